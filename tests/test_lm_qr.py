"""LM whose confirming iteration is a QR Gauss-Newton step: the same solution as GTSAM's LM, a tree whose marginals
are GTSAM's at the returned linearisation, and a converged point."""

import gtsam
import numpy as np

from fgnav.smoother.lm_qr import solve_lm_with_qr_finish
from fgnav.smoother.tree_covariance import marginal_covariances


def _params(rel_tol: float = 1e-6) -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    params.setRelativeErrorTol(rel_tol)
    params.setAbsoluteErrorTol(1e-12)
    params.setMaxIterations(50)
    return params


def _range_chain(rng, n: int, start_error_m: float):
    """Poses on a circle of 100 m, odometry between them and ranges from four beacons to each (nonlinear),
    with a start perturbed by ``start_error_m``."""
    x = lambda i: gtsam.symbol("x", i)  # noqa: E731
    beacons = np.array([[150.0, 0.0, 20.0], [-150.0, 10.0, -20.0], [0.0, 160.0, 30.0], [5.0, -140.0, 0.0]])
    truth = [gtsam.Pose3(gtsam.Rot3.Rz(0.1 * i), np.array([100 * np.cos(0.1 * i), 100 * np.sin(0.1 * i), 0.3 * i]))
             for i in range(n)]
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(x(0), truth[0], gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    odo = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 1e-3), np.full(3, 0.05)])
    rng_noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.5)
    for i in range(1, n):
        rel = truth[i - 1].between(truth[i])
        graph.add(gtsam.BetweenFactorPose3(x(i - 1), x(i), rel, odo))
        for j, b in enumerate(beacons):
            key = gtsam.symbol("b", j)
            measured = float(np.linalg.norm(truth[i].translation() - b) + rng.normal(0, 0.5))
            graph.add(gtsam.RangeFactor3D(x(i), key, measured, rng_noise))
    values = gtsam.Values()
    for j, b in enumerate(beacons):
        graph.add(gtsam.PriorFactorPoint3(gtsam.symbol("b", j), b, gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
        values.insert(gtsam.symbol("b", j), point3=b)
    for i, pose in enumerate(truth):
        delta = np.r_[rng.normal(0, 0.02, 3), rng.normal(0, start_error_m, 3)]
        values.insert(x(i), pose3=pose.retract(delta))
    return graph, values, [x(i) for i in range(n)]


def _max_pose_difference(a: gtsam.Values, b: gtsam.Values, keys) -> float:
    return max(float(np.abs(a.atPose3(k).localCoordinates(b.atPose3(k))).max()) for k in keys)


def test_same_solution_as_lm_and_gtsam_marginals_at_the_linearisation():
    """A nonlinear range chain from 5 m off: the solution equals GTSAM's LM's to 1e-6, the run ends on its QR
    step, and the tree's marginals equal gtsam.Marginals (Cholesky; this graph is well conditioned) of the graph
    at the tree's linearisation."""
    graph, values, keys = _range_chain(np.random.default_rng(2), 40, 5.0)
    reference = gtsam.LevenbergMarquardtOptimizer(graph, values, _params(1e-12)).optimize()
    got = solve_lm_with_qr_finish(graph, values, _params())
    assert got.tree is not None and got.linearisation is not None
    assert _max_pose_difference(got.values, reference, keys) < 1e-6
    marginals = gtsam.Marginals(graph, got.linearisation)
    cov = marginal_covariances(got.tree, got.linearisation, keys)
    for key, c in zip(keys, cov, strict=True):
        ref = marginals.marginalCovariance(key)
        np.testing.assert_allclose(c, ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_returned_point_is_converged():
    """One further LM iteration from the returned point lowers the cost by less than the relative tolerance, and
    the returned point is no worse than its linearisation."""
    graph, values, _ = _range_chain(np.random.default_rng(5), 30, 20.0)
    got = solve_lm_with_qr_finish(graph, values, _params())
    error = graph.error(got.values)
    lm = gtsam.LevenbergMarquardtOptimizer(graph, got.values, _params())
    lm.iterate()
    assert error - lm.error() <= 1e-6 * error
    if got.linearisation is not None:
        assert error <= graph.error(got.linearisation)


def test_start_at_the_solution_stops_on_lm_own_test():
    """From LM's own solution the first LM iteration already decreases nothing: LM's test ends it, no tree."""
    graph, values, keys = _range_chain(np.random.default_rng(9), 20, 2.0)
    solution = gtsam.LevenbergMarquardtOptimizer(graph, values, _params(1e-12)).optimize()
    got = solve_lm_with_qr_finish(graph, solution, _params())
    assert got.tree is None and got.iterations == 1
    assert _max_pose_difference(got.values, solution, keys) < 1e-9


def test_iteration_limit_is_kept():
    """With an iteration limit of 1 the run stops after one LM iteration, without a QR step."""
    graph, values, _ = _range_chain(np.random.default_rng(4), 20, 10.0)
    params = _params()
    params.setMaxIterations(1)
    got = solve_lm_with_qr_finish(graph, values, params)
    assert got.iterations == 1 and got.tree is None
    assert graph.error(got.values) < graph.error(values)
