"""Shared test helpers: the paper scenarios cut to short runs, and estimate errors against truth."""

from pathlib import Path

import numpy as np

from fgnav import attitude as att
from fgnav.config import scenario_text_with

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def cut_scenario(tmp_path: Path, name: str, duration_s: float, outages=(), seed: int | None = None,
                 file_name: str = "short.toml") -> Path:
    """``scenarios/<name>.toml`` without its [[outage]] tables, cut to ``duration_s``, with ``outages`` (start, end)
    for GNSS and star tracker, and optionally another seed; written to ``tmp_path / file_name``."""
    overrides: dict[str, object] = {"run.duration_s": float(duration_s)}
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
