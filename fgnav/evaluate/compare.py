"""``fgnav compare``: scenario or run log -> every estimator -> metrics.json, report.html, recording.rrd.

Flow (the evaluation reads files only; estimators run in their own processes and write estimate files):

1. INPUT a scenario TOML: simulate a run log per seed (``fgnav.sim.simulate_to_file``); INPUT a run log: use it.
2. Run each estimator once per run log (``fgnav.methods.run_producer``; ``isam2`` yields ``isam2`` and
   ``isam2-online``, ``ekf-rts`` yields ``ekf`` too), in up to ``jobs`` worker processes (at most 2: the
   machines this runs on have 2 cores), longest jobs first, each writing ``est_<method>.h5`` atomically.
3. Metrics of every estimate (``fgnav.evaluate.metrics``) as soon as its file is written, and the subsystem
   evaluations of the first run as soon as it is simulated, in the main process while the workers are still
   busy (so the evaluation uses the core an estimator leaves idle); aggregation over seeds;
   ``metrics.json``, ``report.html`` and ``recording.rrd`` (all written atomically).

Output layout: one seed -> ``OUT/runlog.h5`` (scenario input), ``OUT/est_<method>.h5``; several seeds ->
``OUT/seed_<s>/runlog.h5`` and ``OUT/seed_<s>/est_<method>.h5``; always ``OUT/metrics.json``,
``OUT/report.html``, ``OUT/recording.rrd`` (the report and the recording show the first seed).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

from fgnav.errors import FgnavInputError
from fgnav.methods import METHODS as ALL_METHODS

#: Rough relative cost, to start the longest estimator first.
_COST = {"isam2": 5, "fixedlag": 4, "batch": 3, "batch-starvec": 3, "ekf-rts": 2, "ekf": 1, "ekf-starvec": 1}
MAX_WORKERS = 2


def _producers(methods: list[str]) -> dict[str, list[str]]:
    """Which estimator runs produce the requested methods: {producer: [methods it yields that were asked]}."""
    try:
        from fgnav.methods import PRODUCER
    except ImportError:  # pragma: no cover - registry absent
        PRODUCER = {"ekf": "ekf", "ekf-rts": "ekf-rts", "batch": "batch", "isam2": "isam2", "isam2-online": "isam2",
                    "fixedlag": "fixedlag"}
    out: dict[str, list[str]] = {}
    for m in methods:
        p = PRODUCER[m]
        if p == "ekf" and "ekf-rts" in methods:
            p = "ekf-rts"
        out.setdefault(p, []).append(m)
    return dict(sorted(out.items(), key=lambda kv: -_COST.get(kv[0], 0)))


def run_producer_to_files(producer: str, runlog_path: str, out_paths: dict[str, str], options: dict) -> dict:
    """Worker: run one estimator on a run log and write the estimates asked for; returns
    ``{method: {"path", "wall_time_s"}}`` (top-level so that worker processes can import it)."""
    from fgnav.estimate import write_estimate
    from fgnav.methods import run_producer

    start = time.perf_counter()
    ests = run_producer(producer, runlog_path, progress=False, **options)
    elapsed = time.perf_counter() - start
    done = {}
    for est in ests:
        if est.method in out_paths:
            write_estimate(out_paths[est.method], est)
            done[est.method] = {"path": out_paths[est.method], "wall_time_s": float(est.wall_time_s)}
    missing = set(out_paths) - set(done)
    if missing:
        raise RuntimeError(f"{producer} did not produce {sorted(missing)} for {runlog_path}")
    done["_elapsed_s"] = elapsed
    return done


def simulate_task(scenario_path: str, out_path: str, seed: int | None) -> dict:
    """Worker: simulate one seed of a scenario into ``out_path``; returns ``{"path", "wall_time_s"}``."""
    from fgnav.sim import simulate_to_file

    start = time.perf_counter()
    result = simulate_to_file(scenario_path, out_path, seed=seed)
    path = result[0] if isinstance(result, tuple) else result
    return {"path": str(path), "wall_time_s": time.perf_counter() - start}


def _input_kind(path: Path) -> str:
    if not path.is_file():
        raise FgnavInputError(f"{path}: input file not found (expected a scenario .toml or a run log .h5)")
    if path.suffix.lower() == ".toml":
        return "scenario"
    import h5py

    try:
        with h5py.File(path, "r") as h5:
            fmt = h5.attrs.get("format")
    except OSError:
        raise FgnavInputError(f"{path}: neither a scenario TOML nor an HDF5 run log") from None
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    if fmt != "fgnav-runlog":
        raise FgnavInputError(f"{path}: root attribute 'format' is {fmt!r}, expected 'fgnav-runlog'")
    return "runlog"


def _scenario_info(input_path: Path, kind: str, log) -> dict:
    text = None
    if kind == "scenario":
        text = input_path.read_text()
    elif isinstance(log.attrs.get("scenario"), str):
        text = log.attrs["scenario"]
    name = input_path.stem
    if text:
        try:
            name = tomllib.loads(text).get("run", {}).get("name", name)
        except tomllib.TOMLDecodeError:
            pass
    return {"name": name, "input": str(input_path), "input_kind": kind, "duration_s": log.duration_s,
            "epoch_gps_s": log.epoch_gps_s}


class _Progress:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.start = time.perf_counter()

    def __call__(self, text: str) -> None:
        if self.enabled:
            print(f"[{time.perf_counter() - self.start:7.1f} s] {text}", file=sys.stderr, flush=True)


def run_compare(input_path: str | os.PathLike, methods: list[str] | tuple[str, ...], out_dir: str | os.PathLike,
                seeds: list[int] | None = None, jobs: int = 2, progress: bool = True,
                method_options: dict[str, dict] | None = None,
                runner: Callable[[str, str, dict, dict], dict] | None = None,
                write_rrd: bool = True) -> dict:
    """Simulate (scenario input) or take a run log, run the estimators, evaluate, and write the outputs.

    ``methods``: any of ekf, ekf-rts, batch, isam2, isam2-online, fixedlag. ``seeds``: scenario input only;
    None uses the scenario's own seed. ``jobs``: worker processes (capped at 2). ``method_options``:
    ``{producer: {option: value}}`` passed to the estimators. ``runner``: replaces
    :func:`run_producer_to_files` (same signature; for tests). Returns the metrics document (also written to
    ``OUT/metrics.json``), with ``wall_time_s`` of the whole job. Raises RuntimeError after writing the
    outputs when an estimator failed (its error is in the document's ``errors``).
    """
    from fgnav.estimate import read_estimate
    from fgnav.evaluate.metrics import aggregate_seeds, evaluate_estimate, measurement_windows, write_json_atomic
    from fgnav.evaluate.report import MethodResult, write_report
    from fgnav.evaluate.subsystems import evaluate_subsystems
    from fgnav.runlog import read_runlog

    say = _Progress(progress)
    t_start = time.perf_counter()
    input_path = Path(input_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    methods = list(dict.fromkeys(m.strip() for m in methods if m.strip()))
    bad = [m for m in methods if m not in ALL_METHODS]
    if bad or not methods:
        raise FgnavInputError(f"methods {bad or methods!r}: valid methods are {', '.join(ALL_METHODS)}")
    kind = _input_kind(input_path)
    if kind == "runlog" and seeds:
        raise FgnavInputError(f"{input_path}: seeds {seeds} given, but a run log is one realisation (give a scenario)")
    seed_list: list[int | None] = list(seeds) if seeds else [None]
    multi = len(seed_list) > 1
    folders = {s: (out / f"seed_{s}" if multi else out) for s in seed_list}
    producers = _producers(methods)
    options = method_options or {}
    run = runner or run_producer_to_files
    n_tasks = len(seed_list) * len(producers)
    workers = max(1, min(int(jobs), MAX_WORKERS, n_tasks))
    timing: dict = {"simulate_s": {}, "estimators_s": {}}
    runlogs: dict = {}
    est_paths: dict = {s: {} for s in seed_list}
    errors: dict = {}

    def est_task(seed):
        folder = folders[seed]
        folder.mkdir(parents=True, exist_ok=True)
        for prod, ms in producers.items():
            paths = {m: str(folder / f"est_{m}.h5") for m in ms}
            yield seed, prod, (prod, str(runlogs[seed]), paths, options.get(prod, {}))

    say(f"compare {input_path.name}: methods {', '.join(methods)}; seeds {seed_list}; {workers} worker(s)")
    first = seed_list[0]
    per_method_seed: dict = {m: {} for m in methods}
    first_results: list = []
    logs: dict = {}
    remaining = {s: set(methods) for s in seed_list}
    timing["metrics_s"] = 0.0
    sub = None

    def runlog_of(seed):
        if seed not in logs:
            logs[seed] = read_runlog(runlogs[seed])
        return logs[seed]

    def evaluate(seed, method, path: Path) -> None:
        # evaluated as soon as the file exists, while other estimators are still running
        t0 = time.perf_counter()
        log = runlog_of(seed)
        est = read_estimate(path)
        if log.truth is not None:
            result, err, win = evaluate_estimate(log, est, str(runlogs[seed]), str(path))
        else:  # a real log: no errors, the estimate's monitors and timing only
            err, win = None, measurement_windows(log, est.t)
            result = {"wall_time_s": est.wall_time_s, "n_epochs": int(est.t.size),
                      "note": f"{runlogs[seed]} has no /truth: no error metrics"}
        result["estimate_file"] = str(path.relative_to(out)) if path.is_relative_to(out) else str(path)
        per_method_seed[method][seed if seed is not None else 0] = result
        if seed == first:
            first_results.append(MethodResult(method, err, win, result, est.monitor))
        remaining[seed].discard(method)
        if not remaining[seed] and seed != first:
            logs.pop(seed, None)
        timing["metrics_s"] += time.perf_counter() - t0

    def evaluate_first_subsystems() -> None:
        nonlocal sub
        t0 = time.perf_counter()
        sub = evaluate_subsystems(runlog_of(first))
        timing["subsystems_s"] = time.perf_counter() - t0
        say(f"subsystems GPS / CNS / SINS alone ({timing['subsystems_s']:.1f} s)")

    executor = None
    if workers > 1:
        executor = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        pending: dict = {}

        def submit(fn, args, tag):
            if executor is None:
                fut: cf.Future = cf.Future()
                try:
                    fut.set_result(fn(*args))
                except Exception as exc:  # noqa: BLE001 - reported per task below
                    fut.set_exception(exc)
            else:
                fut = executor.submit(fn, *args)
            pending[fut] = tag

        def submit_estimators(seed) -> None:
            for s2, p2, args in est_task(seed):
                submit(run, args, ("est", s2, p2))
            if seed == first:
                evaluate_first_subsystems()

        if kind == "runlog":
            runlogs[None] = input_path
            submit_estimators(None)
        else:
            for s in seed_list:
                folders[s].mkdir(parents=True, exist_ok=True)
                submit(simulate_task, (str(input_path), str(folders[s] / "runlog.h5"), s), ("sim", s, None))
        while pending:
            done, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for fut in done:
                what, seed, prod = pending.pop(fut)
                exc = fut.exception()
                if what == "sim":
                    if exc is not None:
                        raise exc
                    res = fut.result()
                    runlogs[seed] = Path(res["path"])
                    timing["simulate_s"][f"seed_{seed}" if seed is not None else "scenario_seed"] = res["wall_time_s"]
                    say(f"simulated seed {seed}: {res['path']} ({res['wall_time_s']:.1f} s)")
                    submit_estimators(seed)
                else:
                    key = f"{prod}" if not multi else f"{prod}/seed_{seed}"
                    if exc is not None:
                        if isinstance(exc, FgnavInputError):
                            raise exc
                        errors[key] = f"{type(exc).__name__}: {exc}"
                        say(f"FAILED {key}: {errors[key]}")
                        continue
                    res = fut.result()
                    timing["estimators_s"][key] = res.pop("_elapsed_s", None)
                    say(f"{key} done: {', '.join(res)} ({timing['estimators_s'][key] or 0:.1f} s)")
                    for m, info in res.items():
                        est_paths[seed][m] = Path(info["path"])
                        evaluate(seed, m, Path(info["path"]))
    finally:
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
    first_log = runlog_of(first)
    order = {m: k for k, m in enumerate(methods)}
    first_results.sort(key=lambda r: order[r.method])
    say(f"metrics of {sum(len(v) for v in per_method_seed.values())} estimates ({timing['metrics_s']:.1f} s)")

    doc: dict = {
        "scenario": _scenario_info(input_path, kind, first_log),
        "run_log": str(runlogs[first]),
        "seeds": [s for s in seed_list if s is not None] or None,
        "methods": {m: aggregate_seeds(v) for m, v in per_method_seed.items() if v},
        "subsystems": sub.summary() if sub is not None else None,
        "windows": {
            "outages_s": [list(o) for o in first_results[0].windows.outages] if first_results else [],
            "after_outage_s": first_results[0].windows.after_outage_s if first_results else None,
            "definition": "see fgnav.evaluate.metrics: signal = GNSS and star available; outage = both out; "
                          "after_outage = first after_outage_s after each outage; signal_steady = signal "
                          "minus after_outage",
        },
        "errors": errors or None,
        "timing_s": timing,
    }
    t_rep = time.perf_counter()
    write_report(out / "report.html", first_log, first_results, doc, sub,
                 title=f"fgnav: {doc['scenario']['name']} - estimator comparison")
    timing["report_s"] = time.perf_counter() - t_rep
    say(f"report {out / 'report.html'} ({timing['report_s']:.1f} s)")
    if write_rrd:
        from fgnav.evaluate.view import write_recording

        t_rrd = time.perf_counter()
        write_recording(runlogs[first], [est_paths[first][m] for m in methods if m in est_paths[first]],
                        out / "recording.rrd")
        timing["recording_s"] = time.perf_counter() - t_rrd
        say(f"recording {out / 'recording.rrd'} ({timing['recording_s']:.1f} s)")
    doc["wall_time_s"] = time.perf_counter() - t_start
    write_json_atomic(out / "metrics.json", doc)
    say(f"metrics {out / 'metrics.json'}; total {doc['wall_time_s']:.1f} s")
    if errors:
        raise RuntimeError(f"estimators failed (outputs written without them): {errors}")
    return doc
