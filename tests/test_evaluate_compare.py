"""run_compare on a synthetic run log with stand-in estimators: layout of metrics.json, files, recomputation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_evaluate_metrics import make_estimate, make_runlog

from fgnav.errors import FgnavInputError
from fgnav.pipeline import run_compare
from fgnav.runlog import read_runlog

ROOT = Path(__file__).resolve().parents[1]
ERRORS_M = {"ekf": 2.0, "ekf-rts": 1.0, "batch": 0.5, "isam2": 0.6, "isam2-online": 1.5, "fixedlag": 0.8}


def stand_in_runner(producer, runlog_path, out_paths, options):
    """Writes truth + a constant x error per method; counts its calls in a file beside the run log."""
    log = read_runlog(runlog_path)
    with open(f"{runlog_path}.calls", "a") as fh:
        fh.write(producer + "\n")
    done = {}
    for method, path in out_paths.items():
        make_estimate(path, log, dr=[ERRORS_M[method], 0, 0], dv=[0, 0, 0.01], dtheta=[0, 0, 1e-5], method=method,
                      wall_time_s=0.25)
        done[method] = {"path": path, "wall_time_s": 0.25}
    done["_elapsed_s"] = 0.01
    return done


@pytest.fixture(scope="module")
def runlog_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("compare") / "run.h5"
    make_runlog(path, t_end=1200.0, truth_dt=0.5)
    return path


@pytest.mark.parametrize("jobs", [1, 2])
def test_compare_writes_outputs_and_metrics_layout(runlog_path, tmp_path, jobs):
    methods = ["ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag"]
    calls = runlog_path.with_name(runlog_path.name + ".calls")
    calls.unlink(missing_ok=True)
    doc = run_compare(runlog_path, methods, tmp_path / "out", jobs=jobs, progress=False, runner=stand_in_runner)
    out = tmp_path / "out"
    for name in ("metrics.json", "report.html", "recording.rrd"):
        assert (out / name).stat().st_size > 0, name
    for m in methods:
        assert (out / f"est_{m}.h5").exists(), m
    produced = sorted(calls.read_text().split())
    # isam2 and fixedlag from one shared pass (fgnav.methods.SHARED_RUNS)
    assert produced == ["batch", "ekf-rts", "isam2+fixedlag"], f"each producer once: {produced}"
    disk = json.loads((out / "metrics.json").read_text())
    assert set(disk["methods"]) == set(methods)
    for m in methods:
        entry = disk["methods"][m]
        for window in ("all", "signal", "outage", "after_outage"):
            w = entry[window]
            assert len(w["pos_rms_m"]) == 4 and len(w["vel_rms_mps"]) == 4 and len(w["att_rms_rad"]) == 4
            np.testing.assert_allclose(w["pos_rms_m"], [ERRORS_M[m], 0, 0, ERRORS_M[m]], atol=1e-6,
                                       err_msg=f"{m} {window}: constant x error -> RMS")
            np.testing.assert_allclose(w["pos_max_m"][0], ERRORS_M[m], atol=1e-6)
            np.testing.assert_allclose(w["vel_rms_mps"][3], 0.01, rtol=1e-6)
            np.testing.assert_allclose(w["att_rms_rad"], [0, 0, 1e-5, 1e-5], atol=1e-10)
        assert {"pos", "vel", "att"} <= set(entry["nees"])
        assert entry["wall_time_s"] == 0.25
    assert disk["scenario"]["input_kind"] == "runlog"
    assert doc["wall_time_s"] > 0


def test_compare_refuses_seeds_for_a_run_log_and_unknown_methods(runlog_path, tmp_path):
    with pytest.raises(FgnavInputError, match="seeds"):
        run_compare(runlog_path, ["ekf"], tmp_path, seeds=[1, 2], progress=False, runner=stand_in_runner)
    with pytest.raises(FgnavInputError, match="valid methods"):
        run_compare(runlog_path, ["kalman"], tmp_path, progress=False, runner=stand_in_runner)


def _short_scenario(tmp_path):
    """The paper's outage scenario shortened to 300 s with outages 0-50 s and 150-200 s, IMU at 10 Hz."""
    text = (ROOT / "scenarios" / "lu2011_outage.toml").read_text()
    text = text.replace("duration_s = 6000.0", "duration_s = 300.0").replace("rate_hz = 100.0", "rate_hz = 10.0")
    text = text.replace("end_s = 600.0", "end_s = 50.0").replace("start_s = 4000.0", "start_s = 150.0")
    text = text.replace("end_s = 4800.0", "end_s = 200.0")
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def test_compare_scenario_with_seeds_aggregates_and_finds_the_scenario_outages(tmp_path):
    scenario = _short_scenario(tmp_path)
    doc = run_compare(scenario, ["ekf", "batch"], tmp_path / "out", seeds=[1, 2], jobs=1, progress=False,
                      runner=stand_in_runner, write_rrd=False)
    out = tmp_path / "out"
    for s in (1, 2):
        assert (out / f"seed_{s}" / "runlog.h5").exists() and (out / f"seed_{s}" / "est_ekf.h5").exists()
    entry = doc["methods"]["ekf"]
    assert set(entry["per_seed"]) == {"1", "2"} and entry["seeds"] == [1, 2]
    np.testing.assert_allclose(entry["signal"]["pos_rms_m"], [2, 0, 0, 2], atol=1e-6)
    np.testing.assert_allclose(entry["max_over_seeds"]["signal"]["pos_rms_m"], [2, 0, 0, 2], atol=1e-6)
    # outages from the measurement times alone: nothing before 50 s, nothing after the last epoch before 150 s
    outages = doc["windows"]["outages_s"]
    assert len(outages) == 2, outages
    assert outages[0][0] == 0.0 and 50.0 <= outages[0][1] <= 51.0, outages
    assert 148.0 <= outages[1][0] < 150.0 and 200.0 <= outages[1][1] <= 201.0, outages
    assert doc["scenario"]["name"] == "lu2011_outage" and (out / "report.html").exists()


def test_metrics_json_of_real_ekf_agree_with_recomputation_from_the_files(tmp_path):
    """Short simulated run, the real EKF; pos/vel RMS recomputed with h5py and numpy from the files."""
    import h5py

    scenario = _short_scenario(tmp_path)
    doc = run_compare(scenario, ["ekf"], tmp_path / "out", jobs=1, progress=False, write_rrd=False)
    out = tmp_path / "out"
    with h5py.File(out / "runlog.h5") as f:
        t_true, r_true, v_true = f["truth/t"][()], f["truth/r_eci"][()], f["truth/v_eci"][()]
    with h5py.File(out / "est_ekf.h5") as f:
        t_est, r_est, v_est = f["t"][()], f["r_eci"][()], f["v_eci"][()]
    k = np.searchsorted(t_true, t_est - 1e-7)
    ok = (k < t_true.size) & (np.abs(t_true[np.minimum(k, t_true.size - 1)] - t_est) < 1e-6)
    dr, dv, t = r_est[ok] - r_true[k[ok]], v_est[ok] - v_true[k[ok]], t_est[ok]
    # the scenario removes GNSS and star rows for 0 <= t < 50 and 150 <= t < 200 (1 Hz epochs)
    signal = ((t >= 50) & (t <= 149)) | (t >= 200)
    m = doc["methods"]["ekf"]
    for window, sel in (("all", np.ones(t.size, bool)), ("signal", signal), ("outage", ~signal)):
        w = m[window]
        assert w["n_samples"] == int(sel.sum()), (window, w["n_samples"], int(sel.sum()))
        np.testing.assert_allclose(w["pos_rms_m"][:3], np.sqrt(np.mean(dr[sel] ** 2, axis=0)), rtol=1e-9)
        np.testing.assert_allclose(w["pos_rms_m"][3], np.sqrt(np.mean(np.sum(dr[sel] ** 2, axis=1))), rtol=1e-9)
        np.testing.assert_allclose(w["vel_max_mps"][3], np.max(np.linalg.norm(dv[sel], axis=1)), rtol=1e-9)
    assert m["signal"]["pos_rms_m"][3] < 10.0, "EKF with GNSS: 3-D position RMS below the paper's 10 m"


def test_compare_on_a_log_without_truth_reports_monitors_only(runlog_path, tmp_path):
    from fgnav.runlog import write_runlog

    log = read_runlog(runlog_path)
    log.truth = None
    blind = write_runlog(tmp_path / "real.h5", log)

    def runner(producer, path, out_paths, options):
        return stand_in_runner(producer, str(runlog_path), out_paths, options)

    doc = run_compare(blind, ["ekf"], tmp_path / "out", jobs=1, progress=False, runner=runner, write_rrd=True)
    assert "no /truth" in doc["methods"]["ekf"]["note"] and "all" not in doc["methods"]["ekf"]
    text = (tmp_path / "out" / "report.html").read_text()
    assert "no truth" in text and 'id="summary-table"' in text
    assert (tmp_path / "out" / "recording.rrd").stat().st_size > 0


def test_compare_hands_every_run_the_one_navigation_configuration(runlog_path, tmp_path):
    from fgnav.navconfig import NavConfig

    nav = tmp_path / "nav.toml"
    nav.write_text("[smoother]\nkeyframe_interval_s = 2.0\n")
    seen = []

    def runner(run, path, out_paths, config):
        seen.append((run, config))
        return stand_in_runner(run, path, out_paths, config)

    run_compare(runlog_path, ["ekf", "batch"], tmp_path / "out", jobs=1, progress=False, config=nav, runner=runner,
                write_rrd=False)
    assert sorted(run for run, _ in seen) == ["batch", "ekf"]
    for _, config in seen:
        assert isinstance(config, NavConfig) and config.options("smoother").keyframe_interval_s == 2.0


def test_default_workers_are_the_cores_this_process_may_use():
    import os

    from fgnav.pipeline import default_jobs

    assert default_jobs() == len(os.sched_getaffinity(0))


def test_the_packaged_benchmark_scenario_is_the_paper_outage_scenario():
    from fgnav.benchmark import SCENARIO

    assert SCENARIO.read_text() == (ROOT / "scenarios" / "lu2011_outage.toml").read_text()
