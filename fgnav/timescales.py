"""GPS time and its relation to TAI, UTC, TT and UT1; Earth orientation parameters (EOP).

Time convention (DESIGN.md): absolute time is split into an integer ``epoch_gps_s`` (GPS seconds since
1980-01-06T00:00:00 GPST) and a float64 array ``t`` of seconds since that epoch. Julian dates are
returned as two-part pairs ``(jd1, jd2)`` in the SOFA/ERFA sense, with ``jd1`` a whole day ending in .5
and ``jd2`` the fraction, so that nothing is lost to float64 rounding.

Relations used (IERS Conventions 2010, ch. 10; IS-GPS-200 sec. 3.3.4):

- TAI = GPST + 19 s (exactly, by definition of GPS time);
- TT = TAI + 32.184 s, hence TT = GPST + 51.184 s;
- UTC = TAI - (TAI - UTC), with TAI - UTC from the ERFA leap-second table (``erfa.dat``);
- UT1 = TAI + (UT1 - TAI), with UT1 - UTC from the IERS finals2000A table shipped by the
  ``astropy_iers_data`` package (read once per process, offline).

UTC Julian dates here are continuous-time labels: during an inserted leap second (23:59:60) the label
already reads the next day's 00:00:00. The UT1 and frame computations never pass through UTC labels
(they use TAI + (UT1 - TAI), which is continuous), so this only matters for displaying UTC.
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import warnings
from dataclasses import dataclass

import erfa
import numpy as np
from numpy.typing import ArrayLike

from fgnav.errors import FgnavInputError

SECONDS_PER_DAY = 86400.0
SECONDS_PER_WEEK = 604800
GPS_EPOCH_JD = 2444244.5
"""Julian date of 1980-01-06T00:00:00 (GPS time origin)."""
MJD_ZERO = 2400000.5
TAI_MINUS_GPS_S = 19.0
TT_MINUS_TAI_S = 32.184
TT_MINUS_GPS_S = TAI_MINUS_GPS_S + TT_MINUS_TAI_S
_GPS_EPOCH_DATETIME = _dt.datetime(1980, 1, 6)


def _split_seconds(epoch_gps_s: int, t: ArrayLike, offset_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Two-part JD of (GPS time + offset_s): whole days in jd1, the rest in jd2 (days, in [0, 1) at t=0)."""
    if isinstance(epoch_gps_s, float | np.floating) and not float(epoch_gps_s).is_integer():
        raise FgnavInputError(f"timescales: epoch_gps_s must be an integer, got {epoch_gps_s!r}")
    epoch = int(epoch_gps_s)
    t = np.asarray(t, dtype=np.float64)
    days, sec = divmod(epoch, 86400)
    jd1 = np.full(t.shape, GPS_EPOCH_JD + days)
    jd2 = (sec + offset_s + t) / SECONDS_PER_DAY
    return jd1, jd2


def gps_to_jd_tai(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two-part Julian date in TAI: TAI = GPST + 19 s."""
    return _split_seconds(epoch_gps_s, t, TAI_MINUS_GPS_S)


def gps_to_jd_tt(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two-part Julian date in Terrestrial Time: TT = GPST + 51.184 s."""
    return _split_seconds(epoch_gps_s, t, TT_MINUS_GPS_S)


@functools.lru_cache(maxsize=1)
def _leap_table() -> tuple[np.ndarray, np.ndarray]:
    """(GPS second at which each TAI-UTC value starts, GPS-UTC in s from then on), from erfa's table.

    Only the steps since 1980 matter for GPS time (GPS-UTC = 0 at the GPS origin).
    """
    table = erfa.leap_seconds.get()
    starts, values = [], []
    for year, month, tai_utc in zip(table["year"], table["month"], table["tai_utc"], strict=True):
        if year < 1980:
            continue
        gps_minus_utc = int(round(float(tai_utc) - TAI_MINUS_GPS_S))
        utc_midnight = _dt.datetime(int(year), int(month), 1)
        start = int((utc_midnight - _GPS_EPOCH_DATETIME).total_seconds()) + gps_minus_utc
        starts.append(start)
        values.append(gps_minus_utc)
    return np.asarray(starts, dtype=np.int64), np.asarray(values, dtype=np.int64)


def leap_seconds(epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
    """GPS - UTC in whole seconds at GPS times ``epoch_gps_s + t`` (18 s since 2017-01-01).

    Equals (TAI - UTC) - 19 s with TAI - UTC from the ERFA leap-second table (the table behind
    ``erfa.dat``). Returns an int64 array shaped like ``t``.
    """
    t = np.asarray(t, dtype=np.float64)
    starts, values = _leap_table()
    epoch = int(epoch_gps_s)
    # compare in integer seconds relative to the epoch to keep sub-second exactness
    idx = np.searchsorted(starts - epoch, np.floor(t), side="right") - 1
    if np.any(idx < 0):
        raise FgnavInputError(f"timescales: GPS time before 1980-01-06 (epoch_gps_s={epoch}, t min={t.min()})")
    return values[idx]


def gps_to_jd_utc(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two-part Julian date in UTC: UTC = GPST - (GPS - UTC) (continuous label; see module notes)."""
    leap = leap_seconds(epoch_gps_s, t)
    jd1, jd2 = _split_seconds(epoch_gps_s, t, 0.0)
    return jd1, jd2 - leap / SECONDS_PER_DAY


def gps_to_jd_ut1(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two-part Julian date in UT1: UT1 = TAI + (UT1 - TAI), with UT1 - UTC from the IERS EOP table."""
    return ut1_from_ut1_minus_tai(epoch_gps_s, t, eop_at(epoch_gps_s, t).ut1_minus_tai_s)


def ut1_from_ut1_minus_tai(epoch_gps_s: int, t: ArrayLike, ut1_minus_tai_s: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Two-part UT1 Julian date from a given UT1 - TAI (s): UT1 = GPST + 19 s + (UT1 - TAI)."""
    jd1, jd2 = _split_seconds(epoch_gps_s, t, TAI_MINUS_GPS_S)
    return jd1, jd2 + ut1_minus_tai_s / SECONDS_PER_DAY


def gps_seconds_from_iso(s: str) -> int:
    """Integer GPS seconds of a GPST calendar time ``"YYYY-MM-DDTHH:MM:SS"`` (no time zone, whole seconds).

    Example: ``gps_seconds_from_iso("2022-01-01T02:00:00") == 1325037600`` (GPS week 2190, sow 525600).
    """
    when = _parse_iso(s, "gps_seconds_from_iso")
    if when.microsecond:
        raise FgnavInputError(f"timescales: GPST epoch must be whole seconds, got {s!r}")
    return int((when - _GPS_EPOCH_DATETIME).total_seconds())


def iso_from_gps_seconds(epoch_gps_s: int) -> str:
    """GPST calendar time ``"YYYY-MM-DDTHH:MM:SS"`` of integer GPS seconds (inverse of gps_seconds_from_iso)."""
    return (_GPS_EPOCH_DATETIME + _dt.timedelta(seconds=int(epoch_gps_s))).strftime("%Y-%m-%dT%H:%M:%S")


def gps_from_utc_iso(s: str) -> tuple[int, float]:
    """GPS time of a UTC calendar time ``"YYYY-MM-DDTHH:MM:SS[.ffffff]"`` as (whole GPS seconds, fraction).

    GPST = UTC + (GPS - UTC), the leap-second count in force at that UTC time. A leap second itself
    (second 60) is not representable here.
    """
    when = _parse_iso(s, "gps_from_utc_iso")
    utc_whole = int((when.replace(microsecond=0) - _GPS_EPOCH_DATETIME).total_seconds())
    starts, values = _leap_table()
    utc_starts = starts - values  # UTC label (in GPS-origin seconds) where each value starts
    idx = np.searchsorted(utc_starts, utc_whole, side="right") - 1
    if idx < 0:
        raise FgnavInputError(f"timescales: UTC time before 1980-01-06: {s!r}")
    return utc_whole + int(values[idx]), when.microsecond * 1e-6


def _parse_iso(s: str, where: str) -> _dt.datetime:
    try:
        when = _dt.datetime.fromisoformat(s.strip().replace(" ", "T"))
    except (ValueError, AttributeError) as exc:
        raise FgnavInputError(f"timescales.{where}: not an ISO time 'YYYY-MM-DDTHH:MM:SS': {s!r}") from exc
    if when.tzinfo is not None:
        raise FgnavInputError(f"timescales.{where}: give the time without a time zone, got {s!r}")
    return when


def gps_week_sow(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """GPS week number (not rolled over at 1024) and seconds of week at ``epoch_gps_s + t``."""
    t = np.asarray(t, dtype=np.float64)
    week0, sow0 = divmod(int(epoch_gps_s), SECONDS_PER_WEEK)
    sow = sow0 + t
    carry = np.floor(sow / SECONDS_PER_WEEK)
    return (week0 + carry).astype(np.int64), sow - carry * SECONDS_PER_WEEK


# --------------------------------------------------------------------------------------------------
# Earth orientation parameters
# --------------------------------------------------------------------------------------------------

ARCSEC_TO_RAD = np.pi / (180.0 * 3600.0)


@dataclass(frozen=True)
class EopTable:
    """Daily IERS EOP (finals2000A, Bulletin A columns) at 0h UTC.

    mjd_utc (days); xp, yp (rad); ut1_minus_tai_s (s, continuous across leap seconds);
    dx, dy (rad, celestial pole offsets w.r.t. IAU 2006/2000A; zero where the table gives none).
    """

    path: str
    mjd_utc: np.ndarray
    xp: np.ndarray
    yp: np.ndarray
    ut1_minus_tai_s: np.ndarray
    dx: np.ndarray
    dy: np.ndarray


@dataclass(frozen=True)
class Eop:
    """EOP at given epochs: xp, yp, dx, dy (rad), ut1_minus_tai_s (s) and lod_s (s).

    ``lod_s`` is the excess length of day, -d(UT1 - TAI)/dt in s per day; the Earth rotation rate is
    nominal * (1 - lod_s / 86400). A published example's values can be put here directly.
    """

    xp: np.ndarray
    yp: np.ndarray
    ut1_minus_tai_s: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    lod_s: np.ndarray


def eop_file_path() -> str:
    """Path of finals2000A.all inside the installed ``astropy_iers_data`` package."""
    import astropy_iers_data

    return os.path.join(os.path.dirname(astropy_iers_data.__file__), "data", "finals2000A.all")


def _fixed_float(lines: list[bytes], start: int, stop: int) -> np.ndarray:
    """Columns start..stop (1-based, inclusive) as float; blank fields become NaN."""
    field = [ln[start - 1 : stop].strip() for ln in lines]
    return np.array([float(f) if f else np.nan for f in field])


@functools.lru_cache(maxsize=1)
def load_eop_table(path: str | None = None) -> EopTable:
    """Read finals2000A.all (fixed columns, IERS ReadMe.finals2000A) once per process.

    Columns used (Bulletin A, which includes predictions): MJD 8-15, xp 19-27 ("), yp 38-46 ("),
    UT1-UTC 59-68 (s), dX 98-106 (mas), dY 117-125 (mas). Rows without polar motion or UT1 end the
    table; dX, dY absent in the far prediction hold their last given value (they are below 1 mas).
    """
    path = path or eop_file_path()
    try:
        with open(path, "rb") as fh:
            lines = [ln.rstrip(b"\r\n").ljust(125) for ln in fh if ln.strip()]
    except OSError as exc:
        raise FgnavInputError(f"timescales: cannot read EOP file {path}: {exc}") from exc
    mjd = _fixed_float(lines, 8, 15)
    xp = _fixed_float(lines, 19, 27)
    yp = _fixed_float(lines, 38, 46)
    dut1 = _fixed_float(lines, 59, 68)
    dx = _fixed_float(lines, 98, 106)
    dy = _fixed_float(lines, 117, 125)
    valid = np.isfinite(mjd) & np.isfinite(xp) & np.isfinite(yp) & np.isfinite(dut1)
    if not valid.any():
        raise FgnavInputError(f"timescales: no usable rows (MJD, xp, yp, UT1-UTC) in EOP file {path}")
    last = np.nonzero(valid)[0][-1]
    first = np.nonzero(valid)[0][0]
    keep = slice(first, last + 1)
    if not valid[keep].all():
        raise FgnavInputError(f"timescales: gap in EOP file {path} between MJD {mjd[first]} and {mjd[last]}")
    mjd, xp, yp, dut1, dx, dy = (a[keep] for a in (mjd, xp, yp, dut1, dx, dy))
    if np.any(np.diff(mjd) != 1.0):
        raise FgnavInputError(f"timescales: EOP file {path} is not a daily series (field MJD)")
    tai_minus_utc = _tai_minus_utc_at_mjd(mjd)
    return EopTable(
        path=path,
        mjd_utc=mjd,
        xp=xp * ARCSEC_TO_RAD,
        yp=yp * ARCSEC_TO_RAD,
        ut1_minus_tai_s=dut1 - tai_minus_utc,
        dx=_hold_last(dx) * 1e-3 * ARCSEC_TO_RAD,
        dy=_hold_last(dy) * 1e-3 * ARCSEC_TO_RAD,
    )


def _hold_last(x: np.ndarray) -> np.ndarray:
    """Fill NaNs with the previous finite value (zero before the first one)."""
    finite = np.isfinite(x)
    idx = np.maximum.accumulate(np.where(finite, np.arange(x.size), -1))
    return np.where(idx >= 0, x[np.maximum(idx, 0)], 0.0)


def _tai_minus_utc_at_mjd(mjd_utc: np.ndarray) -> np.ndarray:
    """TAI - UTC (s) at 0h UTC of each (integer) MJD, via erfa.dat.

    erfa.dat flags years more than 5 years past its release as "dubious" (a warning): no leap second is
    known beyond its table, so its last value is the best available and the warning is silenced here.
    """
    iy, im, iday, _ = erfa.jd2cal(MJD_ZERO, mjd_utc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", erfa.ErfaWarning)
        return np.asarray(erfa.dat(iy, im, iday, 0.0), dtype=np.float64)


def eop_at(epoch_gps_s: int, t: ArrayLike, table: EopTable | None = None) -> Eop:
    """EOP at GPS times ``epoch_gps_s + t``, linearly interpolated in MJD(UTC) between daily values.

    UT1 - TAI (continuous) is interpolated rather than UT1 - UTC (which jumps at leap seconds); lod_s is
    the slope of that interpolant, so ERA and its rate stay consistent.
    Raises FgnavInputError outside the table's span.
    """
    table = table or load_eop_table()
    mjd = mjd_utc(epoch_gps_s, t)
    lo, hi = table.mjd_utc[0], table.mjd_utc[-1]
    if mjd.size and (mjd.min() < lo or mjd.max() > hi):
        raise FgnavInputError(
            f"timescales: epoch outside the EOP table {table.path}: MJD(UTC) {mjd.min():.3f}..{mjd.max():.3f}"
            f" not within {lo:.1f}..{hi:.1f} (field MJD); update the astropy-iers-data package"
        )
    day = np.clip(np.searchsorted(table.mjd_utc, mjd, side="right") - 1, 0, table.mjd_utc.size - 2)
    return Eop(
        xp=np.interp(mjd, table.mjd_utc, table.xp),
        yp=np.interp(mjd, table.mjd_utc, table.yp),
        ut1_minus_tai_s=np.interp(mjd, table.mjd_utc, table.ut1_minus_tai_s),
        dx=np.interp(mjd, table.mjd_utc, table.dx),
        dy=np.interp(mjd, table.mjd_utc, table.dy),
        lod_s=-np.diff(table.ut1_minus_tai_s)[day],
    )


def mjd_utc(epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
    """Modified Julian date (UTC, continuous label) at GPS times ``epoch_gps_s + t`` (float64 days)."""
    jd1, jd2 = gps_to_jd_utc(epoch_gps_s, t)
    return (jd1 - MJD_ZERO) + jd2
