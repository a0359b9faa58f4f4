"""Attitude from star directions: the star-direction model, Wahba's problem, its covariance, frame screening.

One module for the star-image pipeline (which solves each frame) and the estimators (the EKF's vector
update, the smoother's direction factors and frame screening), so both use the same model.

Star-direction model. A star tracker measures the direction of a catalog star in the body frame. With
q_ib rotating body vectors into J2000 (R = R(q_ib)) and the catalog unit vector u (J2000), the predicted
body-frame direction is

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

Wahba's problem, SVD solution (Markley 1988): B = sum_i w_i u_i b_i^T = U S V^T,
R_ib = U diag(1, 1, det U det V) V^T, with w_i = 1/sigma_i^2. Covariance of the right perturbation
(body frame): P = (sum_i (I - b_i b_i^T)/sigma_i^2)^-1 (Shuster 1990, "Kalman filtering of spacecraft
attitude and the QUEST model", J. Astronaut. Sci. 38(3)).

Quaternions here are [w, x, y, z], Hamilton, q_ib: v_J2000 = R(q_ib) v_body (as everywhere in fgnav).
"""

from __future__ import annotations

import numpy as np

from fgnav.attitude import quat_to_rotmat, rotmat_to_quat, skew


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


def solve_wahba(b_body: np.ndarray, u_eci: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation R_ib (3,3) minimising sum_i w_i |u_i - R b_i|^2 (SVD method, Markley 1988).

    b_body (n,3) body-frame unit vectors, u_eci (n,3) the matching J2000 unit vectors, n >= 2 non-parallel.
    """
    b = np.asarray(b_body, dtype=np.float64)
    u = np.asarray(u_eci, dtype=np.float64)
    w = np.ones(b.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    bmat = np.einsum("n,ni,nj->ij", w, u, b)
    uu, _, vt = np.linalg.svd(bmat)
    d = np.linalg.det(uu) * np.linalg.det(vt)
    return uu @ np.diag([1.0, 1.0, d]) @ vt


def wahba_covariance(b_body: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Attitude covariance (3,3) rad^2 of dtheta (body frame): (sum_i (I - b_i b_i^T)/sigma_i^2)^-1."""
    return np.linalg.inv(star_vector_information(b_body, sigma))


def screen_star_frame(b_body: np.ndarray, u_eci: np.ndarray, sigma: np.ndarray, gate: float) -> np.ndarray:
    """Keep-mask (n,) of the stars of one frame after data snooping against the frame's own attitude.

    With the weighted Wahba solution R of the kept stars (SVD method) and its covariance
    P = (sum_j (I - b_j b_j^T) / sigma_j^2)^-1, the residual z_i = E_i^T (b_i - R^T u_i) of a kept star has
    covariance C_i = sigma_i^2 I_2 - H_i P H_i^T (the solution contains the star), so z_i^T C_i^-1 z_i is
    chi-square with 2 dof (Baarda's normalised residual). The star with the largest value is removed
    while that value exceeds ``gate``; a frame left with fewer than 3 stars cannot check itself and is
    dropped whole if anything was removed. Frames of 2 stars are kept as they are.
    """
    keep = np.ones(len(b_body), dtype=bool)
    while keep.sum() >= 3:
        rows = np.flatnonzero(keep)
        w = 1.0 / sigma[rows] ** 2
        q = rotmat_to_quat(solve_wahba(b_body[rows], u_eci[rows], w))
        z, h = star_vector_residual(q, u_eci[rows], b_body[rows])
        cov = wahba_covariance(b_body[rows], sigma[rows])
        c = sigma[rows, None, None] ** 2 * np.eye(2) - np.einsum("nij,jk,nlk->nil", h, cov, h)
        nis = np.einsum("ni,ni->n", z, np.linalg.solve(c, z[..., None])[..., 0])
        worst = int(np.argmax(nis))
        if not nis[worst] > gate:
            return keep
        keep[rows[worst]] = False
    if not keep.all():
        keep[:] = False
    return keep
