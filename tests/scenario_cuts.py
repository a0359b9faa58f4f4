"""Shared test helpers: the paper scenarios cut to short runs, and estimate errors against truth."""

from pathlib import Path

import numpy as np

from fgnav import attitude as att

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def cut_scenario(tmp_path: Path, name: str, duration_s: float, outages=(), seed: int | None = None,
                 file_name: str = "short.toml") -> Path:
    """``scenarios/<name>.toml`` without its [[outage]] tables, cut to ``duration_s``, with ``outages`` (start, end)
    for GNSS and star tracker, and optionally another seed; written to ``tmp_path / file_name``."""
    head, _, _ = (SCENARIOS / f"{name}.toml").read_text().partition("# Table 2")
    text = head.replace("duration_s = 6000.0", f"duration_s = {duration_s}")
    if seed is not None:
        text = text.replace("seed = 1", f"seed = {seed}")
    for start, end in outages:
        text += f'\n[[outage]]\nstart_s = {start}\nend_s = {end}\nsensors = ["gnss", "star_tracker"]\n'
    path = tmp_path / file_name
    path.write_text(text)
    return path


def state_errors(est, log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and body-frame attitude errors (R_true = R_est Exp(dtheta)) at the estimate's times."""
    tr = log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    return est.r_eci - tr.r_eci[k], est.v_eci - tr.v_eci[k], att.attitude_error_body(tr.q_ib[k], est.q_ib)


def effective_samples(x: np.ndarray) -> float:
    """N / (1 + 2 sum rho_k): effective number of independent samples of a correlated series (the sum of the
    sample autocorrelation up to its first negative value, the initial-positive-sequence estimate)."""
    y = x - x.mean()
    rho = np.correlate(y, y, "full")[len(y) - 1:] / (y @ y)
    stop = int(np.argmax(rho < 0)) if np.any(rho < 0) else len(rho)
    return len(y) / max(1.0, 1.0 + 2.0 * rho[1:stop].sum())
