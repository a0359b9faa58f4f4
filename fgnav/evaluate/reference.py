"""A reference trajectory (a precise orbit of the receiver's satellite) that replaces ``/truth`` for real logs.

Inputs, both Earth-fixed (the IGS realisation of ITRF that the product was made in):

- an SP3 file holding the satellite's orbit (LEO POD orbits are SP3 with IDs such as ``L51``; positions km,
  velocities dm/s when the file has ``V`` records; :func:`fgnav.gnss.sp3.read_sp3_satellite`). Without
  velocity records the Earth-fixed velocity is the derivative of the 11-node Lagrange polynomial of
  :class:`fgnav.gnss.sp3.PreciseEphemeris` (with 1 mm positions at 30 s: 0.05 mm/s inside the table, about
  2 mm/s at its first and last samples, where the window is one-sided);
- the CSV of a POD orbit without a header, ``D/M/YYYY,HH:MM:SS,X,Y,Z,VX,VY,VZ`` in km and dm/s, GPS time
  (the GRACE-B truth of ``shared/data/leo``).

Earth-fixed -> J2000 with the exact IAU 2006/2000A chain (:func:`fgnav.frames.itrf_to_j2000_exact`):
``r_J = R r_T``, ``v_J = R v_T + omega x r_J`` (inertial velocity).

:meth:`ReferenceTrajectory.at` interpolates in J2000 with a cubic Hermite polynomial per sample interval
from the positions and velocities at its ends (de Boor, *A Practical Guide to Splines*, ch. IV): error
``h^4 |r''''| / 384`` for the position, about 0.3 mm for a LEO at ``h = 10 s``. Times outside the sample
span, or inside an interval longer than ``GAP_FACTOR`` times the median spacing, are refused (NaN).
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fgnav.errors import FgnavInputError
from fgnav.frames import itrf_to_j2000_exact
from fgnav.gnss.sp3 import PreciseEphemeris, read_sp3_satellite
from fgnav.gnss.textfile import read_text_lines

#: An interval longer than this many median sample spacings is a gap: no interpolation across it.
GAP_FACTOR = 1.5
_GPS_ORIGIN = _dt.datetime(1980, 1, 6)
_FRAME_NOTES = ("Earth-fixed (ITRF-type) samples rotated to J2000 with fgnav.frames.itrf_to_j2000_exact "
                "(IAU 2006/2000A, IERS EOP, frame bias); v_J2000 = R v_ITRF + omega x r_J2000")


@dataclass
class ReferenceTrajectory:
    """Reference positions ``r_eci`` (K,3) m and inertial velocities ``v_eci`` (K,3) m/s in J2000 at ``t`` (K,)
    s since ``epoch_gps_s`` (GPS), strictly increasing; ``source`` names the file, ``frame_notes`` the
    conversion."""

    epoch_gps_s: int
    t: np.ndarray
    r_eci: np.ndarray
    v_eci: np.ndarray
    source: str
    frame_notes: str = _FRAME_NOTES

    @property
    def span(self) -> tuple[float, float]:
        """First and last sample time (s since ``epoch_gps_s``)."""
        return float(self.t[0]), float(self.t[-1])

    @property
    def gaps(self) -> list[tuple[float, float]]:
        """Sample intervals longer than ``GAP_FACTOR`` median spacings (s since ``epoch_gps_s``)."""
        d = np.diff(self.t)
        k = np.flatnonzero(d > GAP_FACTOR * np.median(d))
        return [(float(self.t[i]), float(self.t[i + 1])) for i in k]

    def _interval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interval index of each time and whether the time is covered (inside the span, not in a gap)."""
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, self.t.size - 2)
        d = np.diff(self.t)
        inside = (t >= self.t[0]) & (t <= self.t[-1])
        return k, inside & (d[k] <= GAP_FACTOR * np.median(d))

    def covers(self, t: ArrayLike) -> np.ndarray:
        """Mask of the times (s since ``epoch_gps_s``) at which :meth:`at` interpolates."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self._interval(t)[1]

    def at(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Cubic Hermite position (M,3) m and velocity (M,3) m/s at times ``t`` (s since ``epoch_gps_s``).

        ``p(s) = h00 p0 + h10 h v0 + h01 p1 + h11 h v1`` with ``s = (t - t0) / h``, ``h00 = 2s^3 - 3s^2 + 1``,
        ``h10 = s^3 - 2s^2 + s``, ``h01 = -2s^3 + 3s^2``, ``h11 = s^3 - s^2``; the velocity is its derivative.
        NaN rows where the time is not covered (:meth:`covers`; count them with ``~covers(t)``)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        k, ok = self._interval(t)
        h = (self.t[k + 1] - self.t[k])[:, None]
        s = ((t - self.t[k]) / h[:, 0])[:, None]
        p0, p1 = self.r_eci[k], self.r_eci[k + 1]
        v0, v1 = self.v_eci[k], self.v_eci[k + 1]
        s2, s3 = s * s, s * s * s
        r = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * h * v0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * h * v1
        v = ((6 * s2 - 6 * s) * (p0 - p1)) / h + (3 * s2 - 4 * s + 1) * v0 + (3 * s2 - 2 * s) * v1
        r[~ok] = np.nan
        v[~ok] = np.nan
        return r, v


def _csv_gps_seconds(path: Path, line_no: int, date: str, clock: str) -> float:
    try:
        day, month, year = (int(x) for x in date.split("/"))
        hh, mm, ss = clock.split(":")
        stamp = _dt.datetime(year, month, day, int(hh), int(mm))
        second = float(ss)
    except ValueError:
        raise FgnavInputError(f"{path}: line {line_no}: field date/time: bad value {date},{clock!r} "
                              "(expected D/M/YYYY,HH:MM:SS)") from None
    if not 0.0 <= second < 61.0:
        raise FgnavInputError(f"{path}: line {line_no}: field seconds: bad value {ss!r}")
    return (stamp - _GPS_ORIGIN).total_seconds() + second


def read_reference_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GPS seconds (K,), Earth-fixed positions (K,3) m and velocities (K,3) m/s of a POD orbit CSV
    (``D/M/YYYY,HH:MM:SS,X,Y,Z,VX,VY,VZ``, km and dm/s, no header). Bad rows raise FgnavInputError naming
    the file, line and value."""
    path = Path(path)
    lines = read_text_lines(path, "reference orbit CSV")
    times: list[float] = []
    rows: list[list[float]] = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != 8:
            raise FgnavInputError(f"{path}: line {i + 1}: expected 8 fields D/M/YYYY,HH:MM:SS,X,Y,Z,VX,VY,VZ, "
                                  f"got {len(cells)}: {line.strip()[:60]!r}")
        t = _csv_gps_seconds(path, i + 1, cells[0], cells[1])
        try:
            values = [float(c) for c in cells[2:]]
        except ValueError:
            raise FgnavInputError(f"{path}: line {i + 1}: field X..VZ: bad value {line.strip()[:80]!r}") from None
        if not all(math.isfinite(x) for x in values):
            raise FgnavInputError(f"{path}: line {i + 1}: field X..VZ: non-finite value {line.strip()[:80]!r}")
        if times and t <= times[-1]:
            raise FgnavInputError(f"{path}: line {i + 1}: field time: {cells[0]},{cells[1]} is not after the "
                                  "previous row")
        times.append(t)
        rows.append(values)
    if len(times) < 2:
        raise FgnavInputError(f"{path}: line {len(lines)}: need at least 2 orbit rows, found {len(times)}")
    table = np.array(rows, dtype=np.float64)
    return np.array(times), table[:, :3] * 1e3, table[:, 3:] * 0.1


def _sp3_ecef(path: Path, satellite: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    orbit = read_sp3_satellite(path, satellite)
    if orbit.time_gps_s.size < 2:
        raise FgnavInputError(f"{path}: satellite {orbit.satellite}: need at least 2 epochs")
    vel = orbit.vel_ecef
    if vel is None or np.any(~np.isfinite(vel)):
        tables = {"time_gps_s": orbit.time_gps_s, "prn": np.array([1]), "pos_ecef": orbit.pos_ecef[:, None, :],
                  "clock_s": np.zeros((orbit.time_gps_s.size, 1))}
        eph = PreciseEphemeris(tables)
        t0 = int(orbit.time_gps_s[0])
        _, lagrange_vel, _, _ = eph.sat_state_ecef(np.ones(orbit.time_gps_s.size, dtype=np.int64), t0,
                                                   (orbit.time_gps_s - t0).astype(float), relativity=False)
        vel = lagrange_vel if vel is None else np.where(np.isfinite(vel), vel, lagrange_vel)
    return orbit.time_gps_s.astype(np.float64), orbit.pos_ecef, vel, orbit.satellite


def read_reference(path: str | Path, epoch_gps_s: int | None = None,
                   satellite: str | None = None) -> ReferenceTrajectory:
    """Read a reference orbit (SP3 or POD CSV, Earth-fixed; see the module docstring) into J2000.

    ``epoch_gps_s``: the run's epoch (integer GPS seconds) that ``t`` counts from; None takes the first
    sample's whole second. ``satellite``: the SP3 ID to read (None: the file's only satellite)."""
    path = Path(path)
    lines = read_text_lines(path, "reference orbit")
    if lines and lines[0].startswith("#"):
        gps_s, r_ecef, v_ecef, sat = _sp3_ecef(path, satellite)
        source = f"{path} (SP3, satellite {sat})"
    else:
        gps_s, r_ecef, v_ecef = read_reference_csv(path)
        source = f"{path} (POD orbit CSV)"
    epoch = int(math.floor(gps_s[0])) if epoch_gps_s is None else int(epoch_gps_s)
    t = gps_s - epoch
    r_eci, v_eci = itrf_to_j2000_exact(epoch, t, r_ecef, v_ecef)
    return ReferenceTrajectory(epoch_gps_s=epoch, t=t, r_eci=r_eci, v_eci=v_eci, source=source)
