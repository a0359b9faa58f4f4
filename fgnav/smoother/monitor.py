"""Per-measurement monitor of a smoother solution: post-fit residuals, NIS, the weight the estimator applied
and the status of every measurement, and per-keyframe counts.

A pseudorange in the graph under a robust loss gets the loss's weight at its final whitened residual
e = (measured - predicted) / sigma: Huber w = min(1, k / |e|), Cauchy w = 1 / (1 + (e / k)^2) (GTSAM's
``mEstimator.weight``); without a loss w = 1. A weight below ``REJECT_WEIGHT`` marks it DOWNWEIGHTED and
counts it in ``n_gnss_rejected``; rows it did not put in the graph (off the keyframes, not finite) are
UNUSED, with weight 0; rows the incremental smoothers' online gate left out (``Problem.pseudorange_gated``,
their rates in ``Problem.rate_excluded``) are GATED, with weight 0. Star attitudes and directions under
``star_robust`` get that loss's weight at their whitened residual norm sqrt(NIS). With ``robust = "gnc"`` every
pseudorange and star row gets the weight GNC finally gave it (0 or 1: truncated least squares) instead.
"""

from __future__ import annotations

import numpy as np

from fgnav.attitude import rotmat_to_quat, rotmat_to_rotvec
from fgnav.estimate import REJECT_WEIGHT, MeasKind, MeasStatus
from fgnav.smoother.factors import C_LIGHT
from fgnav.smoother.graph import Problem
from fgnav.smoother.measurement_factors import robust_loss
from fgnav.smoother.state import State

__all__ = ["measurement_monitor", "robust_weights"]


def robust_weights(whitened: np.ndarray, kind: str | None, k: float) -> np.ndarray:
    """Weight the robust loss ``kind`` (None, "huber", "cauchy"; threshold k) applies at whitened residuals."""
    loss = robust_loss(kind, k)
    if loss is None:
        return np.ones(len(whitened))
    return np.array([loss.weight(float(e)) for e in whitened])


class _Rows:
    """Monitor rows collected by measurement kind, concatenated at the end."""

    def __init__(self) -> None:
        self.columns: dict[str, list] = {name: [] for name in ("t", "prn", "kind", "status", "nis", "residual",
                                                               "weight")}

    def add(self, t, prn, kind: MeasKind, status, nis, residual, weight) -> None:
        for name, val in zip(self.columns, (t, prn, np.full(len(t), int(kind)), status, nis, residual, weight),
                             strict=True):
            self.columns[name].append(np.asarray(val))

    def arrays(self) -> dict[str, np.ndarray]:
        if not self.columns["t"]:
            return {}
        out = {f"meas_{name}": np.concatenate(vals) for name, vals in self.columns.items()}
        for name in ("meas_prn", "meas_kind", "meas_status"):
            out[name] = out[name].astype(int)
        return out


def _status(used: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """USED, DOWNWEIGHTED (weight below REJECT_WEIGHT) or UNUSED (not in the graph) per row."""
    return np.where(~used, int(MeasStatus.UNUSED),
                    np.where(weight < REJECT_WEIGHT, int(MeasStatus.DOWNWEIGHTED), int(MeasStatus.USED)))


def _gnss_rows(problem: Problem, state: State, rows: _Rows, n_used: np.ndarray, n_rej: np.ndarray,
               gnc: dict | None) -> None:
    g = problem.gnss
    opt = problem.options
    used = g.used
    status = np.full(len(g), int(MeasStatus.UNUSED))
    weight = np.zeros(len(g))
    res_rho = np.full(len(g), np.nan)
    res_rate = np.full(len(g), np.nan)
    if used.any():
        k = g.k[used]
        rho, rate = problem.gnss_model.predict(problem.antenna_positions(state, k), state.path.v[k],
                                               state.clock_bias_s[k] * C_LIGHT, state.clock_drift[k] * C_LIGHT,
                                               problem.sat_states(state))
        res_rho[used] = g.pseudorange[used] - rho
        res_rate[used] = g.pseudorange_rate[used] - rate
        weight[used] = (gnc["pseudorange"] if gnc is not None
                        else robust_weights(res_rho[used] / g.pseudorange_sigma, opt.robust, opt.robust_k))
        status[used] = np.where(weight[used] < REJECT_WEIGHT, int(MeasStatus.DOWNWEIGHTED), int(MeasStatus.USED))
        gated = used & problem.pseudorange_gated
        status[gated] = int(MeasStatus.GATED)
        weight[gated] = 0.0
    np.add.at(n_used, g.k[status == int(MeasStatus.USED)], 1)
    np.add.at(n_rej, g.k[status == int(MeasStatus.DOWNWEIGHTED)], 1)
    rows.add(g.t, g.prn, MeasKind.PSEUDORANGE, status, (res_rho / g.pseudorange_sigma) ** 2, res_rho, weight)
    rate_used = used & np.isfinite(g.pseudorange_rate) & opt.use_pseudorange_rate
    excluded = rate_used & problem.rate_excluded
    rate_status = np.where(excluded, int(MeasStatus.GATED),
                           np.where(rate_used, int(MeasStatus.USED), int(MeasStatus.UNUSED)))
    rows.add(g.t, g.prn, MeasKind.PSEUDORANGE_RATE, rate_status,
             (res_rate / g.pseudorange_rate_sigma) ** 2, res_rate, (rate_used & ~excluded).astype(float))


def _star_weights(problem: Problem, kind: str, nis: np.ndarray, gnc: dict | None) -> np.ndarray:
    """Weight of each star row: GNC's, else the star loss's at the whitened norm sqrt(NIS), else 1."""
    if gnc is not None and kind in gnc:
        return gnc[kind]
    opt = problem.options
    return robust_weights(np.sqrt(nis), opt.star_robust, opt.star_robust_k)


def measurement_monitor(problem: Problem, state: State, gnc: dict | None = None) -> dict[str, np.ndarray]:
    """Post-fit residuals, NIS, applied weight and status of every measurement at ``state``, and per-keyframe
    counts (GNSS pseudoranges used and rejected, star frames used and rejected). ``gnc``: the GNC weights of
    the batch solve by kind ("pseudorange" over the used GNSS rows, "star", "star_vector" over their rows)."""
    n_key = len(problem.t_key)
    rows = _Rows()
    n_used = np.zeros(n_key, dtype=int)
    n_rej = np.zeros(n_key, dtype=int)
    star_used = np.zeros(n_key, dtype=int)
    star_rej = np.zeros(n_key, dtype=int)
    if problem.gnss is not None:
        _gnss_rows(problem, state, rows, n_used, n_rej, gnc)
    s = problem.star
    if s is not None:
        e = rotmat_to_rotvec(np.einsum("nji,njk->nik", s.rot, state.path.rot[s.k]))
        info = np.linalg.inv(s.cov_body)
        nis = np.einsum("ni,nij,nj->n", e, info, e) if s.per_frame_cov else np.einsum("ni,ij,nj->n", e, info, e)
        weight = _star_weights(problem, "star", nis, gnc) * s.used
        status = _status(s.used, weight)
        if s.gated is not None:
            status = np.where(s.gated, int(MeasStatus.GATED), status)
        rows.add(s.t, np.zeros(len(s.k), dtype=int), MeasKind.STAR, status, nis, np.linalg.norm(e, axis=1), weight)
        np.add.at(star_used, s.k[status == int(MeasStatus.USED)], 1)
        np.add.at(star_rej, s.k[status == int(MeasStatus.DOWNWEIGHTED)], 1)
    sv = problem.star_vectors
    if sv is not None:
        from fgnav.attitude_determination import star_vector_residual

        z, _ = star_vector_residual(rotmat_to_quat(state.path.rot[sv.k]), sv.catalog, sv.body)
        nis = np.sum(z**2, axis=1) / sv.sigma**2
        weight = _star_weights(problem, "star_vector", nis, gnc) * sv.used
        status = np.where(sv.gated, int(MeasStatus.GATED), _status(sv.used, weight))
        rows.add(sv.t, sv.hip, MeasKind.STAR_VECTOR, status, nis, np.linalg.norm(z, axis=1), weight)
        used_k = np.unique(sv.k[status == int(MeasStatus.USED)])
        star_used[used_k] = np.maximum(star_used[used_k], 1)
    out = {"t": problem.t_key.copy(), "n_gnss_used": n_used, "n_gnss_rejected": n_rej, "star_used": star_used}
    if problem.options.star_robust is not None or gnc is not None:
        out["n_star_rejected"] = star_rej
    out.update(rows.arrays())
    return out
