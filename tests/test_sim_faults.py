"""Injected faults ([[fault]] tables, fgnav/faults.py): each type changes exactly the rows it lists in the truth,
by the amount its physics says, with the same noise everywhere else (diffs against the same seed without it)."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from scenario_cuts import SCENARIOS

from fgnav import attitude as att
from fgnav import faults as fmod
from fgnav.config import ARCSEC, DEG, FAULT_KEYS, load_scenario, scenario_text_with
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasKind
from fgnav.runlog import read_runlog, write_runlog
from fgnav.sim import _N_STREAMS, _STREAM_FAULTS, build_runlog

DURATION = 120.0
C_MS = 299792.458  # 1 ms of light travel, m


def _scenario_path(tmp_path, faults=None, name="lu2011_continuous", file_name="faults.toml", **overrides):
    values = {"run.duration_s": DURATION, **overrides}
    if faults is not None:
        values["fault"] = faults
    path = tmp_path / file_name
    path.write_text(scenario_text_with(SCENARIOS / f"{name}.toml", values, drop_tables=("outage",)))
    return path


def _run(tmp_path, faults):
    return build_runlog(load_scenario(_scenario_path(tmp_path, faults)))[0]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("clean"), None)


@pytest.fixture(scope="module")
def steady_prn(clean):
    """A satellite tracked at every GNSS epoch of the clean cut."""
    epochs = np.unique(clean.gnss.t)
    for prn in np.unique(clean.gnss.prn):
        if np.count_nonzero(clean.gnss.prn == prn) == epochs.size:
            return int(prn)
    pytest.fail("no satellite tracked through the whole cut")


def _rows(log, fault_index, kind=None):
    fr = log.truth.extra["fault_rows"]
    m = fr["fault"] == fault_index
    if kind is not None:
        m &= fr["kind"] == int(kind)
    return {k: v[m] for k, v in fr.items()}


def _same_except(log, clean, *groups):
    """Every sensor group not named is bit-identical to the clean run (same seed: same noise)."""
    pairs = {"imu": [("imu", "gyro"), ("imu", "accel")], "star": [("star", "t"), ("star", "q_ib")],
             "gnss": [("gnss", "t"), ("gnss", "prn"), ("gnss", "pseudorange"), ("gnss", "pseudorange_rate"),
                      ("gnss", "sat_pos_eci")], "clock": [("truth", "clock_bias")]}
    for group, cols in pairs.items():
        if group in groups:
            continue
        for g, c in cols:
            assert np.array_equal(getattr(getattr(log, g), c), getattr(getattr(clean, g), c)), f"{g}.{c} changed"
    assert np.array_equal(log.truth.r_eci, clean.truth.r_eci) and np.array_equal(log.truth.q_ib, clean.truth.q_ib)


# --- streams, codes, a clean run ------------------------------------------------------------------------------

def test_stream_children_are_prefix_stable():
    """SeedSequence.spawn(n) children do not depend on n: the appended fault slot leaves every other slot's noise."""
    for seed in (1, 7, 12345):
        short = np.random.SeedSequence(seed).spawn(_STREAM_FAULTS)
        full = np.random.SeedSequence(seed).spawn(_N_STREAMS)
        for a, b in zip(short, full, strict=False):
            assert np.array_equal(a.generate_state(8), b.generate_state(8))
    assert _STREAM_FAULTS == 7 < _N_STREAMS  # appended after the seven sensor slots (the burn slot follows)


def test_codes_match_the_shared_formats():
    assert fmod.FAULT_TYPES == tuple(FAULT_KEYS) and len(fmod.FAULT_TYPES) == 9
    assert fmod.FAULT_TYPES.index("gap") == 8 and fmod.FAULT_TYPES.index("pseudorange_outlier") == 0
    assert (fmod.KIND_PSEUDORANGE, fmod.KIND_PSEUDORANGE_RATE, fmod.KIND_STAR) == (
        MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE, MeasKind.STAR)


def test_fault_free_run_is_the_run_of_before(clean):
    """Figures of the 120 s cut (seed 1) recorded with the simulator before faults existed; no fault truth."""
    assert clean.gnss.t.size == 1452
    assert clean.gnss.pseudorange[0] == pytest.approx(21825032.89926453, abs=1e-6)
    assert clean.gnss.pseudorange[-1] == pytest.approx(24561400.26453274, abs=1e-6)
    assert clean.gnss.pseudorange_rate[-1] == pytest.approx(-7466.361673742314, abs=1e-9)
    assert clean.imu.gyro[-1, 1] == pytest.approx(-0.0010878338091513669, abs=1e-15)
    assert clean.imu.accel[-1, 0] == pytest.approx(0.000392266, abs=1e-12)
    np.testing.assert_allclose(clean.star.q_ib[-1], [0.6577025860220027, 0.04546086386048289,
                                                     -0.7508051873000663, -0.04064712683992971], atol=1e-14)
    assert clean.truth.clock_bias[-1] == pytest.approx(1958.9289008070134, abs=1e-9)
    assert clean.initial.r_eci[0] == pytest.approx(6938005.486371951, abs=1e-6)
    assert not {"fault_rows", "fault_windows", "clock_jumps"} & set(clean.truth.extra)


# --- GNSS ------------------------------------------------------------------------------------------------------

def test_pseudorange_outlier_rows_size_and_rate(tmp_path, clean):
    rate, size = 0.3, 8.0
    log = _run(tmp_path, [{"type": "pseudorange_outlier", "start_s": 10.0, "end_s": 110.0, "rate": rate,
                           "size_sigma": size}])
    _same_except(log, clean, "gnss")
    assert np.array_equal(log.gnss.t, clean.gnss.t) and np.array_equal(log.gnss.pseudorange_rate,
                                                                        clean.gnss.pseudorange_rate)
    diff = log.gnss.pseudorange - clean.gnss.pseudorange
    changed = np.flatnonzero(diff != 0.0)
    rows = _rows(log, 0)
    assert np.array_equal(log.gnss.t[changed], rows["t"]) and np.array_equal(log.gnss.prn[changed], rows["prn"])
    assert np.all(rows["kind"] == MeasKind.PSEUDORANGE)
    sigma = clean.gnss.spec.pseudorange_sigma
    np.testing.assert_allclose(np.abs(diff[changed]), size * sigma, atol=1e-6)
    np.testing.assert_allclose(diff[changed], rows["error"], atol=1e-6)
    # the rate over the window's rows within binomial bounds, signs equally likely
    n = np.count_nonzero((clean.gnss.t >= 10.0) & (clean.gnss.t < 110.0))
    k = changed.size
    assert abs(k - rate * n) < 4.5 * math.sqrt(n * rate * (1 - rate)), (k, n)
    positive = np.count_nonzero(diff[changed] > 0)
    assert abs(positive - 0.5 * k) < 4.5 * math.sqrt(0.25 * k), (positive, k)
    assert np.all((rows["t"] >= 10.0) & (rows["t"] < 110.0))
    windows = log.truth.extra["fault_windows"]
    assert windows["type"].tolist() == [0] and windows["start_s"].tolist() == [10.0] and windows["prn"].tolist() == [0]


def test_pseudorange_outlier_of_one_satellite(tmp_path, clean, steady_prn):
    log = _run(tmp_path, [{"type": "pseudorange_outlier", "start_s": 0.0, "end_s": DURATION, "rate": 0.5,
                           "size_sigma": 3.0, "prn": steady_prn}])
    changed = log.gnss.pseudorange != clean.gnss.pseudorange
    assert changed.any() and np.all(log.gnss.prn[changed] == steady_prn)
    assert log.truth.extra["fault_windows"]["prn"].tolist() == [steady_prn]


def test_satellite_clock_jump_and_ramp(tmp_path, clean, steady_prn):
    start, end, jump, ramp = 20.0, 100.0, 40.0, 0.75
    log = _run(tmp_path, [{"type": "satellite_clock", "start_s": start, "end_s": end, "prn": steady_prn,
                           "jump_m": jump, "ramp_mps": ramp}])
    _same_except(log, clean, "gnss")
    d_rho = log.gnss.pseudorange - clean.gnss.pseudorange
    d_rate = log.gnss.pseudorange_rate - clean.gnss.pseudorange_rate
    mine = (log.gnss.prn == steady_prn) & (log.gnss.t >= start) & (log.gnss.t < end)
    assert np.all(d_rho[~mine] == 0.0) and np.all(d_rate[~mine] == 0.0)
    t = log.gnss.t[mine]
    slope, offset = np.polyfit(t - start, d_rho[mine], 1)
    assert slope == pytest.approx(ramp, abs=1e-8) and offset == pytest.approx(jump, abs=1e-6)
    np.testing.assert_allclose(d_rate[mine], ramp, atol=1e-9)
    rows = _rows(log, 0, MeasKind.PSEUDORANGE)
    assert np.array_equal(rows["t"], t) and np.all(rows["prn"] == steady_prn)
    np.testing.assert_allclose(rows["error"], d_rho[mine], atol=1e-6)
    rate_rows = _rows(log, 0, MeasKind.PSEUDORANGE_RATE)
    assert np.array_equal(rate_rows["t"], t) and np.all(rate_rows["error"] == ramp)


def _ric_independent(r, v, e):
    """RIC -> J2000 written out component by component."""
    out = np.empty_like(r)
    for i in range(r.shape[0]):
        radial = r[i] / np.sqrt(r[i] @ r[i])
        h = np.array([r[i, 1] * v[i, 2] - r[i, 2] * v[i, 1], r[i, 2] * v[i, 0] - r[i, 0] * v[i, 2],
                      r[i, 0] * v[i, 1] - r[i, 1] * v[i, 0]])
        cross = h / np.sqrt(h @ h)
        along = np.array([cross[1] * radial[2] - cross[2] * radial[1], cross[2] * radial[0] - cross[0] * radial[2],
                          cross[0] * radial[1] - cross[1] * radial[0]])
        out[i] = e[0] * radial + e[1] * along + e[2] * cross
    return out


def test_ephemeris_error_is_its_line_of_sight_projection(tmp_path, clean, steady_prn):
    error_ric = np.array([30.0, -120.0, 60.0])
    log = _run(tmp_path, [{"type": "ephemeris", "start_s": 0.0, "end_s": DURATION, "prn": steady_prn,
                           "error_ric_m": error_ric.tolist()}])
    _same_except(log, clean, "gnss")
    mine = (log.gnss.prn == steady_prn) & (log.gnss.t < DURATION)  # windows are [start_s, end_s)
    diff = log.gnss.pseudorange - clean.gnss.pseudorange
    assert np.all(diff[~mine] == 0.0) and np.array_equal(log.gnss.pseudorange_rate, clean.gnss.pseudorange_rate)
    assert np.array_equal(log.gnss.sat_pos_eci, clean.gnss.sat_pos_eci)  # the logged orbit is the broadcast one
    t, r_sat = log.gnss.t[mine], log.gnss.sat_pos_eci[mine]
    v_sat = np.gradient(r_sat, t, axis=0)  # satellite velocity from the logged positions, 1 s apart
    r_rx = log.truth.r_eci[np.searchsorted(log.truth.t, t - 1e-9)]
    los = r_sat - r_rx
    u = los / np.linalg.norm(los, axis=1, keepdims=True)
    dr = _ric_independent(r_sat, v_sat, error_ric)
    # the true satellite is at the broadcast position minus dr: exact range change, no linearisation
    exact = np.linalg.norm(r_sat - dr - r_rx, axis=1) - np.linalg.norm(los, axis=1)
    np.testing.assert_allclose(diff[mine], -np.einsum("ij,ij->i", u, dr), atol=1e-2)
    np.testing.assert_allclose(diff[mine], exact, atol=1e-2)
    assert np.max(np.abs(diff[mine])) > 10.0
    rows = _rows(log, 0)
    assert np.array_equal(rows["t"], t)
    np.testing.assert_allclose(rows["error"], diff[mine], atol=1e-6)


def test_receiver_clock_jumps_accumulate_in_every_prn_and_the_truth(tmp_path, clean):
    log = _run(tmp_path, [{"type": "receiver_clock_jump", "start_s": 30.0},
                          {"type": "receiver_clock_jump", "start_s": 70.0, "end_s": 70.0, "size_m": -1000.0}])
    _same_except(log, clean, "gnss", "clock")
    expected = np.where(clean.gnss.t >= 30.0, C_MS, 0.0) + np.where(clean.gnss.t >= 70.0, -1000.0, 0.0)
    np.testing.assert_allclose(log.gnss.pseudorange - clean.gnss.pseudorange, expected, atol=1e-6)
    assert np.array_equal(log.gnss.pseudorange_rate, clean.gnss.pseudorange_rate)
    after = clean.gnss.t >= 70.0
    assert np.unique(clean.gnss.prn[after]).size == np.unique(log.gnss.prn[after]).size > 4
    truth_expected = np.where(clean.truth.t >= 30.0, C_MS, 0.0) + np.where(clean.truth.t >= 70.0, -1000.0, 0.0)
    np.testing.assert_allclose(log.truth.clock_bias - clean.truth.clock_bias, truth_expected, atol=1e-9)
    assert np.array_equal(log.truth.clock_drift, clean.truth.clock_drift)
    jumps = log.truth.extra["clock_jumps"]
    assert jumps["t"].tolist() == [30.0, 70.0] and jumps["size_m"].tolist() == [C_MS, -1000.0]
    assert log.truth.extra["fault_rows"]["t"].size == 0  # the measurements follow the (jumped) truth clock
    assert log.truth.extra["fault_windows"]["end_s"].tolist() == [30.0, 70.0]
    # pseudorange minus the truth clock: the same geometry and noise as the clean run
    k = np.searchsorted(log.truth.t, log.gnss.t - 1e-9)
    np.testing.assert_allclose(log.gnss.pseudorange - log.truth.clock_bias[k],
                               clean.gnss.pseudorange - clean.truth.clock_bias[k], atol=1e-6)


# --- star tracker ----------------------------------------------------------------------------------------------

def test_star_misidentification_angle_and_rows(tmp_path, clean):
    angle_deg = 2.5
    log = _run(tmp_path, [{"type": "star_misidentification", "start_s": 0.0, "end_s": DURATION, "rate": 0.2,
                           "angle_deg": angle_deg}])
    _same_except(log, clean, "star")
    assert np.array_equal(log.star.t, clean.star.t)
    turn = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(clean.star.q_ib), log.star.q_ib))
    angle = np.linalg.norm(turn, axis=1)
    changed = np.any(log.star.q_ib != clean.star.q_ib, axis=1)
    rows = _rows(log, 0, MeasKind.STAR)
    assert np.array_equal(log.star.t[changed], rows["t"]) and 10 <= changed.sum() <= 45
    np.testing.assert_allclose(angle[changed], angle_deg * DEG, rtol=1e-9)
    np.testing.assert_allclose(rows["error"], angle_deg * DEG, rtol=1e-12)
    axes = turn[changed] / angle[changed, None]
    assert np.abs(axes.mean(axis=0)).max() < 0.5  # random axes, not one fixed axis


def test_star_bias_in_the_sensor_frame(tmp_path, clean):
    bias = np.array([10.0, -20.0, 60.0])
    log = _run(tmp_path, [{"type": "star_bias", "start_s": 30.0, "end_s": 80.0, "bias_arcsec": bias.tolist()}])
    _same_except(log, clean, "star")
    inside = (clean.star.t >= 30.0) & (clean.star.t < 80.0)
    assert np.array_equal(log.star.q_ib[~inside], clean.star.q_ib[~inside])
    turn = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(clean.star.q_ib[inside]), log.star.q_ib[inside]))
    # body-frame rotation = R(q_bs) b_sensor; this tracker is mounted with roll 180 deg (sensor z = body -z)
    expected = bias * ARCSEC * np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(turn, np.broadcast_to(expected, turn.shape), atol=1e-12)
    rows = _rows(log, 0, MeasKind.STAR)
    assert np.array_equal(rows["t"], clean.star.t[inside])
    np.testing.assert_allclose(rows["error"], np.linalg.norm(bias) * ARCSEC, rtol=1e-12)


# --- IMU -------------------------------------------------------------------------------------------------------

def test_imu_spikes(tmp_path, clean):
    gyro_deg, accel = 0.5, 0.02
    log = _run(tmp_path, [{"type": "imu_spike", "start_s": 10.0, "end_s": 60.0, "rate": 0.002,
                           "gyro_deg_per_s": gyro_deg, "accel_mps2": accel}])
    _same_except(log, clean, "imu")
    dg = np.linalg.norm(log.imu.gyro - clean.imu.gyro, axis=1)
    da = np.linalg.norm(log.imu.accel - clean.imu.accel, axis=1)
    hit = dg > 0
    assert np.array_equal(hit, da > 0)
    n = np.count_nonzero((clean.imu.t >= 10.0) & (clean.imu.t < 60.0))
    assert abs(hit.sum() - 0.002 * n) < 4.5 * math.sqrt(n * 0.002)
    np.testing.assert_allclose(dg[hit], gyro_deg * DEG, rtol=1e-9)
    np.testing.assert_allclose(da[hit], accel, rtol=1e-9)
    rows = _rows(log, 0)
    assert np.all(rows["kind"] == -1) and np.all(rows["prn"] == 0)
    assert np.array_equal(rows["t"], np.repeat(clean.imu.t[hit], 2))  # one row per triad, gyro first
    np.testing.assert_allclose(rows["error"], np.tile([gyro_deg * DEG, accel], hit.sum()), rtol=1e-12)


def test_imu_saturation_clips_inside_the_window(tmp_path, clean):
    gyro_range_deg, accel_range = 0.05, 1e-3
    log = _run(tmp_path, [{"type": "imu_saturation", "start_s": 40.0, "end_s": 70.0,
                           "gyro_range_deg_per_s": gyro_range_deg, "accel_range_mps2": accel_range}])
    _same_except(log, clean, "imu")
    inside = (clean.imu.t >= 40.0) & (clean.imu.t < 70.0)
    assert np.array_equal(log.imu.gyro[~inside], clean.imu.gyro[~inside])
    g_range = gyro_range_deg * DEG
    assert np.max(np.abs(log.imu.gyro[inside])) == pytest.approx(g_range, rel=1e-15)
    # the orbit rate (about 0.0625 deg/s about body y) exceeds the range: every sample is clipped
    clipped_g = np.any(np.abs(clean.imu.gyro[inside]) > g_range, axis=1)
    clipped_a = np.any(np.abs(clean.imu.accel[inside]) > accel_range, axis=1)
    assert clipped_g.all() and 0 < clipped_a.sum() < inside.sum()
    np.testing.assert_array_equal(log.imu.accel[inside], np.clip(clean.imu.accel[inside], -accel_range, accel_range))
    rows = _rows(log, 0)
    expected_t = np.sort(np.concatenate([clean.imu.t[inside][clipped_g], clean.imu.t[inside][clipped_a]]))
    np.testing.assert_array_equal(rows["t"], expected_t)


# --- gaps, independence, files -----------------------------------------------------------------------------------

def test_gap_removes_rows_and_the_faults_inside(tmp_path, clean):
    log = _run(tmp_path, [{"type": "pseudorange_outlier", "start_s": 0.0, "end_s": DURATION, "rate": 0.3,
                           "size_sigma": 5.0},
                          {"type": "gap", "start_s": 50.0, "end_s": 65.0}])
    gap = (clean.gnss.t >= 50.0) & (clean.gnss.t < 65.0)
    star_gap = (clean.star.t >= 50.0) & (clean.star.t < 65.0)
    assert gap.any() and np.array_equal(log.gnss.t, clean.gnss.t[~gap])
    assert np.array_equal(log.star.t, clean.star.t[~star_gap])
    assert np.array_equal(log.star.q_ib, clean.star.q_ib[~star_gap])  # the other frames keep their noise
    outliers_only = _run(tmp_path, [{"type": "pseudorange_outlier", "start_s": 0.0, "end_s": DURATION, "rate": 0.3,
                                     "size_sigma": 5.0}])
    assert np.array_equal(log.gnss.pseudorange, outliers_only.gnss.pseudorange[~gap])  # same draws, gap or not
    rows = _rows(log, 0)
    assert rows["t"].size and not np.any((rows["t"] >= 50.0) & (rows["t"] < 65.0))
    assert np.array_equal(log.gnss.prn[log.gnss.pseudorange != clean.gnss.pseudorange[~gap]], rows["prn"])
    assert log.truth.extra["fault_windows"]["type"].tolist() == [0, 8]


def test_adding_a_table_keeps_the_draws_of_the_others(tmp_path):
    first = {"type": "star_misidentification", "start_s": 0.0, "end_s": DURATION, "rate": 0.3, "angle_deg": 1.0}
    alone = _run(tmp_path, [first])
    both = _run(tmp_path, [first, {"type": "star_misidentification", "start_s": 0.0, "end_s": DURATION,
                                   "rate": 0.3, "angle_deg": 3.0}])
    a, b = _rows(alone, 0), _rows(both, 0)
    assert np.array_equal(a["t"], b["t"])
    second = _rows(both, 1)["t"]
    assert second.size and not np.array_equal(second, a["t"])  # its own draws, not a copy of the first's


def test_fault_truth_round_trips_through_the_run_log(tmp_path, steady_prn):
    log = _run(tmp_path, [{"type": "satellite_clock", "start_s": 10.0, "end_s": 20.0, "prn": steady_prn,
                           "jump_m": 5.0},
                          {"type": "receiver_clock_jump", "start_s": 60.0},
                          {"type": "imu_spike", "start_s": 0.0, "end_s": 5.0, "rate": 0.1, "accel_mps2": 0.1}])
    path = write_runlog(tmp_path / "run.h5", log)
    back = read_runlog(path)
    with h5py.File(path, "r") as h5:
        units = {name: h5[f"truth/{name}"].attrs["units"] for name in (
            "clock_jumps/t", "clock_jumps/size_m", "fault_windows/start_s", "fault_windows/end_s", "fault_rows/t")}
    assert set(units.values()) == {"s", "m"} and units["clock_jumps/size_m"] == "m", units
    for table in ("fault_rows", "fault_windows", "clock_jumps"):
        for column, value in log.truth.extra[table].items():
            assert np.array_equal(back.truth.extra[table][column], value), (table, column)
            assert back.truth.extra[table][column].dtype.kind == value.dtype.kind
    assert back.truth.extra["fault_windows"]["type"].tolist() == [1, 3, 6]
    assert back.truth.extra["fault_windows"]["prn"].tolist() == [steady_prn, 0, 0]
    assert back.gnss is not None and "fault" not in back.gnss.info  # no trace in the measurement groups


# --- bad tables --------------------------------------------------------------------------------------------------

_GOOD = {"type": "star_bias", "start_s": 0.0, "end_s": 10.0, "bias_arcsec": [1.0, 2.0, 3.0]}


@pytest.mark.parametrize(("table", "message"), [
    ({"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 10.0, "rate": 1.5, "size_sigma": 5.0},
     "[[fault]][1].rate = 1.5: must be at most 1"),
    ({"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "size_sigma": 5.0, "sise": 1},
     "unknown key [[fault]][1].sise = 1"),
    ({"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 10.0, "rate": "often", "size_sigma": 5.0},
     "[[fault]][1].rate = 'often': expected a number"),
    ({"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 10.0, "rate": 0.1},
     "missing key [[fault]][1].size_sigma"),
    ({"type": "multipath", "start_s": 0.0, "end_s": 10.0}, "[[fault]][1].type = 'multipath': expected one of"),
    ({"start_s": 0.0, "end_s": 10.0}, "missing key [[fault]][1].type"),
    ({"type": "ephemeris", "start_s": 50.0, "end_s": 40.0, "prn": 3, "error_ric_m": [1, 2, 3]},
     "[[fault]][1].end_s = 40.0: must be after start_s = 50.0"),
    ({"type": "ephemeris", "start_s": 50.0, "end_s": 400.0, "prn": 3, "error_ric_m": [1, 2, 3]},
     "[[fault]][1].end_s = 400.0: ends after the run"),
    ({"type": "ephemeris", "start_s": 0.0, "end_s": 10.0, "prn": 3, "error_ric_m": [1, 2]},
     "[[fault]][1].error_ric_m = [1, 2]: expected a list of 3 numbers"),
    ({"type": "satellite_clock", "start_s": 0.0, "end_s": 10.0, "prn": 33, "jump_m": 1.0},
     "[[fault]][1].prn = 33: must be at most 32"),
    ({"type": "satellite_clock", "start_s": 0.0, "end_s": 10.0, "prn": 3},
     "[[fault]][1].jump_m = 0.0: and ramp_mps are both zero"),
    ({"type": "receiver_clock_jump", "start_s": 10.0, "end_s": 20.0},
     "[[fault]][1].end_s = 20.0: a receiver clock jump is an instant"),
    ({"type": "receiver_clock_jump", "start_s": 500.0}, "[[fault]][1].start_s = 500.0: is not inside the run"),
    ({"type": "star_misidentification", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "angle_deg": 0.0},
     "[[fault]][1].angle_deg = 0.0: must be positive"),
    ({"type": "imu_saturation", "start_s": 0.0, "end_s": 10.0},
     "[[fault]][1].gyro_range_deg_per_s = 0.0: and accel_range_mps2 are both zero"),
    ({"type": "gap", "start_s": 0.0, "end_s": 10.0, "sensors": ["gnss", "imu"]},
     "[[fault]][1].sensors = 'imu': IMU gaps are not simulated"),
    ({"type": "gap", "start_s": 0.0, "end_s": 10.0, "sensors": ["gps"]},
     "[[fault]][1].sensors = 'gps': unknown sensor"),
])
def test_bad_fault_tables_are_refused(tmp_path, table, message):
    path = _scenario_path(tmp_path, [_GOOD, table])
    with pytest.raises(FgnavInputError) as info:
        load_scenario(path)
    text = str(info.value)
    assert str(path) in text and message in text, text
    assert "\n" not in text


@pytest.mark.parametrize(("table", "overrides", "message"), [
    ({"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "size_sigma": 5.0},
     {"gnss.enabled": False}, "[[fault]][0].type = 'pseudorange_outlier': needs the /gnss pseudoranges"),
    ({"type": "star_bias", "start_s": 0.0, "end_s": 10.0, "bias_arcsec": [1.0, 0.0, 0.0]},
     {"star_tracker.enabled": False}, "[[fault]][0].type = 'star_bias': needs the quaternion star tracker"),
    ({"type": "star_misidentification", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "angle_deg": 1.0},
     {"star_tracker.model": "image"}, "needs the quaternion star tracker"),
    ({"type": "imu_spike", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "gyro_deg_per_s": 1.0},
     {"imu.enabled": False}, "[[fault]][0].type = 'imu_spike': needs the [imu]"),
    ({"type": "receiver_clock_jump", "start_s": 10.0},
     {"gnss.observations": {"enabled": True}}, "the /obs records of [gnss.observations] would not carry the jump"),
])
def test_faults_the_sensors_cannot_carry_are_refused(tmp_path, table, overrides, message):
    values = {"run.duration_s": DURATION, "fault": [table], **overrides}
    if "gnss.observations" in values:
        values["gnss"] = {**_gnss_table(), "observations": values.pop("gnss.observations")}
    path = tmp_path / "sensors.toml"
    path.write_text(scenario_text_with(SCENARIOS / "lu2011_continuous.toml", values, drop_tables=("outage",)))
    with pytest.raises(FgnavInputError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and message in str(info.value), str(info.value)


def _gnss_table() -> dict:
    import tomllib

    return tomllib.loads((SCENARIOS / "lu2011_continuous.toml").read_text())["gnss"]


def test_good_tables_parse_to_si(tmp_path):
    sc = load_scenario(_scenario_path(tmp_path, [
        _GOOD, {"type": "receiver_clock_jump", "start_s": 12.0},
        {"type": "imu_spike", "start_s": 0.0, "end_s": 10.0, "rate": 0.1, "gyro_deg_per_s": 1.0}]))
    bias, jump, spike = sc.faults
    assert bias.index == 0 and bias.values["bias_s"] == pytest.approx(tuple(np.array([1.0, 2.0, 3.0]) * ARCSEC))
    assert (jump.start_s, jump.end_s, jump.values["size_m"]) == (12.0, 12.0, C_MS)
    assert spike.values["gyro"] == pytest.approx(DEG) and spike.values["accel"] == 0.0 and spike.prn == 0


def test_receiver_clock_jump_is_found_by_the_detector(tmp_path):
    """The receiver's own detector (fgnav.gnss.clock_jumps) finds the simulated 1 ms jump at the first epoch
    after it, with its size within the pseudorange noise of an epoch's median."""
    from fgnav.gnss.clock_jumps import detect_clock_jumps

    log = _run(tmp_path, [{"type": "receiver_clock_jump", "start_s": 45.5}])
    found = detect_clock_jumps(log.gnss.t, log.gnss.prn, log.gnss.pseudorange, log.gnss.pseudorange_rate)
    assert found.t.tolist() == [46.0]
    assert found.size_m[0] == pytest.approx(C_MS, abs=4 * 15.0 * math.sqrt(2))
    assert log.truth.extra["clock_jumps"]["t"].tolist() == [45.5]
