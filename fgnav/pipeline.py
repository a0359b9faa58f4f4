"""``fgnav compare``: scenario or run log -> every estimator -> metrics.json, report.html, recording.rrd.

Flow (the estimators run in worker processes and write estimate files; the evaluation reads the files):

1. INPUT a scenario TOML: simulate a run log per seed (:func:`fgnav.sim.simulate_to_file`); INPUT a run
   log: use it.
2. The fewest estimator runs that give the requested methods (:func:`fgnav.methods.plan_runs`; ``isam2``
   yields ``isam2`` and ``isam2-online``, ``ekf-rts`` yields ``ekf`` too, and ``isam2`` with ``fixedlag`` come
   from one shared pass where their options allow it), longest first, in ``jobs`` worker
   processes (default: the cores this process may use), each writing ``est_<method>.h5`` atomically, with
   the options of one navigation configuration (:mod:`fgnav.navconfig`).
3. Metrics of every estimate as soon as its file exists, and the subsystem evaluations of the first run
   once every simulation is collected, in the main process while the workers are busy; aggregation over seeds;
   ``metrics.json``, ``report.html`` and ``recording.rrd`` (:mod:`fgnav.evaluate.compare`), the report and the
   recording drawn side by side by the workers when there is a pool (:meth:`Comparison.output_tasks`).

Output layout: one seed -> ``OUT/runlog.h5`` (scenario input), ``OUT/est_<method>.h5``; several seeds ->
``OUT/seed_<s>/runlog.h5`` and ``OUT/seed_<s>/est_<method>.h5``; always ``OUT/metrics.json``,
``OUT/report.html``, ``OUT/recording.rrd`` (the report and the recording show the first seed).

Several inputs (:func:`run_compares`, ``fgnav compare A.toml B.toml -o OUT``): the layout above in
``OUT/<name>/`` for each, then ``OUT/index.html`` and the combined ``OUT/metrics.json``. All inputs share one
pool of workers: the simulations of every input first, then the estimator runs of every run log, longest
first across the inputs (a queue held in the main process, so that a long run whose run log came later
still starts before the short runs waiting). Each input's outputs are written as soon as its own runs are
done, while the workers go on with the other inputs.
"""

from __future__ import annotations

import concurrent.futures as cf
import heapq
import itertools
import multiprocessing
import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from fgnav.errors import FgnavInputError
from fgnav.navconfig import NavConfig, as_nav_config
from fgnav.recipe import is_recipe

#: A worker that runs one estimator run: (run, run-log path, {method: estimate path}, config) -> results.
EstimateRunner = Callable[[str, str, dict, NavConfig], dict]


def default_jobs() -> int:
    """The number of cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def estimate_to_files(run: str, runlog_path: str, out_paths: dict[str, str], config: NavConfig) -> dict:
    """Worker: do one estimator run on a run log and write the estimates asked for; returns
    ``{method: {"path", "wall_time_s"}, "_elapsed_s": s}`` (top-level so that worker processes import it)."""
    from fgnav.estimate import write_estimate
    from fgnav.methods import run_estimates

    start = time.perf_counter()
    ests = run_estimates(run, runlog_path, config)
    elapsed = time.perf_counter() - start
    done: dict = {}
    for method, path in out_paths.items():
        if method not in ests:
            raise RuntimeError(f"{run} did not produce {method} for {runlog_path}")
        write_estimate(path, ests[method])
        done[method] = {"path": path, "wall_time_s": float(ests[method].wall_time_s)}
    done["_elapsed_s"] = elapsed
    return done


def simulate_task(scenario_path: str, out_path: str, seed: int | None) -> dict:
    """Worker: simulate one seed of a scenario into ``out_path``; returns ``{"path", "wall_time_s"}``."""
    from fgnav.sim import simulate_to_file

    start = time.perf_counter()
    path, _ = simulate_to_file(scenario_path, out_path, seed=seed)
    return {"path": str(path), "wall_time_s": time.perf_counter() - start}


def input_kind(path: Path) -> str:
    """``"scenario"`` for a TOML file, ``"runlog"`` for an fgnav run log; FgnavInputError otherwise."""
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


class StageLog:
    """One line per stage on stderr, stamped with the time since the start (silent when disabled)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.start = time.perf_counter()

    def __call__(self, text: str) -> None:
        if self.enabled:
            print(f"[{time.perf_counter() - self.start:7.1f} s] {text}", file=sys.stderr, flush=True)


#: Priority key of a simulation: before every estimator run (the runs wait for its run log).
_SIMULATION_FIRST = (0,)


#: Priority key of a comparison's report and recording tasks: among the estimator runs, where one of cost 2
#: (``ekf-rts``, 7-8 s on a paper run) would be; the report takes 6-7 s there and the recording 2 s.
WRITE_PRIORITY = (1, -2)


def run_priority(run: str) -> tuple:
    """Priority key of an estimator run (lower starts first): the longest run first, whatever its input, so
    that the short runs fill the workers' tails (:attr:`fgnav.methods.MethodSpec.cost`)."""
    from fgnav.methods import run_spec

    return (1, -run_spec(run).cost)


#: The worker processes' thread limits: one BLAS thread each, as the pool already runs one estimator per core.
#: OpenBLAS threads of several processes on the same cores wait on each other: on this 2-core machine beside
#: another process, one 220 x 200 QR took 120-330 ms with the default threads and 1.5 ms with one. A value the
#: user set is kept.
WORKER_THREAD_LIMITS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def limit_worker_threads() -> None:
    """Set :data:`WORKER_THREAD_LIMITS` in this process's environment, which the worker processes it starts
    inherit (its own BLAS, already loaded, keeps its threads)."""
    for name, value in WORKER_THREAD_LIMITS.items():
        os.environ.setdefault(name, value)


class _Tasks:
    """Tasks in worker processes (or inline with one worker), started lowest priority key first with at most
    ``workers`` in flight, and collected as they finish.

    The queue is held here, not in the executor, because an executor starts its tasks first in first out:
    held here, a long run submitted late (another input's run log came later) still starts before the short
    runs already waiting. A feeder thread hands the next task to a worker as soon as one is free, also while
    the main process is busy evaluating an estimate or writing a report. Tasks submitted before
    :meth:`start` (or the first :meth:`finished`) all compete in priority order; ties go in submission order.
    """

    def __init__(self, workers: int) -> None:
        self.pool = None
        if workers > 1:
            limit_worker_threads()
            self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        self.queue: list[tuple] = []  # heap of (priority, sequence, fn, args, tag, hold)
        self.sequence = itertools.count()
        self.cond = threading.Condition()
        self.free = threading.Semaphore(workers)
        self.results: queue.SimpleQueue = queue.SimpleQueue()
        self.outstanding = 0
        self.stopping = False
        self.feeder: threading.Thread | None = None

    def submit(self, fn, args: tuple, tag: tuple, priority: tuple = _SIMULATION_FIRST, hold: bool = False) -> None:
        """Queue ``fn(*args)``; it starts when a worker is free and no queued task has a lower key.

        ``hold``: the task's worker stays taken after it until :meth:`release`. A simulation holds its worker
        until its estimator runs are queued, so that the worker goes to the longest of all runs then waiting
        rather than to a shorter one queued earlier."""
        with self.cond:
            heapq.heappush(self.queue, (priority, next(self.sequence), fn, args, tag, hold))
            self.outstanding += 1
            self.cond.notify()

    def start(self) -> None:
        """Start handing the queued tasks to the workers (inline: they run in :meth:`finished`)."""
        if self.pool is not None and self.feeder is None:
            self.feeder = threading.Thread(target=self._feed, name="fgnav-compare-feeder", daemon=True)
            self.feeder.start()

    def _next(self) -> tuple | None:
        """The first queued task once a worker is free; None when closing."""
        self.free.acquire()
        with self.cond:
            while not self.queue and not self.stopping:
                self.cond.wait()
            return None if self.stopping else heapq.heappop(self.queue)

    def _feed(self) -> None:
        """Feeder thread: hand each task to the pool when a worker is free; its result goes to ``results``."""
        while (item := self._next()) is not None:
            _, _, fn, args, tag, hold = item
            try:
                fut = self.pool.submit(fn, *args)
            except Exception as exc:  # noqa: BLE001 - a broken pool: the task's failure, reported by the caller
                fut = cf.Future()
                fut.set_exception(exc)
            fut.add_done_callback(lambda f, tag=tag, hold=hold: self._done(tag, f, hold))

    def _done(self, tag: tuple, fut: cf.Future, hold: bool) -> None:
        """Done callback (executor thread): free the worker (unless held) and pass the result on; no lock."""
        if not hold:
            self.free.release()
        self.results.put((tag, fut))

    def release(self) -> None:
        """Free the worker of a finished task submitted with ``hold``."""
        self.free.release()

    def _run_inline(self) -> tuple[tuple, cf.Future]:
        """Run the first queued task in this process."""
        _, _, fn, args, tag, _ = heapq.heappop(self.queue)
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args))
        except Exception as exc:  # noqa: BLE001 - reported per task by the caller
            fut.set_exception(exc)
        return tag, fut

    def finished(self):
        """Yield (tag, future) for every task, as each finishes (also those submitted meanwhile)."""
        self.start()
        while self.outstanding:
            tag, fut = self._run_inline() if self.pool is None else self.results.get()
            self.outstanding -= 1
            yield tag, fut

    def close(self) -> None:
        """Drop the queued tasks, wait for those running, stop the feeder and the workers."""
        with self.cond:
            self.stopping = True
            self.queue.clear()
            self.cond.notify_all()
        self.free.release()  # wakes a feeder waiting for a free worker
        if self.feeder is not None:
            self.feeder.join()
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


class Comparison:
    """The state of one comparison: the run logs, estimate files and metrics as they arrive."""

    def __init__(self, input_path: Path, kind: str, methods: list[str], out: Path, seeds: list[int | None],
                 config: NavConfig, say: Callable[[str], None], reference=None) -> None:
        from fgnav.methods import plan_runs

        self.input_path, self.kind, self.methods, self.out, self.seeds = input_path, kind, methods, out, seeds
        self.config, self.say = config, say
        self.reference = reference
        self.references: dict = {}
        # runs that can share a pass do (fgnav.methods.SHARED_RUNS), for the strapdown estimators
        self.runs = plan_runs(methods, None if flies_free(input_path) else config)
        self.multi = len(seeds) > 1
        self.folders = {s: (out / f"seed_{s}" if self.multi else out) for s in seeds}
        self.runlogs: dict = {}
        self.logs: dict = {}
        self.est_paths: dict = {s: {} for s in seeds}
        self.per_method_seed: dict = {m: {} for m in methods}
        self.first_results: list = []
        self.remaining = {s: set(methods) for s in seeds}
        self.errors: dict = {}
        self.subsystems = None
        self.timing: dict = {"simulate_s": {}, "estimators_s": {}, "metrics_s": 0.0}
        self.unfinished = len(seeds) * len(self.runs)  # estimator runs not yet finished (done or failed)
        self.doc: dict | None = None  # the metrics document, once the outputs are begun
        self.outputs_pending, self.outputs_timing = 0, {}  # output tasks not yet done, and their times

    def runlog_of(self, seed):
        from fgnav.runlog import read_runlog

        if seed not in self.logs:
            self.logs[seed] = read_runlog(self.runlogs[seed])
        return self.logs[seed]

    def reference_of(self, seed):
        """(reference trajectory, evaluation window, name) on the run log of ``seed``; None without one."""
        if self.reference is None:
            return None
        if seed not in self.references:
            trajectory, window = self.reference.load(self.runlog_of(seed))
            self.references[seed] = (trajectory, window, self.reference.path)
        return self.references[seed]

    def estimator_tasks(self, seed, runner: EstimateRunner):
        """(function, arguments, tag, priority) of every estimator run on the run log of ``seed``."""
        folder = self.folders[seed]
        folder.mkdir(parents=True, exist_ok=True)
        for run, ms in self.runs.items():
            paths = {m: str(folder / f"est_{m}.h5") for m in ms}
            yield runner, (run, str(self.runlogs[seed]), paths, self.config), ("est", seed, run), run_priority(run)

    def evaluate_subsystems(self) -> None:
        from fgnav.evaluate.subsystems import evaluate_subsystems
        from fgnav.methods import free_fall_log

        path = self.runlogs[self.seeds[0]]
        if free_fall_log(path):
            return  # a GPS-only log: the receiver alone is the method spp; no subsystem to run
        t0 = time.perf_counter()
        self.subsystems = evaluate_subsystems(self.runlog_of(self.seeds[0]))
        self.timing["subsystems_s"] = time.perf_counter() - t0
        self.say(f"subsystems GPS / CNS / SINS alone ({self.timing['subsystems_s']:.1f} s)")

    def simulated(self, seed, res: dict) -> None:
        self.runlogs[seed] = Path(res["path"])
        self.timing["simulate_s"][f"seed_{seed}" if seed is not None else "scenario_seed"] = res["wall_time_s"]
        self.say(f"simulated seed {seed}: {res['path']} ({res['wall_time_s']:.1f} s)")

    def estimated(self, seed, run: str, fut: cf.Future) -> None:
        """Record one finished estimator run and evaluate its files (while other runs go on)."""
        from fgnav.evaluate.compare import evaluate_estimate_file

        key = run if not self.multi else f"{run}/seed_{seed}"
        self.unfinished -= 1
        exc = fut.exception()
        if exc is not None:
            if isinstance(exc, FgnavInputError):
                raise exc
            self.errors[key] = f"{type(exc).__name__}: {exc}"
            self.say(f"FAILED {key}: {self.errors[key]}")
            return
        res = fut.result()
        self.timing["estimators_s"][key] = res.pop("_elapsed_s", None)
        self.say(f"{key} done: {', '.join(res)} ({self.timing['estimators_s'][key] or 0:.1f} s)")
        for method, info in res.items():
            t0 = time.perf_counter()
            path = Path(info["path"])
            self.est_paths[seed][method] = path
            result = evaluate_estimate_file(self.runlog_of(seed), self.runlogs[seed], path, self.out,
                                            self.reference_of(seed))
            self.per_method_seed[method][seed if seed is not None else 0] = result.metrics
            if seed == self.seeds[0]:
                self.first_results.append(result)
            self.remaining[seed].discard(method)
            if not self.remaining[seed] and seed != self.seeds[0]:
                self.logs.pop(seed, None)
            self.timing["metrics_s"] += time.perf_counter() - t0

    def document(self) -> dict:
        """The metrics document of everything evaluated (see :mod:`fgnav.evaluate.compare`)."""
        from fgnav.evaluate.compare import scenario_info, windows_entry
        from fgnav.evaluate.metrics import aggregate_seeds

        order = {m: k for k, m in enumerate(self.methods)}
        self.first_results.sort(key=lambda r: order[r.method])
        first = self.seeds[0]
        doc = {
            "scenario": scenario_info(self.input_path, self.kind, self.runlog_of(first)),
            "run_log": str(self.runlogs[first]),
            "seeds": [s for s in self.seeds if s is not None] or None,
            "methods": {m: aggregate_seeds(v) for m, v in self.per_method_seed.items() if v},
            "subsystems": self.subsystems.summary() if self.subsystems is not None else None,
            "windows": windows_entry(self.first_results),
            "errors": self.errors or None,
            "timing_s": self.timing,
        }
        if self.reference is not None:
            doc["reference"] = self.reference.path
            doc["evaluation_window_s"] = list(self.reference_of(first)[1])
        return doc

    def _begin_outputs(self, write_rrd: bool) -> tuple[dict, tuple | None]:
        """The metrics document of every finished run and the recording's inputs (None: no recording)."""
        self.say(f"metrics of {sum(len(v) for v in self.per_method_seed.values())} estimates "
                 f"({self.timing['metrics_s']:.1f} s)")
        self.doc = self.document()
        first = self.seeds[0]
        recording = None
        if write_rrd:
            recording = (self.runlogs[first], [self.est_paths[first][m] for m in self.methods
                                               if m in self.est_paths[first]])
        return self.doc, recording

    def write_outputs(self, write_rrd: bool, t_start: float) -> dict:
        """Write ``metrics.json``, ``report.html`` and (``write_rrd``) ``recording.rrd`` once every run is done,
        here, then let go of the run logs and results held for them; returns the metrics document (also kept as
        ``doc``), whose ``wall_time_s`` counts from ``t_start`` (the start of the job)."""
        from fgnav.evaluate.compare import write_comparison

        doc, recording = self._begin_outputs(write_rrd)
        timing = write_comparison(self.out, doc, self.runlog_of(self.seeds[0]), self.first_results,
                                  self.subsystems, recording, self.say)
        return self._end_outputs(timing, t_start)

    def output_tasks(self, write_rrd: bool) -> list[tuple]:
        """(function, arguments) of the worker tasks that draw the report (:func:`write_report_task`) and the
        recording (:func:`fgnav.evaluate.compare.write_comparison_recording`) side by side; the metrics document
        is made here, and :meth:`output_written` takes each task's result."""
        from fgnav.evaluate.compare import write_comparison_recording

        doc, recording = self._begin_outputs(write_rrd)
        tasks = [(write_report_task, (str(self.out), doc, str(self.runlogs[self.seeds[0]]), self.first_results,
                                      self.subsystems))]
        if recording is not None:
            tasks.append((write_comparison_recording, (str(self.out), recording)))
        self.outputs_pending, self.outputs_timing = len(tasks), {}
        return tasks

    def output_written(self, timing: dict, t_start: float) -> dict | None:
        """One :meth:`output_tasks` task's result (its stage line); after the last, ``metrics.json`` as
        :meth:`write_outputs` (returns the document; None before the last)."""
        for key, name in (("report_s", "report.html"), ("recording_s", "recording.rrd")):
            if key in timing:
                self.say(f"{name.split('.')[0]} {self.out / name} ({timing[key]:.1f} s)")
        self.outputs_timing.update(timing)
        self.outputs_pending -= 1
        return self._end_outputs(self.outputs_timing, t_start) if self.outputs_pending == 0 else None

    def _end_outputs(self, timing: dict, t_start: float) -> dict:
        from fgnav.evaluate.metrics import write_json_atomic

        doc = self.doc
        self.timing.update(timing)
        doc["wall_time_s"] = time.perf_counter() - t_start
        write_json_atomic(self.out / "metrics.json", doc)
        self.say(f"metrics {self.out / 'metrics.json'}; total {doc['wall_time_s']:.1f} s")
        self.logs.clear()
        self.references.clear()
        self.first_results = []
        self.subsystems = None
        return doc


def write_report_task(out_dir: str, doc: dict, runlog_path: str, results: list, subsystems) -> dict:
    """A comparison's report in a worker process (:func:`fgnav.evaluate.compare.write_comparison` without the
    recording, on the run log read again from ``runlog_path``); returns its time {"report_s"}. The main process
    meanwhile collects the other runs, and the recording is drawn beside it."""
    from fgnav.evaluate.compare import write_comparison
    from fgnav.runlog import read_runlog

    return write_comparison(out_dir, doc, read_runlog(runlog_path), results, subsystems, None)


def _checked_methods(methods) -> list[str]:
    from fgnav.methods import REGISTRY

    methods = list(dict.fromkeys(m.strip() for m in methods if m.strip()))
    bad = [m for m in methods if m not in REGISTRY]
    if bad or not methods:
        raise FgnavInputError(f"methods {bad or methods!r}: valid methods are {', '.join(REGISTRY)}")
    return methods


def default_methods(input_path: str | os.PathLike) -> tuple[str, ...]:
    """The methods ``fgnav compare`` runs when none are named: the paper's comparison, or for a GPS-only log
    (observation records and no IMU, or a scenario that makes one) the receiver's own fix and the
    free-fall estimators (:data:`fgnav.methods.DEFAULT_FREE_FALL_METHODS`)."""
    from fgnav.methods import DEFAULT_FREE_FALL_METHODS, DEFAULT_METHODS

    return DEFAULT_FREE_FALL_METHODS if flies_free(input_path) else DEFAULT_METHODS


def flies_free(input_path: str | os.PathLike) -> bool:
    """True for a GPS-only input: a run log with observation records and no IMU, or a scenario that makes one
    (the estimators fly it on orbit dynamics)."""
    from fgnav.methods import free_fall_log

    path = Path(input_path)
    if input_kind(path) == "runlog":
        return free_fall_log(path)
    from fgnav.config import load_scenario

    scenario = load_scenario(path)
    return scenario.observations.enabled and not scenario.imu.enabled


def _import_recipe(path: Path, out: Path, reference, config, say):
    """Import the receiver log a recipe names into ``OUT/runlog.h5``; the recipe's reference and navigation
    sections apply unless the caller gave its own. Returns (run log, reference, config)."""
    from fgnav.evaluate.compare import ReferenceSpec
    from fgnav.importer import import_obs
    from fgnav.recipe import read_recipe

    recipe = read_recipe(path)
    start = time.perf_counter()
    runlog = import_obs(recipe.inputs, out / "runlog.h5")
    say(f"import {Path(recipe.inputs.obs).name} -> {runlog} ({time.perf_counter() - start:.1f} s)")
    if reference is None and recipe.reference is not None:
        reference = ReferenceSpec(recipe.reference, recipe.reference_satellite, recipe.window)
    return runlog, reference, recipe.nav if config is None else config


def _prepare(input_path: Path, methods, out: Path, seeds: list[int] | None, config, reference,
             say: Callable[[str], None]) -> Comparison:
    """The comparison of one input, checked before any work starts (an import recipe's log imported)."""
    out.mkdir(parents=True, exist_ok=True)
    if is_recipe(input_path):
        input_path, reference, config = _import_recipe(input_path, out, reference, config, say)
    methods = _checked_methods(default_methods(input_path) if methods is None else methods)
    kind = input_kind(input_path)
    if kind == "runlog" and seeds:
        raise FgnavInputError(f"{input_path}: seeds {seeds} given, but a run log is one realisation (give a scenario)")
    return Comparison(input_path, kind, methods, out, list(seeds) if seeds else [None], as_nav_config(config), say,
                      reference)


def _prefixed(say: StageLog, name: str | None) -> Callable[[str], None]:
    """Stage lines of one input, named when the job has several."""
    if name is None:
        return say
    return lambda text: say(f"{name}: {text}")


def _compare_all(inputs: list[tuple[Path, Path, str | None]], methods, seeds, jobs, progress: bool, config,
                 runner: EstimateRunner | None, write_rrd: bool, reference) -> list[Comparison]:
    """Run the comparisons of ``inputs`` = [(input, output folder, name for the stage lines)] in one pool of
    workers; each input's outputs are written as soon as its last run is done. Returns the comparisons
    (``doc``: the metrics document of each; ``errors``: its failed runs)."""
    say, t_start = StageLog(progress), time.perf_counter()
    comps = [_prepare(Path(path), methods, Path(out), seeds, config, reference, _prefixed(say, name))
             for path, out, name in inputs]
    workers = max(1, min(int(jobs or default_jobs()), sum(len(c.seeds) * len(c.runs) for c in comps)))
    for comp in comps:
        comp.say(f"compare {comp.input_path.name}: methods {', '.join(comp.methods)}; seeds {comp.seeds}")
    say(f"{len(comps)} input(s), {sum(c.unfinished for c in comps)} estimator run(s) on {workers} worker(s)")
    tasks = _Tasks(workers)
    try:
        _run_tasks(comps, tasks, runner or estimate_to_files, write_rrd, t_start)
    finally:
        tasks.close()
    return comps


def _failure(errors: dict) -> RuntimeError:
    return RuntimeError(f"estimators failed (outputs written without them): {errors}")


def run_compare(input_path: str | os.PathLike, methods: list[str] | tuple[str, ...] | None,
                out_dir: str | os.PathLike,
                seeds: list[int] | None = None, jobs: int | None = None, progress: bool = True,
                config: NavConfig | str | os.PathLike | None = None, runner: EstimateRunner | None = None,
                write_rrd: bool = True, reference=None) -> dict:
    """Simulate (scenario input), import (recipe input, :mod:`fgnav.recipe`) or take a run log, run the
    estimators, evaluate, and write the outputs.

    ``methods``: names of :data:`fgnav.methods.REGISTRY` (None: :func:`default_methods`). ``seeds``: scenario
    input only; None uses the scenario's own seed. ``jobs``: worker processes (None: :func:`default_jobs`;
    never more than tasks).
    ``config``: the navigation configuration of every estimator (NavConfig, TOML path or None for the
    defaults). ``reference``: a :class:`fgnav.evaluate.compare.ReferenceSpec` to judge every estimate
    against instead of ``/truth`` (the report says so). ``runner``: replaces :func:`estimate_to_files` (same
    signature; for tests). Returns the metrics document (also written to ``OUT/metrics.json``), with
    ``wall_time_s`` of the whole job. Raises RuntimeError after writing the outputs when an estimator failed
    (its error is in ``errors``)."""
    (comp,) = _compare_all([(Path(input_path), Path(out_dir), None)], methods, seeds, jobs, progress, config,
                           runner, write_rrd, reference)
    if comp.errors:
        raise _failure(comp.errors)
    return comp.doc


def run_compares(inputs: list[str | os.PathLike], methods: list[str] | tuple[str, ...] | None,
                 out_dir: str | os.PathLike, names: list[str] | None = None,
                 seeds: list[int] | None = None, jobs: int | None = None, progress: bool = True,
                 config: NavConfig | str | os.PathLike | None = None, runner: EstimateRunner | None = None,
                 write_rrd: bool = True, reference=None) -> dict[str, dict]:
    """:func:`run_compare` of several inputs into ``OUT/<name>/`` each (``names``: default the file stems),
    then ``OUT/index.html`` and the combined ``OUT/metrics.json`` (:func:`fgnav.evaluate.index.write_index`).

    All inputs share one pool of ``jobs`` workers: every simulation first, then the estimator runs of every
    run log, longest first across the inputs, so that no worker waits at the end of one input while another
    has runs left. Each input's outputs are written as soon as its own runs are done, while the workers go on
    with the others. Returns {name: metrics document}. An estimator failure is recorded in its input's
    ``errors``; RuntimeError after every output (the index too) is written. Other arguments: as
    :func:`run_compare`."""
    from fgnav.evaluate.index import write_index

    names = [Path(p).stem for p in inputs] if names is None else list(names)
    if len(names) != len(inputs):
        raise FgnavInputError(f"compare: {len(inputs)} inputs but {len(names)} names")
    if len(set(names)) != len(names):
        raise FgnavInputError(f"compare: inputs must have distinct file names, got {', '.join(map(str, inputs))}")
    out = Path(out_dir)
    comps = _compare_all([(Path(p), out / n, n) for p, n in zip(inputs, names, strict=True)], methods, seeds, jobs,
                         progress, config, runner, write_rrd, reference)
    write_index(out, names)
    errors = {n: c.errors for n, c in zip(names, comps, strict=True) if c.errors}
    if errors:
        raise _failure(errors)
    return {n: c.doc for n, c in zip(names, comps, strict=True)}


def _run_tasks(comps: list[Comparison], tasks: _Tasks, runner: EstimateRunner, write_rrd: bool,
               t_start: float) -> None:
    """Simulate (or take the run logs), start the estimator runs of each run log as it exists, evaluate each
    estimate as it is written and the subsystems of each input's first run log while the workers are busy,
    and write each comparison's outputs as soon as its last run is done (its report and recording as worker
    tasks, :data:`WRITE_PRIORITY`, when there is a pool; here otherwise).

    The subsystem evaluations wait until every simulation is collected: meanwhile the main process answers
    each finished simulation at once, queueing its runs and handing its worker on."""
    due = [comp for comp in comps if comp.kind == "runlog"]  # subsystem evaluations not yet done
    simulations = sum(len(comp.seeds) for comp in comps if comp.kind == "scenario")

    def start_estimators(i: int, seed) -> None:
        for fn, args, tag, priority in comps[i].estimator_tasks(seed, runner):
            tasks.submit(fn, args, (i, *tag), priority)

    def evaluate_due() -> None:
        while due and not simulations:
            due.pop(0).evaluate_subsystems()

    for i, comp in enumerate(comps):
        if comp.kind == "runlog":
            comp.runlogs[None] = comp.input_path
            start_estimators(i, None)
            continue
        for s in comp.seeds:
            comp.folders[s].mkdir(parents=True, exist_ok=True)
            tasks.submit(simulate_task, (str(comp.input_path), str(comp.folders[s] / "runlog.h5"), s),
                         (i, "sim", s, None), _SIMULATION_FIRST, hold=True)
    tasks.start()
    evaluate_due()
    for (i, what, seed, run), fut in tasks.finished():
        comp = comps[i]
        if what == "est":
            comp.estimated(seed, run, fut)
            if comp.unfinished == 0:
                if tasks.pool is None:
                    comp.write_outputs(write_rrd, t_start)
                else:
                    for fn, args in comp.output_tasks(write_rrd):
                        tasks.submit(fn, args, (i, "write", None, None), WRITE_PRIORITY)
            continue
        if what == "write":
            if fut.exception() is not None:
                raise fut.exception()
            comp.output_written(fut.result(), t_start)
            continue
        if fut.exception() is not None:
            raise fut.exception()
        comp.simulated(seed, fut.result())
        start_estimators(i, seed)
        tasks.release()
        simulations -= 1
        if seed == comp.seeds[0]:
            due.append(comp)
        evaluate_due()
