"""Strapdown mechanization against independently integrated truths (fgnav.ins)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fgnav import attitude as att
from fgnav import ins

GM = 3.986004418e14
RE = 6378137.0
J2 = 1.08262668e-3  # EGM2008 C20 = -4.84165e-4 unnormalised (-sqrt(5) C20bar)

R0 = np.array([6938.0e3, -17.032e3, 119.9e3])  # the paper's Table 3
V0 = np.array([-132.0, -1066.0, 7506.5])


class PointMassJ2:
    """Point mass plus J2 about the z axis, written here independently of fgnav.gravity."""

    def accel(self, r):
        r = np.atleast_2d(r)
        x, y, z = r.T
        rn2 = np.sum(r * r, axis=1)
        rn = np.sqrt(rn2)
        k = 1.5 * J2 * (RE * RE / rn2)
        zz = 5 * z * z / rn2
        f = -GM / rn**3
        return np.stack([f * x * (1 + k * (1 - zz)), f * y * (1 + k * (1 - zz)), f * z * (1 + k * (3 - zz))],
                        axis=1)


def _truth_orbit(t, thrust_eci):
    grav = PointMassJ2()

    def rhs(_, y):
        return np.concatenate([y[3:], grav.accel(y[:3])[0] + thrust_eci])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.concatenate([R0, V0]), method="DOP853", t_eval=t,
                    rtol=1e-12, atol=1e-6)
    return sol.y[:3].T, sol.y[3:].T


W1 = np.array([1.0e-3, -4.0e-4, 2.0e-3])  # rad/s, fixed axis in J2000
W2 = np.array([0.0, 3.0e-2, 0.0])  # rad/s, fixed axis in the body: makes the body rate rotate (coning)
Q0 = np.array([0.9, 0.1, -0.3, 0.3]) / np.linalg.norm([0.9, 0.1, -0.3, 0.3])


def _truth_attitude(t):
    """q(t) = q0 (x) Exp(W1 t) (x) Exp(W2 t); body rate w = R(Exp(W2 t))^T W1 + W2 (analytic)."""
    e1 = att.quat_from_rotvec(t[:, None] * W1)
    e2 = att.quat_from_rotvec(t[:, None] * W2)
    q = att.quat_multiply(Q0, att.quat_multiply(e1, e2))
    w = np.einsum("nji,j->ni", att.quat_to_rotmat(e2), W1) + W2
    return q, w


def _angle_between(q_true, q_est):
    return np.linalg.norm(att.quat_to_rotvec(att.quat_multiply(q_est * [1, -1, -1, -1], q_true)), axis=1)


@pytest.mark.parametrize("thrust", [np.zeros(3), np.array([2e-3, -1e-3, 5e-4])])
def test_free_fall_and_thrust_follow_truth_orbit_600s(thrust):
    """Error-free 100 Hz IMU data (gyro = analytic body rate, accel = R^T thrust) reproduce the orbit."""
    dt = 0.01
    t = np.arange(60001) * dt
    r_true, v_true = _truth_orbit(t, thrust)
    q_true, w_true = _truth_attitude(t)
    f_body = np.einsum("nji,j->ni", att.quat_to_rotmat(q_true), thrust)
    traj = ins.propagate(ins.InsState(R0, V0, q_true[0]), w_true, f_body, dt, PointMassJ2())
    pos_err = np.max(np.linalg.norm(traj.r_eci - r_true, axis=1))
    vel_err = np.max(np.linalg.norm(traj.v_eci - v_true, axis=1))
    att_err = np.max(_angle_between(q_true, traj.q_ib))
    assert pos_err < 1.0, f"position error {pos_err:.3e} m over 600 s, bound 1 m"
    assert vel_err < 5e-3, f"velocity error {vel_err:.3e} m/s, bound 5e-3"
    assert att_err < 1e-7, f"attitude error {att_err:.3e} rad, bound 1e-7"


def test_attitude_error_falls_as_dt_squared_with_coning_term():
    """Halving dt divides the attitude error by about 4; the coning term halves the plain trapezoid's error.

    Under this coning motion the trapezoidal rotation vector alone gives 3.3e-7 rad after 100 s at dt 0.1 s;
    with the w_k x w_k+1 / 12 term 1.7e-7 rad: the bound 2.5e-7 fails without the term.
    """
    t_end = 100.0
    errs = []
    for dt in (0.1, 0.05):
        t = np.arange(round(t_end / dt) + 1) * dt
        q_true, w_true = _truth_attitude(t)
        q = ins.integrate_attitude(q_true[0], w_true, dt)
        errs.append(_angle_between(q_true[-1:], q[-1:])[0])
    assert errs[0] < 2.5e-7, f"attitude error {errs[0]:.2e} rad at dt 0.1 s, bound 2.5e-7"
    assert errs[1] < errs[0] / 3.0, f"errors {errs} do not fall as dt^2"


def test_block_propagation_matches_single_steps():
    """The vectorised Picard block scheme equals the sequential single-step implicit scheme."""
    dt = 0.01
    n = 501
    t = np.arange(n) * dt
    q_true, w_true = _truth_attitude(t)
    rng = np.random.default_rng(1)
    f_body = 1e-3 * rng.standard_normal((n, 3))
    grav = PointMassJ2()
    traj = ins.propagate(ins.InsState(R0, V0, q_true[0]), w_true, f_body, dt, grav, block=64)
    s = ins.InsState(R0.copy(), V0.copy(), q_true[0].copy())
    for k in range(n - 1):
        s = ins.strapdown_step(s, w_true[k:k + 2], f_body[k:k + 2], dt, grav)
    assert np.linalg.norm(s.r_eci - traj.r_eci[-1]) < 1e-6
    assert np.linalg.norm(s.v_eci - traj.v_eci[-1]) < 1e-9
    assert _angle_between(s.q_ib[None], traj.q_ib[-1:])[0] < 1e-12


def test_biases_are_subtracted():
    """A constant gyro/accel bias in the data and the same bias given as estimate cancel exactly."""
    dt = 0.01
    t = np.arange(201) * dt
    q_true, w_true = _truth_attitude(t)
    bg = np.array([1e-5, -2e-5, 3e-5])
    ba = np.array([1e-4, 2e-4, -3e-4])
    grav = PointMassJ2()
    ref = ins.propagate(ins.InsState(R0, V0, q_true[0]), w_true, np.zeros((201, 3)), dt, grav)
    biased = ins.propagate(ins.InsState(R0, V0, q_true[0]), w_true + bg, np.zeros((201, 3)) + ba, dt, grav,
                           gyro_bias=bg, accel_bias=ba)
    assert np.max(np.abs(ref.r_eci - biased.r_eci)) < 1e-9
    assert np.max(np.abs(ref.q_ib - biased.q_ib)) < 1e-14


@pytest.mark.parametrize("rate_scale", [1.0, 50.0])
def test_short_block_path_equals_the_block_propagation(rate_scale):
    """propagate_short (the EKF's epoch span) gives the last and middle states of propagate with one Picard
    pass to rounding, with an extra inertial acceleration, for the truth slew and one 50 times faster (rotation
    increments above the 1e-4 rad series threshold)."""
    dt = 0.01
    n = 101
    t = np.arange(n) * dt
    q_true, w_true = _truth_attitude(t)
    w = rate_scale * w_true
    rng = np.random.default_rng(4)
    f_body = 1e-3 * rng.standard_normal((n, 3))
    extra = np.array([2e-6, -1e-6, 3e-6])
    grav = PointMassJ2()
    start = ins.InsState(R0, V0, q_true[0])
    traj = ins.propagate(start, w, f_body, dt, grav, extra_accel_eci=extra, n_iter=1)
    block = ins.propagate_short(start, w, f_body, dt, grav, extra)
    m = (n - 1) // 2
    assert np.linalg.norm(block.end.r_eci - traj.r_eci[-1]) < 1e-8, "end position (m)"
    assert np.linalg.norm(block.r_mid - traj.r_eci[m]) < 1e-8, "middle position (m)"
    assert np.linalg.norm(block.end.v_eci - traj.v_eci[-1]) < 1e-11, "end velocity (m/s)"
    assert _angle_between(block.end.q_ib[None], traj.q_ib[-1:])[0] < 1e-14, "end attitude (rad)"
    assert _angle_between(block.q_mid[None], traj.q_ib[m:m + 1])[0] < 1e-14, "middle attitude (rad)"


@pytest.mark.parametrize("n", [1, 2, 31, 32, 33, 1000, 40_000])
def test_attitude_scan_is_the_sequential_product(n):
    """The two-level scan (blocks of SCAN_WIDTH, then the blocks' products, recursively for long runs) gives the
    product of the increments in order, as one multiplication after the other does."""
    from fgnav.attitude import quat_from_rotvec, quat_multiply_one
    from fgnav.ins import SCAN_WIDTH, _prefix_products

    assert 40_000 > SCAN_WIDTH**2  # the block products themselves take the two-level path
    dq = quat_from_rotvec(np.random.default_rng(n).normal(scale=0.05, size=(n, 3)))
    expected = np.empty_like(dq)
    expected[0] = dq[0]
    for k in range(1, n):
        expected[k] = quat_multiply_one(expected[k - 1], dq[k])
    np.testing.assert_allclose(_prefix_products(dq), expected, rtol=0, atol=1e-12)
