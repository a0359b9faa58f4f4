"""Every marginal covariance from one square-root pass down a QR Bayes tree, against independent computations."""

import gtsam
import numpy as np
import pytest

from fgnav.runlog import read_runlog
from fgnav.smoother.batch import keyframe_marginals, load_problem, solve_batch
from fgnav.smoother.factors import V, X
from fgnav.smoother.tree_covariance import bayes_tree_covariances, eliminate_qr


def _random_graph(rng, n: int, scales: np.ndarray, loops: int) -> tuple[gtsam.GaussianFactorGraph, dict[int, int]]:
    """A chain of ``n`` variables of dimensions 1, 3 and 6 (unit priors, random relative factors), variable i's
    coordinates scaled by ``scales[i]``, and ``loops`` factors between random pairs (branches in the tree)."""
    dims = {gtsam.symbol("z", i): [1, 3, 6][i % 3] for i in range(n)}
    keys = list(dims)
    graph = gtsam.GaussianFactorGraph()
    unit = gtsam.noiseModel.Unit

    def block(i, rows):
        return rng.normal(size=(rows, dims[keys[i]])) / scales[i]

    graph.add(keys[0], block(0, dims[keys[0]]), rng.normal(size=dims[keys[0]]), unit.Create(dims[keys[0]]))
    for i in range(1, n):
        rows = dims[keys[i]] + 1
        graph.add(keys[i - 1], block(i - 1, rows), keys[i], block(i, rows), rng.normal(size=rows), unit.Create(rows))
    for _ in range(loops):
        i, j = sorted(rng.choice(n, size=2, replace=False))
        graph.add(keys[i], block(i, 2), keys[j], block(j, 2), rng.normal(size=2), unit.Create(2))
    return graph, dims


def _dense_covariances(graph: gtsam.GaussianFactorGraph, dims: dict[int, int]) -> dict[int, np.ndarray]:
    """Marginals from the inverse of the dense information matrix A^T A (small, well-conditioned graphs only)."""
    order = gtsam.Ordering()
    for key in dims:
        order.push_back(key)
    a, _ = graph.jacobian(order)
    cov = np.linalg.inv(a.T @ a)
    out, offset = {}, 0
    for key, dim in dims.items():
        out[key] = cov[offset:offset + dim, offset:offset + dim]
        offset += dim
    return out


def test_marginals_equal_the_dense_inverse():
    """A branching tree (a chain with loop factors): every marginal equals the dense inverse's block to 1e-10."""
    rng = np.random.default_rng(7)
    graph, dims = _random_graph(rng, 60, np.ones(60), loops=12)
    tree = graph.eliminateMultifrontal(gtsam.Ordering.ColamdGaussianFactorGraph(graph), gtsam.EliminateQR)
    assert len(tree.roots()) == 1 and tree.size() > 1
    got = bayes_tree_covariances(tree, dims, set(dims))
    ref = _dense_covariances(graph, dims)
    for key in dims:
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1e-10 * np.abs(ref[key]).max())


def test_long_chain_of_disparate_scales_matches_gtsam_queries():
    """3000 variables whose units span 1e-7..1e3 (a condition number of A^T A beyond 1e16, where no dense inverse
    works): every tenth marginal equals GTSAM's own query on the same tree to 1e-8 of its diagonal."""
    rng = np.random.default_rng(11)
    n = 3000
    scales = 10.0 ** rng.uniform(-7, 3, size=n)
    graph, dims = _random_graph(rng, n, scales, loops=0)
    tree = graph.eliminateMultifrontal(gtsam.Ordering.ColamdGaussianFactorGraph(graph), gtsam.EliminateQR)
    keys = list(dims)[::10]
    got = bayes_tree_covariances(tree, dims, set(keys))
    for key in keys:
        ref = tree.marginalCovariance(key)
        norm = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
        assert np.max(np.abs(got[key] - ref) / norm) < 1e-8


def test_missing_key_is_named():
    rng = np.random.default_rng(3)
    graph, dims = _random_graph(rng, 5, np.ones(5), loops=0)
    tree = graph.eliminateMultifrontal(gtsam.Ordering.ColamdGaussianFactorGraph(graph), gtsam.EliminateQR)
    with pytest.raises(KeyError, match="q7"):
        bayes_tree_covariances(tree, dims, {gtsam.symbol("q", 7)})


@pytest.fixture(scope="module")
def solved(outage_cut_300s):
    """The batch solution of 300 s of the paper's outage scenario with a 60 s outage."""
    problem = load_problem(read_runlog(outage_cut_300s))
    _, graph, values, _ = solve_batch(problem)
    return problem, graph, values


def test_smoother_marginals_are_isam2s(solved):
    """The batch smoother's graph (poses, velocities, biases, clocks, gravity variables): every keyframe's pose
    and velocity marginal equals that of an ISAM2 eliminating the same graph by QR, to 1e-8 of its diagonal. (On
    this graph the covariance form of the recursion is off by 1e167 at the far end, and GTSAM's queries on the
    multifrontal tree itself stop as indeterminate: they marginalise by Cholesky.)"""
    problem, graph, values = solved
    ks = np.arange(len(problem.t_key))
    pose, vel = keyframe_marginals(eliminate_qr(graph, values), values, ks)
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    isam = gtsam.ISAM2(params)
    isam.update(graph, values)
    for k in ks:
        for got, ref in ((pose[k], isam.marginalCovariance(X(int(k)))), (vel[k], isam.marginalCovariance(V(int(k))))):
            norm = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
            assert np.max(np.abs(got - ref) / norm) < 1e-8, k
