"""One campaign run: simulate, estimate with every method, evaluate, and reduce to a small result.

:func:`execute_run` is what a Dask worker computes: a pure function of its :class:`RunJob` (the run's
scenario text already drawn, its seed, the methods and the navigation configuration). It works in a private
temporary folder and returns the result to the client, which writes it (workers need no shared disk). The
result holds, per method, the error and predicted-sigma series on the campaign's common time grid, the NEES
series, the per-window figures of :func:`fgnav.evaluate.metrics.evaluate_estimate`, the detections and the
wall time. :func:`write_run_file` / :func:`read_run_file` store it as one small HDF5 file.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgnav.atomic import replacing
from fgnav.errors import FgnavInputError

#: Series kept per method on the grid: errors (J2000 components), 1-sigma (diagonal), NEES (3 dof each).
SERIES = ("err_pos", "err_vel", "err_att", "sig_pos", "sig_vel", "sig_att", "nees_pos", "nees_vel", "nees_att")
RUN_FORMAT = "fgnav-campaign-run"
#: Estimate epochs within this of a grid time are taken for it, s.
GRID_MATCH_TOL_S = 1e-3


@dataclass(frozen=True)
class RunJob:
    """Everything one run needs. ``case``: None for a campaign run, else the error-budget case; then
    ``nominal_text`` is the run's nominal scenario, whose sensor specifications the estimators see.
    ``keep_dir``: keep the run log and the estimate files there."""

    index: int
    scenario_text: str
    sim_seed: int
    draws: dict
    methods: tuple[str, ...]
    config: object
    grid_s: float
    case: str | None = None
    nominal_text: str | None = None
    keep_dir: str | None = None

    @property
    def name(self) -> str:
        """File stem of the run: ``run_00037`` or ``run_00037_gyro_bias``."""
        return f"run_{self.index:05d}" + (f"_{self.case}" if self.case else "")


def _simulate(text: str, folder: Path, seed: int):
    from fgnav.config import load_scenario
    from fgnav.sim import build_runlog

    path = folder / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return build_runlog(load_scenario(path), seed=seed)[0]


def grid_series(err, grid: np.ndarray) -> dict[str, np.ndarray]:
    """The errors, sigmas and NEES of :class:`fgnav.evaluate.metrics.NavErrors` on ``grid`` (NaN where no
    estimate epoch lies within :data:`GRID_MATCH_TOL_S`)."""
    from fgnav.evaluate.metrics import match_times, nees_samples

    i_err, i_grid = match_times(err.t, grid, GRID_MATCH_TOL_S)
    cb = err.cov_blocks
    values = {"err_pos": err.dr_eci, "err_vel": err.dv_eci, "err_att": err.datt, "sig_pos": err.sigma_r,
              "sig_vel": err.sigma_v, "sig_att": err.sigma_att, "nees_pos": nees_samples(err.dr_eci, cb["pos"]),
              "nees_vel": nees_samples(err.dv_eci, cb["vel"]), "nees_att": nees_samples(err.datt, cb["att"])}
    out = {}
    for name, v in values.items():
        full = np.full((grid.size, *v.shape[1:]), np.nan)
        full[i_grid] = v[i_err]
        out[name] = full
    return out


def execute_run(job: RunJob) -> dict:
    """Simulate, estimate and evaluate one run; returns ``{"attrs": {...}, "grid_t": (G,), "methods":
    {method: {"series": {...}, "metrics": {...}}}}`` (see the module docstring)."""
    from fgnav.campaign.budget import with_nominal_knowledge
    from fgnav.evaluate.detections import detection_summary
    from fgnav.evaluate.metrics import evaluate_estimate
    from fgnav.methods import free_fall_log, plan_runs, run_estimates
    from fgnav.navconfig import as_nav_config
    from fgnav.runlog import write_runlog

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fgnav-run-") as tmp:
        folder = Path(job.keep_dir) / job.name if job.keep_dir else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log = _simulate(job.scenario_text, folder, job.sim_seed)
        if job.nominal_text is not None:
            nominal_dir = Path(tmp) / "nominal"
            nominal_dir.mkdir()
            with_nominal_knowledge(log, _simulate(job.nominal_text, nominal_dir, job.sim_seed))
        runlog_path = write_runlog(folder / "runlog.h5", log)
        sim_s = time.perf_counter() - start
        duration = float(log.duration_s)
        grid = np.arange(0.0, duration + 0.5 * job.grid_s, job.grid_s)
        grid = grid[grid <= duration + 1e-9]
        methods: dict = {}
        gaps: dict = {}
        config = as_nav_config(job.config)
        # runs that can share a pass do (fgnav.methods.SHARED_RUNS), on a strapdown log
        for run, wanted in plan_runs(list(job.methods), None if free_fall_log(runlog_path) else config).items():
            ests = run_estimates(run, runlog_path, config)
            for method in wanted:
                est = ests[method]
                metrics, err, win = evaluate_estimate(log, est, str(runlog_path), method)
                gaps = {"gnss_gaps": [list(iv) for iv in win.gnss_gaps],
                        "star_gaps": [list(iv) for iv in win.star_gaps]}
                metrics["detections"] = detection_summary(log, est)
                methods[method] = {"series": grid_series(err, grid), "metrics": metrics}
                if job.keep_dir:
                    from fgnav.estimate import write_estimate

                    write_estimate(folder / f"est_{method}.h5", est)
    methods = {m: methods[m] for m in job.methods}
    attrs = {"index": job.index, "case": job.case or "", "sim_seed": job.sim_seed, "draws": job.draws,
             "methods": list(job.methods), "wall_time_s": time.perf_counter() - start, "simulate_s": sim_s,
             "host": socket.gethostname(), "pid": os.getpid(), "duration_s": duration, **gaps}
    return {"attrs": attrs, "grid_t": grid, "methods": methods}


def write_run_file(path: str | os.PathLike, result: dict) -> Path:
    """Write one run's result atomically (HDF5: root attributes, ``grid_t``, one group per method with its
    series and its metrics as JSON)."""
    import h5py

    from fgnav.evaluate.metrics import _jsonable

    path = Path(path)
    with replacing(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            h5.attrs["format"] = RUN_FORMAT
            h5.attrs["run"] = json.dumps(_jsonable(result["attrs"]))
            h5.create_dataset("grid_t", data=result["grid_t"])
            for method, res in result["methods"].items():
                g = h5.create_group(method)
                for name in SERIES:
                    g.create_dataset(name, data=res["series"][name], compression="gzip", compression_opts=4)
                g.attrs["metrics"] = json.dumps(_jsonable(res["metrics"]))
    return path


def read_run_file(path: str | os.PathLike) -> dict:
    """One run's result as :func:`execute_run` returned it; FgnavInputError naming the file if it is not one."""
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as h5:
            fmt = h5.attrs.get("format")
            fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
            if fmt != RUN_FORMAT:
                raise FgnavInputError(f"{path}: root attribute 'format' is {fmt!r}, expected {RUN_FORMAT!r}")
            attrs = json.loads(h5.attrs["run"])
            order = [m for m in attrs.get("methods", []) if m in h5] or [m for m in h5 if m != "grid_t"]
            methods = {m: {"series": {n: h5[m][n][()] for n in SERIES}, "metrics": json.loads(h5[m].attrs["metrics"])}
                       for m in order}  # in the campaign's order (HDF5 lists groups by name)
            return {"attrs": attrs, "grid_t": h5["grid_t"][()], "methods": methods}
    except (OSError, KeyError) as exc:
        raise FgnavInputError(f"{path}: not a readable campaign run file ({exc})") from None
