"""The truth chain (ITRF <-> J2000 frames, 20x20 EGM2008 field, DOP853, Sun and Moon) against real orbits.

1. GRACE-B, 2010-07-27, precise orbit determination by CODE/Univ. of Bern (Bernese 5.2), 10 s, Earth-fixed
   positions (km) and velocities (dm/s). Time tags taken as GPS time: the data notes (SOURCES.md) find the
   file consistent with the GRACE-B GPS observations and the CODE GPS orbits at the metre level, which a
   15 s GPS-UTC offset would break by kilometres (the orbit comparison below cannot tell: the field is
   Earth-fixed and the dynamics nearly symmetric about the pole, a 15 s shift changes it by ~1 mm).
2. IGS final GPS orbits, 2010-07-01 (igs15904.sp3), 15 min, ITRF positions.
"""

import datetime as dt

import numpy as np
import pytest

from fgnav import frames, timescales
from fgnav.ephemerides import CannonballSrp
from fgnav.gnss.sp3 import read_sp3
from fgnav.orbit import propagate_truth

GRACE_FILE = "leo/grace_b_2010-07-27/grcb_truth_0000_1200.csv"
SP3_FILE = "gnss/precise/igs15904.sp3"
GRACE_EPOCH = timescales.gps_seconds_from_iso("2010-07-27T00:00:00")
# GRACE: C_D A / m ~ 2.3 x 1.0 m^2 / 487 kg (nominal, not fitted); with the default exponential atmosphere
# (1.4e-12 kg/m^3 at 455 km) the drag is ~2e-7 m/s^2.
GRACE_DRAG = {"ballistic_coefficient": 0.0047}
# Bound for an orbit propagated from one POD state (see test_grace_b_pod_two_orbits...): 60 m.
GRACE_BOUND_M = 60.0


@pytest.fixture(scope="module")
def grace(shared_data):
    rows = np.loadtxt(shared_data / GRACE_FILE, delimiter=",", dtype=str)
    origin = dt.datetime(1980, 1, 6)
    gps_s = np.array([int((dt.datetime.strptime(f"{d} {h}", "%d/%m/%Y %H:%M:%S") - origin).total_seconds())
                      for d, h in rows[:, :2]])
    values = rows[:, 2:].astype(float)
    return gps_s, values[:, :3] * 1e3, values[:, 3:] * 0.1  # s, m, m/s (the file: km, dm/s)


def _grace_arc(grace, start_s: int, duration_s: float, earth_for_field=None, degree: int = 20):
    """Propagate from the POD state at GRACE_EPOCH + start_s; return (t, RIC error (N,3) m) along the arc."""
    gps_s, pos, vel = grace
    epoch = GRACE_EPOCH + start_s
    sel = (gps_s >= epoch) & (gps_s <= epoch + duration_s)
    t = (gps_s[sel] - epoch).astype(float)
    earth = frames.EarthOrientation(epoch, 0.0, duration_s)
    r_pod, v_pod = earth.itrf_to_j2000(t, pos[sel], vel[sel])
    truth = propagate_truth(epoch, r_pod[0], v_pod[0], t, degree=degree, drag=GRACE_DRAG, third_body=True,
                            earth=earth if earth_for_field is None else earth_for_field(earth))
    r_itrf, _ = earth.j2000_to_itrf(t, truth.r_eci)
    r_back, _ = earth.itrf_to_j2000(t, r_itrf)  # compare in ITRF, resolve the error in RIC
    ric = frames.rot_j2000_to_ric(r_pod, v_pod)
    err_itrf = np.linalg.norm(r_itrf - pos[sel], axis=1)
    err_ric = np.einsum("nij,nj->ni", ric, r_back - r_pod)
    assert np.allclose(np.linalg.norm(err_ric, axis=1), err_itrf, rtol=0, atol=1e-6)
    return t, err_ric


def test_grace_b_pod_two_orbits_match_20x20_propagation(grace):
    # Error budget over 1-2 orbits at 455 km from a POD state (position ~cm, velocity ~1e-5 m/s: < 1 m):
    # the field beyond degree 20 (a 16x16 field is already 33 m off after one orbit and 20x20 removes
    # most of that; the tail to degree ~60 is estimated at 10-30 m from the degree sensitivity), drag
    # mis-modelled by 50 % (1e-7 m/s^2 -> 3/2 a t^2 ~ 15 m at 10800 s), tides ~1e-7 m/s^2 (periodic, few m).
    # Bound 60 m, mostly along-track. Measured 16 m (along-track 8 m at 5400 s, 16 m max).
    t, err = _grace_arc(grace, 0, 10800.0)
    e = np.linalg.norm(err, axis=1)
    peak = np.abs(err).max(axis=0)
    assert e.max() < GRACE_BOUND_M, (
        f"GRACE-B POD vs propagation over 2 orbits: max {e.max():.1f} m (R {peak[0]:.1f}, I {peak[1]:.1f}, "
        f"C {peak[2]:.1f}) > {GRACE_BOUND_M} m")
    assert peak[1] >= max(peak[0], peak[2]), f"error should be mostly along-track: RIC peaks {peak.round(1)}"
    assert peak[2] < 15.0 and peak[0] < 15.0, f"radial/cross-track peaks {peak.round(1)} m, bound 15 m"


def test_grace_b_every_one_orbit_window_within_bound(grace):
    # One orbit (5400 s) from each of four POD states 3 h apart; measured 10..36 m.
    worst = {}
    for start in (0, 10800, 21600, 32400):
        _, err = _grace_arc(grace, start, 5400.0)
        worst[start] = float(np.linalg.norm(err, axis=1).max())
    assert max(worst.values()) < GRACE_BOUND_M, f"one-orbit max errors by start (s): {worst}, bound {GRACE_BOUND_M} m"


class _TiltedPole:
    """EarthOrientation with the ITRF rotated by a fixed angle about x before R(t): a pole error."""

    def __init__(self, earth, angle_rad: float):
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        self._earth = earth
        self._rx = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])

    def r_itrf_to_j2000(self, t):
        return self._earth.r_itrf_to_j2000(t) @ self._rx


def test_grace_b_comparison_detects_pole_error_and_lower_degree_field(grace):
    # The bound is tight enough to catch a frame chain without the precession since J2000 (the pole off by
    # ~20"/yr x 10.6 yr = 0.058 deg: measured 111 m) and a 12x12 field (88 m).
    _, err_tilt = _grace_arc(grace, 0, 10800.0, earth_for_field=lambda e: _TiltedPole(e, np.radians(0.058)))
    _, err_12 = _grace_arc(grace, 0, 10800.0, degree=12)
    tilt, deg12 = np.linalg.norm(err_tilt, axis=1).max(), np.linalg.norm(err_12, axis=1).max()
    assert tilt > GRACE_BOUND_M, f"pole tilted by 0.058 deg: max error {tilt:.1f} m, should exceed {GRACE_BOUND_M} m"
    assert deg12 > GRACE_BOUND_M, f"12x12 field: max error {deg12:.1f} m, should exceed {GRACE_BOUND_M} m"


# --- GPS: IGS final orbits ------------------------------------------------------------------------------

GPS_PRNS = (2, 13, 25, 31)
GPS_START_NODE = 6  # 01:30 GPST: the 11-node Lagrange window is centred, so the velocity is its best
GPS_ARC_S = 43200.0
# Bounds over 12 h from an SP3-derived state (position 2.5 cm, interpolated velocity ~1e-5 m/s: < 2 m):
# without radiation pressure, the unmodelled ~1e-7 m/s^2 (P C_R A/m = 4.56e-6 x 0.02) moves the orbit by
# tens to ~200 m (an inertially fixed force: eccentricity and period change, ~ 3 a t / n ~ 100 m);
# bound 300 m. Without Sun and Moon (~5e-6 m/s^2): hundreds of metres to km, and at least 3x the error
# with them. With a cannonball SRP at a nominal C_R A/m = 0.02 m^2/kg (C_R ~1.3, ~15 m^2, ~1000 kg for
# Blocks IIA/IIR; not fitted) the residual (box-wing shape, Y-bias, Moon series ~1 m) is bounded at 60 m.
GPS_BOUND_M = 300.0
GPS_SRP_BOUND_M = 60.0


@pytest.fixture(scope="module")
def gps_arcs(shared_data):
    eph = read_sp3(shared_data / SP3_FILE)
    epoch = int(eph.time_gps_s[GPS_START_NODE])
    n = int(GPS_ARC_S // 900) + 1
    t = (eph.time_gps_s[GPS_START_NODE:GPS_START_NODE + n] - epoch).astype(float)
    earth = frames.EarthOrientation(epoch, 0.0, GPS_ARC_S)
    errors = {}
    for prn in GPS_PRNS:
        p_sp3 = eph.pos_ecef[GPS_START_NODE:GPS_START_NODE + n, eph.prn.tolist().index(prn)]
        p0, v0, _, _ = eph.sat_state_ecef(np.array([prn]), epoch, np.array([0.0]))
        r0, v0_eci = earth.itrf_to_j2000(t[:1], p0, v0)
        row = {}
        for name, options in (("no_third_body", {}), ("sun_moon", {"third_body": True}),
                              ("sun_moon_srp", {"third_body": True, "srp": CannonballSrp(0.02)})):
            truth = propagate_truth(epoch, r0[0], v0_eci[0], t, earth=earth, **options)
            r_itrf, _ = earth.j2000_to_itrf(t, truth.r_eci)
            row[name] = float(np.linalg.norm(r_itrf - p_sp3, axis=1).max())
        errors[prn] = row
    return errors


def test_gps_orbit_with_sun_and_moon_matches_igs_final_over_12_h(gps_arcs):
    # Measured max over 12 h: 25..177 m.
    for prn, row in gps_arcs.items():
        assert row["sun_moon"] < GPS_BOUND_M, (
            f"G{prn:02d}: 20x20 + Sun + Moon vs IGS final over 12 h: max {row['sun_moon']:.1f} m > {GPS_BOUND_M} m")


def test_gps_orbit_without_third_body_is_visibly_worse(gps_arcs):
    # Measured 490..1700 m without Sun and Moon, 4..50x the error with them.
    for prn, row in gps_arcs.items():
        assert row["no_third_body"] > max(3.0 * row["sun_moon"], GPS_BOUND_M), (
            f"G{prn:02d}: without third body {row['no_third_body']:.1f} m vs with {row['sun_moon']:.1f} m: "
            f"expected > 3x and > {GPS_BOUND_M} m")


def test_gps_orbit_with_cannonball_srp_is_closer_to_igs_final(gps_arcs):
    # Measured 1.7..28 m over 12 h with SRP at the nominal coefficient.
    for prn, row in gps_arcs.items():
        assert row["sun_moon_srp"] < min(GPS_SRP_BOUND_M, 0.5 * row["sun_moon"]), (
            f"G{prn:02d}: with SRP {row['sun_moon_srp']:.1f} m vs without {row['sun_moon']:.1f} m: expected "
            f"< {GPS_SRP_BOUND_M} m and < half")
