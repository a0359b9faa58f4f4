"""The comparison of estimate files against their run log: metrics document, report.html, recording.rrd.

Reads files only (run logs and estimate files): :mod:`fgnav.pipeline` produces the files and calls these as
soon as each estimate exists; ``fgnav evaluate RUN EST...`` calls them on files made earlier.
Metrics document (``metrics.json``): ``scenario`` (name, input, kind, duration, epoch), ``run_log``,
``seeds``, ``methods`` ({method: metrics of :func:`fgnav.evaluate.metrics.evaluate_estimate`, aggregated
over seeds}), ``subsystems``, ``windows``, ``errors``, ``timing_s``, ``wall_time_s``.

With a reference trajectory (:class:`ReferenceSpec`, ``--reference``) every estimate is judged against it
instead of ``/truth`` (also when the log has one): each method's metrics are those of
:func:`fgnav.evaluate.reference_metrics.evaluate_against_reference` (marked ``"against": "reference: FILE"``,
windows ``all`` = the evaluation window and its hours of the log's day), and the document names the
``reference``.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from fgnav.estimate import read_estimate
from fgnav.evaluate.detections import detection_summary
from fgnav.evaluate.metrics import evaluate_estimate, measurement_windows, write_json_atomic
from fgnav.evaluate.reference import ReferenceTrajectory, read_reference
from fgnav.evaluate.reference_metrics import evaluate_against_reference, hour_windows, parse_window
from fgnav.evaluate.report import MethodResult, write_report
from fgnav.runlog import RunLog

WINDOWS_DEFINITION = ("see fgnav.evaluate.metrics: signal = GNSS and star available; outage = both out; "
                      "after_outage = first after_outage_s after each outage; signal_steady = signal minus "
                      "after_outage")


@dataclass(frozen=True)
class ReferenceSpec:
    """What to judge estimates against instead of ``/truth``: a reference orbit file (SP3 or POD CSV),
    the SP3 satellite ID (None: the file's only one) and the evaluation window (``START,END`` s of the log or
    ``HH:MM-HH:MM`` of its day; None: the reference's span)."""

    path: str
    satellite: str | None = None
    window: str | None = None

    def load(self, log: RunLog) -> tuple[ReferenceTrajectory, tuple[float, float]]:
        """The reference on the log's epoch and the evaluation window (s since the log's epoch)."""
        ref = read_reference(self.path, epoch_gps_s=log.epoch_gps_s, satellite=self.satellite)
        window = parse_window(self.window, log.epoch_gps_s) if self.window else ref.span
        return ref, window


def evaluate_estimate_file(log: RunLog, runlog_path: str | os.PathLike, estimate_path: str | os.PathLike,
                           out_dir: str | os.PathLike | None = None,
                           reference: tuple[ReferenceTrajectory, tuple[float, float], str] | None = None,
                           ) -> MethodResult:
    """Metrics of one estimate file against ``log`` (read from ``runlog_path``), with what the report needs.

    ``reference`` = (trajectory on the log's epoch, evaluation window, its name): the estimate is judged
    against it instead of ``/truth``. A log without ``/truth`` and no reference gives the estimate's timing
    and monitors only. The metrics' ``estimate_file`` is relative to ``out_dir`` when the file lies inside it."""
    path = Path(estimate_path)
    est = read_estimate(path)
    if reference is not None:
        ref, window, name = reference
        result, ref_err = evaluate_against_reference(est, ref, name, window, hour_windows(window, log.epoch_gps_s))
        out = Path(out_dir) if out_dir is not None else None
        result["estimate_file"] = str(path.relative_to(out)) if out and path.is_relative_to(out) else str(path)
        return MethodResult(est.method, None, measurement_windows(log, est.t), result, est.monitor,
                            reference_errors=ref_err, clock_t=est.t, clock_bias_m=est.clock_bias)
    if log.truth is not None:
        result, err, win = evaluate_estimate(log, est, str(runlog_path), str(path))
        result["detections"] = detection_summary(log, est)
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
        timing.update(write_comparison_recording(out, recording_inputs))
        if say:
            say(f"recording {out / 'recording.rrd'} ({timing['recording_s']:.1f} s)")
    return timing


def write_comparison_recording(out_dir: str | os.PathLike, recording_inputs: tuple[str | os.PathLike, list]
                               ) -> dict[str, float]:
    """Write ``recording.rrd`` of ``recording_inputs`` = (run log, estimate files) into ``out_dir``; returns its
    time {"recording_s"}."""
    import time

    from fgnav.evaluate.view import write_recording

    t0 = time.perf_counter()
    write_recording(recording_inputs[0], recording_inputs[1], Path(out_dir) / "recording.rrd")
    return {"recording_s": time.perf_counter() - t0}


def evaluate_files_to_json(runlog_path: str | os.PathLike, estimate_paths: list[str | os.PathLike],
                           out_path: str | os.PathLike, reference: ReferenceSpec | None = None) -> dict:
    """``fgnav evaluate``: metrics of estimate files made earlier, written to ``out_path`` (metrics.json layout:
    ``scenario``, ``run_log``, ``methods``, ``windows``); nothing is re-run. Two files of one method are refused.
    ``out_path`` not ending in ``.json`` is a folder: ``metrics.json`` and ``report.html`` are written into it.
    ``reference``: judge against a reference trajectory instead of ``/truth`` (module docstring)."""
    from fgnav.errors import FgnavInputError
    from fgnav.runlog import read_runlog

    log = read_runlog(runlog_path)
    ref = None
    if reference is not None:
        trajectory, window = reference.load(log)
        ref = (trajectory, window, reference.path)
    out = Path(out_path)
    folder = out if out.suffix.lower() != ".json" else None
    results = [evaluate_estimate_file(log, runlog_path, p, folder, ref) for p in estimate_paths]
    methods: dict = {}
    for path, res in zip(estimate_paths, results, strict=True):
        if res.method in methods:
            raise FgnavInputError(f"{path}: a second estimate of method {res.method!r} "
                                  f"(first: {methods[res.method]['estimate_file']})")
        methods[res.method] = res.metrics
    doc = {"scenario": scenario_info(runlog_path, "runlog", log), "run_log": str(runlog_path), "methods": methods,
           "windows": windows_entry(results)}
    if reference is not None:
        doc["reference"] = reference.path
        doc["evaluation_window_s"] = list(ref[1])
    if folder is None:
        write_json_atomic(out, doc)
        return doc
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "metrics.json", doc)
    write_report(folder / "report.html", log, results, doc, None,
                 title=f"fgnav: {doc['scenario']['name']} - estimates against "
                       f"{'the reference' if reference else 'truth'}")
    return doc
