"""Several inputs in one worker pool (`run_compares`): the longest runs first across the inputs, each input's
outputs the same as when it runs alone, a failed run of one input leaving the other's outputs whole.

The estimators are stand-ins (module level, so that spawned workers import them): each writes truth plus a
constant position error that names its method and its input, and records its start in the file named by
``FGNAV_TEST_STARTS``. Where the report's figures are not the point, ``quick_report`` stands in for the
report and the recording (they are tested in test_evaluate_compare.py and test_evaluate_report.py).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from test_evaluate_compare import ERRORS_M, _short_scenario
from test_evaluate_metrics import make_estimate, make_runlog

from fgnav.pipeline import _Tasks, run_compare, run_compares
from fgnav.runlog import read_runlog

METHODS = ["ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag"]
#: Position error scale of each input's stand-in estimates (a mix-up of inputs changes the metrics).
SCALE = {"a": 1.0, "b": 3.0}
#: The runs of METHODS, longest first (fgnav.methods.plan_runs: isam2 and fixedlag share a pass by default).
RUNS = ["isam2+fixedlag", "batch", "ekf-rts"]


def _input_name(runlog_path: str) -> str:
    """``a`` for ``.../a.h5`` (run-log input) or ``.../a/runlog.h5`` (scenario input)."""
    path = Path(runlog_path)
    return path.parent.name if path.stem == "runlog" else path.stem


def _record(line: str) -> None:
    with open(os.environ["FGNAV_TEST_STARTS"], "a") as fh:
        fh.write(line + "\n")


def stand_in_runner(run, runlog_path, out_paths, config):
    """Truth + a constant x error of ERRORS_M[method] * SCALE[input]; records "input run" at its start."""
    name = _input_name(runlog_path)
    _record(f"{name} {run}")
    log = read_runlog(runlog_path)
    done = {}
    for method, path in out_paths.items():
        make_estimate(path, log, dr=[ERRORS_M[method] * SCALE[name], 0, 0], dv=[0, 0, 0.01], dtheta=[0, 0, 1e-5],
                      method=method, wall_time_s=0.25)
        done[method] = {"path": path, "wall_time_s": 0.25}
    done["_elapsed_s"] = 0.01
    return done


def failing_runner(run, runlog_path, out_paths, config):
    """:func:`stand_in_runner`, but the batch run of input ``b`` fails."""
    if run == "batch" and _input_name(runlog_path) == "b":
        raise ValueError("batch diverged on b")
    return stand_in_runner(run, runlog_path, out_paths, config)


def sleep_task(name: str, seconds: float) -> str:
    """Records its start, then sleeps."""
    _record(name)
    time.sleep(seconds)
    return name


@pytest.fixture
def quick_report(monkeypatch) -> None:
    """Report and recording files without their figures (seconds each otherwise), for the runs inline
    (``jobs=1``): with a pool, the workers draw the real ones."""
    import fgnav.evaluate.compare

    def write(out_dir, doc, log, results, subsystems, recording_inputs, say=None):
        out = Path(out_dir)
        (out / "report.html").write_text(f"<html>{doc['scenario']['name']}: {', '.join(doc['methods'])}</html>")
        if recording_inputs is not None:
            (out / "recording.rrd").write_text(" ".join(str(p) for p in recording_inputs[1]))
        return {"report_s": 0.0}

    monkeypatch.setattr(fgnav.evaluate.compare, "write_comparison", write)


@pytest.fixture
def starts(tmp_path, monkeypatch) -> Path:
    path = tmp_path / "starts.txt"
    monkeypatch.setenv("FGNAV_TEST_STARTS", str(path))
    return path


@pytest.fixture(scope="module")
def runlogs(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("pool")
    paths = [folder / "a.h5", folder / "b.h5"]
    make_runlog(paths[0], t_end=900.0, truth_dt=0.5)
    make_runlog(paths[1], t_end=1200.0, truth_dt=0.5)
    return paths


def _without_timing(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if k not in ("timing_s", "wall_time_s")}


def test_scenario_inputs_simulate_first_then_run_longest_first_across_inputs(tmp_path, starts, quick_report):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    scenarios = [_short_scenario(a).rename(a / "a.toml"), _short_scenario(b).rename(b / "b.toml")]
    out = tmp_path / "out"
    docs = run_compares(scenarios, METHODS, out, jobs=1, progress=False, runner=stand_in_runner, write_rrd=False)
    order = starts.read_text().split("\n")[:-1]
    # one input after the other would give a's three runs, then b's
    assert order == [f"{name} {run}" for run in RUNS for name in ("a", "b")], order
    assert set(docs) == {"a", "b"}
    for name in ("a", "b"):
        assert (out / name / "runlog.h5").is_file() and (out / name / "report.html").is_file()
        np.testing.assert_allclose(docs[name]["methods"]["batch"]["all"]["pos_rms_m"][0],
                                   ERRORS_M["batch"] * SCALE[name], rtol=1e-9)


def test_a_long_run_submitted_late_starts_before_short_runs_already_waiting(starts):
    tasks = _Tasks(2)
    try:
        tasks.submit(sleep_task, ("short-0", 0.05), ("short-0",), (2,))
        for k in range(1, 5):
            tasks.submit(sleep_task, (f"short-{k}", 0.4), (f"short-{k}",), (2,))
        seen = []
        for (name,), fut in tasks.finished():
            seen.append(fut.result())
            if name == "short-0":  # the other input's run log is there: its long run arrives
                tasks.submit(sleep_task, ("long", 0.4), ("long",), (1,))
    finally:
        tasks.close()
    assert sorted(seen) == ["long"] + [f"short-{k}" for k in range(5)]
    order = starts.read_text().split()
    # First in first out would start the long run last. Held in priority order, it goes to the first worker free
    # after it came (or the second, when two become free at once), 0.4 s or more before short-4 can start.
    assert order.index("long") < order.index("short-4"), order


def test_a_held_worker_goes_to_the_runs_its_result_made_possible(starts):
    tasks = _Tasks(2)
    try:
        tasks.submit(sleep_task, ("sim-a", 0.05), ("sim-a",), hold=True)
        # sim-b keeps the other worker busy long enough that sim-a ends first however late a worker process
        # starts on a loaded machine (spawned workers have started up to a second apart)
        tasks.submit(sleep_task, ("sim-b", 3.0), ("sim-b",), hold=True)
        tasks.submit(sleep_task, ("short", 0.05), ("short",), (2,))
        for (name,), _ in tasks.finished():
            if name.startswith("sim-"):
                time.sleep(0.2)  # the main process reads the run log before queueing its runs
                tasks.submit(sleep_task, (f"long-{name[-1]}", 0.05), (f"long-{name[-1]}",), (1,))
                tasks.release()
    finally:
        tasks.close()
    order = starts.read_text().split()
    # a worker freed at once would have started the short run while long-a was not yet queued
    assert order.index("long-a") < order.index("short"), order


def test_shared_pool_outputs_are_those_of_each_input_alone(runlogs, tmp_path, starts, quick_report):
    out = tmp_path / "pool"
    docs = run_compares(runlogs, METHODS, out, jobs=2, progress=False, runner=stand_in_runner)
    assert sorted(starts.read_text().split("\n")[:-1]) == sorted(f"{n} {r}" for r in RUNS for n in ("a", "b"))
    combined = json.loads((out / "metrics.json").read_text())
    page = (out / "index.html").read_text()
    for path in runlogs:
        name = path.stem
        folder = out / name
        for file in ("metrics.json", "report.html", "recording.rrd", *(f"est_{m}.h5" for m in METHODS)):
            assert (folder / file).stat().st_size > 0, (name, file)
        alone = run_compare(path, METHODS, tmp_path / "alone" / name, jobs=1, progress=False,
                            runner=stand_in_runner)
        disk = json.loads((folder / "metrics.json").read_text())
        assert _without_timing(disk) == json.loads(json.dumps(_without_timing(docs[name])))
        assert _without_timing(disk) == json.loads(json.dumps(_without_timing(alone)))
        assert combined["modes"][name] == disk
        # with a pool the report and the recording are drawn by the workers (their times reach metrics.json)
        assert disk["timing_s"]["report_s"] > 0 and disk["timing_s"]["recording_s"] > 0
        assert "<img" in (folder / "report.html").read_text()  # the real report: the stand-in has no figures
        assert f"{name}/report.html" in page
        np.testing.assert_allclose(disk["methods"]["isam2"]["all"]["pos_rms_m"][0], ERRORS_M["isam2"] * SCALE[name],
                                   rtol=1e-9)


def test_a_failed_run_of_one_input_leaves_the_other_whole_and_raises_after_writing(runlogs, tmp_path, starts):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="batch diverged on b"):
        run_compares(runlogs, METHODS, out, jobs=1, progress=False, runner=failing_runner)
    a = json.loads((out / "a" / "metrics.json").read_text())
    assert a["errors"] is None and set(a["methods"]) == set(METHODS)
    for file in ("report.html", "recording.rrd", *(f"est_{m}.h5" for m in METHODS)):
        assert (out / "a" / file).stat().st_size > 0, file
    b = json.loads((out / "b" / "metrics.json").read_text())
    assert set(b["errors"]) == {"batch"} and "diverged" in b["errors"]["batch"]
    assert set(b["methods"]) == set(METHODS) - {"batch"}
    assert (out / "b" / "report.html").is_file() and not (out / "b" / "est_batch.h5").exists()
    assert set(json.loads((out / "metrics.json").read_text())["modes"]) == {"a", "b"}
    assert (out / "index.html").is_file()


def test_inputs_are_checked_before_any_run_starts(runlogs, tmp_path, starts):
    from fgnav.errors import FgnavInputError

    with pytest.raises(FgnavInputError, match="valid methods"):
        run_compares(runlogs, ["ekf", "kalman"], tmp_path / "out", jobs=1, progress=False, runner=stand_in_runner)
    with pytest.raises(FgnavInputError, match="distinct file names"):
        run_compares([runlogs[0], runlogs[0]], ["ekf"], tmp_path / "out", jobs=1, progress=False,
                     runner=stand_in_runner)
    assert not starts.exists()


def blas_threads_setting(_: int) -> str | None:
    """The worker's OPENBLAS_NUM_THREADS (module level, for spawned workers)."""
    return os.environ.get("OPENBLAS_NUM_THREADS")


@pytest.mark.parametrize("preset", [None, "2"])
def test_workers_run_one_blas_thread_unless_the_user_set_it(monkeypatch, preset):
    """The pool runs one estimator per core: each worker gets one BLAS thread, and a value set by the user stays."""
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", preset or "")  # restored after the test, whatever the pool sets
    if preset is None:
        monkeypatch.delenv("OPENBLAS_NUM_THREADS")
    tasks = _Tasks(2)
    try:
        tasks.submit(blas_threads_setting, (0,), ("probe", None, None))
        seen = [fut.result() for _, fut in tasks.finished()]
    finally:
        tasks.close()
    assert seen == ["1" if preset is None else preset]
