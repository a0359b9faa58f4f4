"""Built-in constellation against the published nominal slot table (GPS SPS Performance Standard)."""

import numpy as np

from fgnav.gnss.constellation import (
    BASELINE_SLOTS,
    GREENWICH_HOUR_ANGLE_REF_RAD,
    REFERENCE_EPOCH_GPS_S,
    SEMI_MAJOR_AXIS_M,
    builtin_constellation,
)

PAPER_EPOCH = 1325037600


def _rz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_baseline_slots_match_sps_table_at_its_epoch():
    """At 1993-07-01T00:00Z (Greenwich hour angle 18h36m14.4s) each baseline satellite is where the
    published RAAN and argument of latitude put it (SPS PS Table 3.1-1; a = 26,559.7 km, i = 55 deg, e = 0)."""
    eph = builtin_constellation(REFERENCE_EPOCH_GPS_S)
    pos, _, _, _ = eph.sat_state_ecef(np.arange(1, 25), REFERENCE_EPOCH_GPS_S, np.zeros(24))
    raan = np.deg2rad([s[1] for s in BASELINE_SLOTS])
    u = np.deg2rad([s[2] for s in BASELINE_SLOTS])
    inc = np.deg2rad(55.0)
    in_plane = np.stack([np.cos(u), np.sin(u) * np.cos(inc), np.sin(u) * np.sin(inc)], 1)
    inertial = np.einsum("nij,nj->ni", np.stack([_rz(a) for a in raan]), in_plane) * SEMI_MAJOR_AXIS_M
    expected_ecef = inertial @ _rz(GREENWICH_HOUR_ANGLE_REF_RAD)  # = Rz(-GHA) @ r_inertial
    err = np.linalg.norm(pos - expected_ecef, axis=1)
    assert err.max() < 1e-3, f"baseline slot position off the published table by {err.max():.3e} m, bound 1 mm"


def test_any_epoch_shows_the_reference_geometry_one_nodal_day_cycle_later():
    """Repeat ground track: the constellation built at the paper epoch equals the reference-epoch constellation
    propagated by (paper - reference) modulo one nodal day, in the Earth-fixed frame."""
    ref = builtin_constellation(REFERENCE_EPOCH_GPS_S)
    now = builtin_constellation(PAPER_EPOCH)
    n0 = np.sqrt(3.986005e14 / SEMI_MAJOR_AXIS_M**3)
    omega_dot = now.records["omega_dot"][0]
    nodal_day = 2 * np.pi / (7.2921151467e-5 - omega_dot)
    offset = np.fmod(float(PAPER_EPOCH - REFERENCE_EPOCH_GPS_S), nodal_day)
    prn = np.arange(1, 32)
    p_now = now.sat_state_ecef(prn, PAPER_EPOCH, np.zeros(31))[0]
    p_ref = ref.sat_state_ecef(prn, REFERENCE_EPOCH_GPS_S, np.full(31, offset))[0]
    err = np.linalg.norm(p_now - p_ref, axis=1)
    assert err.max() < 1e-2, f"Earth-fixed geometry differs by {err.max():.3e} m after folding, bound 1 cm"
    assert abs(omega_dot + 8.0e-9) < 0.5e-9 and abs(now.records["delta_n"][0]) < 2e-5 * n0


def test_builtin_has_31_healthy_satellites_valid_over_a_day_without_collisions():
    eph = builtin_constellation(PAPER_EPOCH)
    assert eph.prns.tolist() == list(range(1, 32))
    t = np.arange(-24 * 3600.0, 24 * 3600.0 + 1, 600.0)
    prn = np.repeat(eph.prns, t.size)
    tt = np.tile(t, eph.prns.size)
    pos, _, clk, clk_rate = eph.sat_state_ecef(prn, PAPER_EPOCH, tt)
    assert np.isfinite(clk).all(), "built-in records must cover epoch +- 24 h"
    assert np.max(np.abs(clk)) < 5e-4 and np.max(np.abs(clk_rate)) < 1e-11
    pos = pos.reshape(eph.prns.size, t.size, 3)
    unit = pos / np.linalg.norm(pos, axis=2, keepdims=True)
    cosines = np.einsum("ati,bti->abt", unit, unit)
    cosines[np.arange(31), np.arange(31)] = -1.0
    sep = np.rad2deg(np.arccos(cosines.max(axis=2)))
    baseline_min = sep[:24, :24].min()
    added_min = sep[24:, :].min()
    assert baseline_min > 11.0, f"baseline satellites within {baseline_min:.2f} deg (B2-E4 nominal 11.2)"
    assert added_min > 15.0, f"an added satellite comes within {added_min:.2f} deg of another, bound 15 deg"
    assert builtin_constellation(PAPER_EPOCH, n_satellites=24).prns.size == 24
