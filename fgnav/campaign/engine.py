"""``fgnav campaign``: many runs of a scenario on dask.distributed, one result file per run, resumable.

The client draws every run's scenario (:mod:`fgnav.campaign.dispersions`), checks it, and submits
:func:`fgnav.campaign.run.execute_run` to a ``LocalCluster`` of worker processes or to an existing scheduler.
Results come back through ``as_completed`` and are written by the client, atomically, to
``DIR/runs/run_<index>.h5`` as each arrives: a run on disk is never lost and never recomputed. A run that
raised is written to ``DIR/failures/run_<index>.txt`` with its traceback and submitted once more; a worker
that dies is replaced by its nanny and its runs are rescheduled by the scheduler. Ctrl-C cancels what is in
flight; the same command resumes. ``DIR/campaign.json`` records what the campaign is (scenario text,
navigation configuration, methods, campaign seed, grid); a resume with different ones is refused.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from fgnav.atomic import write_text_atomic
from fgnav.errors import FgnavInputError
from fgnav.navconfig import SECTION_CLASSES

MANIFEST = "campaign.json"
#: Attempts of a run that raised (the first and one retry).
ATTEMPTS = 2


@dataclass
class CampaignOutcome:
    """What a campaign call did: runs written now, skipped (already on disk), failed for good."""

    out: Path
    total: int
    computed: list[int] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    workers: int = 0


class CampaignInterrupted(Exception):
    """Ctrl-C during a campaign: finished runs are on disk, the same command resumes."""


def _manifest(scenario_path: Path, text: str, config, methods, seed: int, grid_s: float, budget: bool) -> dict:
    return {"format": "fgnav-campaign", "scenario": str(scenario_path),
            "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "nav_config": config.resolved_json(tuple(sorted(SECTION_CLASSES))),
            "nav_config_path": None if config.source == "defaults" else config.source,
            "methods": list(methods), "campaign_seed": seed, "grid_s": grid_s, "budget": budget}


def _check_manifest(out: Path, new: dict) -> None:
    path = out / MANIFEST
    if not path.is_file():
        write_text_atomic(path, json.dumps(new, indent=2))
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FgnavInputError(f"{path}: unreadable campaign manifest ({exc})") from None
    for key in ("scenario_sha256", "nav_config", "methods", "campaign_seed", "grid_s", "budget"):
        if old.get(key) != new[key]:
            raise FgnavInputError(f"{path}: {key} = {old.get(key)!r}, but this campaign has {new[key]!r}: resume "
                                  f"with the same scenario, configuration and methods, or use another -o folder")


def finished_runs(out: Path) -> set[str]:
    """Stems of the complete run files under ``out/runs`` (temporary names of a write cut short are not)."""
    folder = out / "runs"
    return {p.stem for p in folder.glob("run_*.h5")} if folder.is_dir() else set()


def campaign_jobs(scenario_path: Path, runs: int | list[int], methods, config, budget: bool = False,
                  keep_dir: str | None = None) -> tuple[list, dict]:
    """The :class:`~fgnav.campaign.run.RunJob` of every run (``runs``: a count, or the indices) and the
    manifest; every drawn scenario is loaded once here, so a bad draw fails before anything is submitted."""
    import tempfile

    from fgnav.campaign.budget import CASES, case_tables
    from fgnav.campaign.dispersions import read_scenario_tables, run_scenario_tables, scenario_text
    from fgnav.campaign.run import RunJob
    from fgnav.campaign_table import CampaignSettings
    from fgnav.config import load_scenario

    scenario = load_scenario(scenario_path)
    settings = scenario.campaign or CampaignSettings()
    seed = settings.seed if settings.seed is not None else int(scenario.run.seed)
    raw = read_scenario_tables(scenario_path)
    indices = list(range(runs)) if isinstance(runs, int) else sorted(set(runs))
    jobs = []
    with tempfile.TemporaryDirectory(prefix="fgnav-campaign-check-") as tmp:
        check = Path(tmp) / "run.toml"
        for index in indices:
            tables, sim_seed, drawn = run_scenario_tables(raw, settings, seed, index)
            texts = {None: scenario_text(tables)}
            if budget:
                texts = {case: scenario_text(case_tables(tables, case)) for case in CASES}
            for case, text in texts.items():
                check.write_text(text, encoding="utf-8")
                try:
                    load_scenario(check)
                except FgnavInputError as exc:
                    what = f"run {index}" + (f" (budget case {case})" if case else "")
                    raise FgnavInputError(f"{scenario_path}: the draws of {what} give a bad scenario: "
                                          f"{str(exc).split(': ', 1)[-1]}; draws {drawn}") from None
                jobs.append(RunJob(index=index, scenario_text=text, sim_seed=sim_seed, draws=drawn,
                                   methods=tuple(methods), config=config, grid_s=settings.grid_s, case=case,
                                   nominal_text=texts.get("all") if case not in (None, "all") else None,
                                   keep_dir=keep_dir))
    return jobs, _manifest(scenario_path, scenario.text, config, methods, seed, settings.grid_s, budget)


def _say(enabled: bool, text: str) -> None:
    if enabled:
        print(f"campaign: {text}", file=sys.stderr, flush=True)


def _eta(done: int, total: int, elapsed: float) -> str:
    if done == 0:
        return "ETA -"
    rest = elapsed / done * (total - done)
    return f"ETA {rest / 60:.1f} min" if rest >= 60 else f"ETA {rest:.0f} s"


def _client(scheduler: str | None, workers: int | None):
    """(client, cluster or None, number of workers)."""
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as exc:
            raise FgnavInputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        return client, None, len(client.scheduler_info()["workers"])
    from fgnav.pipeline import default_jobs

    n = int(workers or default_jobs())
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster, n


def _record_failure(out: Path, job, attempt: int, exc: BaseException, tb) -> str:
    text = "".join(traceback.format_exception(type(exc), exc, tb)) if tb is not None else repr(exc)
    path = out / "failures" / f"{job.name}.txt"
    previous = path.read_text() if path.is_file() else ""
    write_text_atomic(path, f"{previous}--- attempt {attempt} of {ATTEMPTS}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n"
                            f"{text}\n")
    return f"{type(exc).__name__}: {exc}"


def run_campaign(scenario_path: str | os.PathLike, out_dir: str | os.PathLike, runs: int | list[int],
                 methods, config=None, *, scheduler: str | None = None, workers: int | None = None,
                 budget: bool = False, keep: bool = False, progress: bool = True,
                 on_written=None) -> CampaignOutcome:
    """Run (or resume) a campaign; see the module docstring. ``runs``: a count (indices 0..N-1) or a list of
    indices. ``on_written(name)`` is called after each run file is written (tests interrupt there).
    Raises :class:`CampaignInterrupted` on Ctrl-C after closing the cluster."""
    from dask.distributed import as_completed

    from fgnav.campaign.run import write_run_file
    from fgnav.navconfig import as_nav_config

    start = time.perf_counter()
    out = Path(out_dir)
    scenario_path = Path(scenario_path)
    config = as_nav_config(config)
    jobs, manifest = campaign_jobs(scenario_path, runs, methods, config, budget,
                                   str(out / "kept") if keep else None)
    out.mkdir(parents=True, exist_ok=True)
    _check_manifest(out, manifest)
    done_before = finished_runs(out)
    todo = [j for j in jobs if j.name not in done_before]
    outcome = CampaignOutcome(out=out, total=len(jobs), skipped=sorted(j.name for j in jobs if j.name in done_before))
    if not todo:
        _say(progress, f"all {len(jobs)} runs already in {out / 'runs'}")
        outcome.wall_time_s = time.perf_counter() - start
        return outcome
    client, cluster, n_workers = _client(scheduler, workers)
    outcome.workers = n_workers
    _say(progress, f"{len(todo)} runs to compute ({len(outcome.skipped)} on disk) on {n_workers} workers"
                   f"{' at ' + scheduler if scheduler else ''}")
    attempts: dict[str, int] = {}
    by_key: dict[str, object] = {}
    t0 = time.perf_counter()
    try:
        from fgnav.campaign.run import execute_run

        def submit(job):
            attempts[job.name] = attempts.get(job.name, 0) + 1
            fut = client.submit(execute_run, job, key=f"{job.name}-attempt{attempts[job.name]}", pure=False)
            by_key[fut.key] = job
            return fut

        pending = as_completed([submit(j) for j in todo])
        n_done = 0
        for fut in pending:
            job = by_key.pop(fut.key)
            if fut.status == "finished":
                write_run_file(out / "runs" / f"{job.name}.h5", fut.result())
                outcome.computed.append(job.index)
                n_done += 1
                if on_written is not None:
                    on_written(job.name)
            else:
                exc = fut.exception()
                message = _record_failure(out, job, attempts[job.name], exc, fut.traceback())
                if attempts[job.name] < ATTEMPTS:
                    _say(progress, f"{job.name} failed ({message}); retrying")
                    pending.add(submit(job))
                else:
                    outcome.failed[job.name] = message
                    _say(progress, f"{job.name} failed twice ({message}): see {out / 'failures' / job.name}.txt")
            fut.release()
            elapsed = time.perf_counter() - t0
            finished = n_done + len(outcome.failed)
            _say(progress, f"{n_done}/{len(todo)} runs done, {n_done / elapsed * 60:.1f} runs/min, "
                           f"{_eta(finished, len(todo), elapsed)}, {len(outcome.failed)} failed")
    except KeyboardInterrupt:
        _say(progress, f"interrupted: {len(outcome.computed)} runs written now, "
                       f"{len(outcome.skipped)} before; the same command resumes")
        raise CampaignInterrupted(str(out)) from None
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    outcome.wall_time_s = time.perf_counter() - start
    return outcome
