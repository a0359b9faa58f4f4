"""The fixed-lag smoother with its IMU read from the file window by window follows the smoother that holds the
whole log: the same segments, star transport, initial guess, factors and estimates."""

from pathlib import Path

import numpy as np
import pytest

from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.association import gyro_transport
from fgnav.smoother.batch import load_problem
from fgnav.smoother.imu_stream import OffsetArray
from fgnav.smoother.incremental import run_fixedlag
from fgnav.smoother.options import FixedLagOptions, SmootherOptions
from fgnav.smoother.preintegration import segment_imu
from tests.scenario_cuts import cut_scenario

SPIKES = [{"type": "imu_spike", "start_s": 0.0, "end_s": 400.0, "rate": 0.002, "gyro_deg_per_s": 0.5,
           "accel_mps2": 0.02}]


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """400 s of the paper's outage scenario with an outage at 100-160 s and IMU spikes (for the despiking)."""
    tmp = tmp_path_factory.mktemp("lagstream")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 400.0, [(100.0, 160.0)], overrides={"fault": SPIKES}), out)
    return out


def test_the_scan_gives_the_whole_logs_segments_transport_and_initial_guess(run_log):
    whole = load_problem(run_log)
    streamed = load_problem(run_log, stream_window_s=50.0)
    assert np.array_equal(streamed.seg.first, whole.seg.first)
    assert np.array_equal(streamed.t_key, whole.t_key)
    log = read_runlog(run_log, load_truth=False)
    t, k = log.star.t, whole.star.k
    bias = np.asarray(log.initial.gyro_bias, dtype=float)
    direct = gyro_transport(whole.gyro, whole.seg, whole.t_key, bias, t, k)
    assert np.max(np.abs(streamed._scan.transport(whole.t_key, bias, t, k) - direct)) < 1e-15
    g0, g1 = whole.initial_state().path, streamed.initial_state().path
    # the attitude's quaternion products restart at each window: 1e-9 m after 400 s of strapdown (3e-6 m at the
    # last keyframe)
    assert np.max(np.abs(g0.r - g1.r)) < 1e-5 and np.max(np.abs(g0.rot - g1.rot)) < 1e-12
    for kk in (0, 57, 123, 398):  # every interval's samples, wherever the window is
        streamed.ensure_imu(kk, kk + 1)
        js = slice(whole.seg.first[kk], whole.seg.first[kk + 1])
        assert np.array_equal(streamed.seg.t_start[js], whole.seg.t_start[js])
        assert np.array_equal(streamed.gyro[streamed.seg.sample[js]], whole.gyro[whole.seg.sample[js]])
    assert len(streamed.gyro.data) < 0.2 * len(whole.gyro)  # one window held


@pytest.mark.parametrize("despike", [0.0, 20.0])
def test_fixed_lag_over_windows_is_the_whole_log_fixed_lag(run_log, despike):
    options = SmootherOptions(imu_despike_sigma=despike)
    whole = run_fixedlag(run_log, options, FixedLagOptions(stream_window_s=0))["fixedlag"]
    streamed = run_fixedlag(run_log, options, FixedLagOptions(stream_window_s=60.0, reject_sigma=0.0))["fixedlag"]
    assert np.array_equal(whole.t, streamed.t)
    assert np.max(np.abs(whole.r_eci - streamed.r_eci)) < 1e-6
    assert np.max(np.abs(whole.v_eci - streamed.v_eci)) < 1e-8
    assert np.max(np.abs(whole.sigma_r / streamed.sigma_r - 1.0)) < 1e-6
    for name, value in whole.monitor.items():
        rtol = 1e-4 if name == "cov_condition" else 1e-6  # a condition number of 1e10 moves in its 6th digit
        assert np.allclose(value, streamed.monitor[name], rtol=rtol, atol=1e-6, equal_nan=True), name  # m, m/s


def test_segments_of_a_window_are_those_of_the_whole_timeline():
    t_imu = np.arange(0, 20.001, 0.01)
    t_key = np.arange(0.0, 20.5, 0.75)[:-1]  # keyframes between samples
    whole = segment_imu(t_imu, t_key)
    a, b = 4, 13
    lo = np.searchsorted(t_imu, t_key[a], side="right") - 1
    part = segment_imu(t_imu[lo:], t_key[a : b + 1])
    js = slice(whole.first[a], whole.first[b])
    assert np.array_equal(part.t_start, whole.t_start[js]) and np.array_equal(part.sample + lo, whole.sample[js])


def test_an_offset_array_is_indexed_with_the_long_arrays_rows_and_guards_its_window():
    long = np.arange(100.0)
    win = OffsetArray(long[40:60], 40, 100)
    assert len(win) == 100 and win[45] == 45.0
    assert np.array_equal(win[42:50], long[42:50]) and np.array_equal(win[np.array([41, 59])], [41.0, 59.0])
    assert np.array_equal(OffsetArray(long[40:60, None], 40, 100)[44:46, 0], [44.0, 45.0])
    for bad in (slice(30, 45), np.array([60]), 39):
        with pytest.raises(IndexError, match="outside the loaded window 40:60"):
            win[bad]
