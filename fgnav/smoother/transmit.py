"""Satellite transmit states of the incremental smoothers' GNSS rows, solved ahead for blocks of keyframes."""

from __future__ import annotations

import numpy as np

from fgnav.smoother.graph import Problem
from fgnav.smoother.state import State

__all__ = ["TransmitStateCache"]


class TransmitStateCache:
    """Transmit states of the GNSS rows of upcoming keyframes, solved for blocks in one vectorised call
    (the light time from the satellites at t_rx - 75 ms, which :meth:`Problem.row_transmit_states` evaluates
    once for every row).

    The receiver positions of a block are extrapolated from keyframe k's prediction by the Taylor series
    r + v s + g s^2/2 + (G v) s^3/6 (gravity g and gradient G of the estimator model; neglected snap
    ~w^4 r s^4/24 < 0.1 m for s < 20 s). A keyframe's cached rows are used while its own predicted antenna
    position is within ``tol_m`` of the one they were solved for (the light time then moves the satellite
    by at most |v_sat| tol_m / c = 3e-5 m for 2 m); otherwise the block is solved again from that keyframe
    (after every large correction, e.g. GPS back after an outage). ``rows_by_key[k]``: indices into the
    used GNSS rows (``Problem.gnss_used``) of keyframe k."""

    def __init__(self, problem: Problem, rows_by_key: list[np.ndarray], block: int = 20, tol_m: float = 2.0):
        self.problem = problem
        self.rows_by_key = rows_by_key
        self.block = block
        self.tol_m = tol_m
        self.cached: dict[int, tuple[np.ndarray, object]] = {}  # keyframe -> (antenna position used, states)
        self.used = problem.gnss_used

    def states(self, k: int, state: State):
        """TransmitStates of the rows of keyframe k for ``state``'s predicted antenna position."""
        pb = self.problem
        lever = pb.gnss.lever_arm_b
        r_ant = state.path.r[k] + state.path.rot[k] @ lever
        hit = self.cached.get(k)
        if hit is not None and np.linalg.norm(hit[0] - r_ant) <= self.tol_m:
            return hit[1]
        t_key = pb.t_key
        ks = [j for j in range(k, min(k + self.block, len(t_key))) if len(self.rows_by_key[j])]
        s = (t_key[ks] - t_key[k])[:, None]
        r, v = state.path.r[k], state.path.v[k]
        g, grad = pb.gravity.accel_and_gradient(r)
        r_blk = r + v * s + 0.5 * np.asarray(g) * s**2 + (np.asarray(grad) @ v) * s**3 / 6.0
        r_ant_blk = r_blk + state.path.rot[k] @ lever
        r_ant_blk[0] = r_ant
        counts = [len(self.rows_by_key[j]) for j in ks]
        idx = self.used[np.concatenate([self.rows_by_key[j] for j in ks])]
        sats = pb.row_transmit_states(idx, np.repeat(r_ant_blk, counts, axis=0))
        self.cached = {}
        start = 0
        for j, r_j, n in zip(ks, r_ant_blk, counts, strict=True):
            self.cached[j] = (r_j, _rows_of(sats, slice(start, start + n)))
            start += n
        return self.cached[k][1]


def _rows_of(sats, rows: slice):
    """The transmit states of a slice of rows (``TransmitStates.subset``, or any namespace of row arrays)."""
    if hasattr(sats, "subset"):
        return sats.subset(rows)
    return type(sats)(**{name: np.asarray(val)[rows] for name, val in vars(sats).items()})
