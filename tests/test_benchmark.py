"""The benchmark's arithmetic: the power-law fit of time against run length and the ratios to the anchor."""

import numpy as np
import pytest

from fgnav.benchmark import ANCHOR_GOALS, anchor_ratios, power_fit, run_scaling
from fgnav.errors import FgnavInputError


def test_power_fit_recovers_an_exact_power_law_and_measures_departure_from_it():
    d = np.array([1500.0, 6000.0, 24000.0])
    fit = power_fit(d, 0.004 * d**1.0)
    assert fit["exponent"] == pytest.approx(1.0, abs=1e-12)
    assert fit["coefficient"] == pytest.approx(0.004, rel=1e-12)
    assert fit["max_rel_residual"] < 1e-12
    quad = power_fit(d, 2e-7 * d**2 + 5.0)  # a constant part bends the log-log line below 2
    assert 1.0 < quad["exponent"] < 2.0 and quad["max_rel_residual"] > 0.01


def test_power_fit_skips_failed_points_and_needs_two():
    assert power_fit([1.0, 2.0, 4.0], [3.0, np.nan, 12.0])["exponent"] == pytest.approx(1.0)
    assert power_fit([1.0, 2.0], [3.0, np.nan]) == {}


def test_anchor_ratios_divide_by_the_mean_build_plus_qr_of_the_two_anchor_runs():
    parts = {"batch": {"wall_time_s": 20.0, "peak_rss_mb": 1.0, "batch": {"wall_time_s": 9.0}},
             "ekf-rts": {"wall_time_s": 9.0, "ekf": {"wall_time_s": 6.0}, "ekf-rts": {"wall_time_s": 7.0}}}
    anchors = [{"build_s": 5.0, "lm_qr_s": 3.0}, {"build_s": 6.0, "lm_qr_s": 4.0}]
    r = anchor_ratios(parts, anchors)
    assert r["anchor_build_plus_qr_s"] == pytest.approx(9.0)
    assert r["batch"] == {"ratio": pytest.approx(1.0), "goal": ANCHOR_GOALS["batch"], "met": True}
    assert r["ekf-rts"]["ratio"] == pytest.approx(7.0 / 9.0) and r["ekf-rts"]["met"] is False
    assert r["ekf"] == {"ratio": pytest.approx(6.0 / 9.0)}
    assert anchor_ratios(parts, [{"error": ["failed"]}]) == {}


def test_scaling_refuses_bad_durations_and_parts():
    with pytest.raises(FgnavInputError, match="durations"):
        run_scaling([1500.0, -1.0])
    with pytest.raises(FgnavInputError, match="valid parts"):
        run_scaling([1500.0], ["batch", "nope"])


def test_a_scenario_of_another_duration_keeps_the_outages_inside_it(tmp_path):
    from fgnav.benchmark import SCENARIO, scenario_of_duration
    from fgnav.config import load_scenario

    for d, expect in ((1500.0, [(0.0, 600.0)]), (4400.0, [(0.0, 600.0), (4000.0, 4400.0)]),
                      (24000.0, [(0.0, 600.0), (4000.0, 4800.0)])):
        path = tmp_path / f"s{int(d)}.toml"
        path.write_text(scenario_of_duration(SCENARIO, d), encoding="utf-8")
        sc = load_scenario(path)
        assert sc.run.duration_s == d
        assert sc.outage_windows("gnss") == expect


def test_a_batch_run_that_would_not_fit_is_refused_up_front_naming_what_it_needs(tmp_path, monkeypatch):
    from fgnav.smoother import memory
    from fgnav.smoother.memory import batch_memory_bytes, check_batch_memory
    from fgnav.smoother.options import SmootherOptions
    path = _imu_only_log(tmp_path / "run.h5", 600.0)
    need = check_batch_memory(path, 1.0)
    assert need == pytest.approx(batch_memory_bytes(601, 60001))
    monkeypatch.setattr(memory, "available_bytes", lambda: 0.5 * need)
    with pytest.raises(FgnavInputError, match=r"run\.h5: the batch smoother over 0\.2 h \(601 keyframes, 60001 IMU "
                                              r"samples\) needs about [\d.]+ GB of memory; [\d.]+ GB available now"):
        check_batch_memory(path, 1.0)
    with pytest.raises(FgnavInputError, match=r"memory_limit_gb = 0\.1"):
        check_batch_memory(path, 1.0, limit_gb=0.1)
    from fgnav.smoother import run_batch

    with pytest.raises(FgnavInputError, match="needs about"):  # before reading the log
        run_batch(path, SmootherOptions(memory_limit_gb=0.1))
    # a day of the paper scenario fits this machine's 24 GB; the model grows linearly with the run
    day = batch_memory_bytes(86401, 8640001)
    assert 8e9 < day < 0.9 * 24e9
    assert batch_memory_bytes(2 * 6001, 2 * 600001) - batch_memory_bytes(6001, 600001) == pytest.approx(
        batch_memory_bytes(6001, 600001) - memory.BASE_BYTES)


def _imu_only_log(path, duration_s: float):
    """A run log of ``duration_s`` of 100 Hz IMU zeros and an initial state (what the memory check reads)."""
    from fgnav.runlog import ImuLog, InitialState, RunLog, write_runlog
    from tests.sensor_specs import IMU_SPEC

    n = int(duration_s * 100) + 1
    initial = InitialState(
        r_eci=np.array([6938.0e3, 0.0, 0.0]), v_eci=np.array([0.0, 0.0, 7500.0]), q_ib=np.array([1.0, 0, 0, 0]),
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3), clock_bias=0.0, clock_drift=0.0, sigma_r=np.ones(3),
        sigma_v=np.ones(3), sigma_att=np.ones(3), sigma_gyro_bias=np.ones(3), sigma_accel_bias=np.ones(3),
        sigma_clock_bias=1.0, sigma_clock_drift=1.0)
    imu = ImuLog(t=np.arange(n) / 100.0, gyro=np.zeros((n, 3)), accel=np.zeros((n, 3)), spec=IMU_SPEC)
    return write_runlog(path, RunLog(epoch_gps_s=1325037600, initial=initial, imu=imu))


def test_batch_memory_model_covers_the_measured_peaks():
    """The model against the batch smoother's measured peak resident memory in the committed benchmark outputs
    (``tools/bench.py --durations`` -> docs/scaling.json and docs/scaling_batch.json, the day -> docs/day.json and
    docs/day_batch.json): never below a measured peak, and within a factor 1.5 of it (a model far above would refuse
    runs that fit)."""
    import json
    from pathlib import Path

    from fgnav.smoother.memory import batch_memory_bytes

    docs = Path(__file__).resolve().parents[1] / "docs"
    points = []
    for name in ("scaling.json", "scaling_batch.json"):
        scaling = json.loads((docs / name).read_text())
        for duration, run in scaling["runs"].items():
            if "batch" in run and "peak_rss_mb" in run["batch"]:
                points.append((float(duration), run["batch"]["peak_rss_mb"] * 2**20))
    for name in ("day.json", "day_batch.json"):
        day = json.loads((docs / name).read_text())
        points.append((86400.0, day["parts"]["batch"]["peak_rss_mb"] * 2**20))
    assert len(points) >= 8
    for duration, peak in points:
        model = batch_memory_bytes(int(duration) + 1, int(100 * duration) + 1)
        assert peak <= model <= 1.5 * peak, (duration, peak / 1e9, model / 1e9)
