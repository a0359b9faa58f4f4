"""The estimator registry: one :class:`MethodSpec` per method name, and the functions that run them.

A method is what the evaluation compares (one estimate file). Some methods come out of the same run: the
``isam2`` run yields the final smoothed trajectory (``isam2``) and the estimate available at each time
(``isam2-online``); the ``ekf-rts`` run yields the filter (``ekf``) on the way. Every run returns
``{method: Estimate}``. Options come from a navigation configuration (:mod:`fgnav.navconfig`): a method
reads the sections listed in its spec, and the resolved options are written into every estimate's
attribute ``options`` (JSON, per section).

Each estimator family is called from one small adapter below; nothing else in fgnav calls the estimators.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, write_estimate
from fgnav.navconfig import NavConfig, as_nav_config, section_keys
from fgnav.threads import one_blas_thread

#: An adapter: (spec, run-log path, configuration, progress, live logger) -> {method: Estimate}.
Runner = Callable[["MethodSpec", str, NavConfig, bool, object], dict[str, Estimate]]


@dataclass(frozen=True)
class MethodSpec:
    """One estimation method.

    name: the method (estimate file ``est_<name>.h5``). runner: the adapter of its estimator family.
    sections: the configuration sections it reads (their dataclasses: :func:`fgnav.navconfig.section_class`).
    online: its run produces an estimate at each step while it runs, so it can feed a live viewer.
    cost: relative run time (the longest runs start first). produced_by: the method whose run yields it.
    yields: the methods one run of it produces (runs only). use_star_vectors: the star tracker coupled by its
    star directions (/star_vectors) instead of its quaternion. run_only: a run that is no method of its own: it
    yields the methods of several runs from one pass (:data:`SHARED_RUNS`).
    """

    name: str
    runner: Runner
    sections: tuple[str, ...]
    online: bool
    cost: int
    produced_by: str
    yields: tuple[str, ...] = ()
    use_star_vectors: bool = False
    free_fall_sections: tuple[str, ...] = ()
    run_only: bool = False

    def sections_for(self, runlog_path: str) -> tuple[str, ...]:
        """The sections a run on this log reads: ``free_fall_sections`` for a log flown on orbit dynamics."""
        return self.free_fall_sections if self.free_fall_sections and free_fall_log(runlog_path) else self.sections

    def options(self, config: NavConfig) -> dict[str, object]:
        """The options dataclass of every section this method reads, as configured."""
        return {section: config.options(section) for section in self.sections}


def free_fall_log(runlog_path: str | os.PathLike) -> bool:
    """True for a log the estimators fly on orbit dynamics: GNSS observation records and no IMU."""
    from fgnav.runlog import has_group

    return has_group(runlog_path, "obs") and not has_group(runlog_path, "imu")


def _refuse_onlinefree_fall_log(spec: MethodSpec, runlog_path: str) -> None:
    raise FgnavInputError(f"{runlog_path} has GNSS observations and no IMU: method {spec.name} needs a star "
                          f"tracker; use spp, ekf, ekf-rts, batch, isam2, isam2-online or fixedlag")


def _run_ekf(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool, live) -> dict[str, Estimate]:
    if free_fall_log(runlog_path):
        from fgnav.baselines.ekf.orbit_filter import run_orbit_ekf

        if spec.use_star_vectors:
            _refuse_onlinefree_fall_log(spec, runlog_path)
        if live is not None:
            live.close()
        return run_orbit_ekf(runlog_path, config.options("ekf"), config.options("orbit"), config.options("spp"),
                             config.options("phase"), config.options("arcs"), rts="ekf-rts" in spec.yields)
    from fgnav.baselines.ekf import run_ekf

    return run_ekf(runlog_path, config.options("ekf"), rts="ekf-rts" in spec.yields, progress=progress, live=live)


def _run_ekf_robust(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool,
                    live) -> dict[str, Estimate]:
    if free_fall_log(runlog_path):
        raise FgnavInputError(f"{runlog_path} has GNSS observations and no IMU: method {spec.name} is the IMU-coupled "
                              f"filter; use ekf or ekf-rts")
    from fgnav.baselines.ekf import run_ekf

    return run_ekf(runlog_path, config.options("ekf_robust"), rts="ekf-robust-rts" in spec.yields,
                   progress=progress, live=live, method="ekf-robust")


def _run_batch(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool, live) -> dict[str, Estimate]:
    if free_fall_log(runlog_path):
        from fgnav.smoother.orbit_batch import run_orbit_batch

        if spec.use_star_vectors:
            _refuse_onlinefree_fall_log(spec, runlog_path)
        return run_orbit_batch(runlog_path, config.options("orbit"), config.options("smoother"),
                               config.options("spp"), config.options("phase"), config.options("arcs"))
    from fgnav.smoother import run_batch

    return run_batch(runlog_path, config.options("smoother"), progress=progress, live=live)


def _run_spp(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool, live) -> dict[str, Estimate]:
    from fgnav.gnssobs.spp_method import run_spp

    return run_spp(runlog_path, config.options("spp"), config.options("orbit"))


def _run_incremental(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool,
                     live) -> dict[str, Estimate]:
    if free_fall_log(runlog_path):
        from fgnav.smoother.orbit_incremental import run_orbit_fixedlag, run_orbit_isam2

        if live is not None:
            live.close()
        if "isam2" in spec.sections:
            return run_orbit_isam2(runlog_path, config.options("orbit"), config.options("isam2"),
                                   config.options("spp"), config.options("phase"), config.options("arcs"))
        return run_orbit_fixedlag(runlog_path, config.options("orbit"), config.options("fixedlag"),
                                  config.options("spp"), config.options("phase"), config.options("arcs"))
    from fgnav.smoother import run_fixedlag, run_isam2

    if "isam2" in spec.sections:
        return run_isam2(runlog_path, config.options("smoother"), config.options("isam2"), progress=progress,
                         live=live)
    return run_fixedlag(runlog_path, config.options("smoother"), config.options("fixedlag"), progress=progress,
                        live=live)


def _run_isam2_and_fixedlag(spec: MethodSpec, runlog_path: str, config: NavConfig, progress: bool,
                            live) -> dict[str, Estimate]:
    if live is not None:
        live.close()
    if free_fall_log(runlog_path):
        out = _run_incremental(REGISTRY["isam2"], runlog_path, config, progress, None)
        out.update(_run_incremental(REGISTRY["fixedlag"], runlog_path, config, progress, None))
        return out
    from fgnav.smoother.incremental_pair import run_isam2_and_fixedlag

    return run_isam2_and_fixedlag(runlog_path, config.options("smoother"), config.options("isam2"),
                                  config.options("fixedlag"), progress=progress)


#: A log without an IMU and with GNSS observations is flown on orbit dynamics: the free-fall estimators read
#: ``[orbit]``, ``[spp]`` (screening), ``[phase]`` and ``[arcs]`` (carrier phase) beside their own section.
_FREE_FALL = ("orbit", "spp", "phase", "arcs")
_EKF = ("ekf",)
_EKF_ROBUST = ("ekf_robust",)
_ISAM2 = ("smoother", "isam2")

#: Every method, by name.
REGISTRY: dict[str, MethodSpec] = {spec.name: spec for spec in (
    MethodSpec("ekf", _run_ekf, _EKF, online=True, cost=1, produced_by="ekf", yields=("ekf",),
               free_fall_sections=_EKF + _FREE_FALL),
    MethodSpec("ekf-rts", _run_ekf, _EKF, online=True, cost=2, produced_by="ekf-rts", yields=("ekf", "ekf-rts"),
               free_fall_sections=_EKF + _FREE_FALL),
    MethodSpec("batch", _run_batch, ("smoother",), online=False, cost=3, produced_by="batch", yields=("batch",),
               free_fall_sections=("smoother",) + _FREE_FALL),
    MethodSpec("isam2", _run_incremental, _ISAM2, online=True, cost=5, produced_by="isam2",
               yields=("isam2", "isam2-online"), free_fall_sections=("isam2",) + _FREE_FALL),
    MethodSpec("isam2-online", _run_incremental, _ISAM2, online=True, cost=5, produced_by="isam2",
               free_fall_sections=("isam2",) + _FREE_FALL),
    MethodSpec("fixedlag", _run_incremental, ("smoother", "fixedlag"), online=True, cost=4, produced_by="fixedlag",
               yields=("fixedlag",), free_fall_sections=("fixedlag",) + _FREE_FALL),
    MethodSpec("ekf-starvec", _run_ekf, _EKF, online=True, cost=1, produced_by="ekf-starvec",
               yields=("ekf-starvec",), use_star_vectors=True),
    MethodSpec("batch-starvec", _run_batch, ("smoother",), online=False, cost=3, produced_by="batch-starvec",
               yields=("batch-starvec",), use_star_vectors=True),
    MethodSpec("ekf-robust", _run_ekf_robust, _EKF_ROBUST, online=True, cost=1, produced_by="ekf-robust",
               yields=("ekf-robust",)),
    MethodSpec("ekf-robust-rts", _run_ekf_robust, _EKF_ROBUST, online=True, cost=2, produced_by="ekf-robust-rts",
               yields=("ekf-robust", "ekf-robust-rts")),
    MethodSpec("spp", _run_spp, _FREE_FALL, online=False, cost=1, produced_by="spp", yields=("spp",),
               free_fall_sections=_FREE_FALL),
)}

#: Runs that one pass can do together when their options allow it: {(runs): the shared run}. ``isam2`` and
#: ``fixedlag`` add the same factors at every keyframe (:mod:`fgnav.smoother.incremental_pair`). A shared run is
#: no method of its own (not in :data:`REGISTRY`).
SHARED_RUNS: dict[tuple[str, ...], MethodSpec] = {
    ("isam2", "fixedlag"): MethodSpec(
        "isam2+fixedlag", _run_isam2_and_fixedlag, ("smoother", "isam2", "fixedlag"), online=False, cost=6,
        produced_by="isam2+fixedlag", yields=("isam2", "isam2-online", "fixedlag"),
        free_fall_sections=("isam2", "fixedlag") + _FREE_FALL, run_only=True),
}
_SHARED_BY_NAME = {spec.name: spec for spec in SHARED_RUNS.values()}

#: The methods of ``fgnav compare`` by default (the paper's comparison).
DEFAULT_METHODS = ("ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag")
#: The default methods for a log flown on orbit dynamics (GNSS observations, no IMU).
DEFAULT_FREE_FALL_METHODS = ("spp", "ekf", "ekf-rts", "batch", "isam2", "isam2-online", "fixedlag")


def method_spec(name: str) -> MethodSpec:
    """The spec of a method; FgnavInputError listing the valid names otherwise."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise FgnavInputError(f"unknown method {name!r}; valid: {', '.join(REGISTRY)}") from None


def run_spec(name: str) -> MethodSpec:
    """The spec of the run ``name``: a run of :data:`SHARED_RUNS`, or the run that produces method ``name``."""
    if name in _SHARED_BY_NAME:
        return _SHARED_BY_NAME[name]
    return method_spec(method_spec(name).produced_by)


def _can_share(runs: tuple[str, ...], config: NavConfig) -> bool:
    if runs == ("isam2", "fixedlag"):
        from fgnav.smoother.incremental_pair import shares_pass

        return shares_pass(config.options("smoother"), config.options("isam2"), config.options("fixedlag"))
    return False


def plan_runs(methods: list[str] | tuple[str, ...], config: NavConfig | None = None) -> dict[str, list[str]]:
    """The fewest runs that produce ``methods``: {run: [requested methods it yields]}, longest run first.

    A method comes from the largest requested run that yields it (``ekf`` with ``ekf-rts`` requested comes
    from the ``ekf-rts`` run), else from its own producer. With ``config`` (a strapdown run log's), runs of
    :data:`SHARED_RUNS` that its options let share a pass become that one run."""
    specs = [method_spec(m) for m in methods]
    producers = list(dict.fromkeys(spec.produced_by for spec in specs))
    runs: dict[str, list[str]] = {}
    for spec in specs:
        candidates = [p for p in producers if spec.name in REGISTRY[p].yields]
        run = max(candidates, key=lambda p: len(REGISTRY[p].yields))
        runs.setdefault(run, []).append(spec.name)
    if config is not None:
        for group, shared in SHARED_RUNS.items():
            if all(r in runs for r in group) and _can_share(group, config):
                runs[shared.name] = [m for r in group for m in runs.pop(r)]
    return dict(sorted(runs.items(), key=lambda kv: -run_spec(kv[0]).cost))


def with_option(name: str, config: NavConfig, option: str, value, label: str | None = None) -> NavConfig:
    """``config`` with ``option`` set for method ``name``, in the one section of the method that has the field.

    An option that no section of the method has is refused (``--lag`` for ``batch``), naming ``label`` (what
    the user called the option, default its field name), the method and the sections that do have it."""
    from fgnav.navconfig import SECTION_CLASSES

    spec = method_spec(name)
    label = label or option
    owners = [s for s in spec.sections if option in section_keys(s)]
    if not owners:
        elsewhere = [f"[{s}]" for s in SECTION_CLASSES if option in section_keys(s)]
        where = f"; {option} is an option of {', '.join(elsewhere)}" if elsewhere else ""
        raise FgnavInputError(f"{label} does not apply to method {name} (it reads "
                              f"{', '.join(f'[{s}]' for s in spec.sections)}){where}")
    if len(owners) > 1:
        raise FgnavInputError(f"{label}: {option} is in {' and '.join(f'[{s}]' for s in owners)} of method "
                              f"{name}; set it in a configuration file")
    return config.with_values(owners[0], {option: value}, label)


def _method_config(spec: MethodSpec, config: NavConfig) -> NavConfig:
    if not spec.use_star_vectors:
        return config
    return with_option(spec.name, config, "use_star_vectors", True, f"method {spec.name}")


def run_estimates(name: str, runlog_path: str | os.PathLike, config: NavConfig | str | os.PathLike | None = None,
                  *, progress: bool = False, live=None) -> dict[str, Estimate]:
    """Run the run that produces method ``name`` (or the shared run ``name``, :data:`SHARED_RUNS`) on a run log;
    returns every estimate it yields.

    ``config``: a loaded :class:`NavConfig`, a navigation TOML path, or None (every default). Each estimate
    gets the attributes ``options`` (JSON of the resolved options of the sections the method read) and
    ``nav_config`` (where they came from)."""
    spec = run_spec(name)
    cfg = _method_config(spec, as_nav_config(config))
    path = str(runlog_path)
    start = time.perf_counter()
    # one BLAS thread for the strapdown estimators, two for the free-fall orbit ones (fgnav.threads)
    with contextlib.nullcontext() if free_fall_log(path) else one_blas_thread():
        ests = spec.runner(spec, path, cfg, progress, live)
    if spec.use_star_vectors:
        (est,) = ests.values()
        est.method = spec.name
        ests = {spec.name: est}
    wall = time.perf_counter() - start
    for est in ests.values():
        est.run_log = est.run_log or path
        if est.wall_time_s != est.wall_time_s:  # NaN: the estimator did not time itself
            est.wall_time_s = wall
        # each estimate's own sections (a shared run reads those of all its methods)
        own = REGISTRY[est.method] if est.method in REGISTRY else spec
        est.attrs["options"] = cfg.resolved_json(own.sections_for(path))
        est.attrs["nav_config"] = cfg.source
    return ests


def run_method(name: str, runlog_path: str | os.PathLike, out_path: str | os.PathLike,
               config: NavConfig | str | os.PathLike | None = None, *, progress: bool = False, live=None,
               **overrides) -> Path:
    """Run one method on a run log and write its estimate file atomically; returns the path.

    ``overrides``: option values by field name (``lag_s=30.0``) on top of ``config``, refused where the
    method has no such option."""
    cfg = as_nav_config(config)
    for option, value in overrides.items():
        cfg = with_option(name, cfg, option, value)
    est = run_estimates(name, runlog_path, cfg, progress=progress, live=live)[name]
    return write_estimate(out_path, est)
