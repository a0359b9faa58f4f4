"""Quaternion algebra against rotation-matrix identities; LVLH-hold body rate against differentiation."""

import numpy as np
import pytest

from fgnav import attitude as att

MU = 3.986004418e14


def _random_quats(rng, n):
    return att.quat_normalize(rng.normal(size=(n, 4)))


def test_quaternion_product_is_matrix_product():
    rng = np.random.default_rng(0)
    p, q = _random_quats(rng, 100), _random_quats(rng, 100)
    lhs = att.quat_to_rotmat(att.quat_multiply(p, q))
    np.testing.assert_allclose(lhs, att.quat_to_rotmat(p) @ att.quat_to_rotmat(q), atol=1e-14)
    r = att.quat_to_rotmat(p)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-14)


def test_hamilton_convention_rotates_body_vector():
    # 90 deg about z (Hamilton, active): body x maps to inertial y
    q = att.quat_from_rotvec([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(att.quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)


def test_rotmat_quat_round_trip_all_branches():
    rng = np.random.default_rng(1)
    q = _random_quats(rng, 2000)
    # include near-pi rotations about each axis (the branches where w is small)
    q = np.concatenate([q, [[1e-9, 1, 0, 0], [1e-9, 0, 1, 0], [0, 0, 0, 1], [1, 0, 0, 0]]])
    q = att.quat_normalize(q)
    back = att.rotmat_to_quat(att.quat_to_rotmat(q))
    same = np.minimum(np.abs(back - q).max(axis=-1), np.abs(back + q).max(axis=-1))
    assert same.max() < 1e-14, f"round-trip error {same.max():.2e}"


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-6, 5e-5, 1e-4, 0.3, 3.0, np.pi - 1e-9])
def test_rotvec_exp_log_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.81])
    phi = angle * axis / np.linalg.norm(axis)
    back = att.quat_to_rotvec(att.quat_from_rotvec(phi))
    assert np.linalg.norm(back - phi) < 1e-14 * max(1.0, angle) + 1e-9 * (angle > 3.1), back - phi
    # Rodrigues formula as the independent truth for the matrix
    k = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    if angle > 0:
        kn = k / angle
        rod = np.eye(3) + np.sin(angle) * kn + (1 - np.cos(angle)) * kn @ kn
    else:
        rod = np.eye(3)
    np.testing.assert_allclose(att.rotmat_from_rotvec(phi), rod, atol=1e-15)


def test_euler_rpy_is_rz_ry_rx():
    roll, pitch, yaw = 0.1, -0.2, 0.3
    rx = att.rotmat_from_rotvec([roll, 0, 0])
    ry = att.rotmat_from_rotvec([0, pitch, 0])
    rz = att.rotmat_from_rotvec([0, 0, yaw])
    np.testing.assert_allclose(att.euler_rpy_to_rotmat([roll, pitch, yaw]), rz @ ry @ rx, atol=1e-15)


def test_attitude_error_is_right_perturbation():
    rng = np.random.default_rng(2)
    q_est = _random_quats(rng, 50)
    dtheta = rng.normal(size=(50, 3)) * 1e-3
    q_true = att.quat_multiply(q_est, att.quat_from_rotvec(dtheta))
    np.testing.assert_allclose(att.attitude_error_body(q_true, q_est), dtheta, atol=1e-15)
    r_true = att.quat_to_rotmat(q_est) @ att.rotmat_from_rotvec(dtheta)
    np.testing.assert_allclose(att.quat_to_rotmat(q_true), r_true, atol=1e-14)
    # sign-agnostic: -q is the same attitude
    np.testing.assert_allclose(att.attitude_error_body(-q_true, q_est), dtheta, atol=1e-15)


def _wobbly_orbit(t):
    """Circular orbit plus a 50 km out-of-plane oscillation: r, v, a analytic (a has a large a_h)."""
    r0 = 6.938e6
    n = np.sqrt(MU / r0**3)
    amp, m = 5.0e4, 3.0 * n
    c, s = np.cos(n * t), np.sin(n * t)
    cm, sm = np.cos(m * t), np.sin(m * t)
    incl = np.radians(98.08)
    rot = np.array([[1, 0, 0], [0, np.cos(incl), -np.sin(incl)], [0, np.sin(incl), np.cos(incl)]])
    r = np.stack([r0 * c, r0 * s, amp * sm], -1) @ rot.T
    v = np.stack([-r0 * n * s, r0 * n * c, amp * m * cm], -1) @ rot.T
    a = np.stack([-r0 * n * n * c, -r0 * n * n * s, -amp * m * m * sm], -1) @ rot.T
    return r, v, a


def _rate_by_central_difference(q_of_t, t, h):
    """w_b = 2 vec(q* (x) dq/dt) with dq/dt = (q(t+h) - q(t-h)) / 2h: truncation error O(h^2)."""
    q0, qp, qm = q_of_t(t), q_of_t(t + h), q_of_t(t - h)
    qp = qp * np.sign(np.sum(qp * q0, axis=-1, keepdims=True))
    qm = qm * np.sign(np.sum(qm * q0, axis=-1, keepdims=True))
    q_dot = (qp - qm) / (2 * h)
    return 2.0 * att.quat_multiply(att.quat_conjugate(q0), q_dot)[..., 1:]


SLEWS = (att.Slew(300.0, 120.0, (0.2, -0.3, 0.5)), att.Slew(400.0, 60.0, (0, 0, -1.0)))


# bounds: h^2 |w''| / 6 at h = 0.05 s; LVLH only |w''| ~ n^2 |w| ~ 1e-9 rad/s^3, slews ~ 2e-4 rad/s^3
@pytest.mark.parametrize("slews, bound", [((), 1e-12), (SLEWS, 1e-7)])
def test_lvlh_body_rate_matches_quaternion_derivative(slews, bound):
    offset = np.radians([1.0, 1.0, 1.0])
    t = np.linspace(0.0, 600.0, 241) + 0.123

    def q_of_t(tt):
        r, v, a = _wobbly_orbit(tt)
        return att.lvlh_hold(r, v, a, offset, t=tt, slews=slews)[0]

    r, v, a = _wobbly_orbit(t)
    _, w = att.lvlh_hold(r, v, a, offset, t=t, slews=slews)
    errs = []
    for h in (0.1, 0.05):
        errs.append(np.abs(_rate_by_central_difference(q_of_t, t, h) - w).max())
    # central differences: error ~ h^2 |w''| / 6 (ratio 4 when h halves); an O(1) mistake would not shrink
    assert errs[1] < bound, f"rate vs differentiated quaternion {errs[1]:.2e} rad/s > {bound:.0e}"
    assert 3.0 < errs[0] / errs[1] < 5.0, f"error ratio {errs[0] / errs[1]:.2f}, expected ~4 (O(h^2))"


def test_out_of_plane_term_matters():
    # without the a_h term the rate would be wrong by r a_h/|h| (here ~1e-4 rad/s): check its size
    t = np.linspace(0, 600, 61)
    r, v, a = _wobbly_orbit(t)
    w_l = att.lvlh_rate(r, v, a)
    h = np.linalg.norm(np.cross(r, v), axis=-1)
    a_h = np.sum(a * np.cross(r, v), -1) / h
    np.testing.assert_allclose(w_l[:, 2], -np.linalg.norm(r, axis=-1) * a_h / h, rtol=1e-14)
    assert np.abs(w_l[:, 2]).max() > 1e-5


def test_lvlh_hold_offset_and_nadir():
    t = np.array([0.0, 100.0])
    r, v, a = _wobbly_orbit(t)
    q, _ = att.lvlh_hold(r, v, a, np.zeros(3))
    # zero offset: body z points to nadir, body x along the in-plane velocity direction
    z_i = att.quat_rotate(q, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(z_i, -r / np.linalg.norm(r, axis=-1, keepdims=True), atol=1e-15)
    offset = np.radians([1.0, 2.0, 3.0])
    q_off, _ = att.lvlh_hold(r, v, a, offset)
    rel = att.quat_multiply(att.quat_conjugate(q), q_off)
    np.testing.assert_allclose(
        att.quat_to_rotmat(rel), np.broadcast_to(att.euler_rpy_to_rotmat(offset), (2, 3, 3)), atol=1e-14
    )


def test_slew_reaches_target_and_stops():
    slew = att.Slew(10.0, 50.0, (0.3, 0.0, -0.4))
    t = np.array([0.0, 10.0, 35.0, 60.0, 80.0])
    r, v, a = _wobbly_orbit(t)
    q0, w0 = att.lvlh_hold(r, v, a, np.zeros(3))
    q1, w1 = att.lvlh_hold(r, v, a, np.zeros(3), t=t, slews=[slew])
    rel = att.quat_to_rotmat(att.quat_multiply(att.quat_conjugate(q0), q1))
    np.testing.assert_allclose(rel[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(rel[-1], att.euler_rpy_to_rotmat(slew.delta_rpy_rad), atol=1e-14)
    # rate profile zero at both ends, peak 2 angle / duration mid-slew about the eigen-axis
    angle = np.linalg.norm(att.rotmat_to_rotvec(att.euler_rpy_to_rotmat(slew.delta_rpy_rad)))
    extra = w1 - np.einsum("nji,nj->ni", rel, w0)
    assert np.abs(extra[[0, 1, 3, 4]]).max() < 1e-15
    assert abs(np.linalg.norm(extra[2]) - 2 * angle / 50.0) < 1e-12


@pytest.mark.parametrize("angle", [0.0, 3e-9, 5e-5, 2e-4, 0.3, 3.0])
def test_quat_times_exp_one_is_the_array_product(angle):
    """q (x) Exp(phi) in scalar arithmetic equals the array functions' product, normalised, below and above the
    small-angle series threshold, and is a unit quaternion."""
    rng = np.random.default_rng(7)
    q = att.quat_normalize(rng.standard_normal(4))
    axis = rng.standard_normal(3)
    phi = angle * axis / np.linalg.norm(axis)
    expected = att.quat_multiply(q, att.quat_from_rotvec(phi))
    got = att.quat_times_exp_one(q, phi)
    np.testing.assert_allclose(got, expected / np.linalg.norm(expected), rtol=0, atol=1e-15)
    assert abs(np.linalg.norm(got) - 1.0) < 1e-15
