"""The run-wide gravity tie factors (one array pass) against the one-interval form they replace."""

import gtsam
import numpy as np

from fgnav.smoother.factors import FEW_TIE_INTERVALS, G, X, gravity_tie_factor, gravity_tie_factors


def _random_run(n_key: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    g_now = rng.normal(size=(n_key - 1, 3))
    g_model = rng.normal(size=(n_key - 1, 3))
    grad = rng.normal(size=(n_key - 1, 3, 3))
    rot = np.array([gtsam.Rot3.Expmap(rng.normal(size=3)).matrix() for _ in range(n_key)])
    lin = gtsam.Values()
    for k in range(n_key):
        lin.insert(X(k), pose3=gtsam.Pose3(gtsam.Rot3(rot[k]), rng.normal(size=3)))
    for k in range(n_key - 1):
        lin.insertPoint3(G(k), g_now[k])
    return g_now, g_model, grad, rot, lin


def test_run_wide_ties_equal_one_interval_ties():
    """Every interval (the first, with its stationary prior, included), with the blocks formed for all intervals
    at once: the same keys and the same whitened Jacobian and right-hand side as the per-interval form."""
    n_key = 3 * FEW_TIE_INTERVALS
    g_now, g_model, grad, rot, lin = _random_run(n_key)
    ks = np.arange(n_key - 1)
    many = gravity_tie_factors(ks, g_now, g_model, grad, rot, 7e-5, 0.997, lin)
    assert len(many) == len(ks)
    for k, factor in zip(ks, many, strict=True):
        lo = max(k - 1, 0)
        one = gravity_tie_factor(int(k), g_now[[lo, k]], g_model[[lo, k]], grad[[lo, k]], rot[[lo, k, k + 1]],
                                 7e-5, 0.997, lin)
        a, b = one.linearize(lin), factor.linearize(lin)
        assert list(a.keys()) == list(b.keys())
        scale = np.abs(a.augmentedJacobian()).max()
        assert np.abs(a.augmentedJacobian() - b.augmentedJacobian()).max() <= 1e-14 * scale


def _values(rot: np.ndarray, gravity: np.ndarray) -> gtsam.Values:
    values = gtsam.Values()
    for k in range(len(rot)):
        values.insert(X(k), pose3=gtsam.Pose3(gtsam.Rot3(rot[k]), np.zeros(3)))
    for k in range(len(gravity)):
        values.insertPoint3(G(k), gravity[k])
    return values


def test_tie_error_is_zero_on_the_model_and_grows_with_the_offset():
    """Gravity variables equal to the model at the linearisation point: zero error. The first interval's
    gravity moved by d (the others kept): error |d|^2 / (2 sigma^2) from its stationary prior plus the
    second interval's transition, (phi |d|)^2 / (2 sigma^2 (1 - phi^2))."""
    n_key, sigma, phi = 4, 1e-4, 0.9
    _, g_model, grad, rot, _ = _random_run(n_key)
    lin = _values(rot, g_model)
    ties = gravity_tie_factors(np.arange(n_key - 1), g_model, g_model, grad, rot, sigma, phi, lin)
    assert max(f.error(lin) for f in ties) < 1e-20
    d = np.array([2e-4, -1e-4, 0.5e-4])
    moved = g_model.copy()
    moved[0] += d
    at = _values(rot, moved)
    expected = [0.5 * d @ d / sigma**2, 0.5 * phi**2 * (d @ d) / (sigma**2 * (1 - phi**2)), 0.0]
    np.testing.assert_allclose([f.error(at) for f in ties], expected, rtol=1e-12, atol=1e-20)
