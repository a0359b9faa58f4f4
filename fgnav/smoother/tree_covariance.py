"""Marginal covariances of every variable from one QR elimination, by a square-root pass down the Bayes tree.

Eliminating a linearised graph by QR leaves a Bayes tree of Gaussian conditionals, one per clique:
R x_F + S x_S = d with unit noise, for the clique's frontal variables x_F given its separator x_S. So
x_F = R^-1 (d - S x_S - w), w ~ N(0, I), and with the separator's marginal Sigma_S = L_S L_S^T the clique's
joint marginal over (x_F, x_S) has the square root

    L = [[R^-1, -R^-1 S L_S],
         [0,     L_S       ]],      Sigma = L L^T.

A clique's separator is part of its parent's variables (the running intersection property), so its L_S is a
block of rows of the parent's L. One pass from the roots to the leaves gives every clique's L and with it the
marginal of every frontal variable: O(1) per clique, against a separate query per variable that eliminates
the clique's joint with its separator's cached marginal (``gtsam.ISAM2.marginalCovariance``: 0.2 ms each, 2.5 s
for the 12,002 poses and velocities of the 6000 s paper run).

The covariance form of the same recursion, Sigma_F = R^-1 R^-T + A Sigma_S A^T with A = R^-1 S, overflows
within a few thousand cliques of that run: its information matrix has a condition number of ~1e12 along the
chain's common modes, and the covariance form squares the error it carries down. The square root keeps it:
the marginals agree with GTSAM's queries to 1e-9 of their size (``tests/test_tree_covariance.py``). The rows
taken from a parent's L are carried as they are until they are wider than ``COMPRESS_WIDTH`` times the
clique, then compressed by a QR (the covariance is unchanged: M M^T = T^T T for M^T = Q T).
"""

from __future__ import annotations

import functools

import gtsam
import numpy as np
from scipy.linalg import lapack

__all__ = ["eliminate_qr", "eliminate_linear_qr", "bayes_tree_covariances", "marginal_covariances", "upper_mask"]

#: a separator's square root is compressed by QR once it is this many times wider than the clique's rows
COMPRESS_WIDTH = 2


def eliminate_qr(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.GaussianBayesTree:
    """``graph`` linearised at ``values`` and eliminated by QR in COLAMD order (multifrontal)."""
    return eliminate_linear_qr(graph.linearize(values))


def eliminate_linear_qr(linear: gtsam.GaussianFactorGraph) -> gtsam.GaussianBayesTree:
    """A linear graph eliminated by QR in COLAMD order (multifrontal)."""
    return linear.eliminateMultifrontal(gtsam.Ordering.ColamdGaussianFactorGraph(linear), gtsam.EliminateQR)


def bayes_tree_covariances(tree: gtsam.GaussianBayesTree, dims: dict[int, int],
                           wanted: set[int]) -> dict[int, np.ndarray]:
    """Marginal covariance of each key in ``wanted`` (the tangent-space covariance GTSAM's marginals give),
    from the QR Bayes tree ``tree``; ``dims`` the dimension of every key in it."""
    out: dict[int, np.ndarray] = {}
    trtri, geqrf = lapack.dtrtri, lapack.dgeqrf
    stack: list = [(clique, None) for clique in tree.roots()]
    while stack:
        clique, parent = stack.pop()
        cond = clique.conditional()
        keys = cond.keys()
        r_inv, info = trtri(cond.R(), lower=0)
        if info != 0:
            raise np.linalg.LinAlgError(f"a clique of the Bayes tree has a singular R (LAPACK dtrtri info {info})")
        n_f = r_inv.shape[0]
        key_dims = [dims[key] for key in keys]
        n_frontal, acc = 0, 0
        while acc < n_f:
            acc += key_dims[n_frontal]
            n_frontal += 1
        if parent is None:
            sqrt = r_inv
        else:
            sep = _separator_rows(parent, keys[n_frontal:])
            n_sep = sep.shape[0]
            if sep.shape[1] > COMPRESS_WIDTH * (n_sep + n_f):
                # the same covariance from the triangle of a QR of sep^T: n_sep columns
                qr, _, _, _ = geqrf(sep.T)
                sep = (qr[:n_sep] * upper_mask(n_sep)).T
            sqrt = np.empty((n_f + n_sep, n_f + sep.shape[1]))
            sqrt[:n_f, :n_f] = r_inv
            sqrt[:n_f, n_f:] = -(r_inv @ (cond.S() @ sep))
            sqrt[n_f:, :n_f] = 0.0
            sqrt[n_f:, n_f:] = sep
        at = 0
        for key, dim in zip(keys[:n_frontal], key_dims, strict=False):
            if key in wanted:
                block = sqrt[at:at + dim]
                out[key] = block @ block.T
            at += dim
        n_children = clique.nrChildren()
        if n_children:
            rows_of, at = {}, 0
            for key, dim in zip(keys, key_dims, strict=True):
                rows_of[key] = range(at, at + dim)
                at += dim
            node = (rows_of, sqrt)
            for i in range(n_children):
                stack.append((clique[i], node))
    missing = wanted.difference(out)
    if missing:
        raise KeyError(f"{len(missing)} wanted keys are not in the Bayes tree (first: "
                       f"{gtsam.Symbol(min(missing)).string()})")
    return out


@functools.lru_cache(maxsize=64)
def upper_mask(n: int) -> np.ndarray:
    """(n, n) ones on and above the diagonal, zeros below (read only)."""
    mask = np.triu(np.ones((n, n)))
    mask.flags.writeable = False
    return mask


def _separator_rows(parent: tuple, sep_keys: list) -> np.ndarray:
    """The rows of the parent's square root (``parent``: the rows of each of its keys and the square root) for the
    separator ``sep_keys``, in their order."""
    rows_of, sqrt = parent
    index: list[int] = []
    for key in sep_keys:
        index.extend(rows_of[key])
    return sqrt[index]


def marginal_covariances(tree: gtsam.GaussianBayesTree, values: gtsam.Values, keys) -> list[np.ndarray]:
    """Marginal covariances of ``keys`` (in that order) from ``tree``, the QR elimination of a graph over
    ``values``."""
    keys = [int(key) for key in keys]
    dims_of = values.dims()
    dims = {key: int(dims_of[key]) for key in values.keys()}
    cov = bayes_tree_covariances(tree, dims, set(keys))
    return [cov[key] for key in keys]
