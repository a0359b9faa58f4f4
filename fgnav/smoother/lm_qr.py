"""Levenberg-Marquardt whose confirming iteration is a QR Gauss-Newton step, kept for the marginals.

GTSAM's LM stops after an iteration whose error decrease is below its tolerances, so its last iteration, a whole
linearisation and elimination, only confirms that the one before it converged. The marginal covariances then
need a QR elimination of the same graph at the solution (Cholesky breaks down on the undamped Hessian, see
:mod:`fgnav.smoother.batch`). Here that QR elimination is the confirming iteration.

After every LM iteration from x to x' the linear model it solved, m(dx) = 1/2 ||A dx - b||^2 linearised at x
(returned by ``iterate``), is compared with the cost at the step: where |f(x') - m(x' - x)| <= relTol f(x') the
model held over the whole step, and the next iteration is expected to confirm. It is then done by QR at x': the
Gauss-Newton step dx* from the Bayes tree and its predicted decrease m'(0) - m'(dx*). Below the LM tolerances
(relative, or absolute) the solve has converged at x', and the tree is x''s, the linearisation the marginals
need; its step is taken, as LM takes its confirming step, where it lowers the cost. Otherwise the step is taken
like an undamped LM step (kept if it lowers the cost) and LM goes on. The
prediction only decides which elimination the next iteration uses; the convergence test is the Gauss-Newton
decrement at the returned point itself.

On the 6000 s paper runs the model held to 5e-11 (outage) and 3e-11 (continuous) of the cost over LM's second
step, and the QR step then predicts a relative decrease of 1e-11: the solution is LM's to micrometres, in one
Cholesky elimination fewer.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam

from fgnav.smoother.tree_covariance import eliminate_linear_qr

__all__ = ["LmQrResult", "solve_lm_with_qr_finish", "gauss_newton_qr"]


@dataclass
class LmQrResult:
    """``values``: the solution; ``tree``: the QR Bayes tree of the graph linearised at ``linearisation``, the
    point its Gauss-Newton step (taken into ``values`` where it lowered the cost) converged from (both None when
    LM converged by its own test first); ``iterations``: LM and QR iterations taken."""

    values: gtsam.Values
    tree: gtsam.GaussianBayesTree | None
    linearisation: gtsam.Values | None
    iterations: int


def gauss_newton_qr(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
                    ) -> tuple[gtsam.GaussianBayesTree, gtsam.VectorValues, float]:
    """The Gauss-Newton step at ``values`` by QR (COLAMD order, multifrontal): (Bayes tree, step, the linear
    model's predicted cost decrease m(0) - m(step))."""
    linear = graph.linearize(values)
    tree = eliminate_linear_qr(linear)
    step = tree.optimize()
    return tree, step, float(linear.error(gtsam.VectorValues.Zero(step)) - linear.error(step))


def _small(decrease: float, error: float, params: gtsam.LevenbergMarquardtParams) -> bool:
    """GTSAM's LM convergence test on one iteration's decrease from ``error``."""
    return decrease <= params.getRelativeErrorTol() * error or decrease <= params.getAbsoluteErrorTol()


def _with_initial_lambda(params: gtsam.LevenbergMarquardtParams, lam: float) -> gtsam.LevenbergMarquardtParams:
    """A copy of ``params`` (solver, tolerances, damping) starting from damping ``lam`` (the wrapper has no copy
    constructor)."""
    out = gtsam.LevenbergMarquardtParams()
    out.setLinearSolverType(params.getLinearSolverType())
    out.setMaxIterations(params.getMaxIterations())
    out.setRelativeErrorTol(params.getRelativeErrorTol())
    out.setAbsoluteErrorTol(params.getAbsoluteErrorTol())
    out.setErrorTol(params.getErrorTol())
    out.setlambdaFactor(params.getlambdaFactor())
    out.setlambdaUpperBound(params.getlambdaUpperBound())
    out.setlambdaLowerBound(params.getlambdaLowerBound())
    out.setDiagonalDamping(params.getDiagonalDamping())
    out.setlambdaInitial(lam)
    return out


def solve_lm_with_qr_finish(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                            params: gtsam.LevenbergMarquardtParams) -> LmQrResult:
    """LM from ``values`` (``params``: its solver, tolerances and iteration limit), its confirming iteration a QR
    Gauss-Newton step (module docstring)."""
    lm = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    x, error = gtsam.Values(values), lm.error()
    iterations = 0
    while iterations < params.getMaxIterations():
        linear = lm.iterate()
        iterations += 1
        x_new, error_new = gtsam.Values(lm.values()), lm.error()
        if _small(error - error_new, error, params):
            return LmQrResult(x_new, None, None, iterations)
        model = linear.error(x.localCoordinates(x_new))
        del linear  # the QR step below makes its own linearisation: one whole-run linear graph at a time
        x, error = x_new, error_new
        if abs(error - model) > params.getRelativeErrorTol() * error or iterations >= params.getMaxIterations():
            continue
        damping = lm.lambda_()
        del lm  # nor the optimizer's state beside the QR elimination
        tree, step, predicted = gauss_newton_qr(graph, x)
        iterations += 1
        stepped = x.retract(step)
        error_stepped = graph.error(stepped)
        if _small(predicted, error, params):
            return LmQrResult(stepped if error_stepped <= error else x, tree, x, iterations)
        del tree
        if error_stepped < error:
            x, error = stepped, error_stepped
        lm = gtsam.LevenbergMarquardtOptimizer(graph, x, _with_initial_lambda(params, damping))
    return LmQrResult(x, None, None, iterations)
