"""Built-in nominal GPS constellation, expressed as broadcast ephemeris records (no file needed).

Source of the orbit slots: GPS Standard Positioning Service Performance Standard (4th ed. 2008 and 5th ed.
2020, Table 3.1-1 "Baseline 24-Slot Constellation Slot Assignments as of the Defined Epoch"; the same
values appear in the 2001 edition, Table 3-1): right ascension of the ascending node (RAAN) and argument
of latitude of the 24 baseline slots at the defined epoch 1993-07-01T00:00:00Z, when the Greenwich hour
angle was 18h 36m 14.4s (FK5/J2000). Nominal orbit: semi-major axis 26,559.7 km, inclination 55 deg,
eccentricity 0.

Beyond the 24 baseline slots, fgnav places further satellites (default total 31, as the operational
constellation has) in the six planes at the positions of :data:`EXTRA_SLOTS`, chosen to keep every pair
of satellites well apart. These extra positions are an fgnav choice, not the published expandable slots.

The slots are maintained to a repeating ground track (two revolutions per nodal day), so the Earth-fixed
geometry at any epoch follows from the reference epoch modulo one nodal day: the node's Earth-fixed
longitude moves at Omega_dot - Omega_E and the argument of latitude at 2 (Omega_E - Omega_dot), so both
return to their reference values every nodal day. Omega_dot is the J2 secular node regression.

Satellite clocks are illustrative: fixed pseudo-random af0 within +-0.3 ms, af1 within +-5e-12 s/s and
T_GD within +-10 ns (drawn from a fixed seed, identical on every call), af2 = 0.
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

from fgnav.constants import GM_GPS, OMEGA_EARTH_WGS84, RADIUS_WGS84
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.gnss.rinex import SECONDS_PER_WEEK

# (slot, RAAN deg, argument of latitude deg) at the defined epoch, SPS PS Table 3.1-1.
BASELINE_SLOTS: tuple[tuple[str, float, float], ...] = (
    ("A1", 272.847, 268.126), ("A2", 272.847, 161.786), ("A3", 272.847, 11.676), ("A4", 272.847, 41.806),
    ("B1", 332.847, 80.956), ("B2", 332.847, 173.336), ("B3", 332.847, 309.976), ("B4", 332.847, 204.376),
    ("C1", 32.847, 111.876), ("C2", 32.847, 11.796), ("C3", 32.847, 339.666), ("C4", 32.847, 241.556),
    ("D1", 92.847, 135.226), ("D2", 92.847, 265.446), ("D3", 92.847, 35.156), ("D4", 92.847, 167.356),
    ("E1", 152.847, 197.046), ("E2", 152.847, 302.596), ("E3", 152.847, 66.066), ("E4", 152.847, 333.686),
    ("F1", 212.847, 238.886), ("F2", 212.847, 345.226), ("F3", 212.847, 105.206), ("F4", 212.847, 135.346),
)  # fmt: skip
_PLANE_RAAN_DEG = {"A": 272.847, "B": 332.847, "C": 32.847, "D": 92.847, "E": 152.847, "F": 212.847}
# Satellites 25..36 (fgnav's placement, not published slots): each, in turn, at the plane and argument of
# latitude (0.5 deg grid, at the reference epoch) that maximises its minimum angular separation, seen from
# the Earth's centre over one revolution, from all satellites placed before it. Satellites 25..31 stay at
# least 16.4 deg from any other (the baseline 24 come within 11.2 deg of each other, B2 and E4).
EXTRA_SLOTS: tuple[tuple[str, float], ...] = (
    ("F", 6.5), ("A", 140.5), ("D", 283.5), ("C", 223.5), ("A", 285.5), ("F", 221.5),
    ("C", 95.5), ("D", 151.5), ("C", 355.5), ("E", 318.0), ("B", 189.0), ("D", 250.5),
)
SEMI_MAJOR_AXIS_M = 26_559_700.0
INCLINATION_RAD = np.deg2rad(55.0)
GREENWICH_HOUR_ANGLE_REF_RAD = np.deg2rad((18.0 + 36.0 / 60.0 + 14.4 / 3600.0) * 15.0)
# 1993-07-01T00:00:00 UTC in GPS seconds: GPS - UTC was 9 s from 1993-07-01 (leap second of 1993-06-30).
REFERENCE_EPOCH_GPS_S = (_dt.date(1993, 7, 1) - _dt.date(1980, 1, 6)).days * 86400 + 9
_J2 = 1.08262668e-3
FIT_INTERVAL_H = 50.0
"""Curve-fit interval of the built-in records: Toe is at the epoch, so the records serve epoch +- 25 h."""
_CLOCK_SEED = 19930701


def _slot_table(n_satellites: int) -> tuple[np.ndarray, np.ndarray]:
    """(RAAN, argument of latitude) in rad at the reference epoch for n_satellites >= 24 satellites."""
    slots = BASELINE_SLOTS + tuple((f"{p}x", _PLANE_RAAN_DEG[p], u) for p, u in EXTRA_SLOTS)
    chosen = slots[:n_satellites]
    return np.deg2rad([s[1] for s in chosen]), np.deg2rad([s[2] for s in chosen])


def builtin_constellation(epoch_gps_s: int, n_satellites: int = 31) -> BroadcastEphemeris:
    """Nominal GPS constellation valid around ``epoch_gps_s`` (GPS s), as broadcast records (PRN 1..n).

    Toe = Toc = epoch_gps_s rounded down to 16 s (the Toe resolution of IS-GPS-200); fit interval 50 h.
    Orbits: circular, a = 26,559.7 km, i = 55 deg, J2 node regression, repeat ground track (module
    docstring). 24 <= n_satellites <= 36.
    """
    if not 24 <= n_satellites <= 36:
        raise ValueError(f"builtin_constellation: n_satellites must be in 24..36, got {n_satellites}")
    raan_ref, u_ref = _slot_table(n_satellites)
    n0 = np.sqrt(GM_GPS / SEMI_MAJOR_AXIS_M**3)
    omega_dot = -1.5 * n0 * _J2 * (RADIUS_WGS84 / SEMI_MAJOR_AXIS_M) ** 2 * np.cos(INCLINATION_RAD)
    nodal_day = 2 * np.pi / (OMEGA_EARTH_WGS84 - omega_dot)
    n_repeat = 2.0 * (OMEGA_EARTH_WGS84 - omega_dot)

    toe = (int(epoch_gps_s) // 16) * 16
    toe_sow = toe % SECONDS_PER_WEEK
    # Elapsed time since the reference epoch, folded to one nodal day (the geometry repeats).
    elapsed = np.fmod(float(toe - REFERENCE_EPOCH_GPS_S), nodal_day)
    u_toe = np.mod(u_ref + n_repeat * elapsed, 2 * np.pi)
    node_longitude = raan_ref - GREENWICH_HOUR_ANGLE_REF_RAD + (omega_dot - OMEGA_EARTH_WGS84) * elapsed

    n = raan_ref.size
    clock_rng = np.random.default_rng(_CLOCK_SEED)
    af0 = clock_rng.uniform(-3e-4, 3e-4, n)
    af1 = clock_rng.uniform(-5e-12, 5e-12, n)
    tgd = clock_rng.uniform(-1e-8, 1e-8, n)
    zeros = np.zeros(n)
    iod = np.arange(1, n + 1, dtype=np.float64)
    records = {
        "prn": np.arange(1, n + 1, dtype=np.int64),
        "toc_gps_s": np.full(n, toe, dtype=np.int64),
        "toe_gps_s": np.full(n, toe, dtype=np.int64),
        "af0": af0, "af1": af1, "af2": zeros.copy(),
        "iode": iod, "crs": zeros.copy(), "delta_n": np.full(n, n_repeat - n0), "m0": u_toe,
        "cuc": zeros.copy(), "e": zeros.copy(), "cus": zeros.copy(),
        "sqrt_a": np.full(n, np.sqrt(SEMI_MAJOR_AXIS_M)),
        "toe_sow": np.full(n, float(toe_sow)), "cic": zeros.copy(),
        "omega0": np.mod(node_longitude + OMEGA_EARTH_WGS84 * toe_sow, 2 * np.pi), "cis": zeros.copy(),
        "i0": np.full(n, INCLINATION_RAD), "crc": zeros.copy(), "omega": zeros.copy(),
        "omega_dot": np.full(n, omega_dot),
        "idot": zeros.copy(), "l2_codes": np.ones(n), "week": np.full(n, float(toe // SECONDS_PER_WEEK)),
        "l2p_flag": zeros.copy(),
        "sv_accuracy": np.full(n, 2.0), "sv_health": zeros.copy(), "tgd": tgd, "iodc": iod.copy(),
        "transmission_time": np.full(n, float(toe_sow)), "fit_interval": np.full(n, FIT_INTERVAL_H),
    }  # fmt: skip
    return BroadcastEphemeris(records)
