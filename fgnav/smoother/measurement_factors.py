"""Measurement factors from the associated arrays (``fgnav.smoother.association``): pseudoranges, linearised
pseudorange rates, star-tracker rotation priors and star directions. Each builder takes arrays and noise
parameters and returns GTSAM factors (and the keyframe of each)."""

from __future__ import annotations

import gtsam
import numpy as np

from fgnav.constants import SPEED_OF_LIGHT as C_LIGHT
from fgnav.errors import FgnavInputError
from fgnav.smoother.association import StarRows, StarVectorRows
from fgnav.smoother.factors import (
    C,
    X,
    earth_rotation_pose,
    pseudorange_rate_factors,
    star_tracker_factor,
)

__all__ = ["robust_noise", "pseudorange_factors", "pseudorange_rate_factor_blocks",
           "star_attitude_factors", "star_direction_factors", "ROBUST_LOSSES"]

ROBUST_LOSSES = (None, "huber", "cauchy", "gnc")


def robust_loss(kind: str | None, k: float):
    """GTSAM m-estimator of ``kind`` (None, "huber", "cauchy") with threshold k (whitened units), or None.
    "gnc" is None too: graduated non-convexity keeps the factors Gaussian and weights them in the optimizer."""
    if kind is None or kind == "gnc":
        return None
    if kind == "huber":
        return gtsam.noiseModel.mEstimator.Huber.Create(k)
    if kind == "cauchy":
        return gtsam.noiseModel.mEstimator.Cauchy.Create(k)
    raise FgnavInputError(f"smoother option robust={kind!r}: use None, 'huber' or 'cauchy'")


def robust_noise(base: gtsam.noiseModel.Base, kind: str | None, k: float) -> gtsam.noiseModel.Base:
    """``base`` wrapped in the robust loss ``kind`` with threshold ``k`` sigmas (``base`` itself for None)."""
    loss = robust_loss(kind, k)
    return base if loss is None else gtsam.noiseModel.Robust.Create(loss, base)


def pseudorange_factors(k: np.ndarray, pseudorange: np.ndarray, sats, rot_itrf_j2000_key: np.ndarray,
                        lever_arm_b: np.ndarray, noise: gtsam.noiseModel.Base) -> list:
    """One ``PseudorangeFactorArm`` per row (keyframe k[j], measured pseudorange[j] m, transmit state j of
    ``sats``; ``rot_itrf_j2000_key`` (K,3,3) the Earth rotation at every keyframe; see
    ``factors.pseudorange_factor``). The keys and the Earth rotation pose are made once per keyframe (a Pose3
    costs as much as the factor)."""
    k = np.asarray(k, dtype=int)
    pos_ecef = list(np.asarray(sats.sat_pos_ecef_tx, dtype=float))
    clk_s = (np.asarray(sats.sat_clock_m, dtype=float) / C_LIGHT).tolist()
    rho = np.asarray(pseudorange, dtype=float).tolist()
    lever = np.asarray(lever_arm_b, dtype=float)
    keys = {int(kk): (X(kk), C(kk), earth_rotation_pose(rot_itrf_j2000_key[kk])) for kk in np.unique(k)}
    make = gtsam.PseudorangeFactorArm
    out = []
    for j, kk in enumerate(k.tolist()):
        x_key, c_key, earth = keys[kk]
        out.append(make(x_key, c_key, rho[j], pos_ecef[j], lever, earth, clk_s[j], noise))
    return out


def pseudorange_rate_factor_blocks(k: np.ndarray, residual: np.ndarray, h_v: np.ndarray, sigma_mps: float,
                                   linpoint: gtsam.Values) -> tuple[list, list[int]]:
    """One linear rate factor per run of equal keyframes in ``k`` (``factors.pseudorange_rate_factors``)."""
    out, keys = [], []
    starts = np.flatnonzero(np.concatenate(([True], k[1:] != k[:-1])))
    for a, b in zip(starts.tolist(), starts[1:].tolist() + [len(k)], strict=True):
        out.append(pseudorange_rate_factors(int(k[a]), residual[a:b], h_v[a:b], sigma_mps, linpoint))
        keys.append(int(k[a]))
    return out, keys


def star_noise_models(rows: StarRows, idx: np.ndarray, robust: str | None = None, robust_k: float = 3.0) -> list:
    """Gaussian noise model of each star row ``idx`` (under the robust loss ``robust`` with threshold
    ``robust_k`` on the whitened residual norm, if set); smart=False because GTSAM's default takes
    off-diagonals below 1e-9 (absolute) for zero, i.e. every correlation of a star-tracker covariance
    (1e-12..1e-8 rad^2)."""
    if rows.per_frame_cov:
        return [robust_noise(gtsam.noiseModel.Gaussian.Covariance(rows.cov_body[i], False), robust, robust_k)
                for i in idx]
    return [robust_noise(gtsam.noiseModel.Gaussian.Covariance(rows.cov_body, False), robust, robust_k)] * len(idx)


def star_attitude_factors(rows: StarRows, idx: np.ndarray, robust: str | None = None, robust_k: float = 3.0) -> list:
    """Star-tracker rotation priors of rows ``idx`` on the poses of their keyframes (robust loss optional)."""
    return [star_tracker_factor(int(rows.k[i]), rows.rot[i], noise)
            for i, noise in zip(idx, star_noise_models(rows, idx, robust, robust_k), strict=True)]


def star_direction_factors(rows: StarVectorRows, idx: np.ndarray, robust: str | None = None,
                           robust_k: float = 3.0) -> list:
    """One 2-dof ``AttitudeFactorPose3`` per star direction ``idx`` on the pose of its keyframe (robust loss
    optional)."""
    from fgnav.smoother.factors import gtsam_star_factor

    if robust is None:
        return [gtsam_star_factor(X(int(rows.k[i])), rows.catalog[i], rows.body[i], float(rows.sigma[i]))
                for i in idx]
    return [gtsam_star_factor(X(int(rows.k[i])), rows.catalog[i], rows.body[i], float(rows.sigma[i]),
                              robust_noise(gtsam.noiseModel.Isotropic.Sigma(2, float(rows.sigma[i])), robust,
                                           robust_k)) for i in idx]
