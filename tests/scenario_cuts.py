"""Shared test helpers: the paper scenarios cut to short runs, and estimate errors against truth."""

from pathlib import Path

import numpy as np

from fgnav import attitude as att
from fgnav.config import scenario_text_with

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def cut_scenario(tmp_path: Path, name: str, duration_s: float, outages=(), seed: int | None = None,
                 file_name: str = "short.toml", overrides: dict | None = None) -> Path:
    """``scenarios/<name>.toml`` without its [[outage]] tables, cut to ``duration_s``, with ``outages`` (start, end)
    for GNSS and star tracker, optionally another seed and further ``overrides`` (``config.scenario_text_with``:
    ``"run.truth_step_s": 1.0``, ``"fault": [{...}]``); written to ``tmp_path / file_name``."""
    overrides = {"run.duration_s": float(duration_s), **(overrides or {})}
    if seed is not None:
        overrides["run.seed"] = int(seed)
    if outages:
        overrides["outage"] = [{"start_s": float(start), "end_s": float(end), "sensors": ["gnss", "star_tracker"]}
                               for start, end in outages]
    path = tmp_path / file_name
    path.write_text(scenario_text_with(SCENARIOS / f"{name}.toml", overrides, drop_tables=("outage",)))
    return path


def state_errors(est, log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and body-frame attitude errors (R_true = R_est Exp(dtheta)) at the estimate's times."""
    tr = log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    return est.r_eci - tr.r_eci[k], est.v_eci - tr.v_eci[k], att.attitude_error_body(tr.q_ib[k], est.q_ib)


def rms3(x: np.ndarray) -> float:
    """RMS of the norms of the rows of x (N, 3): a 3-D RMS error."""
    return float(np.sqrt(np.mean(np.sum(x**2, axis=1))))


def add_pseudorange_outliers(log, fraction: float, n_sigma: float, seed: int = 0) -> np.ndarray:
    """Add +-n_sigma pseudorange sigmas to a random ``fraction`` of the read log's pseudoranges; the faulty rows."""
    rng = np.random.default_rng(seed)
    g = log.gnss
    bad = rng.random(len(g.t)) < fraction
    size = n_sigma * float(g.spec.pseudorange_sigma) * rng.choice([-1.0, 1.0], len(g.t))
    g.pseudorange = g.pseudorange + np.where(bad, size, 0.0)
    return bad
