"""Graduated non-convexity (GNC) with a truncated-least-squares (TLS) loss for the batch smoother.

Yang, Antonante, Tzoumas, Carlone (2020), "Graduated Non-Convexity for Robust Spatial Perception", RA-L 5(2):
minimise sum_i rho_TLS(r_i) with rho_TLS(r) = min(r^2, c^2) by a sequence of surrogates with weights

    w_i = 1                                   if r_i^2 <= mu c^2 / (mu + 1)
    w_i = c sqrt(mu (mu + 1)) / |r_i| - mu    in between
    w_i = 0                                   if r_i^2 >= (mu + 1) c^2 / mu

(mu grows from a convex start until the weights are binary), alternating with weighted least squares
(``gtsam.GncLMOptimizer``, Levenberg-Marquardt with multifrontal QR inside). Only the measurement factors
(pseudoranges, star attitudes and directions) are outlier candidates; IMU, priors, process, gravity ties and
pseudorange rates are known inliers. The inlier threshold of a d-dof factor is the d-dof chi-square quantile at
the probability of |e| < k for one dof, so ``k`` sigmas means the same for every factor.
"""

from __future__ import annotations

import gtsam
import numpy as np
from scipy.stats import chi2

__all__ = ["inlier_probability", "gnc_solve", "without_factors", "OUTLIER_WEIGHT"]

OUTLIER_WEIGHT = 0.5  # a converged TLS weight is 0 or 1 (to GncParams.weightsTol): this splits them
# growth factor of mu per GNC iteration (GTSAM's default 1.4). Measured on a 300 s run: 2.0 gives the same
# weights and errors as 1.4, with 5 % of the pseudoranges 10 sigma off (11 s against 24 s) and with 2 % of the
# star frames 5 deg off (22 s against 31 s); every GNC iteration re-solves LM from the initial values.
MU_STEP = 2.0


def inlier_probability(k: float) -> float:
    """P(|e| < k) for a standard normal e: the probability of the chi-square quantile that bounds the inlier
    cost of every factor (barc^2 = chi2_d^-1(P) / 2 for d dof; factor error 0.5 |e|^2)."""
    return float(chi2.cdf(k * k, 1))


def gnc_solve(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, candidates: np.ndarray, k: float,
              lm: gtsam.LevenbergMarquardtParams) -> tuple[gtsam.Values, np.ndarray]:
    """GNC-TLS over ``graph`` from ``values`` with the factors ``candidates`` (graph indices) as the only
    outlier candidates, threshold ``k`` sigmas; returns (solution, the GNC weight of each candidate)."""
    candidates = np.asarray(candidates, dtype=int)
    params = gtsam.GncLMParams(lm)
    params.setLossType(gtsam.GncLossType.TLS)
    params.setLambdaStep(MU_STEP)
    params.setAllowNonNoiseModelFactors(True)  # the linear process and rate factors: inliers by construction
    inlier = np.ones(graph.size(), dtype=bool)
    inlier[candidates] = False
    params.setKnownInliers([int(i) for i in np.flatnonzero(inlier)])
    opt = gtsam.GncLMOptimizer(graph, values, params)
    # GTSAM sets barc^2 = chi2_d^-1(alpha) / 2 per factor of d dof: alpha = P(|e| < k) for one dof
    opt.setInlierCostThresholdsAtProbability(inlier_probability(k))
    result = opt.optimize()
    return result, np.asarray(opt.getWeights(), dtype=float)[candidates]


def without_factors(graph: gtsam.NonlinearFactorGraph, drop: np.ndarray) -> gtsam.NonlinearFactorGraph:
    """``graph`` without the factors ``drop`` (graph indices): fixed binary GNC weights (0 for those)."""
    if len(drop) == 0:
        return graph
    keep = np.ones(graph.size(), dtype=bool)
    keep[np.asarray(drop, dtype=int)] = False
    out = gtsam.NonlinearFactorGraph()
    for i in np.flatnonzero(keep):
        out.add(graph.at(int(i)))
    return out
