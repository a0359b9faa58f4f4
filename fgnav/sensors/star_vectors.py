"""Star-direction measurement model for the estimators (EKF vector update, smoother direction factor).

A star tracker measures the direction of a catalog star in the body frame. With q_ib rotating body vectors
into J2000 (R = R(q_ib)) and the catalog unit vector u (J2000), the predicted body-frame direction is

    b_pred = R^T u.

The attitude error is the right (body-frame) perturbation, R_true = R_est Exp(dtheta). To first order
Exp(dtheta)^T = I - [dtheta]x, so b_true = b_pred + [b_pred]x dtheta, and the Jacobian of the predicted
direction is d b_pred / d dtheta = [b_pred]x (3x3, rank 2: a direction has two degrees of freedom).

The residual is taken in the tangent plane of the measured direction b_meas, with an orthonormal basis
E = [e1 e2] (3x2) perpendicular to b_meas:

    z = E^T (b_meas - b_pred)   (2,)  [rad, small-angle],   H = E^T [b_pred]x   (2x3),

and z ~ N(0, sigma^2 I_2) with sigma the angular noise of the star direction (rad), i.e. the centroid
sigma divided by the focal length in pixels. The innovation of an EKF whose attitude error state is
dtheta is then z - H dtheta. Shuster & Oh (1981), "Three-axis attitude determination from vector
observations", J. Guidance Control 4(1), give the same linearisation (QUEST measurement model).

Quaternions here are [w, x, y, z], Hamilton, q_ib: v_J2000 = R(q_ib) v_body (as everywhere in fgnav).
"""

from __future__ import annotations

import numpy as np

from fgnav.attitude import quat_to_rotmat, skew


def tangent_basis(b: np.ndarray) -> np.ndarray:
    """Orthonormal bases (..., 3, 2) of the planes perpendicular to unit vectors b (..., 3).

    e1 = normalize(a x b) with a the coordinate axis least aligned with b, e2 = b x e1, so (e1, e2, b) is
    right-handed. Continuous in b except where the chosen axis changes.
    """
    b = np.asarray(b, dtype=np.float64)
    axis = np.zeros_like(b)
    idx = np.argmin(np.abs(b), axis=-1)
    np.put_along_axis(axis, idx[..., None], 1.0, axis=-1)
    e1 = np.cross(axis, b)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(b, e1)
    return np.stack([e1, e2], axis=-1)


def predict_star_body(q_ib: np.ndarray, u_eci: np.ndarray) -> np.ndarray:
    """Predicted body-frame unit vectors b = R(q_ib)^T u (N,3); q_ib (4,) or (N,4), u_eci (N,3)."""
    r = quat_to_rotmat(q_ib)
    u = np.asarray(u_eci, dtype=np.float64)
    if r.ndim == 2:
        return u @ r
    return np.einsum("nji,nj->ni", r, u)


def star_vector_residual(
    q_ib: np.ndarray, u_eci: np.ndarray, b_meas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Tangent-plane residual z (N,2) and its Jacobian H (N,2,3) w.r.t. the right perturbation dtheta.

    z = E^T (b_meas - R(q_ib)^T u_eci), H = E^T [b_pred]x with E = tangent_basis(b_meas): the measurement
    model of the module docstring, so that z(q Exp(dtheta)) = z(q) - H dtheta + O(dtheta^2).
    Units: rad (small angle). Inputs: q_ib (4,) or (N,4), u_eci (N,3) J2000, b_meas (N,3) body frame.
    """
    b_meas = np.asarray(b_meas, dtype=np.float64)
    b_pred = predict_star_body(q_ib, u_eci)
    e = tangent_basis(b_meas)
    z = np.einsum("nki,nk->ni", e, b_meas - b_pred)
    h = np.einsum("nki,nkj->nij", e, skew(b_pred))
    return z, h


def star_vector_information(b_body: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Fisher information (3,3) on dtheta of N star directions: sum_i (I - b_i b_i^T) / sigma_i^2.

    Its inverse is Shuster's QUEST/Wahba attitude covariance (body frame, right perturbation), rad^2.
    """
    b = np.asarray(b_body, dtype=np.float64)
    w = 1.0 / np.asarray(sigma, dtype=np.float64) ** 2
    return np.sum(w) * np.eye(3) - np.einsum("n,ni,nj->ij", w, b, b)


def gtsam_star_factor(key: int, u_eci: np.ndarray, b_meas: np.ndarray, sigma: float):
    """A gtsam.AttitudeFactorPose3 for one star: reference nRef = u_eci (J2000), bMeasured = b_meas.

    GTSAM's error is nRef.error(R b_meas) (2-dof, Unit3 tangent basis of nRef), isotropic noise sigma (rad).
    Its error equals star_vector_residual up to a rotation within the tangent plane and second-order terms,
    so the chi-square of one star is the same in both models.
    """
    import gtsam

    model = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma))
    return gtsam.AttitudeFactorPose3(
        key, gtsam.Unit3(np.asarray(u_eci, dtype=float)), model, gtsam.Unit3(np.asarray(b_meas, dtype=float))
    )
