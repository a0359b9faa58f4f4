"""Marginal covariances of recent keyframes from a square-root information filter along the keyframe chain.

A fixed-lag run that neither relinearises nor rebuilds a factor solves one linear least-squares problem, and each
keyframe step adds factors that reach only a few variables of the steps before it (here keyframe k-1's and the
pose and gravity variable of k-2, through the gravity tie). So the whitened Jacobian can be eliminated by QR in
the order the variables stop receiving factors, one step at a time: at step s the rows of the step's factors
are stacked under the triangle R_F of the variables still open (the frontier F), and a QR of

    [[R_F cols],        columns: [E_s | F_s]
     [A_s     ]]        E_s the variables no later factor reaches, F_s the new frontier

leaves the conditional R_E x_E + S_E x_F = d (kept for the last ``depth`` steps) and the new frontier's
triangle. That is the QR Bayes net of the whole problem in this order, and the newest frontier's R_F^-1 is the
square root of its marginal given every factor so far, exactly the marginal a fixed-lag window holds.

Going back down the kept conditionals gives the joint marginal of every variable eliminated there, by the
square-root recursion of :mod:`fgnav.smoother.tree_covariance` on a path:

    L_(E,F) = [[R_E^-1, -R_E^-1 S_E L_F],
               [0,       L_F           ]],      Sigma = L L^T,

the rows of the earlier frontier taken from it and compressed by a QR once they are wider than
``COMPRESS_WIDTH`` times their number. Runs of ``group_steps`` conditionals are composed into one map from the
frontier after them to the one before them, x_B = T x_F + C w, built once and used by every later pass that
crosses them whole. A step may hold several keyframes (the fixed-lag read-outs add two at a time). Per keyframe
this costs part of one small QR (about 90 x 66 for two keyframes) and per read-out one pass of small products over
the lag, against a linearisation and elimination of the whole window per read-out
(:mod:`fgnav.smoother.window_marginals`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import accumulate

import gtsam
import numpy as np
from scipy.linalg import lapack

from fgnav.smoother.tree_covariance import upper_mask

__all__ = ["ChainBroken", "SquareRootChain"]

#: the carried rows of a frontier's square root are compressed once they are this many times wider than tall
COMPRESS_WIDTH = 2
#: steps whose conditionals are composed into one frontier-to-frontier map for the read-outs that pass them
#: (by default)
GROUP_STEPS = 10


class ChainBroken(ValueError):
    """A step's factors reach a variable the chain has already eliminated (the problem is not a chain in the
    order given), or a step leaves a variable undetermined."""


@dataclass(frozen=True)
class _Conditional:
    """One step's eliminated variables given the frontier after it: x_E = -R_E^-1 S_E x_F + ..., with the rows
    of the frontier before the step in [E, F] order (``before``)."""

    eliminated: tuple[int, ...]
    offsets: dict[int, tuple[int, int]]  # key -> (first row, last row + 1) in [E, F]
    r_inv: np.ndarray  # R_E^-1, (n_E, n_E)
    r_inv_s: np.ndarray  # R_E^-1 S_E, (n_E, n_F)
    before: np.ndarray  # rows of [E, F] that make the frontier before the step, in its order
    step: int  # the step's number in the chain


@dataclass(frozen=True)
class _Transfer:
    """``group_steps`` steps composed: the frontier before the group is x_B = T x_F + C w (w ~ N(0, I)) for the
    frontier x_F after it; ``eliminated`` the keys its steps eliminate."""

    t: np.ndarray
    c: np.ndarray
    eliminated: frozenset[int]


def _triangle(a: np.ndarray, n: int) -> np.ndarray:
    """The upper triangle R (n, n) of a QR of the tall ``a`` (m >= n rows, n columns), zeros below it (LAPACK
    dgeqrf: numpy's ``qr`` costs twice as much on these small matrices)."""
    qr, _, _, info = lapack.dgeqrf(a)
    if info != 0:
        raise ChainBroken(f"a QR of the chain failed (LAPACK dgeqrf info {info})")
    return qr[:n] * upper_mask(n)


@dataclass(frozen=True)
class _Layout:
    """A step's columns: the keys eliminated and kept, the span of each eliminated key, the columns of the frontier
    before the step, and the order and columns of the step's Jacobian (``jacobian_columns`` None when they are all
    of them, in order)."""

    n_col: int
    n_e: int
    eliminated: tuple[int, ...]
    kept: tuple[int, ...]
    offsets: dict[int, tuple[int, int]]
    before: np.ndarray
    jacobian_keys: tuple[int, ...]
    jacobian_columns: np.ndarray | None


def _compressed(sqrt: np.ndarray) -> np.ndarray:
    """A square root of sqrt sqrt^T with at most ``COMPRESS_WIDTH`` times as many columns as rows: the triangle
    of a QR of its transpose once it is wider (M M^T = T^T T for M^T = Q T)."""
    rows = sqrt.shape[0]
    if sqrt.shape[1] > COMPRESS_WIDTH * rows:
        return _triangle(sqrt.T, rows).T
    return sqrt


class SquareRootChain:
    """Square-root information filter over a chain of linear steps, keeping the conditionals of the last
    ``depth`` steps for marginal queries (module docstring)."""

    def __init__(self, depth: int, group_steps: int = GROUP_STEPS) -> None:
        self.keys: tuple[int, ...] = ()
        self.dims: dict[int, int] = {}
        self.r = np.zeros((0, 0))
        self._done: set[int] = set()  # every key eliminated so far (no later step may reach one)
        self.conditionals: deque[_Conditional] = deque(maxlen=int(depth))
        self.group_steps = int(group_steps)
        self._transfers: dict[int, _Transfer] = {}  # by the number of the group's newest step
        self.n_steps = 0

    def add(self, linear: gtsam.GaussianFactorGraph, dims, keep) -> None:
        """Add one step's whitened linear factors ``linear`` (``dims``: the dimension of each of their keys), then
        eliminate every frontier variable not in ``keep`` (the variables later steps can still reach)."""
        step_keys = [int(key) for key in linear.keyVector()]
        reached = [key for key in step_keys if key in self._done]
        if reached:
            raise ChainBroken(f"a step reaches {gtsam.Symbol(reached[0]).string()}, which an earlier step "
                              "eliminated")
        for key in step_keys:
            if key not in self.dims:
                self.dims[key] = int(dims[key])
        lay = self._layout(step_keys, keep)
        a_step, _ = linear.jacobian(gtsam.Ordering(list(lay.jacobian_keys)))
        n_f, n_col, n_e = self.r.shape[0], lay.n_col, lay.n_e
        stacked = np.zeros((n_f + a_step.shape[0], n_col))
        if n_f:
            stacked[:n_f, lay.before] = self.r
        if lay.jacobian_columns is None:
            stacked[n_f:] = a_step  # every variable in the layout has rows of this step (the usual case)
        else:
            stacked[n_f:, lay.jacobian_columns] = a_step
        if stacked.shape[0] < n_col:
            raise ChainBroken(f"a step leaves {n_col} dimensions to {stacked.shape[0]} rows (not determined)")
        qr, _, _, info = lapack.dgeqrf(stacked)
        if info != 0:
            raise ChainBroken(f"a QR of the chain failed (LAPACK dgeqrf info {info})")
        # dtrtri inverts the upper triangle in place and keeps what lies below it: dgeqrf's reflectors, zeroed first
        r_inv, info = lapack.dtrtri(qr[:n_e, :n_e] * upper_mask(n_e), lower=0) if n_e else (np.zeros((0, 0)), 0)
        if info != 0 or not np.isfinite(r_inv.sum()):
            raise ChainBroken(f"a step's eliminated variables are not determined (LAPACK dtrtri info {info})")
        elim = lay.eliminated
        # R_E^-1 S_E: S_E lies above the diagonal; the frontier's triangle without dgeqrf's reflectors below it
        self.conditionals.append(_Conditional(elim, lay.offsets, r_inv, r_inv @ qr[:n_e, n_e:n_col], lay.before,
                                              self.n_steps))
        self.n_steps += 1
        oldest = self.conditionals[0].step
        for step in [step for step in self._transfers if step - self.group_steps + 1 < oldest]:
            del self._transfers[step]
        self.r = qr[n_e:n_col, n_e:n_col] * upper_mask(n_col - n_e)
        self.keys = lay.kept
        self._done.update(elim)
        for key in elim:
            del self.dims[key]

    def _layout(self, step_keys: list[int], keep) -> _Layout:
        """The column layout of a step, [eliminated | kept] in frontier-then-new order."""
        dims = self.dims
        frontier = set(self.keys)
        all_keys = list(self.keys) + [key for key in step_keys if key not in frontier]
        keep = set(keep)
        layout = [key for key in all_keys if key not in keep]
        n_elim = len(layout)
        layout += [key for key in all_keys if key in keep]
        starts = list(accumulate((dims[key] for key in layout), initial=0))
        position = {key: i for i, key in enumerate(layout)}

        def columns(keys) -> np.ndarray:
            if not keys:
                return np.zeros(0, dtype=int)
            return np.concatenate([np.arange(starts[position[key]], starts[position[key] + 1]) for key in keys])

        touched = set(step_keys)
        in_layout_order = [key for key in layout if key in touched]
        return _Layout(n_col=starts[-1], n_e=starts[n_elim], eliminated=tuple(layout[:n_elim]),
                       kept=tuple(layout[n_elim:]),
                       offsets={key: (starts[i], starts[i + 1]) for i, key in enumerate(layout[:n_elim])},
                       before=columns(self.keys), jacobian_keys=tuple(in_layout_order),
                       jacobian_columns=None if len(in_layout_order) == len(layout) else columns(in_layout_order))

    def covariances(self, wanted) -> dict[int, np.ndarray]:
        """Marginal covariance of each key in ``wanted``: open in the frontier or eliminated within the kept
        steps (tangent-space covariances, as GTSAM's marginals)."""
        wanted = set(int(key) for key in wanted)
        out: dict[int, np.ndarray] = {}
        sqrt, info = lapack.dtrtri(self.r, lower=0)
        if info != 0:
            raise ChainBroken(f"the frontier is not determined (LAPACK dtrtri info {info})")
        at = 0
        for key in self.keys:
            dim = self.dims[key]
            if key in wanted:
                block = sqrt[at:at + dim]
                out[key] = block @ block.T
            at += dim
        conds = self.conditionals
        i = len(conds) - 1
        while i >= 0 and len(out) < len(wanted):
            cond = conds[i]
            if cond.step % self.group_steps == self.group_steps - 1 and i >= self.group_steps - 1:
                transfer = self._transfer(i)
                if not transfer.eliminated & wanted:  # the whole group at once: x_B = T x_F + C w
                    sqrt = _compressed(np.hstack([transfer.t @ sqrt, transfer.c]))
                    i -= self.group_steps
                    continue
            n_e, n_f = cond.r_inv.shape[0], sqrt.shape[0]
            joint = np.zeros((n_e + n_f, n_e + sqrt.shape[1]))
            joint[:n_e, :n_e] = cond.r_inv
            joint[:n_e, n_e:] = -(cond.r_inv_s @ sqrt)
            joint[n_e:, n_e:] = sqrt
            for key in cond.eliminated:
                if key in wanted:
                    lo, hi = cond.offsets[key]
                    block = joint[lo:hi]
                    out[key] = block @ block.T
            sqrt = _compressed(joint[cond.before])
            i -= 1
        missing = wanted.difference(out)
        if missing:
            raise KeyError(f"{len(missing)} wanted keys are neither open nor in the kept steps (first: "
                           f"{gtsam.Symbol(min(missing)).string()})")
        return out

    def _transfer(self, top: int) -> _Transfer:
        """The map of the ``group_steps`` kept conditionals ending at index ``top`` (cached: the conditionals do
        not change, and each group is passed by the read-outs of the next lag's worth of steps). Each step maps
        the frontier after it to the one before it as x_B = P [[-R_E^-1 S_E], [I]] x_F + P [[R_E^-1], [0]] w."""
        conds = self.conditionals
        transfer = self._transfers.get(conds[top].step)
        if transfer is not None:
            return transfer
        n_f = conds[top].r_inv_s.shape[1]
        t, c = np.eye(n_f), np.zeros((n_f, 0))
        eliminated: set[int] = set()
        for i in range(top, top - self.group_steps, -1):
            cond = conds[i]
            n_e = cond.r_inv.shape[0]
            t_joint = np.vstack([-(cond.r_inv_s @ t), t])
            c_joint = np.zeros((n_e + t.shape[0], c.shape[1] + n_e))
            c_joint[:n_e, :c.shape[1]] = -(cond.r_inv_s @ c)
            c_joint[:n_e, c.shape[1]:] = cond.r_inv
            c_joint[n_e:, :c.shape[1]] = c
            t, c = t_joint[cond.before], _compressed(c_joint[cond.before])
            eliminated.update(cond.eliminated)
        transfer = _Transfer(t, c, frozenset(eliminated))
        self._transfers[conds[top].step] = transfer
        return transfer
