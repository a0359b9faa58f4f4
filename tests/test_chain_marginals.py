"""The square-root chain's marginals against the inverse of the whole problem's information matrix, and the
fixed-lag read-outs it gives against the window's own elimination."""

import gtsam
import numpy as np
import pytest

from fgnav.smoother.chain_marginals import ChainBroken, SquareRootChain
from fgnav.smoother.factors import B, C, D, G, V, X

DIMS = {"x": 6, "v": 3, "b": 6, "c": 1, "d": 1, "g": 3}


def _dim(key: int) -> int:
    return DIMS[chr(gtsam.Symbol(key).chr())]


def _factor(rng, keys: list[int], rows: int, scale: float = 1.0) -> gtsam.JacobianFactor:
    """A random whitened measurement on up to three ``keys`` (unit noise)."""
    blocks = [scale * rng.standard_normal((rows, _dim(key))) for key in keys]
    args = [item for pair in zip(keys, blocks, strict=True) for item in pair]
    return gtsam.JacobianFactor(*args, rng.standard_normal(rows), gtsam.noiseModel.Unit.Create(rows))


def _transition(rng, new: int, old: int | None, others: list[int]) -> gtsam.JacobianFactor:
    """A tight random transition new ~ old + others (sigma 0.1, as the IMU and process factors hold their
    keyframes together far more tightly than the measurements hold any one of them)."""
    n = _dim(new)
    terms = [(new, 10.0 * (np.eye(n) + 0.01 * np.triu(rng.standard_normal((n, n)))))]
    if old is not None:
        terms.append((old, -10.0 * np.eye(n) + 0.1 * rng.standard_normal((n, n))))
    terms += [(key, 0.3 * rng.standard_normal((n, _dim(key)))) for key in others]
    return gtsam.JacobianFactor(gtsam.GaussianConditional(terms, 1, rng.standard_normal(n),
                                                          gtsam.noiseModel.Unit.Create(n)))


def _step_factors(rng, k: int) -> gtsam.GaussianFactorGraph:
    """Keyframe k's factors with the structure of the strapdown smoothers: IMU (k-1 -> k with the interval's gravity),
    bias and clock processes, the gravity tie reaching back to the pose of k-2, GNSS rows on keyframe k (every
    third keyframe none, as in an outage) and a star attitude."""
    graph = gtsam.GaussianFactorGraph()
    if k == 0:
        for key in (X(0), V(0), B(0), C(0), D(0)):
            graph.add(_factor(rng, [key], _dim(key)))
    else:
        graph.add(_transition(rng, X(k), X(k - 1), [V(k - 1), B(k - 1), G(k - 1)]))
        graph.add(_transition(rng, V(k), V(k - 1), [X(k - 1), B(k - 1), G(k - 1)]))
        graph.add(_transition(rng, B(k), B(k - 1), []))
        graph.add(_transition(rng, C(k), C(k - 1), [D(k - 1)]))
        graph.add(_transition(rng, D(k), D(k - 1), []))
        if k > 1:
            graph.add(_transition(rng, G(k - 1), G(k - 2), [X(k - 1), X(k), X(k - 2)]))
        else:
            graph.add(_transition(rng, G(0), None, [X(0), X(1)]))
    if k % 3:
        for _ in range(8):
            graph.add(_factor(rng, [C(k), X(k), V(k)], 1, scale=0.05))
    graph.add(_factor(rng, [X(k)], 3, scale=0.1))
    return graph


def _keep(k: int) -> set[int]:
    return {X(k), V(k), B(k), C(k), D(k)} | ({X(k - 1), G(k - 1)} if k else set())


def _run_chain(n_steps: int, depth: int, seed: int = 3, per_step: int = 1,
               group_steps: int = 10) -> tuple[SquareRootChain, gtsam.GaussianFactorGraph]:
    """The keyframes' factors added ``per_step`` keyframes at a time (a step then eliminates variables it brings
    in itself)."""
    rng = np.random.default_rng(seed)
    chain, everything = SquareRootChain(depth, group_steps=group_steps), gtsam.GaussianFactorGraph()
    step = gtsam.GaussianFactorGraph()
    for k in range(n_steps):
        factors = _step_factors(rng, k)
        everything.push_back(factors)
        step.push_back(factors)
        if (k + 1) % per_step == 0 or k == n_steps - 1:
            chain.add(step, {int(key): _dim(int(key)) for key in step.keyVector()}, _keep(k))
            step = gtsam.GaussianFactorGraph()
    return chain, everything


def _dense_covariances(graph: gtsam.GaussianFactorGraph, keys: list[int]) -> dict[int, np.ndarray]:
    """Marginals from the inverse of the whole problem's information matrix (A^T A)."""
    order = [int(key) for key in graph.keyVector()]
    a, _ = graph.jacobian(gtsam.Ordering(order))
    cov = np.linalg.inv(a.T @ a)
    start = np.cumsum([0] + [_dim(key) for key in order])
    where = {key: slice(start[i], start[i + 1]) for i, key in enumerate(order)}
    return {key: cov[where[key], where[key]] for key in keys}


def test_marginals_equal_the_inverse_of_the_whole_information_matrix():
    """Every key still open or eliminated within the kept steps: the same covariance as inverting the information
    matrix of all 40 steps, to 1e-9 of its size."""
    n_steps, depth = 40, 12
    chain, everything = _run_chain(n_steps, depth)
    wanted = [X(j) for j in range(n_steps - depth, n_steps)] + [V(j) for j in range(n_steps - depth, n_steps)]
    wanted += [B(n_steps - depth), G(n_steps - 3), C(n_steps - 5), D(n_steps - 1)]
    got = chain.covariances(wanted)
    truth = _dense_covariances(everything, wanted)
    for key in wanted:
        np.testing.assert_allclose(got[key], truth[key], rtol=0, atol=1e-9 * np.abs(truth[key]).max())


def test_marginals_through_composed_groups_of_steps():
    """Keys thirty steps down: the read-out passes whole groups of steps by their composed maps (built once and
    reused by the next read-out) and the rest step by step; the same covariances as the inverse."""
    n_steps, depth = 64, 40
    chain, everything = _run_chain(n_steps, depth, seed=5)
    for block in (range(25, 35), range(30, 40)):
        wanted = [X(j) for j in block] + [V(j) for j in block]
        got, truth = chain.covariances(wanted), _dense_covariances(everything, wanted)
        for key in wanted:
            np.testing.assert_allclose(got[key], truth[key], rtol=0, atol=1e-9 * np.abs(truth[key]).max())
    assert chain._transfers  # the groups above the keys were passed at once


def test_steps_of_two_keyframes_eliminate_their_own_variables():
    """Two keyframes per step (as the fixed-lag read-outs add them): each step eliminates variables it brings in
    itself, whose rows reach into the triangle's lower part during its QR; the same covariances as the inverse."""
    chain, everything = _run_chain(41, 20, seed=4, per_step=2, group_steps=5)
    wanted = [X(j) for j in range(12, 41)] + [V(j) for j in range(12, 41)] + [B(30), G(31), C(29), D(40)]
    got, truth = chain.covariances(wanted), _dense_covariances(everything, wanted)
    for key in wanted:
        np.testing.assert_allclose(got[key], truth[key], rtol=0, atol=1e-9 * np.abs(truth[key]).max())


def test_marginals_after_the_first_steps():
    """Before any step has left the kept conditionals (and the first step, which eliminates nothing)."""
    chain, everything = _run_chain(4, 20)
    wanted = [X(0), V(0), B(0), X(3), G(2)]
    got, truth = chain.covariances(wanted), _dense_covariances(everything, wanted)
    for key in wanted:
        np.testing.assert_allclose(got[key], truth[key], rtol=0, atol=1e-9 * np.abs(truth[key]).max())


def test_a_key_beyond_the_kept_steps_is_refused():
    chain, _ = _run_chain(30, 5)
    with pytest.raises(KeyError, match="v20"):
        chain.covariances([V(20)])


def test_a_step_reaching_an_eliminated_variable_breaks_the_chain():
    """A factor on a variable eliminated steps ago (a chain in another order) is refused, not misread as a new
    variable."""
    chain, _ = _run_chain(6, 10)
    graph = _step_factors(np.random.default_rng(0), 6)
    graph.add(_factor(np.random.default_rng(1), [V(2), X(6)], 3))
    with pytest.raises(ChainBroken, match="v2"):
        chain.add(graph, {int(key): _dim(int(key)) for key in graph.keyVector()}, _keep(6))


def test_an_undetermined_step_breaks_the_chain():
    """A new variable with fewer rows than dimensions (a clock with no factor but a 1-row one) is not eliminated
    silently."""
    chain = SquareRootChain(4)
    graph = gtsam.GaussianFactorGraph()
    rng = np.random.default_rng(2)
    graph.add(_factor(rng, [X(0)], 6))
    graph.add(_factor(rng, [V(0)], 2))
    with pytest.raises(ChainBroken, match="not determined"):
        chain.add(graph, {X(0): 6, V(0): 3}, set())
