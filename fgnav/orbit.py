"""Truth orbit propagation in J2000 with an EGM2008 field evaluated in ITRF, dense output at the IMU rate.

Equations of motion (J2000, inertial):

    r'' = R(t) g_ITRF(R(t)^T r) [+ a_sun(r, t) + a_moon(r, t)] [+ a_drag(r, r')] [+ a_srp(r, t)] [+ a_thrust(t, r, r')]

with R(t) the ITRF -> J2000 rotation of ``fgnav.frames.EarthOrientation`` and g the gravity field of
``fgnav.gravity``. Integrated by scipy's DOP853 (Dormand-Prince 8(5,3), Hairer, Norsett & Wanner,
Solving ODEs I, 1993) with its 7th-order dense output, evaluated at every output time in one
vectorised pass; the force model is then recomputed at the outputs (vectorised) for ``a_eci``.

Gravity options:

- ``"point_mass"``: GM/r^2 (EGM2008 GM), no Earth orientation needed.
- ``"j2"`` / ``"zonal"`` (``degree`` 2..6): EGM2008 zonal field about the true pole of date at the epoch
  (``frames.pole_of_date_rotation``, held constant over the run), no Earth rotation needed.
- ``"egm2008"``: the spherical-harmonic field to ``degree`` x ``order`` (default 20 x 20) in ITRF.

Drag (optional, :class:`ExponentialDrag`): exponential atmosphere co-rotating with the Earth.

Third bodies (optional, ``third_body=True``): the Sun (ERFA's Earth ephemeris) and the Moon (Montenbruck &
Gill low-precision series) of ``fgnav.ephemerides``, both geocentric J2000, with the indirect term,
a = GM_b ((s - r)/|s - r|^3 - s/|s|^3) (``fgnav.ephemerides``); tabulated every 30 min and spline
interpolated (``ephemerides.SunMoonTable``), so they cost microseconds per right-hand side. Gravitational:
part of ``a_eci``, not of ``a_nongrav_eci``.

Solar radiation pressure (optional, ``srp``: :class:`fgnav.ephemerides.CannonballSrp`): cannonball model
with a cylindrical Earth shadow. Orbit burns (optional, ``burns``: :class:`fgnav.thrust.Burn`): constant thrust
over windows, integrated piecewise between the burn edges. Drag, SRP and thrust are the non-gravitational
(specific) forces, returned as ``a_nongrav_eci``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from fgnav import ephemerides as _eph
from fgnav import gravity as _gravity
from fgnav import thrust as _thrust
from fgnav.constants import (
    ERA_RATE_NOMINAL,
    FLATTENING_WGS84,
    GM_EGM2008,
    GM_MOON,
    GM_SUN,
    RADIUS_EGM2008,
    RADIUS_WGS84,
)
from fgnav.errors import FgnavInputError

GRAVITY_MODELS = ("point_mass", "j2", "zonal", "egm2008")


@dataclass(frozen=True)
class ExponentialDrag:
    """Atmospheric drag with an exponential density profile, atmosphere co-rotating with the Earth.

    a_drag = -1/2 rho(h) B |v_rel| v_rel,  v_rel = v - omega_E x r,  rho(h) = rho0 exp(-(h - h0)/H),
    omega_E the rate of the Earth rotation angle (``constants.ERA_RATE_NOMINAL``, the rotation of the truth
    field) about the pole of date.
    B = C_D A / m (m^2/kg). Defaults: the 500-600 km band of Vallado, Fundamentals of Astrodynamics
    (4th ed., 2013), Table 8-4 (rho0 = 6.967e-13 kg/m^3 at 500 km, H = 63.822 km). Height above an
    ellipsoid approximated at the geocentric latitude, h = |r| - a (1 - f sin^2 phi).
    """

    ballistic_coefficient: float
    rho0: float = 6.967e-13
    h0: float = 500.0e3
    scale_height: float = 63.822e3

    def __post_init__(self) -> None:
        for name in ("ballistic_coefficient", "rho0", "scale_height"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise FgnavInputError(f"ExponentialDrag: {name} must be a positive number, got {value!r}")

    def accel(self, r_eci: np.ndarray, v_eci: np.ndarray, pole_eci: np.ndarray) -> np.ndarray:
        """Drag acceleration (N,3) m/s^2 for positions (N,3) m and velocities (N,3) m/s in J2000."""
        rn = np.linalg.norm(r_eci, axis=1)
        sin_phi = (r_eci @ pole_eci) / rn
        h = rn - RADIUS_WGS84 * (1.0 - FLATTENING_WGS84 * sin_phi**2)
        rho = self.rho0 * np.exp(-(h - self.h0) / self.scale_height)
        v_rel = v_eci - np.cross(ERA_RATE_NOMINAL * pole_eci, r_eci)
        speed = np.linalg.norm(v_rel, axis=1)
        return (-0.5 * self.ballistic_coefficient * rho * speed)[:, None] * v_rel


@dataclass
class OrbitTruth:
    """Truth trajectory at the output times, J2000, SI.

    ``t`` (N,) s since ``epoch_gps_s``; ``r_eci``, ``v_eci`` (N,3) m, m/s; ``a_eci`` (N,3) total
    acceleration m/s^2; ``a_nongrav_eci`` (N,3) non-gravitational acceleration (the specific force an
    accelerometer at the centre of mass senses: drag and solar radiation pressure; zero without them).
    ``info`` holds the model and integrator figures (gravity, degree, order, rtol, atol, n_rhs, n_steps,
    drag, third_body, srp).
    """

    t: np.ndarray
    r_eci: np.ndarray
    v_eci: np.ndarray
    a_eci: np.ndarray
    a_nongrav_eci: np.ndarray
    epoch_gps_s: int = 0
    info: dict = field(default_factory=dict)


class _EarthRotationInterpolator:
    """ITRF -> J2000 rotation R(t) = S(t) Rz(w0 t) from a grid of ``EarthOrientation`` matrices.

    S(t) = R(t) Rz(w0 t)^T carries precession-nutation, polar motion and UT1 - w0 t: slow, so a cubic
    spline of its elements on a 60 s grid reproduces R(t) to < 1e-13 rad (checked in tests); Rz(w0 t)
    is exact. This gives the integrator a rotation in a few microseconds per call.
    """

    def __init__(self, earth, t_end: float, step_s: float = 60.0) -> None:
        n = max(int(math.ceil(t_end / step_s)), 1)
        grid = step_s * np.arange(-1, n + 2, dtype=float)
        rot = earth.r_itrf_to_j2000(grid)
        s = np.einsum("nij,nkj->nik", rot, self._rz(grid))
        self._spline = CubicSpline(grid, s.reshape(-1, 9), axis=0)
        self._t0 = float(grid[0])
        self._step = float(step_s)
        self._coef = [np.ascontiguousarray(self._spline.c[k]) for k in range(4)]
        self._nseg = self._coef[0].shape[0]

    @staticmethod
    def _rz(t: np.ndarray) -> np.ndarray:
        c, s = np.cos(ERA_RATE_NOMINAL * t), np.sin(ERA_RATE_NOMINAL * t)
        out = np.zeros((t.size, 3, 3))
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
        return out

    def one(self, t: float) -> np.ndarray:
        """R(t) (3,3) for a single time."""
        i = min(max(int((t - self._t0) // self._step), 0), self._nseg - 1)
        dt = t - (self._t0 + i * self._step)
        c0, c1, c2, c3 = self._coef
        s = (((c0[i] * dt + c1[i]) * dt + c2[i]) * dt + c3[i]).reshape(3, 3)
        th = ERA_RATE_NOMINAL * t
        c, sn = math.cos(th), math.sin(th)
        out = np.empty((3, 3))
        out[:, 0] = c * s[:, 0] + sn * s[:, 1]
        out[:, 1] = c * s[:, 1] - sn * s[:, 0]
        out[:, 2] = s[:, 2]
        return out

    def many(self, t: np.ndarray) -> np.ndarray:
        """R(t) (N,3,3) for an array of times."""
        s = self._spline(t).reshape(-1, 3, 3)
        return np.einsum("nij,njk->nik", s, self._rz(t))


def _as_drag(drag) -> ExponentialDrag | None:
    """None, an ExponentialDrag, or a mapping of its fields (e.g. {"ballistic_coefficient": 0.02})."""
    if drag is None or isinstance(drag, ExponentialDrag):
        return drag
    if isinstance(drag, Mapping):
        known = set(ExponentialDrag.__dataclass_fields__)
        unknown = sorted(set(drag) - known)
        if unknown or "ballistic_coefficient" not in drag:
            raise FgnavInputError(
                f"propagate_truth: drag keys must be among {sorted(known)} and include ballistic_coefficient, "
                f"got {dict(drag)!r}"
            )
        return ExponentialDrag(**{k: float(v) for k, v in drag.items()})
    raise FgnavInputError(f"propagate_truth: drag must be None, an ExponentialDrag or a mapping, got {drag!r}")


def _as_srp(srp) -> _eph.CannonballSrp | None:
    """None, a CannonballSrp, or a mapping of its fields (e.g. {"cr_area_over_mass": 0.02})."""
    if srp is None or isinstance(srp, _eph.CannonballSrp):
        return srp
    if isinstance(srp, Mapping):
        if set(srp) != {"cr_area_over_mass"}:
            raise FgnavInputError(f"propagate_truth: srp keys must be exactly ['cr_area_over_mass'], got {dict(srp)!r}")
        return _eph.CannonballSrp(float(srp["cr_area_over_mass"]))
    raise FgnavInputError(f"propagate_truth: srp must be None, a CannonballSrp or a mapping, got {srp!r}")


def _third_body_one(r: np.ndarray, s: np.ndarray, gm: float) -> np.ndarray:
    """Scalar-position form of ``ephemerides.third_body_accel`` for the integrator (no array-norm overhead)."""
    d = s - r
    dn2 = float(d @ d)
    sn2 = float(s @ s)
    return gm * (d / (dn2 * math.sqrt(dn2)) - s / (sn2 * math.sqrt(sn2)))


def _check_inputs(r0_eci, v0_eci, t_out) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r0 = np.asarray(r0_eci, dtype=float).reshape(-1)
    v0 = np.asarray(v0_eci, dtype=float).reshape(-1)
    t = np.asarray(t_out, dtype=float).reshape(-1)
    if r0.shape != (3,) or not np.all(np.isfinite(r0)) or np.linalg.norm(r0) < 6.0e6:
        raise FgnavInputError(
            f"propagate_truth: r0_eci must be a finite (3,) position outside the Earth, got {r0_eci!r}"
        )
    if v0.shape != (3,) or not np.all(np.isfinite(v0)):
        raise FgnavInputError(f"propagate_truth: v0_eci must be a finite (3,) velocity, got {v0_eci!r}")
    if t.size == 0 or not np.all(np.isfinite(t)) or t[0] < 0.0 or np.any(np.diff(t) < 0.0):
        raise FgnavInputError("propagate_truth: t_out must be a non-empty, non-decreasing array of times >= 0 s, "
                              f"got {t.size} values starting {t[:3]!r}")
    return r0, v0, t


def propagate_truth(
    epoch_gps_s: int,
    r0_eci,
    v0_eci,
    t_out,
    gravity: str = "egm2008",
    degree: int = 20,
    drag: ExponentialDrag | None = None,
    *,
    order: int | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-6,
    earth=None,
    third_body: bool = False,
    srp: _eph.CannonballSrp | Mapping | None = None,
    sun_moon: _eph.SunMoonTable | None = None,
    burns: Sequence[_thrust.Burn] = (),
) -> OrbitTruth:
    """Propagate the truth orbit from (r0_eci, v0_eci) at t = 0 (``epoch_gps_s``) to the times ``t_out``.

    Parameters: position (3,) m and velocity (3,) m/s in J2000 at the epoch; ``t_out`` (N,) s since the
    epoch, non-decreasing, >= 0; ``gravity`` one of ``GRAVITY_MODELS`` with ``degree`` (and ``order``,
    default = degree, for ``"egm2008"``; degree <= 90, the shipped coefficients); ``drag`` an
    :class:`ExponentialDrag`, a mapping of its fields, or None; ``rtol`` and
    ``atol`` (m for position; m/s scaled by 1e-3 for velocity) of DOP853; ``earth`` an existing
    ``frames.EarthOrientation`` covering [0, max(t_out)] (built here when needed and not given);
    ``third_body`` adds the Sun and Moon attractions; ``srp`` a :class:`fgnav.ephemerides.CannonballSrp` or a
    mapping {"cr_area_over_mass": C_R A/m in m^2/kg}, or None; ``sun_moon`` an existing
    :class:`fgnav.ephemerides.SunMoonTable` covering [0, max(t_out)] (built here when needed and not given);
    ``burns`` constant-thrust windows (:class:`fgnav.thrust.Burn`): the run is integrated piecewise between their
    edges (each piece a fresh DOP853 start, so no step straddles a thrust discontinuity) and their acceleration
    is part of ``a_eci`` and ``a_nongrav_eci`` on [start_s, end_s).

    Returns :class:`OrbitTruth` at ``t_out``.
    """
    r0, v0, t_eval = _check_inputs(r0_eci, v0_eci, t_out)
    if gravity not in GRAVITY_MODELS:
        raise FgnavInputError(f"propagate_truth: gravity must be one of {GRAVITY_MODELS}, got {gravity!r}")
    drag = _as_drag(drag)
    srp = _as_srp(srp)
    if not (0.0 < rtol < 1e-3 and atol > 0.0):
        raise FgnavInputError(f"propagate_truth: need 0 < rtol < 1e-3 and atol > 0, got rtol={rtol}, atol={atol}")
    t_end = float(t_eval[-1])
    gm = GM_EGM2008

    rotation = None
    if gravity == "egm2008":
        if earth is None:
            from fgnav.frames import EarthOrientation

            earth = EarthOrientation(epoch_gps_s, 0.0, max(t_end, 1.0))
        rotation = _EarthRotationInterpolator(earth, max(t_end, 1.0))
        field_model = _gravity.SphericalHarmonicGravity(degree, degree if order is None else order)
        rot_mid = rotation.one(0.5 * t_end)
        pole_eci = rot_mid[:, 2].copy()
    else:
        from fgnav.frames import pole_of_date_rotation

        pole_eci = pole_of_date_rotation(epoch_gps_s)[2, :].copy()
        zonal_degree = {"point_mass": 0, "j2": 2}.get(gravity, degree)
        if gravity == "zonal" and zonal_degree not in (2, 3, 4, 5, 6):
            raise FgnavInputError(f"propagate_truth: zonal degree must be 2..6, got {degree!r}")
        field_model = _gravity.ZonalGravity(zonal_degree, gm, RADIUS_EGM2008, pole=pole_eci)

    if (third_body or srp is not None) and sun_moon is None:
        sun_moon = _eph.SunMoonTable(epoch_gps_s, 0.0, max(t_end, 1.0))
    if sun_moon is not None and (sun_moon.epoch_gps_s != int(epoch_gps_s) or sun_moon.t_min > 0.0
                                 or sun_moon.t_max < t_end):
        raise FgnavInputError(f"propagate_truth: sun_moon table for epoch {sun_moon.epoch_gps_s} "
                              f"[{sun_moon.t_min}, {sun_moon.t_max}] s does not cover epoch {epoch_gps_s} "
                              f"[0, {t_end}] s")

    n_rhs = 0
    thrusting: list[_thrust.Burn] = []

    def accel_one(t: float, r: np.ndarray) -> np.ndarray:
        if rotation is None:
            return field_model.accel(r)
        rot = rotation.one(t)
        return rot @ field_model.accel(rot.T @ r)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        nonlocal n_rhs
        n_rhs += 1
        r = y[:3]
        a = accel_one(t, r)
        if drag is not None:
            a = a + drag.accel(r[None], y[None, 3:], pole_eci)[0]
        if sun_moon is not None:
            sun, moon = sun_moon.one(t)
            if third_body:
                a = a + _third_body_one(r, sun, GM_SUN) + _third_body_one(r, moon, GM_MOON)
            if srp is not None:
                a = a + srp.accel(r, sun)
        for burn in thrusting:
            a = a + burn.accel_eci(r[None], y[None, 3:])[0]
        return np.concatenate((y[3:], a))

    y0 = np.concatenate((r0, v0))
    atol_vec = np.array([atol] * 3 + [atol * 1e-3] * 3)
    if t_end > 0.0:
        # one piece without burns; else pieces between burn edges, each output time in the piece it opens
        edges = np.concatenate(([0.0], _thrust.burn_edges(burns, t_end), [t_end]))
        piece = np.clip(np.searchsorted(edges, t_eval, side="right") - 1, 0, edges.size - 2)
        states = np.empty((t_eval.size, 6))
        n_steps = 0
        y_start = y0
        for k in range(edges.size - 1):
            thrusting[:] = _thrust.active_burns(burns, edges[k], edges[k + 1])
            sol = solve_ivp(rhs, (edges[k], edges[k + 1]), y_start, method="DOP853", rtol=rtol, atol=atol_vec,
                            dense_output=True)
            if not sol.success:
                raise RuntimeError(f"propagate_truth: integration failed: {sol.message}")
            here = piece == k
            states[here] = sol.sol(t_eval[here]).T
            n_steps += int(sol.t.size - 1)
            y_start = sol.y[:, -1]
        # The dense output at exactly t = 0 is the initial state; keep it bit-exact.
        states[t_eval == 0.0] = y0
    else:
        states = np.tile(y0, (t_eval.size, 1))
        n_steps = 0
    r_eci = np.ascontiguousarray(states[:, :3])
    v_eci = np.ascontiguousarray(states[:, 3:])

    if rotation is None:
        a_grav = field_model.accel(r_eci)
    else:
        a_grav = _field_accel_at_outputs(field_model, rotation, t_eval, r_eci, gm, pole_eci)
    a_nongrav = np.zeros_like(r_eci) if drag is None else drag.accel(r_eci, v_eci, pole_eci)
    if burns:
        a_nongrav = a_nongrav + _thrust.thrust_accel_eci(burns, t_eval, r_eci, v_eci)
    if sun_moon is not None:
        if third_body:
            a_grav = a_grav + _smooth_at_outputs(t_eval, r_eci, lambda tc, rc: _third_body_many(sun_moon, tc, rc))
        if srp is not None:
            # Not smooth across shadow boundaries: evaluated at every output.
            a_nongrav = a_nongrav + srp.accel(r_eci, sun_moon.many(t_eval)[0])
    info = {
        "gravity": gravity,
        "degree": {"point_mass": 0, "j2": 2}.get(gravity, degree),
        "order": 0 if gravity != "egm2008" else (degree if order is None else order),
        "gm": gm,
        "rtol": rtol,
        "atol": atol,
        "n_rhs": n_rhs,
        "n_steps": n_steps,
        "drag": None if drag is None else drag.__dict__.copy(),
        "third_body": bool(third_body),
        "srp": None if srp is None else srp.__dict__.copy(),
        "burns": len(burns),
    }
    return OrbitTruth(t_eval.copy(), r_eci, v_eci, a_grav + a_nongrav, a_nongrav, int(epoch_gps_s), info)


def _field_accel_eci(field_model, rotation, t: np.ndarray, r_eci: np.ndarray) -> np.ndarray:
    """The ITRF field at J2000 positions, rotated to J2000, in chunks."""
    out = np.empty_like(r_eci)
    chunk = 65536
    for start in range(0, t.size, chunk):
        sl = slice(start, start + chunk)
        rot = rotation.many(t[sl])
        r_itrf = np.einsum("nji,nj->ni", rot, r_eci[sl])
        out[sl] = np.einsum("nij,nj->ni", rot, field_model.accel(r_itrf))
    return out


def _field_accel_at_outputs(field_model, rotation, t: np.ndarray, r_eci: np.ndarray, gm: float,
                            pole_eci: np.ndarray, max_spacing_s: float = 1.0) -> np.ndarray:
    """Full-field acceleration at dense outputs (e.g. 600,001 IMU times) without evaluating 20x20 everywhere.

    a = a_J2(r) exactly at every output + the smooth remainder (a_field - a_J2) evaluated on a subset spaced
    at most ``max_spacing_s`` apart and interpolated by a cubic spline along the trajectory. The remainder
    (~1e-4 m/s^2) varies on time scales of minutes (degree 20 over a 96 min orbit), so the spline error at
    1 s spacing is far below 1e-12 m/s^2.
    """
    n = t.size
    if n < 4:
        return _field_accel_eci(field_model, rotation, t, r_eci)
    spacing = float(np.median(np.diff(t))) if n > 1 else 0.0
    stride = int(max_spacing_s // spacing) if spacing > 0 else 1
    if stride <= 1:
        return _field_accel_eci(field_model, rotation, t, r_eci)
    from scipy.interpolate import CubicSpline

    coarse = np.unique(np.concatenate([np.arange(0, n, stride), [n - 1]]))
    j2 = _gravity.ZonalGravity(2, gm, RADIUS_EGM2008, pole=pole_eci)
    remainder = _field_accel_eci(field_model, rotation, t[coarse], r_eci[coarse]) - j2.accel(r_eci[coarse])
    return j2.accel(r_eci) + CubicSpline(t[coarse], remainder, axis=0)(t)


def _third_body_many(sun_moon: _eph.SunMoonTable, t: np.ndarray, r_eci: np.ndarray) -> np.ndarray:
    """Sun + Moon perturbing acceleration (N,3) m/s^2 at J2000 positions r_eci and times t."""
    sun, moon = sun_moon.many(t)
    return _eph.third_body_accel(r_eci, sun, GM_SUN) + _eph.third_body_accel(r_eci, moon, GM_MOON)


def _smooth_at_outputs(t: np.ndarray, r_eci: np.ndarray, accel, max_spacing_s: float = 1.0) -> np.ndarray:
    """A smooth acceleration ``accel(t, r)`` at dense outputs: evaluated on outputs at most ``max_spacing_s``
    apart and spline-interpolated along the trajectory (third-body terms vary over the orbit period, so the
    cubic-spline error at 1 s spacing is ~1e-18 m/s^2)."""
    n = t.size
    spacing = float(np.median(np.diff(t))) if n > 1 else 0.0
    stride = int(max_spacing_s // spacing) if spacing > 0 else 1
    if n < 4 or stride <= 1:
        return accel(t, r_eci)
    coarse = np.unique(np.concatenate([np.arange(0, n, stride), [n - 1]]))
    return CubicSpline(t[coarse], accel(t[coarse], r_eci[coarse]), axis=0)(t)
