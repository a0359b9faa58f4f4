"""The force model of free-fall orbit estimation, in J2000, vectorised over points and times.

    r'' = R(t) g_ITRF(R(t)^T r) + a_sun + a_moon + a_tide [+ a_drag(r, r')] [+ a_srp(r, t)]

- Geopotential: EGM2008 tide-free to ``degree`` x ``order`` (<= 90), :class:`fgnav.gravity.SphericalHarmonicGravity`
  evaluated in ITRF; R(t) the ITRF -> J2000 rotation of ``fgnav.frames.EarthOrientation`` through the
  interpolator of the truth propagator (``fgnav.orbit``), so both fly the same Earth.
- Sun and Moon: point masses with the indirect term (``fgnav.ephemerides.third_body_accel``) from the
  tabulated positions of ``fgnav.ephemerides.SunMoonTable``.
- Solid Earth tides (``solid_tides=True``): IERS Conventions 2010, sec. 6.2.1, step 1 (eq. 6.6, degree 2,
  frequency independent). Since EGM2008 is tide-free, the whole step-1 correction applies. With one Love
  number k2 for m = 0, 1, 2 the correction of C2m/S2m is the external potential
      dV(r) = k2 GM_b R^5 / (|s|^3 |r|^3) P2(cos psi),   cos psi = s.r / (|s| |r|)
  of each body b at s (the addition theorem turns eq. 6.6 into this). IERS gives k20 = 0.30190,
  k21 = 0.29830, k22 = 0.30102: the mean 0.3004 is used, within 0.6 % of each, i.e. < 1e-9 m/s^2 of a
  tide acceleration of ~1.5e-7 m/s^2 at LEO. Its gradient is evaluated directly in J2000 (no Earth
  rotation enters an instantaneous elastic response).
- Drag (``drag``, :class:`fgnav.orbit.ExponentialDrag` or a mapping of its fields) and SRP (``srp``,
  :class:`fgnav.ephemerides.CannonballSrp` or {"cr_area_over_mass": ...}) as in the truth propagator.

``gradient`` is the gravity gradient of a lower-degree field (``gradient_degree``, default 8, in ITRF and
rotated, G_J2000 = R G_ITRF R^T): the transition matrices of 10-60 s intervals need it to ~1e-3 of
the central term (the terms beyond degree 8 change dg/dr by ~1e-9 1/s^2 against 1.2e-6), and the third
bodies, tides, drag and SRP contribute below 1e-12 1/s^2 and are left out of it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgnav import ephemerides as _eph
from fgnav import gravity as _gravity
from fgnav import orbit as _orbit
from fgnav.constants import GM_MOON, GM_SUN, RADIUS_EGM2008
from fgnav.errors import FgnavInputError

LOVE_K2_MEAN = 0.3004
"""Mean of the IERS 2010 degree-2 elastic Love numbers k20, k21, k22 (0.30190, 0.29830, 0.30102), Table 6.3."""


def solid_tide_accel(r_eci: np.ndarray, body_eci: np.ndarray, gm_body: float, k2: float = LOVE_K2_MEAN,
                     radius: float = RADIUS_EGM2008) -> np.ndarray:
    """Acceleration (N,3) m/s^2 of the degree-2 solid-Earth tide raised by one body (IERS 2010 eq. 6.6, step 1).

    With u = s/|s|: dV = k2 GM_b R^5 / |s|^3 (3/2 (u.r)^2 |r|^-5 - 1/2 |r|^-3), so
        grad dV = k2 GM_b R^5 / |s|^3 [3 (u.r) u |r|^-5 + (3/2 - 15/2 (u.r)^2 / |r|^2) r |r|^-5].
    ``r_eci`` (N,3) and ``body_eci`` (N,3) geocentric in one frame, m.
    """
    sn = np.linalg.norm(body_eci, axis=1)
    u = body_eci / sn[:, None]
    rn2 = np.einsum("ij,ij->i", r_eci, r_eci)
    rn5 = rn2 * rn2 * np.sqrt(rn2)
    ur = np.einsum("ij,ij->i", u, r_eci)
    k = k2 * gm_body * radius**5 / sn**3 / rn5
    return (3.0 * k * ur)[:, None] * u + (k * (1.5 - 7.5 * ur * ur / rn2))[:, None] * r_eci


def _times_for(t: ArrayLike, n: int) -> np.ndarray:
    times = np.asarray(t, dtype=float).reshape(-1)
    if times.size == 1 and n != 1:
        times = np.full(n, float(times[0]))
    if times.size != n:
        raise FgnavInputError(f"OrbitForceModel: {times.size} times for {n} positions")
    return times


def _positions(r_eci: ArrayLike) -> np.ndarray:
    r = np.asarray(r_eci, dtype=float)
    if r.ndim == 1:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3:
        raise FgnavInputError(f"OrbitForceModel: positions must be (N,3) m, got shape {r.shape}")
    return r


class OrbitForceModel:
    """Accelerations (and a gravity gradient) of a satellite in J2000 over one run (module docstring).

    ``epoch_gps_s`` the run epoch (int GPS s); ``t_span`` (t_start, t_end) s since it, the times the model
    will be asked for (Earth orientation and Sun/Moon tables are built over it); ``degree``/``order`` of
    EGM2008 (order defaults to degree); ``sun_moon`` third bodies; ``solid_tides`` the step-1 solid tide;
    ``drag``, ``srp`` optional non-gravitational forces (need ``v_eci``); ``gradient_degree`` the field of
    :meth:`gradient` (0 point mass .. degree). ``field_eci`` (an object with ``accel(r)`` and
    ``accel_and_gradient(r)`` in J2000, e.g. :class:`fgnav.gravity.EstimatorGravity`) replaces the rotating
    EGM2008 field, for tests with a field fixed in inertial space.
    """

    def __init__(self, epoch_gps_s: int, t_span: tuple[float, float], degree: int = 70, order: int | None = None,
                 sun_moon: bool = True, solid_tides: bool = False, drag=None, srp=None, *,
                 gradient_degree: int = 8, field_eci=None) -> None:
        t0, t1 = (float(v) for v in t_span)
        if not (np.isfinite(t0) and np.isfinite(t1) and t1 >= t0):
            raise FgnavInputError(f"OrbitForceModel: t_span must be (t_start, t_end) with t_end >= t_start, "
                                  f"got {t_span!r}")
        order = degree if order is None else order
        if not (0 <= gradient_degree <= degree):
            raise FgnavInputError(f"OrbitForceModel: gradient_degree must be in 0..degree ({degree}), "
                                  f"got {gradient_degree}")
        self.epoch_gps_s = int(epoch_gps_s)
        self.t_span = (t0, t1)
        self.degree, self.order = int(degree), int(order)
        self.sun_moon, self.solid_tides = bool(sun_moon), bool(solid_tides)
        self.drag = _orbit._as_drag(drag)
        self.srp = _orbit._as_srp(srp)
        self.field_eci = field_eci
        self.gradient_degree = int(gradient_degree)
        # Margins so that an interval's integrator stages just past t_end stay inside the tables.
        lo, hi = t0 - 120.0, t1 + 120.0
        if field_eci is None:
            from fgnav.frames import EarthOrientation

            self.field = _gravity.SphericalHarmonicGravity(self.degree, self.order)
            self.gradient_field = _gravity.SphericalHarmonicGravity(self.gradient_degree,
                                                                    min(self.gradient_degree, self.order))
            self._t_shift = lo
            earth = EarthOrientation(self.epoch_gps_s, lo, hi)
            self._rotation = _orbit._EarthRotationInterpolator(_ShiftedEarth(earth, lo), hi - lo)
            pole = self._rotation.many(np.array([0.5 * (t0 + t1) - lo]))[0][:, 2]
        else:
            from fgnav.frames import pole_of_date_rotation

            self._rotation = None
            pole = pole_of_date_rotation(self.epoch_gps_s)[2, :]
        self.pole_eci = pole / np.linalg.norm(pole)
        needs_bodies = self.sun_moon or self.solid_tides or self.srp is not None
        self._bodies = _eph.SunMoonTable(self.epoch_gps_s, lo, hi) if needs_bodies else None

    def rotation_itrf_to_j2000(self, t: ArrayLike) -> np.ndarray:
        """R(t) (N,3,3), r_J2000 = R r_ITRF, from the interpolated Earth orientation."""
        return self._rotation.many(np.asarray(t, dtype=float).reshape(-1) - self._t_shift)

    def geopotential_accel(self, t: ArrayLike, r_eci: ArrayLike) -> np.ndarray:
        """Acceleration (N,3) m/s^2 of the Earth's field alone, J2000."""
        r = _positions(r_eci)
        if self._rotation is None:
            return np.asarray(self.field_eci.accel(r), dtype=float).reshape(-1, 3)
        rot = self.rotation_itrf_to_j2000(_times_for(t, r.shape[0]))
        r_itrf = np.einsum("nji,nj->ni", rot, r)
        return np.einsum("nij,nj->ni", rot, self.field.accel(r_itrf))

    def third_body_accel(self, t: ArrayLike, r_eci: ArrayLike) -> np.ndarray:
        """Sun + Moon perturbing acceleration (N,3) m/s^2, J2000."""
        r = _positions(r_eci)
        sun, moon = self._bodies.many(_times_for(t, r.shape[0]))
        return _eph.third_body_accel(r, sun, GM_SUN) + _eph.third_body_accel(r, moon, GM_MOON)

    def tide_accel(self, t: ArrayLike, r_eci: ArrayLike) -> np.ndarray:
        """Solid-Earth-tide acceleration (N,3) m/s^2 from the Sun and the Moon, J2000 (IERS 2010 step 1)."""
        r = _positions(r_eci)
        sun, moon = self._bodies.many(_times_for(t, r.shape[0]))
        return solid_tide_accel(r, sun, GM_SUN) + solid_tide_accel(r, moon, GM_MOON)

    def accel(self, t: ArrayLike, r_eci: ArrayLike, v_eci: ArrayLike | None = None) -> np.ndarray:
        """Total acceleration (N,3) m/s^2 in J2000 at times ``t`` ((N,) or scalar, s since the epoch) and
        positions ``r_eci`` (N,3) m; ``v_eci`` (N,3) m/s is needed with drag."""
        r = _positions(r_eci)
        times = _times_for(t, r.shape[0])
        a = self.geopotential_accel(times, r)
        if self._bodies is not None:
            sun, moon = self._bodies.many(times)
            if self.sun_moon:
                a = a + _eph.third_body_accel(r, sun, GM_SUN) + _eph.third_body_accel(r, moon, GM_MOON)
            if self.solid_tides:
                a = a + solid_tide_accel(r, sun, GM_SUN) + solid_tide_accel(r, moon, GM_MOON)
            if self.srp is not None:
                a = a + self.srp.accel(r, sun)
        if self.drag is not None:
            if v_eci is None:
                raise FgnavInputError("OrbitForceModel: drag needs the velocities v_eci")
            a = a + self.drag.accel(r, np.asarray(v_eci, dtype=float).reshape(-1, 3), self.pole_eci)
        return a

    def gradient(self, t: ArrayLike, r_eci: ArrayLike) -> np.ndarray:
        """Gravity gradient d a / d r (N,3,3) 1/s^2 in J2000 of the field to ``gradient_degree`` (module docstring)."""
        r = _positions(r_eci)
        if self._rotation is None:
            return np.asarray(self.field_eci.accel_and_gradient(r)[1], dtype=float).reshape(-1, 3, 3)
        rot = self.rotation_itrf_to_j2000(_times_for(t, r.shape[0]))
        r_itrf = np.einsum("nji,nj->ni", rot, r)
        _, grad = self.gradient_field.accel_and_gradient(r_itrf)
        return np.einsum("nij,njk,nlk->nil", rot, grad.reshape(-1, 3, 3), rot)


class _ShiftedEarth:
    """An ``EarthOrientation`` seen with its time origin moved to ``t_shift`` (the truth propagator's
    rotation interpolator starts its grid at 0, the force model's span may start anywhere)."""

    def __init__(self, earth, t_shift: float) -> None:
        self._earth = earth
        self._shift = float(t_shift)

    def r_itrf_to_j2000(self, t: ArrayLike) -> np.ndarray:
        return self._earth.r_itrf_to_j2000(np.asarray(t, dtype=float) + self._shift)

