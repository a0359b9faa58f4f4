"""The estimator registry: method name -> the function that runs it on a run log.

Every estimator takes a run-log path and returns :class:`fgnav.estimate.Estimate` objects, so the CLI, the
comparison and future Monte Carlo campaigns call them the same way. ``isam2`` yields both the final smoothed
trajectory (``isam2``) and the estimate available at each time (``isam2-online``) from one run; ``ekf-rts``
yields the filter (``ekf``) on the way.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, write_estimate

METHODS = ("ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag", "ekf-starvec", "batch-starvec")

#: Which single run produces each method's estimate (methods sharing a run are computed once).
PRODUCER = {"ekf": "ekf", "ekf-rts": "ekf-rts", "batch": "batch", "isam2": "isam2", "isam2-online": "isam2",
            "fixedlag": "fixedlag", "ekf-starvec": "ekf-starvec", "batch-starvec": "batch-starvec"}

#: Variants coupling the star tracker by its star directions (/star_vectors, one update or factor per star)
#: instead of its quaternion: the same estimator with ``use_star_vectors=True``, under its own method name.
STAR_VECTOR_VARIANTS = {"ekf-starvec": "ekf", "batch-starvec": "batch"}


def _as_list(result) -> list[Estimate]:
    if isinstance(result, Estimate):
        return [result]
    return [e for e in result if e is not None]


def run_producer(producer: str, runlog_path: str | os.PathLike, progress: bool = False, **options) -> list[Estimate]:
    """Run one estimator; returns every estimate it yields (e.g. isam2 -> [isam2, isam2-online])."""
    path = str(runlog_path)
    start = time.perf_counter()
    if producer in STAR_VECTOR_VARIANTS:
        ests = run_producer(STAR_VECTOR_VARIANTS[producer], path, progress=progress,
                            **{**options, "use_star_vectors": True})
        for est in ests:
            est.method = producer
        return ests
    if producer in ("ekf", "ekf-rts"):
        from baselines.ekf import run_ekf

        result = _as_list(run_ekf(path, rts=producer == "ekf-rts", progress=progress, **options))
    elif producer == "batch":
        from fgnav.smoother import SmootherOptions, options_from_kwargs, run_batch

        live = options.pop("live", None)
        result = list(run_batch(path, *options_from_kwargs(options, SmootherOptions), progress=progress,
                                live=live).values())
    elif producer == "isam2":
        from fgnav.smoother import Isam2Options, SmootherOptions, options_from_kwargs, run_isam2

        live = options.pop("live", None)
        result = list(run_isam2(path, *options_from_kwargs(options, SmootherOptions, Isam2Options),
                                progress=progress, live=live).values())
    elif producer == "fixedlag":
        from fgnav.smoother import FixedLagOptions, SmootherOptions, options_from_kwargs, run_fixedlag

        live = options.pop("live", None)
        result = list(run_fixedlag(path, *options_from_kwargs(options, SmootherOptions, FixedLagOptions),
                                   progress=progress, live=live).values())
    else:
        raise FgnavInputError(f"unknown method {producer!r}; valid: {', '.join(METHODS)}")
    wall = time.perf_counter() - start
    for est in result:
        if not est.run_log:
            est.run_log = path
        if est.wall_time_s != est.wall_time_s:  # NaN: the estimator did not time itself
            est.wall_time_s = wall
    return result


def run_methods(methods: list[str], runlog_path: str | os.PathLike, progress: bool = False,
                **options) -> dict[str, Estimate]:
    """Run the requested methods, each producer once; returns {method: Estimate} for the requested ones."""
    for m in methods:
        if m not in METHODS:
            raise FgnavInputError(f"unknown method {m!r}; valid: {', '.join(METHODS)}")
    producers = []
    for m in methods:
        p = PRODUCER[m]
        if p == "ekf" and "ekf-rts" in methods:
            p = "ekf-rts"
        if p not in producers:
            producers.append(p)
    out: dict[str, Estimate] = {}
    for p in producers:
        for est in run_producer(p, runlog_path, progress=progress, **options.get(p, {})):
            if est.method in methods:
                out[est.method] = est
    missing = [m for m in methods if m not in out]
    if missing:
        raise RuntimeError(f"estimators did not produce {missing}")
    return out


def run_method(name: str, runlog_path: str | os.PathLike, out_path: str | os.PathLike, progress: bool = False,
               **options) -> Path:
    """Run one method on a run log and write its estimate file atomically; returns the path."""
    est = run_methods([name], runlog_path, progress=progress, **{PRODUCER[name]: options})[name]
    return write_estimate(out_path, est)
