"""Attitude determination: the star-direction model (Jacobian against finite differences, GTSAM factor
agreement), Wahba's problem and its covariance (Monte Carlo), frame screening."""

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2 as chi2_dist

from fgnav.attitude import attitude_error_body, quat_to_rotmat, rotmat_from_rotvec, rotmat_to_quat
from fgnav.attitude_determination import (
    predict_star_body,
    screen_star_frame,
    solve_wahba,
    star_vector_residual,
    tangent_basis,
    wahba_covariance,
)
from fgnav.smoother.factors import gtsam_star_factor


def _random_unit_vectors(rng, n, dim=3):
    """n directions uniform on the unit sphere of R^dim (dim 4: uniformly random rotations as quaternions)."""
    x = rng.normal(size=(n, dim))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_tangent_basis_orthonormal_right_handed():
    rng = np.random.default_rng(1)
    b = _random_unit_vectors(rng, 300)
    e = tangent_basis(b)
    np.testing.assert_allclose(np.einsum("nki,nkj->nij", e, e), np.broadcast_to(np.eye(2), (300, 2, 2)), atol=1e-14)
    np.testing.assert_allclose(np.einsum("nk,nki->ni", b, e), 0.0, atol=1e-14)
    np.testing.assert_allclose(np.cross(e[:, :, 0], e[:, :, 1]), b, atol=1e-14)


def test_residual_zero_at_truth():
    rng = np.random.default_rng(2)
    q = _random_unit_vectors(rng, 1, 4)[0]
    u = _random_unit_vectors(rng, 20)
    z, _ = star_vector_residual(q, u, predict_star_body(q, u))
    assert np.max(np.abs(z)) < 1e-15


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_jacobian_matches_central_differences(seed):
    """d z / d dtheta = -H, dtheta the right perturbation R -> R Exp(dtheta): central differences, step 1e-6."""
    rng = np.random.default_rng(seed)
    q = _random_unit_vectors(rng, 1, 4)[0]
    u = _random_unit_vectors(rng, 10)
    r = quat_to_rotmat(q)
    b_meas = predict_star_body(q, u) + 1e-4 * rng.normal(size=(10, 3))  # off the prediction, like real data
    b_meas /= np.linalg.norm(b_meas, axis=1, keepdims=True)
    _, h = star_vector_residual(q, u, b_meas)
    step = 1e-6
    num = np.zeros_like(h)
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        zp, _ = star_vector_residual(rotmat_to_quat(r @ rotmat_from_rotvec(d)), u, b_meas)
        zm, _ = star_vector_residual(rotmat_to_quat(r @ rotmat_from_rotvec(-d)), u, b_meas)
        num[:, :, k] = -(zp - zm) / (2 * step)
    err = np.max(np.abs(num - h))
    assert err < 1e-9, f"Jacobian vs central differences: {err:.2e}, bound 1e-9"


def test_gtsam_attitude_factor_agrees_with_residual_model():
    """AttitudeFactorPose3 error norm = |z| to second order, and its chi-square 0.5 |z|^2 / sigma^2, at 5 poses."""
    rng = np.random.default_rng(6)
    sigma = 2e-5
    for q in _random_unit_vectors(rng, 5, 4):
        u = _random_unit_vectors(rng, 1)[0]
        r_true = quat_to_rotmat(q)
        b_meas = r_true.T @ u
        r_est = r_true @ rotmat_from_rotvec(rng.normal(size=3) * 1e-4)
        q_est = rotmat_to_quat(r_est)
        z, h = star_vector_residual(q_est, u[None], b_meas[None])
        factor = gtsam_star_factor(1, u, b_meas, sigma)
        values = gtsam.Values()
        values.insert(1, gtsam.Pose3(gtsam.Rot3(r_est), np.zeros(3)))
        e = factor.unwhitenedError(values)
        assert abs(np.linalg.norm(e) - np.linalg.norm(z)) < 1e-3 * np.linalg.norm(z) + 1e-12, (
            f"|gtsam error| {np.linalg.norm(e):.6e} vs |z| {np.linalg.norm(z):.6e}"
        )
        chi2 = 0.5 * float(np.sum(z**2)) / sigma**2
        assert abs(factor.error(values) - chi2) < 2e-3 * chi2
        # Jacobian: same information on the attitude (H^T H vs J^T J over the rotation part)
        jac = factor.linearize(values).jacobian()[0][:, :3] * sigma
        np.testing.assert_allclose(jac.T @ jac, h[0].T @ h[0], atol=1e-3)


# ---- Wahba ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [2, 3, 25])
def test_wahba_exact_for_noise_free_vectors(n):
    rng = np.random.default_rng(n)
    r_true = quat_to_rotmat(_random_unit_vectors(rng, 1, 4)[0])
    b = _random_unit_vectors(rng, n)
    r = solve_wahba(b, b @ r_true.T, rng.uniform(0.5, 2.0, n))
    err = np.max(np.abs(r - r_true))
    assert err < 1e-12, f"Wahba rotation error {err:.2e}, bound 1e-12"
    assert abs(np.linalg.det(r) - 1.0) < 1e-12


def test_wahba_covariance_matches_monte_carlo():
    """Sample covariance of dtheta over 4000 noisy solutions vs Shuster's P (trace within 5 %, 4 sigma)."""
    rng = np.random.default_rng(20)
    r_true = quat_to_rotmat(_random_unit_vectors(rng, 1, 4)[0])
    b = np.array([[0.05, 0.02, 1.0], [-0.1, 0.08, 1.0], [0.12, -0.1, 1.0], [0.0, 0.15, 1.0], [-0.14, -0.05, 1.0]])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    sigma = np.array([1e-5, 2e-5, 1e-5, 3e-5, 1.5e-5])
    u = b @ r_true.T
    p = wahba_covariance(b, sigma)
    d = []
    for _ in range(4000):
        b_noisy = b + (rng.normal(size=b.shape) * sigma[:, None])
        b_noisy /= np.linalg.norm(b_noisy, axis=1, keepdims=True)
        r = solve_wahba(b_noisy, u, 1 / sigma**2)
        d.append(attitude_error_body(rotmat_to_quat(r_true), rotmat_to_quat(r)))
    d = np.array(d)
    ratio = np.trace(np.cov(d.T)) / np.trace(p)
    assert abs(ratio - 1.0) < 0.05, f"Monte Carlo / Shuster covariance trace {ratio:.3f}, bound 1 +- 0.05"
    # roll (about the mean direction, ~ z) is the weak axis: rho ~ 0.1 rad -> ~ 10x the cross-boresight sigma
    assert p[2, 2] > 30 * p[0, 0]


def test_screening_drops_a_misidentified_star_alone():
    """A frame of 12 stars with one catalog direction 0.05 deg off (a misidentification): the screen removes
    that star and keeps the other 11; the same frame without the fault keeps every star."""
    rng = np.random.default_rng(31)
    r_true = quat_to_rotmat(_random_unit_vectors(rng, 1, 4)[0])
    b = np.column_stack([rng.uniform(-0.15, 0.15, (12, 2)), np.ones(12)])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    sigma = np.full(12, 2e-5)
    b_meas = b + rng.normal(size=b.shape) * sigma[:, None]
    b_meas /= np.linalg.norm(b_meas, axis=1, keepdims=True)
    u = b @ r_true.T
    gate = chi2_dist.ppf(1 - 1e-4, 2)
    assert screen_star_frame(b_meas, u, sigma, gate).all(), "a clean frame must keep all its stars"
    u_bad = u.copy()
    u_bad[5] = rotmat_from_rotvec(np.cross(u[5], [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(u[5], [0.0, 0.0, 1.0]))
                                  * np.radians(0.05)) @ u[5]
    keep = screen_star_frame(b_meas, u_bad, sigma, gate)
    assert not keep[5] and keep.sum() == 11, f"kept {np.flatnonzero(keep)}, expected all but star 5"
