"""Geocentric Sun and Moon positions and directions in J2000, third-body and solar-radiation-pressure accelerations.

The one source of Sun and Moon positions in fgnav: the truth orbit's third-body forces, the star
trackers' exclusion angles and the radiation pressure all call this module.

Frames. Every position returned here is geocentric, in J2000 (EME2000: mean equator and equinox of
J2000.0), metres, geometric (no light time, no aberration: a gravitational or radiation-pressure force
is computed from where the body is, the ~8 min light time of the Sun changing its direction by only
~20 arcsec).

- Sun, ``model="epv00"`` (default): ``erfa.epv00`` (SOFA, a fit to JPL DE405, ~km accuracy for the
  Earth), the negated heliocentric Earth vector, in BCRS = ICRS axes, rotated to J2000 by the frame bias
  (``frames.frame_bias_matrix``). ``model="analytic"``: the low-precision Kepler series of Montenbruck &
  Gill, *Satellite Orbits* (2000), sect. 3.3.2, eqs. (3.43)-(3.46): ecliptic longitude and distance from
  the Sun's mean anomaly, referred to the mean ecliptic and equinox of J2000 (no precession term),
  rotated to the equator by the J2000 obliquity eps = 23.43929111 deg. The book holds the longitude of
  perihelion at 282.9400 deg; it moves by 0.3225 deg per century relative to the fixed J2000 equinox
  (1.7195 deg/century of date, Simon et al. 1994, minus the 1.3970 deg/century general precession), which
  is added here: without it the longitude drifts by 0.0034 deg per year from 2000. Accuracy then ~0.005 deg
  in direction and 1e-4 in distance (measured against epv00 in tests).
- Moon: the low-precision series of Montenbruck & Gill sect. 3.3.2, eqs. (3.47)-(3.49) (after Brown's
  lunar theory): 14 terms in longitude, 8 in latitude, 9 in distance, in Delaunay arguments. The mean
  longitude carries the -1.3972 deg T precession term, so lambda, beta refer to the mean ecliptic and
  equinox of J2000 and the same rotation by eps(J2000) gives J2000 equatorial coordinates; using the
  mean-of-date equinox instead would be wrong by 1.3972 deg per century (0.3 deg in 2022). Accuracy a
  few arcminutes and a few hundred km (measured against ``erfa.moon98``, Meeus' full series, in tests).

Time argument: T = Julian centuries of TT since J2000.0 (TDB - TT < 2 ms is neglected), from the
project's split (epoch_gps_s, t) time via ``timescales.gps_to_jd_tt``.

Third-body acceleration (Montenbruck & Gill eq. 3.37), the direct attraction of body b on the
spacecraft minus its attraction on the Earth (the geocentric frame's acceleration):

    a = GM_b ( (s - r)/|s - r|^3 - s/|s|^3 )

with r the spacecraft and s the body, both geocentric J2000. At LEO the sum Sun + Moon is ~5e-7 m/s^2,
at GPS altitude ~5e-6 m/s^2.

Solar radiation pressure (cannonball, M&G eq. 3.75 with a cylindrical shadow, sect. 3.4.2):

    a = -nu P_sun (AU / |s - r|)^2 C_R A/m  (s - r)/|s - r|,   P_sun = 4.56e-6 N/m^2 at 1 AU

with nu = 0 when the spacecraft is behind the Earth (r . s_hat < 0 and |r - (r . s_hat) s_hat| < R_E),
1 otherwise. It is a non-gravitational (specific) force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import erfa
import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from fgnav import timescales
from fgnav.constants import AU_M, GM_MOON, GM_SUN, RADIUS_WGS84
from fgnav.errors import FgnavInputError

__all__ = [
    "AU_M", "GM_MOON", "GM_SUN", "SUN_MODELS", "CannonballSrp", "SunMoonTable", "in_cylindrical_shadow",
    "moon_direction_j2000", "moon_position_j2000", "sun_direction_j2000", "sun_position_j2000", "third_body_accel",
]

SOLAR_PRESSURE_1AU = 4.56e-6
"""Solar radiation pressure at 1 AU, N/m^2 (solar constant ~1367 W/m^2 over c; M&G sect. 3.4)."""
EARTH_RADIUS_SHADOW = RADIUS_WGS84
"""Earth radius of the cylindrical shadow, m (WGS84 equatorial)."""
OBLIQUITY_J2000_MG = math.radians(23.43929111)
"""Mean obliquity of the ecliptic at J2000.0 used with the M&G series (IAU 1976 value 84381.448"), rad."""

_ARCSEC = math.pi / (180.0 * 3600.0)
_DEG = math.pi / 180.0
SUN_MODELS = ("epv00", "analytic")


def _centuries_tt(epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
    """Julian centuries of TT since J2000.0 (JD 2451545.0 TT), keeping the two-part date's precision."""
    jd1, jd2 = timescales.gps_to_jd_tt(epoch_gps_s, np.atleast_1d(np.asarray(t, dtype=np.float64)))
    return ((jd1 - 2451545.0) + jd2) / 36525.0


def _ecliptic_j2000_to_equator(lon: np.ndarray, lat: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Spherical ecliptic-of-J2000 coordinates (rad, rad, m) to J2000 equatorial (N,3) m: Rx(-eps) r_ecl."""
    ce, se = math.cos(OBLIQUITY_J2000_MG), math.sin(OBLIQUITY_J2000_MG)
    x = dist * np.cos(lon) * np.cos(lat)
    y = dist * np.sin(lon) * np.cos(lat)
    z = dist * np.sin(lat)
    return np.stack((x, ce * y - se * z, se * y + ce * z), axis=-1)


def sun_position_j2000(epoch_gps_s: int, t: ArrayLike, model: str = "epv00") -> np.ndarray:
    """Geocentric geometric position of the Sun (N,3) m, J2000, at GPS times epoch_gps_s + t.

    ``model``: ``"epv00"`` (ERFA Earth ephemeris with the frame bias to J2000) or ``"analytic"``
    (Montenbruck & Gill eqs. 3.43-3.46, ecliptic and equinox of J2000). See the module docstring.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if model == "epv00":
        from fgnav.frames import frame_bias_matrix

        tt1, tt2 = timescales.gps_to_jd_tt(epoch_gps_s, t)
        pvh, _ = erfa.epv00(tt1, tt2)  # heliocentric Earth, au, BCRS (ICRS axes); TDB ~ TT
        p = pvh["p"] if pvh.dtype.names else pvh[..., 0, :]
        return -(np.asarray(p) * AU_M) @ frame_bias_matrix().T
    if model == "analytic":
        tc = _centuries_tt(epoch_gps_s, t)
        m = (357.5256 + 35999.049 * tc) * _DEG
        # Longitude of perihelion w.r.t. the J2000 equinox: the book's constant plus its 0.3225 deg/century motion.
        perihelion = (282.9400 + 0.3225 * tc) * _DEG
        lon = perihelion + m + (6892.0 * np.sin(m) + 72.0 * np.sin(2.0 * m)) * _ARCSEC
        dist = (149.619 - 2.499 * np.cos(m) - 0.021 * np.cos(2.0 * m)) * 1e9
        return _ecliptic_j2000_to_equator(lon, np.zeros_like(lon), dist)
    raise FgnavInputError(f"ephemerides: Sun model must be one of {SUN_MODELS}, got {model!r}")


def moon_position_j2000(epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
    """Geocentric position of the Moon (N,3) m, J2000 (Montenbruck & Gill eqs. 3.47-3.49), see module docstring."""
    tc = _centuries_tt(epoch_gps_s, t)
    # Mean longitude (referred to the equinox of J2000 by the -1.3972 T term) and Delaunay arguments, rad.
    l0 = (218.31617 + 481267.88088 * tc - 1.3972 * tc) * _DEG
    l = (134.96292 + 477198.86753 * tc) * _DEG
    lp = (357.52543 + 35999.04944 * tc) * _DEG
    f = (93.27283 + 483202.01873 * tc) * _DEG
    d = (297.85027 + 445267.11135 * tc) * _DEG
    dlon = (22640.0 * np.sin(l) + 769.0 * np.sin(2 * l) - 4586.0 * np.sin(l - 2 * d) + 2370.0 * np.sin(2 * d)
            - 668.0 * np.sin(lp) - 412.0 * np.sin(2 * f) - 212.0 * np.sin(2 * l - 2 * d)
            - 206.0 * np.sin(l + lp - 2 * d) + 192.0 * np.sin(l + 2 * d) - 165.0 * np.sin(lp - 2 * d)
            + 148.0 * np.sin(l - lp) - 125.0 * np.sin(d) - 110.0 * np.sin(l + lp) - 55.0 * np.sin(2 * f - 2 * d))
    dlon = dlon * _ARCSEC
    lon = l0 + dlon
    lat = (18520.0 * np.sin(f + dlon + (412.0 * np.sin(2 * f) + 541.0 * np.sin(lp)) * _ARCSEC)
           - 526.0 * np.sin(f - 2 * d) + 44.0 * np.sin(l + f - 2 * d) - 31.0 * np.sin(-l + f - 2 * d)
           - 25.0 * np.sin(-2 * l + f) - 23.0 * np.sin(lp + f - 2 * d) + 21.0 * np.sin(-l + f)
           + 11.0 * np.sin(-lp + f - 2 * d)) * _ARCSEC
    dist = (385000.0 - 20905.0 * np.cos(l) - 3699.0 * np.cos(2 * d - l) - 2956.0 * np.cos(2 * d)
            - 570.0 * np.cos(2 * l) + 246.0 * np.cos(2 * l - 2 * d) - 205.0 * np.cos(lp - 2 * d)
            - 171.0 * np.cos(l + 2 * d) - 152.0 * np.cos(l + lp - 2 * d)) * 1e3
    return _ecliptic_j2000_to_equator(lon, lat, dist)


def sun_direction_j2000(epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
    """Geocentric unit vectors (N,3) to the Sun in J2000 (``sun_position_j2000``, model ``"epv00"``).

    Geometric direction: the aberration (about 20 arcsec) is neglected.
    """
    sun = sun_position_j2000(epoch_gps_s, t)
    return sun / np.linalg.norm(sun, axis=-1, keepdims=True)


def moon_direction_j2000(epoch_gps_s: int, t: ArrayLike, r_eci: ArrayLike | None = None) -> np.ndarray:
    """Unit vectors (N,3) to the Moon in J2000 (``moon_position_j2000``): from the spacecraft at r_eci (N,3) m
    when given (the parallax reaches 1 deg in LEO), else geocentric."""
    moon = moon_position_j2000(epoch_gps_s, t)
    if r_eci is not None:
        moon = moon - np.asarray(r_eci, dtype=np.float64).reshape(-1, 3)
    return moon / np.linalg.norm(moon, axis=-1, keepdims=True)


def third_body_accel(r_eci: ArrayLike, s_eci: ArrayLike, gm: float) -> np.ndarray:
    """Third-body perturbing acceleration (N,3) m/s^2: GM ((s - r)/|s - r|^3 - s/|s|^3) (M&G eq. 3.37).

    ``r_eci`` spacecraft and ``s_eci`` body positions, geocentric, same frame, m, (3,) or (N,3).
    """
    r = np.asarray(r_eci, dtype=np.float64)
    s = np.asarray(s_eci, dtype=np.float64)
    d = s - r
    dn = np.linalg.norm(d, axis=-1, keepdims=True)
    sn = np.linalg.norm(s, axis=-1, keepdims=True)
    return gm * (d / dn**3 - s / sn**3)


def in_cylindrical_shadow(r_eci: ArrayLike, sun_eci: ArrayLike, radius: float = EARTH_RADIUS_SHADOW) -> np.ndarray:
    """True where the spacecraft is in the Earth's cylindrical shadow (anti-Sun side, within ``radius`` of the axis)."""
    r = np.asarray(r_eci, dtype=np.float64)
    u = np.asarray(sun_eci, dtype=np.float64)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    along = np.sum(r * u, axis=-1)
    perp = np.linalg.norm(r - along[..., None] * u, axis=-1)
    return (along < 0.0) & (perp < radius)


@dataclass(frozen=True)
class CannonballSrp:
    """Cannonball solar radiation pressure with a cylindrical Earth shadow (module docstring equation).

    ``cr_area_over_mass``: C_R A / m in m^2/kg (GPS Block IIA/IIR: ~0.02).
    """

    cr_area_over_mass: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cr_area_over_mass) and self.cr_area_over_mass >= 0.0):
            raise FgnavInputError(f"CannonballSrp: cr_area_over_mass must be >= 0 (m^2/kg), "
                                  f"got {self.cr_area_over_mass!r}")

    def accel(self, r_eci: ArrayLike, sun_eci: ArrayLike) -> np.ndarray:
        """SRP acceleration (N,3) or (3,) m/s^2 at spacecraft positions r_eci for Sun positions sun_eci (m, J2000)."""
        r = np.asarray(r_eci, dtype=np.float64)
        d = np.asarray(sun_eci, dtype=np.float64) - r
        dn = np.linalg.norm(d, axis=-1, keepdims=True)
        lit = ~in_cylindrical_shadow(r, sun_eci)
        scale = -SOLAR_PRESSURE_1AU * self.cr_area_over_mass * (AU_M / dn) ** 2 / dn
        return np.where(lit[..., None], scale * d, 0.0)


class SunMoonTable:
    """Sun and Moon J2000 positions over one run, tabulated and cubic-spline interpolated.

    Positions are evaluated on a grid of ``step_s`` (default 1800 s) covering [t_start, t_end] with two
    steps of margin; the spline error is below a millimetre for the Moon (its position's fourth derivative
    is ~2e-14 m/s^4: 5/384 h^4 f'''' ~ 3e-3 m at h = 1800 s) and negligible for the Sun. ``one(t)`` costs a
    few microseconds (for the integrator's right-hand side), ``many(t)`` is vectorised.
    """

    def __init__(self, epoch_gps_s: int, t_start: float, t_end: float, step_s: float = 1800.0,
                 sun_model: str = "epv00") -> None:
        if not (np.isfinite(t_start) and np.isfinite(t_end) and t_end >= t_start and step_s > 0):
            raise FgnavInputError(f"ephemerides.SunMoonTable: need t_start <= t_end and step_s > 0, "
                                  f"got {t_start}, {t_end}, {step_s}")
        n = max(int(math.ceil((t_end - t_start) / step_s)), 1)
        grid = t_start + step_s * np.arange(-2, n + 3, dtype=float)
        table = np.hstack((sun_position_j2000(epoch_gps_s, grid, sun_model), moon_position_j2000(epoch_gps_s, grid)))
        self.epoch_gps_s = int(epoch_gps_s)
        self.sun_model = sun_model
        self._spline = CubicSpline(grid, table, axis=0)
        self._t0 = float(grid[0])
        self._step = float(step_s)
        self._coef = [np.ascontiguousarray(self._spline.c[k]) for k in range(4)]
        self._nseg = self._coef[0].shape[0]
        self.t_min, self.t_max = float(grid[0]), float(grid[-1])

    def one(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(sun (3,), moon (3,)) positions in m at a single time t (s since the epoch)."""
        i = min(max(int((t - self._t0) // self._step), 0), self._nseg - 1)
        dt = t - (self._t0 + i * self._step)
        c0, c1, c2, c3 = self._coef
        x = ((c0[i] * dt + c1[i]) * dt + c2[i]) * dt + c3[i]
        return x[:3], x[3:]

    def many(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(sun (N,3), moon (N,3)) positions in m at times t (N,) s since the epoch."""
        x = self._spline(np.atleast_1d(np.asarray(t, dtype=np.float64)))
        return x[:, :3], x[:, 3:]
