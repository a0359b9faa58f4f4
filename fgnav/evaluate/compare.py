"""The comparison of estimate files against their run log: metrics document, report.html, recording.rrd.

Reads files only (run logs and estimate files): :mod:`fgnav.pipeline` produces the files and calls these as
soon as each estimate exists; ``fgnav evaluate RUN EST...`` calls them on files made earlier.
Metrics document (``metrics.json``): ``scenario`` (name, input, kind, duration, epoch), ``run_log``,
``seeds``, ``methods`` ({method: metrics of :func:`fgnav.evaluate.metrics.evaluate_estimate`, aggregated
over seeds}), ``subsystems``, ``windows``, ``errors``, ``timing_s``, ``wall_time_s``.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from fgnav.estimate import read_estimate
from fgnav.evaluate.metrics import evaluate_estimate, measurement_windows, write_json_atomic
from fgnav.evaluate.report import MethodResult, write_report
from fgnav.runlog import RunLog

WINDOWS_DEFINITION = ("see fgnav.evaluate.metrics: signal = GNSS and star available; outage = both out; "
                      "after_outage = first after_outage_s after each outage; signal_steady = signal minus "
                      "after_outage")


def evaluate_estimate_file(log: RunLog, runlog_path: str | os.PathLike, estimate_path: str | os.PathLike,
                           out_dir: str | os.PathLike | None = None) -> MethodResult:
    """Metrics of one estimate file against ``log`` (read from ``runlog_path``), with what the report needs.

    A log without ``/truth`` (a real log) gives the estimate's timing and monitors only. The metrics'
    ``estimate_file`` is relative to ``out_dir`` when the file lies inside it."""
    path = Path(estimate_path)
    est = read_estimate(path)
    if log.truth is not None:
        result, err, win = evaluate_estimate(log, est, str(runlog_path), str(path))
    else:
        err, win = None, measurement_windows(log, est.t)
        result = {"wall_time_s": est.wall_time_s, "n_epochs": int(est.t.size),
                  "note": f"{runlog_path} has no /truth: no error metrics"}
    out = Path(out_dir) if out_dir is not None else None
    result["estimate_file"] = str(path.relative_to(out)) if out and path.is_relative_to(out) else str(path)
    return MethodResult(est.method, err, win, result, est.monitor)


def scenario_info(input_path: str | os.PathLike, kind: str, log: RunLog) -> dict:
    """The ``scenario`` entry: name (the scenario's [run].name, else the file stem), input, kind, span."""
    input_path = Path(input_path)
    text = input_path.read_text() if kind == "scenario" else log.attrs.get("scenario")
    name = input_path.stem
    if isinstance(text, str) and text:
        try:
            name = tomllib.loads(text).get("run", {}).get("name", name)
        except tomllib.TOMLDecodeError:
            pass
    return {"name": name, "input": str(input_path), "input_kind": kind, "duration_s": log.duration_s,
            "epoch_gps_s": log.epoch_gps_s}


def windows_entry(results: list[MethodResult]) -> dict:
    """The ``windows`` entry: the outages found in the first estimate's windows and their definition."""
    first = results[0].windows if results else None
    return {"outages_s": [list(o) for o in first.outages] if first else [],
            "after_outage_s": first.after_outage_s if first else None,
            "definition": WINDOWS_DEFINITION}


def write_comparison(out_dir: str | os.PathLike, doc: dict, log: RunLog, results: list[MethodResult], subsystems,
                     recording_inputs: tuple[str | os.PathLike, list] | None, say=None) -> dict[str, float]:
    """Write ``report.html`` and (``recording_inputs`` = (run log, estimate files)) ``recording.rrd`` into
    ``out_dir``; returns their times {"report_s", "recording_s"}."""
    import time

    out = Path(out_dir)
    timing = {}
    t0 = time.perf_counter()
    write_report(out / "report.html", log, results, doc, subsystems,
                 title=f"fgnav: {doc['scenario']['name']} - estimator comparison")
    timing["report_s"] = time.perf_counter() - t0
    if say:
        say(f"report {out / 'report.html'} ({timing['report_s']:.1f} s)")
    if recording_inputs is not None:
        from fgnav.evaluate.view import write_recording

        t1 = time.perf_counter()
        write_recording(recording_inputs[0], recording_inputs[1], out / "recording.rrd")
        timing["recording_s"] = time.perf_counter() - t1
        if say:
            say(f"recording {out / 'recording.rrd'} ({timing['recording_s']:.1f} s)")
    return timing


def evaluate_files_to_json(runlog_path: str | os.PathLike, estimate_paths: list[str | os.PathLike],
                           out_path: str | os.PathLike) -> dict:
    """``fgnav evaluate``: metrics of estimate files made earlier, written to ``out_path`` (metrics.json layout:
    ``scenario``, ``run_log``, ``methods``, ``windows``); nothing is re-run. Two files of one method are refused."""
    from fgnav.errors import FgnavInputError
    from fgnav.runlog import read_runlog

    log = read_runlog(runlog_path)
    results = [evaluate_estimate_file(log, runlog_path, p) for p in estimate_paths]
    methods: dict = {}
    for path, res in zip(estimate_paths, results, strict=True):
        if res.method in methods:
            raise FgnavInputError(f"{path}: a second estimate of method {res.method!r} "
                                  f"(first: {methods[res.method]['estimate_file']})")
        methods[res.method] = res.metrics
    doc = {"scenario": scenario_info(runlog_path, "runlog", log), "run_log": str(runlog_path), "methods": methods,
           "windows": windows_entry(results)}
    write_json_atomic(out_path, doc)
    return doc
