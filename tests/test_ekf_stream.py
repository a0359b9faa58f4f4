"""The EKF over a run log read window by window follows the whole-log filter: same epochs, measurements, state and
covariance (to the light-time blocks restarting at a window), same monitors, carried across the cuts."""

from pathlib import Path

import numpy as np
import pytest

from fgnav.baselines.ekf import EkfOptions, EkfRobustOptions, run_ekf
from fgnav.baselines.ekf.stream import fold_onto_outputs, needs_streaming
from fgnav.sim import simulate_to_file
from tests.scenario_cuts import cut_scenario

FAULTS = [
    {"type": "receiver_clock_jump", "start_s": 240.0, "end_s": 240.0, "size_m": 299792.458},
    {"type": "pseudorange_outlier", "start_s": 0.0, "end_s": 400.0, "rate": 0.05, "size_sigma": 10.0, "prn": 0},
    {"type": "star_misidentification", "start_s": 0.0, "end_s": 400.0, "rate": 0.05, "angle_deg": 5.0},
]


@pytest.fixture(scope="module")
def faulty_log(tmp_path_factory) -> Path:
    """400 s of the paper's outage scenario, an outage at 100-160 s, a receiver clock jump at 240 s (right on a
    window cut), pseudorange outliers and misidentified star frames."""
    tmp = tmp_path_factory.mktemp("stream")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 400.0, [(100.0, 160.0)], overrides={"fault": FAULTS}), out)
    return out


def _assert_same(whole, streamed):
    assert np.array_equal(whole.t, streamed.t)
    assert np.max(np.abs(whole.r_eci - streamed.r_eci)) < 1e-4  # light-time blocks: ~1e-6 m
    assert np.max(np.abs(whole.v_eci - streamed.v_eci)) < 1e-6
    assert np.max(np.abs(whole.q_ib - streamed.q_ib)) < 1e-10
    assert np.max(np.abs(whole.sigma_r / streamed.sigma_r - 1.0)) < 1e-8
    assert np.max(np.abs(whole.clock_bias - streamed.clock_bias)) < 1e-4
    for name, value in whole.monitor.items():
        other = streamed.monitor[name]
        assert value.shape == other.shape, name
        if name in ("meas_nis", "meas_residual", "meas_weight", "cov_asymmetry", "cov_min_eig", "cov_condition"):
            assert np.allclose(value, other, rtol=1e-5, atol=1e-5, equal_nan=True), name  # m, m/s: light time
        else:
            assert np.array_equal(value, other), name
    counts = {k: v for k, v in whole.attrs.items() if k.startswith("n_")}
    assert counts == {k: streamed.attrs[k] for k in counts}


@pytest.mark.parametrize("window_s", [60.0, 240.0])
def test_the_filter_in_windows_is_the_whole_log_filter(faulty_log, window_s):
    whole = run_ekf(faulty_log, EkfOptions(stream_window_s=0))["ekf"]
    streamed = run_ekf(faulty_log, EkfOptions(stream_window_s=window_s))["ekf"]
    _assert_same(whole, streamed)
    assert whole.monitor["n_gnss_rejected"].sum() > 0  # the outliers were met


def test_the_robust_filter_carries_its_clock_jumps_lockout_and_despiking_across_windows(faulty_log):
    whole = run_ekf(faulty_log, EkfRobustOptions(stream_window_s=0), method="ekf-robust")["ekf-robust"]
    streamed = run_ekf(faulty_log, EkfRobustOptions(stream_window_s=60.0), method="ekf-robust")["ekf-robust"]
    assert list(whole.attrs["clock_jump_t"]) == [240.0]
    assert np.array_equal(whole.attrs["clock_jump_t"], streamed.attrs["clock_jump_t"])
    _assert_same(whole, streamed)


def test_streaming_is_for_long_files_only(faulty_log):
    assert needs_streaming(faulty_log, 60.0) and not needs_streaming(faulty_log, 400.0)
    assert not needs_streaming(faulty_log, 0.0)
    rts = run_ekf(faulty_log, EkfOptions(stream_window_s=60.0), rts=True)  # the RTS pass reads the log whole
    assert set(rts) == {"ekf", "ekf-rts"}


def test_counts_fold_onto_the_next_output_across_windows():
    counts = np.array([1, 2, 3, 4, 5, 6])
    sums, left = fold_onto_outputs(counts, np.array([1, 3]), pending=10)
    assert list(sums) == [13, 7] and left == 11
    sums, left = fold_onto_outputs(np.array([2, 2]), np.zeros(0, int), pending=1)
    assert len(sums) == 0 and left == 5
