"""Broadcast ephemeris (IS-GPS-200 Table 20-IV): derivatives, record selection, time handling, run-log form."""

import h5py
import numpy as np
import pytest

from fgnav.gnss.ephemeris import DATASET_FIELDS, BroadcastEphemeris
from fgnav.gnss.rinex import read_rinex_nav

BRDC_2010 = "gnss/broadcast/brdc1820.10n"
ELKO = "gnss/broadcast/ELKO00USA_R_20182100000_01D_MN.rnx.gz"
DAY_START_2010 = 1590 * 604800 + 4 * 86400  # 2010-07-01T00:00:00 GPST


@pytest.fixture(scope="module")
def brdc(shared_data):
    return BroadcastEphemeris(read_rinex_nav(shared_data / BRDC_2010))


def test_velocity_and_clock_rate_are_the_time_derivatives(brdc):
    """Analytic rates against central differences of the position and clock over +-0.5 s."""
    prn = np.repeat(brdc.prns, 50)
    t = np.tile(np.linspace(100.0, 86000.0, 50), brdc.prns.size)
    pos, vel, clk, clk_rate = brdc.sat_state_ecef(prn, DAY_START_2010, t)
    ok = np.isfinite(clk)
    assert ok.sum() > 1400
    idx = brdc.record_index(prn, DAY_START_2010, t)
    h = 0.5
    p1, _, c1, _ = brdc.sat_state_ecef(prn, DAY_START_2010, t + h, index=idx)
    p0, _, c0, _ = brdc.sat_state_ecef(prn, DAY_START_2010, t - h, index=idx)
    vel_err = np.max(np.abs((p1 - p0) / (2 * h) - vel)[ok])
    rate_err = np.max(np.abs((c1 - c0) / (2 * h) - clk_rate)[ok])
    assert vel_err < 2e-4, f"velocity vs finite difference: {vel_err:.2e} m/s, bound 2e-4"
    assert rate_err < 1e-15, f"clock rate vs finite difference: {rate_err:.2e} s/s, bound 1e-15"
    radius = np.linalg.norm(pos[ok], axis=1)
    assert radius.min() > 25.9e6 and radius.max() < 27.2e6


def test_selection_takes_nearest_healthy_toe_within_fit_interval(brdc):
    rec = brdc.records
    # PRN 5 records every 2 h: at 03:10 the 04:00 record is nearer than the 02:00 one.
    idx = brdc.record_index([5, 5], DAY_START_2010, [3 * 3600 + 600.0, 2 * 3600 + 3000.0])
    assert rec["toe_gps_s"][idx[0]] - DAY_START_2010 == 4 * 3600
    assert rec["toe_gps_s"][idx[1]] - DAY_START_2010 == 2 * 3600
    # Unhealthy records (PRN 1 at 00:00 has health 63) are never selected.
    chosen = brdc.record_index(np.ones(200, int), DAY_START_2010, np.linspace(0, 86000, 200))
    assert np.all(rec["sv_health"][chosen[chosen >= 0]] == 0)
    # Beyond half the 4-hour fit interval of the last record there is no valid ephemeris.
    last_toe = rec["toe_gps_s"][rec["prn"] == 5].max()
    pos, _, clk, _ = brdc.sat_state_ecef([5, 5], int(last_toe), [7000.0, 7300.0])
    assert np.isfinite(clk[0]) and np.isnan(clk[1]) and np.isnan(pos[1]).all()
    assert brdc.record_index(33, DAY_START_2010, 0.0) == -1


def test_time_split_does_not_change_the_result(brdc):
    """tk from integer parts: the same instant with different (epoch, t) splits gives the same state."""
    t_abs_offset = np.array([3600.25, 45000.125, 80000.0625])
    prn = np.array([3, 12, 31])
    a = brdc.sat_state_ecef(prn, DAY_START_2010, t_abs_offset)
    b = brdc.sat_state_ecef(prn, DAY_START_2010 + 40000, t_abs_offset - 40000)
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(b[2], a[2], rtol=0, atol=1e-18)


def test_consecutive_rinex3_records_agree_at_their_boundary(shared_data):
    """ELKO GPS records: two consecutive records of a PRN agree at the midpoint of their Toes (fit error ~1 m),
    across the 2018-07-29 week rollover too."""
    eph = BroadcastEphemeris(read_rinex_nav(shared_data / ELKO))
    rec, sel = eph.records, eph._sel_index
    prn, toe = rec["prn"][sel], rec["toe_gps_s"][sel]
    pair = np.flatnonzero((prn[1:] == prn[:-1]) & (toe[1:] - toe[:-1] <= 4 * 3600))
    mid = (toe[pair] + toe[pair + 1]) // 2
    epoch = int(mid.min())
    t = (mid - epoch).astype(float)
    pa, _, ca, _ = eph.sat_state_ecef(prn[pair], epoch, t, index=sel[pair])
    pb, _, cb, _ = eph.sat_state_ecef(prn[pair], epoch, t, index=sel[pair + 1])
    jump = np.linalg.norm(pa - pb, axis=1)
    crosses_week = (toe[pair] // 604800) != (toe[pair + 1] // 604800)
    assert pair.size > 150 and crosses_week.sum() >= 10
    rms = np.sqrt(np.mean(jump**2))
    print(f"ELKO record boundaries: {pair.size} pairs, RMS {rms:.2f} m, max {jump.max():.2f} m")
    assert jump.max() < 5.0, f"max boundary jump {jump.max():.2f} m, bound 5 m"
    assert rms < 2.0, f"boundary jump RMS {rms:.2f} m, bound 2 m"
    assert np.max(np.abs(ca - cb)) < 20e-9, "clock jump at a record boundary above 20 ns"


def test_run_log_datasets_round_trip_exactly(brdc, tmp_path):
    datasets = brdc.to_datasets()
    assert set(datasets) == set(DATASET_FIELDS)
    path = tmp_path / "eph.h5"
    with h5py.File(path, "w") as f:
        group = f.create_group("gnss/ephemeris")
        for name, values in datasets.items():
            group.create_dataset(name, data=values)
    with h5py.File(path, "r") as f:
        back = BroadcastEphemeris.from_datasets({k: v[()] for k, v in f["gnss/ephemeris"].items()})
    for name in DATASET_FIELDS:
        np.testing.assert_array_equal(back.records[name], brdc.records[name], err_msg=name)
        assert back.records[name].dtype == brdc.records[name].dtype
    prn = np.repeat(brdc.prns, 5)
    t = np.tile(np.linspace(0, 86000, 5), brdc.prns.size)
    for a, b in zip(brdc.sat_state_ecef(prn, DAY_START_2010, t), back.sat_state_ecef(prn, DAY_START_2010, t),
                    strict=True):
        np.testing.assert_array_equal(a, b)
