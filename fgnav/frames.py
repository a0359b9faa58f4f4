"""Reference frames: ITRF <-> J2000 (EME2000) with IAU 2006/2000A and EOP; LVLH and RIC orbit frames.

The terrestrial-to-celestial chain is the CIO-based one of the IERS Conventions 2010 (ch. 5, eq. 5.1),
computed with ERFA (the SOFA routines), followed by the frame bias to J2000 (DESIGN.md: J2000 is the
mean equator and equinox of J2000.0, not the GCRS; they differ by about 23 mas):

    r_GCRS  = C(t)^T R3(-ERA) W(t) r_ITRF              (IERS 2010 eq. 5.1, CIO based)
    r_J2000 = B r_GCRS                                   (B: frame-bias matrix, erfa.bp06)
    r_J2000 = Q(t) Rz(ERA) W(t) r_ITRF,   Q = B C^T      (Q: CIRS -> J2000)

with C = erfa.c2ixys(X + dX, Y + dY, s) (X, Y from the IAU 2006/2000A series erfa.xy06, s from erfa.s06,
celestial pole offsets dX, dY from the EOP), ERA = erfa.era00(UT1), W^T = erfa.pom00(xp, yp, s')
(polar motion with the TIO locator s' from erfa.sp00), and Rz(a) the active rotation by angle a about z.

Velocity: v_J2000 = R v_ITRF + omega x r_J2000, with omega the axial vector of dR/dt R^T (the angular
velocity of ITRF w.r.t. J2000, expressed in J2000). Its dominant part is Q e_z dERA/dt with
dERA/dt = 2 pi 1.00273781191135448 / 86400 * (1 - LOD/86400 s), LOD the slope of the same UT1
interpolation used for ERA; the precession-nutation and polar-motion rates (~1e-11 rad/s, 0.3 mm/s at
GPS radius) are included too, so the velocity transform is the exact time derivative of r_J2000 = R r_ITRF.

``rot_itrf_to_j2000`` evaluates the whole chain at every epoch (about 25 us per epoch);
``EarthOrientation`` evaluates Q and W on a coarse grid over a run and interpolates them (cubic spline),
with ERA computed analytically at every epoch: same result to ~1e-16 rad (measured over 6000 s), at
below 1 us per epoch.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import erfa
import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from fgnav import timescales
from fgnav.constants import ERA_RATE_NOMINAL
from fgnav.errors import FgnavInputError


@functools.lru_cache(maxsize=1)
def frame_bias_matrix() -> np.ndarray:
    """Frame-bias matrix B (3,3): r_J2000 = B r_GCRS (IAU 2006, erfa.bp06; constant)."""
    rb, _, _ = erfa.bp06(2451545.0, 0.0)
    return np.array(rb)


@dataclass(frozen=True)
class _EarthRotationParts:
    q_cirs_to_j2000: np.ndarray  # (N,3,3)
    era: np.ndarray  # (N,) rad
    w_itrf_to_tirs: np.ndarray  # (N,3,3)
    era_rate: np.ndarray  # (N,) rad/s
    q_dot: np.ndarray  # (N,3,3) 1/s
    w_dot: np.ndarray  # (N,3,3) 1/s

    def rotation(self) -> np.ndarray:
        return self.q_cirs_to_j2000 @ _rz_active_times(self.era, self.w_itrf_to_tirs)

    def omega_j2000(self) -> np.ndarray:
        """Angular velocity of ITRF w.r.t. J2000, in J2000: the axial vector of dR/dt R^T.

        With R = Q Rz W: vee(dR/dt R^T) = vee(dQ/dt Q^T) + Q e_z dERA/dt + Q Rz vee(dW/dt W^T).
        """
        q = self.q_cirs_to_j2000
        w_tirs = _vee_of_product(self.w_dot, self.w_itrf_to_tirs)
        c, s = np.cos(self.era), np.sin(self.era)
        w_cirs = np.stack([c * w_tirs[:, 0] - s * w_tirs[:, 1], s * w_tirs[:, 0] + c * w_tirs[:, 1], w_tirs[:, 2]], -1)
        w_cirs[:, 2] += self.era_rate
        return _vee_of_product(self.q_dot, q) + np.einsum("nij,nj->ni", q, w_cirs)


def _vee_of_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Axial vector of the skew part of a b^T, (N,3), without forming the product."""

    def element(i: int, j: int) -> np.ndarray:
        return np.einsum("nk,nk->n", a[:, i], b[:, j])

    return 0.5 * np.stack(
        [element(2, 1) - element(1, 2), element(0, 2) - element(2, 0), element(1, 0) - element(0, 1)], axis=-1
    )


def _rz_active_times(angle: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Rz(angle) @ m for stacks (N,3,3), using the structure of Rz (two rows mixed, one kept)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    out = np.empty_like(m)
    out[:, 0] = c * m[:, 0] - s * m[:, 1]
    out[:, 1] = s * m[:, 0] + c * m[:, 1]
    out[:, 2] = m[:, 2]
    return out


_DIFF_STEP_S = 30.0


def _celestial_and_polar(epoch_gps_s: int, t: np.ndarray, eop: timescales.Eop) -> tuple[np.ndarray, np.ndarray]:
    """Q = B C^T (CIRS -> J2000) and W (ITRF -> TIRS) at each epoch, both (N,3,3)."""
    tt1, tt2 = timescales.gps_to_jd_tt(epoch_gps_s, t)
    x, y = erfa.xy06(tt1, tt2)
    s = erfa.s06(tt1, tt2, x, y)
    c2i = erfa.c2ixys(x + eop.dx, y + eop.dy, s)
    q = frame_bias_matrix() @ np.swapaxes(c2i, -1, -2)
    sp = erfa.sp00(tt1, tt2)
    w = np.swapaxes(erfa.pom00(eop.xp, eop.yp, sp), -1, -2)
    return q, w


def _era_and_rate(epoch_gps_s: int, t: np.ndarray, eop: timescales.Eop) -> tuple[np.ndarray, np.ndarray]:
    ut1_1, ut1_2 = timescales.ut1_from_ut1_minus_tai(epoch_gps_s, t, eop.ut1_minus_tai_s)
    era = erfa.era00(ut1_1, ut1_2)
    return era, ERA_RATE_NOMINAL * (1.0 - eop.lod_s / 86400.0)


def _parts_exact(
    epoch_gps_s: int, t: ArrayLike, eop: timescales.Eop | None, with_rates: bool = False
) -> _EarthRotationParts:
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    eop_fixed = eop is not None
    if eop is None:
        eop = timescales.eop_at(epoch_gps_s, t)
    else:
        eop = timescales.Eop(
            *(
                np.broadcast_to(np.asarray(f, dtype=np.float64), t.shape)
                for f in (eop.xp, eop.yp, eop.ut1_minus_tai_s, eop.dx, eop.dy, eop.lod_s)
            )
        )
    q, w = _celestial_and_polar(epoch_gps_s, t, eop)
    era, rate = _era_and_rate(epoch_gps_s, t, eop)
    if with_rates:
        # slow parts differentiated by central differences (their rates are ~1e-11 rad/s); EOP given by
        # the caller are taken as constant, table EOP are re-interpolated
        eop_p = eop if eop_fixed else timescales.eop_at(epoch_gps_s, t + _DIFF_STEP_S)
        eop_m = eop if eop_fixed else timescales.eop_at(epoch_gps_s, t - _DIFF_STEP_S)
        q_p, w_p = _celestial_and_polar(epoch_gps_s, t + _DIFF_STEP_S, eop_p)
        q_m, w_m = _celestial_and_polar(epoch_gps_s, t - _DIFF_STEP_S, eop_m)
        q_dot, w_dot = (q_p - q_m) / (2 * _DIFF_STEP_S), (w_p - w_m) / (2 * _DIFF_STEP_S)
    else:
        q_dot = w_dot = np.zeros_like(q)
    return _EarthRotationParts(q, era, w, rate, q_dot, w_dot)


def rot_itrf_to_j2000(epoch_gps_s: int, t: ArrayLike, eop: timescales.Eop | None = None) -> np.ndarray:
    """Rotation matrices (N,3,3) with r_J2000 = R @ r_ITRF at GPS times ``epoch_gps_s + t``.

    Full IAU 2006/2000A CIO-based chain at every epoch plus frame bias (module docstring). EOP come
    from the IERS table (timescales.eop_at) unless ``eop`` is given (e.g. a published example's values).
    """
    return _parts_exact(epoch_gps_s, t, eop).rotation()


def rot_itrf_to_gcrs(epoch_gps_s: int, t: ArrayLike, eop: timescales.Eop | None = None) -> np.ndarray:
    """Rotation matrices (N,3,3) with r_GCRS = R @ r_ITRF (the same chain without the frame bias)."""
    return frame_bias_matrix().T @ rot_itrf_to_j2000(epoch_gps_s, t, eop)


def omega_earth_j2000(epoch_gps_s: int, t: ArrayLike, eop: timescales.Eop | None = None) -> np.ndarray:
    """Angular velocity (N,3) rad/s of ITRF w.r.t. J2000, expressed in J2000 (exact chain, module notes)."""
    parts = _parts_exact(epoch_gps_s, t, eop, with_rates=True)
    return parts.omega_j2000()


def itrf_to_j2000_exact(
    epoch_gps_s: int,
    t: ArrayLike,
    r_itrf: ArrayLike,
    v_itrf: ArrayLike | None = None,
    eop: timescales.Eop | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Position (m) and optionally velocity (m/s) ITRF -> J2000 with the exact chain at every epoch.

    v_J2000 = R v_ITRF + omega x r_J2000. Inputs (3,) or (N,3); outputs (N,3).
    """
    parts = _parts_exact(epoch_gps_s, t, eop, with_rates=v_itrf is not None)
    rot = parts.rotation()
    return _apply_forward(rot, parts.omega_j2000(), r_itrf, v_itrf)


def _as_vectors(x: ArrayLike, n: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1:] != (3,) or x.ndim > 2:
        raise FgnavInputError(f"frames: {name} must have shape (3,) or (N,3), got {x.shape}")
    return np.broadcast_to(x, (n, 3))


def _apply_forward(rot, omega, r, v):
    n = rot.shape[0]
    r_out = np.einsum("nij,nj->ni", rot, _as_vectors(r, n, "r"))
    if v is None:
        return r_out, None
    v_out = np.einsum("nij,nj->ni", rot, _as_vectors(v, n, "v")) + np.cross(omega, r_out)
    return r_out, v_out


def _apply_inverse(rot, omega, r, v):
    n = rot.shape[0]
    r_in = _as_vectors(r, n, "r")
    r_out = np.einsum("nji,nj->ni", rot, r_in)
    if v is None:
        return r_out, None
    v_rel = _as_vectors(v, n, "v") - np.cross(omega, r_in)
    return r_out, np.einsum("nji,nj->ni", rot, v_rel)


class EarthOrientation:
    """Fast ITRF <-> J2000 over one run: slow parts on a grid, Earth rotation angle exact per epoch.

    Q (CIRS -> J2000, precession-nutation-bias with dX, dY) and W (ITRF -> TIRS, polar motion with s')
    are evaluated with the exact chain every ``step_s`` seconds over ``[t_start, t_end]`` (plus two steps
    of margin) and interpolated element-wise by cubic splines; ERA(UT1) and its rate are computed at each
    requested epoch from the same EOP interpolation as ``rot_itrf_to_j2000``. The nutation's shortest
    periods (days) make the spline error negligible: measured ~1e-16 rad with the default step.
    Times ``t`` are seconds since ``epoch_gps_s`` (GPS).
    """

    def __init__(self, epoch_gps_s: int, t_start: float, t_end: float, step_s: float = 600.0) -> None:
        if not (np.isfinite(t_start) and np.isfinite(t_end) and t_end >= t_start):
            raise FgnavInputError(f"frames.EarthOrientation: need t_start <= t_end, got {t_start}, {t_end}")
        if not step_s > 0:
            raise FgnavInputError(f"frames.EarthOrientation: step_s must be > 0, got {step_s}")
        self.epoch_gps_s = int(epoch_gps_s)
        n_steps = max(int(np.ceil((t_end - t_start) / step_s)), 1)
        grid = t_start - 2.0 * step_s + step_s * np.arange(n_steps + 5)
        self.t_min, self.t_max = float(grid[0]), float(grid[-1])
        eop = timescales.eop_at(self.epoch_gps_s, grid)
        q, w = _celestial_and_polar(self.epoch_gps_s, grid, eop)
        self._q_spline = CubicSpline(grid, q.reshape(-1, 9), axis=0)
        self._w_spline = CubicSpline(grid, w.reshape(-1, 9), axis=0)
        self._q_dot_spline = self._q_spline.derivative()
        self._w_dot_spline = self._w_spline.derivative()
        self._eop_table = timescales.load_eop_table()

    def _check(self, t: ArrayLike) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.ndim != 1:
            raise FgnavInputError(f"frames.EarthOrientation: t must be 1-D, got shape {t.shape}")
        if t.size and (t.min() < self.t_min or t.max() > self.t_max):
            raise FgnavInputError(
                f"frames.EarthOrientation: t in [{t.min()}, {t.max()}] s outside the grid "
                f"[{self.t_min}, {self.t_max}] s built for this run"
            )
        return t

    def _parts(self, t: ArrayLike, with_rates: bool = False) -> _EarthRotationParts:
        t = self._check(t)
        eop = timescales.eop_at(self.epoch_gps_s, t, self._eop_table)
        era, rate = _era_and_rate(self.epoch_gps_s, t, eop)
        q = self._q_spline(t).reshape(-1, 3, 3)
        w = self._w_spline(t).reshape(-1, 3, 3)
        if with_rates:
            q_dot = self._q_dot_spline(t).reshape(-1, 3, 3)
            w_dot = self._w_dot_spline(t).reshape(-1, 3, 3)
        else:
            q_dot = w_dot = np.zeros_like(q)
        return _EarthRotationParts(q, era, w, rate, q_dot, w_dot)

    def r_itrf_to_j2000(self, t: ArrayLike) -> np.ndarray:
        """Rotation matrices (N,3,3), r_J2000 = R @ r_ITRF."""
        return self._parts(t).rotation()

    def r_j2000_to_itrf(self, t: ArrayLike) -> np.ndarray:
        """Rotation matrices (N,3,3), r_ITRF = R @ r_J2000 (transpose of r_itrf_to_j2000)."""
        return np.swapaxes(self.r_itrf_to_j2000(t), -1, -2)

    def omega_itrf_in_j2000(self, t: ArrayLike) -> np.ndarray:
        """Angular velocity (N,3) rad/s of ITRF w.r.t. J2000, in J2000 (axial vector of dR/dt R^T)."""
        parts = self._parts(t, with_rates=True)
        return parts.omega_j2000()

    def itrf_to_j2000(
        self, t: ArrayLike, r: ArrayLike, v: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """ITRF position (m) [and velocity (m/s)] to J2000: r' = R r, v' = R v + omega x r'. (N,3)."""
        parts = self._parts(t, with_rates=v is not None)
        rot = parts.rotation()
        return _apply_forward(rot, parts.omega_j2000() if v is not None else None, r, v)

    def j2000_to_itrf(
        self, t: ArrayLike, r: ArrayLike, v: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """J2000 position (m) [and velocity (m/s)] to ITRF: r' = R^T r, v' = R^T (v - omega x r). (N,3)."""
        parts = self._parts(t, with_rates=v is not None)
        rot = parts.rotation()
        return _apply_inverse(rot, parts.omega_j2000() if v is not None else None, r, v)


def pole_of_date_rotation(epoch_gps_s: int) -> np.ndarray:
    """Rotation (3,3) J2000 -> true equator of date (CIRS: z = CIP, x = CIO) at ``epoch_gps_s``.

    For zonal gravity, which depends only on the pole: M = Q^T = C B^T. Neglected: polar motion (the
    figure axis is within ~0.5" of the CIP) and the pole's drift over a run (< 1e-8 rad per day). Each epoch's
    rotation is computed once per process (every estimator of a run asks for the same one).
    """
    return _pole_of_date_rotation(int(epoch_gps_s)).copy()


@functools.lru_cache(maxsize=32)
def _pole_of_date_rotation(epoch_gps_s: int) -> np.ndarray:
    parts = _parts_exact(epoch_gps_s, np.zeros(1), None)
    return parts.q_cirs_to_j2000[0].T.copy()


def _unit(x: np.ndarray, name: str) -> np.ndarray:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(norm == 0.0):
        raise FgnavInputError(f"frames: zero-length {name} vector")
    return x / norm


def rot_j2000_to_lvlh(r_eci: ArrayLike, v_eci: ArrayLike) -> np.ndarray:
    """Rotation matrices (N,3,3), v_LVLH = C v_J2000; rows are the LVLH axes in J2000.

    LVLH (nadir-pointing): z = -r/|r|, y = -h/|h| with h = r x v, x = y x z (along velocity for a
    circular orbit).
    """
    r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v_eci, dtype=np.float64))
    z = -_unit(r, "r_eci")
    y = -_unit(np.cross(r, v), "angular momentum")
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-2)


def rot_j2000_to_ric(r_eci: ArrayLike, v_eci: ArrayLike) -> np.ndarray:
    """Rotation matrices (N,3,3), rows radial, in-track, cross-track: R = r/|r|, C = h/|h|, I = C x R."""
    r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v_eci, dtype=np.float64))
    radial = _unit(r, "r_eci")
    cross = _unit(np.cross(r, v), "angular momentum")
    return np.stack([radial, np.cross(cross, radial), cross], axis=-2)
