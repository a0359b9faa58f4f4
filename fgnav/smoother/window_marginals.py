"""Marginal covariances of the oldest keyframes of a fixed-lag window, by one elimination that ends on them.

ISAM2 keeps the newest keyframe at the root of its Bayes tree, so the oldest keyframes are the deepest cliques,
and a marginal query there computes the separator marginal of every clique on the way up (GTSAM caches them
only until the next update): 13-16 ms for the first keyframe of a read-out block of the 60 s window.

Here the window's factors, linearised where ISAM2 holds them, are eliminated by QR newest keyframe first down to
the block (:meth:`gtsam.GaussianFactorGraph.eliminatePartialMultifrontal`). What is left is the joint marginal
factor of the block's variables, p(block | every measurement in the window) = N(., (A^T A)^-1) for its whitened
Jacobian A; its covariance is R^-1 R^-T from a dense QR of A (R upper triangular), never the normal equations
(the window's information matrix has condition ~1e12: squaring the Jacobian would lose the small directions).
The same covariances as ISAM2's queries to 3e-10 of their size: 10 ms per block of 10 keyframes of the 6000 s paper
run, against 16 ms.
"""

from __future__ import annotations

import gtsam
import numpy as np
from scipy.linalg import solve_triangular

from fgnav.smoother.factors import V, X
from fgnav.threads import one_blas_thread

__all__ = ["oldest_block_marginals"]


INDEX_BITS = 56  # gtsam.Symbol: the character in the top 8 bits of the 64-bit key, the index below


def oldest_block_marginals(isam: gtsam.ISAM2, block: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Pose (n,6,6) [rotation, translation] and velocity (n,3,3) marginal covariances of keyframes ``block``
    (the oldest of the window held by ``isam``).

    The block's poses and velocities are the last columns of its Jacobian, so their covariance is that of the
    trailing block R_t of R alone: R_t^-1 R_t^-T."""
    theta = isam.getLinearizationPoint()
    linear = isam.getFactorsUnsafe().linearize(theta)
    keys = np.array(theta.keys(), dtype=np.uint64)
    index = (keys & np.uint64((1 << INDEX_BITS) - 1)).astype(np.int64)
    in_block = np.isin(index, block)
    newest_first = np.argsort(-index, kind="stable")
    # every keyframe but the block's, newest first
    order = gtsam.Ordering(keys[newest_first][~in_block[newest_first]].tolist())
    _, rest = linear.eliminatePartialMultifrontal(order, gtsam.EliminateQR)
    dims = theta.dims()
    wanted = [X(j) for j in block] + [V(j) for j in block]
    wanted_set = set(wanted)
    others = [key for key in keys[in_block].tolist() if key not in wanted_set]
    block_keys = gtsam.Ordering(others + wanted)
    n_other = sum(dims[key] for key in others)
    m = len(block)
    n = n_other + 6 * m + 3 * m
    a, _ = rest.jacobian(block_keys)
    if a.shape[0] < n:  # ISAM2 could not have solved the window either
        raise ValueError(f"keyframes {block[0]}..{block[-1]}: the window leaves {a.shape[0]} rows on their {n} "
                         "dimensions (not determined)")
    with one_blas_thread():  # 10 ms per block with one thread, 27 ms with two (fgnav.threads)
        r_tail = np.linalg.qr(a, mode="r")[n_other:, n_other:]
        r_inv = solve_triangular(r_tail, np.eye(n - n_other))
    # only the diagonal blocks of cov = r_inv r_inv^T: each keyframe's rows of r_inv times their transpose
    rows_pose = r_inv[:6 * m].reshape(m, 6, -1)
    rows_vel = r_inv[6 * m:].reshape(m, 3, -1)
    pose = np.einsum("kic,kjc->kij", rows_pose, rows_pose)
    vel = np.einsum("kic,kjc->kij", rows_vel, rows_vel)
    return pose, vel
