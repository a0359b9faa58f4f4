"""Smoother factors against independent truths: exact inertial light time, eq. 2 discretisation, finite
differences of the error at several points, Markov stationarity."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fgnav.attitude import rotmat_to_quat
from fgnav.sensors.startracker import star_tracker_covariance_body
from fgnav.smoother.factors import (
    C_LIGHT,
    B,
    C,
    D,
    V,
    X,
    bias_markov_discrete,
    bias_markov_factor,
    clock_discrete,
    clock_factor,
    pseudorange_factor,
    pseudorange_rate_factor,
    star_tracker_factor,
)
from fgnav.smoother.preintegration import rotvec_to_rotmat

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST, the paper's default epoch


def _leo_receiver():
    r = np.array([6938e3, -17.032e3, 119.9e3])
    v = np.array([-132.0, -1066.0, 7506.5])
    return r, v


@pytest.fixture(scope="module")
def broadcast_geometry():
    from fgnav.frames import EarthOrientation
    from fgnav.gnss import geometry
    from fgnav.gnss.constellation import builtin_constellation

    eph = builtin_constellation(EPOCH)
    earth = EarthOrientation(EPOCH, -10.0, 100.0)
    r, _ = _leo_receiver()
    prn = np.asarray(eph.prns)
    t_rx = np.full(len(prn), 10.0)
    sats = geometry.transmit_states_eci(eph, earth, EPOCH, t_rx, prn, np.tile(r, (len(prn), 1)))
    ok = np.isfinite(sats.sat_pos_eci[:, 0])
    # above the receiver's horizon
    ok &= np.einsum("ni,i->n", sats.sat_pos_eci - r, r) > 0
    return geometry, earth, sats, ok, eph


def _pose_error(factor, pose, clock):
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(C(0), clock)
    return factor.unwhitenedError(v)[0]


def test_pseudorange_factor_matches_exact_inertial_light_time(broadcast_geometry):
    """PseudorangeFactorArm with ecef_T_nav = R_ITRF<-J2000(t_rx) and the ITRF satellite at transmit time
    reproduces fgnav.gnss.geometry.predict_pseudorange (exact inertial light time) to < 1 mm."""
    geometry, earth, sats, ok, eph = broadcast_geometry
    r, v = _leo_receiver()
    lever = np.array([0.3, -0.4, 1.2])
    rot_ib = rotvec_to_rotmat(np.array([[0.2, -0.1, 0.4]]))[0]
    r_ant = r + rot_ib @ lever
    sats = geometry.transmit_states_eci(eph, earth, EPOCH, np.full(ok.sum(), 10.0),
                                        np.asarray(eph.prns)[ok], np.tile(r_ant, (ok.sum(), 1)))
    clock_m = 1234.5
    rho, _, _ = geometry.predict_pseudorange(r_ant, v, clock_m, 0.0, sats)
    rot_ie = earth.r_itrf_to_j2000(np.array([10.0]))[0]
    worst = 0.0
    for j in range(len(rho)):
        f = pseudorange_factor(0, rho[j], sats.sat_pos_ecef_tx[j], sats.sat_clock_m[j], rot_ie, lever,
                                 gtsam.noiseModel.Isotropic.Sigma(1, 15.0))
        worst = max(worst, abs(_pose_error(f, gtsam.Pose3(gtsam.Rot3(rot_ib), r), clock_m / C_LIGHT)))
    assert len(rho) >= 4
    print(f"native pseudorange factor vs inertial light time: worst {worst:.2e} m")
    assert worst < 1e-3, f"native pseudorange factor differs from the inertial light-time model by {worst} m > 1 mm"


def test_sagnac_is_what_the_ecef_mapping_fixes(broadcast_geometry):
    """Without ecef_T_nav (J2000 pose taken as ECEF) the factor is off by tens of metres (the Sagnac
    term), so the check above is able to fail."""
    geometry, earth, sats, ok, _ = broadcast_geometry
    r, v = _leo_receiver()
    rho, _, _ = geometry.predict_pseudorange(r, v, 0.0, 0.0, sats)
    worst = 0.0
    for j in np.flatnonzero(ok):
        f = pseudorange_factor(0, rho[j], sats.sat_pos_eci[j], sats.sat_clock_m[j], np.eye(3), np.zeros(3),
                                 gtsam.noiseModel.Isotropic.Sigma(1, 15.0))
        worst = max(worst, abs(_pose_error(f, gtsam.Pose3(gtsam.Rot3(), r), 0.0)))
    assert worst > 1.0, f"J2000 positions in an ECEF factor should show the Sagnac term, got {worst} m"


def _numerical_jacobian(err, dim, eps):
    cols = []
    for i in range(dim):
        d = np.zeros(dim)
        d[i] = eps[i]
        cols.append((err(d) - err(-d)) / (2 * eps[i]))
    return np.array(cols).T


@pytest.mark.parametrize("point", [0, 1])
def test_pseudorange_factor_jacobian_matches_finite_differences(broadcast_geometry, point):
    """d residual / d (pose tangent, clock) of the native factor with ecef_T_nav against central differences."""
    _, earth, sats, ok, _ = broadcast_geometry
    j = np.flatnonzero(ok)[point]
    rng = np.random.default_rng(point)
    rot_ib = rotvec_to_rotmat(rng.normal(0, 1, (1, 3)))[0]
    r, _ = _leo_receiver()
    pose = gtsam.Pose3(gtsam.Rot3(rot_ib), r + rng.normal(0, 100, 3))
    clock = 1e-4 * (1 + point)
    lever = np.array([0.5, -1.0, 2.0])
    rot_ie = earth.r_itrf_to_j2000(np.array([10.0]))[0]
    f = pseudorange_factor(0, 2.2e7, sats.sat_pos_ecef_tx[j], sats.sat_clock_m[j], rot_ie, lever,
                             gtsam.noiseModel.Isotropic.Sigma(1, 1.0))
    v = gtsam.Values()
    v.insert(X(0), pose)
    v.insert(C(0), clock)
    lin = f.linearize(v)
    a_full = gtsam.JacobianFactor(lin).jacobian()[0]
    a_pose, a_clk = a_full[:, :6], a_full[:, 6:]

    def err(d):
        return np.array([_pose_error(f, pose.retract(d[:6]), clock + d[6])])

    num = _numerical_jacobian(err, 7, [1e-6] * 3 + [1e-2] * 3 + [1e-9])
    np.testing.assert_allclose(a_pose, num[:, :6], rtol=1e-5, atol=1e-5 * np.abs(num).max())
    np.testing.assert_allclose(a_clk, num[:, 6:], rtol=1e-6)


@pytest.mark.parametrize("dv", [np.zeros(3), np.array([3.0, -2.0, 5.0])])
def test_pseudorange_rate_factor_matches_inertial_model(broadcast_geometry, dv):
    """The linearised rate factor's residual equals measured - predict_pseudorange rate at other points of
    (v, drift) (the inertial rate is linear in both for a fixed line of sight), and its Jacobian equals
    the finite-difference derivative of the shared model."""
    geometry, _, sats, ok, _ = broadcast_geometry
    j = np.flatnonzero(ok)[:1]
    sub = type(sats)(**{k: getattr(sats, k)[j] for k in sats.__dataclass_fields__})
    r, v0 = _leo_receiver()
    d0 = 2.0
    meas = 123.0
    _, rate0, _ = geometry.predict_pseudorange(r[None], v0[None], 0.0, d0, sub)
    h_v = np.array([(geometry.predict_pseudorange(r[None], (v0 + e)[None], 0.0, d0, sub)[1] - rate0)[0]
                    for e in np.eye(3)])
    f = pseudorange_rate_factor(0, meas - rate0[0], h_v, v0, d0 / C_LIGHT, 0.2)
    v1, d1 = v0 + dv, d0 + 0.3
    vals = gtsam.Values()
    vals.insert(V(0), v1)
    vals.insert(D(0), d1 / C_LIGHT)
    _, rate1, _ = geometry.predict_pseudorange(r[None], v1[None], 0.0, d1, sub)
    expected = 0.5 * ((meas - rate1[0]) / 0.2) ** 2
    assert f.error(vals) == pytest.approx(expected, rel=1e-6, abs=1e-9)
    a = gtsam.JacobianFactor(f.linearize(vals)).jacobian()[0][0] * 0.2
    np.testing.assert_allclose(a[:3], h_v, rtol=1e-6)
    np.testing.assert_allclose(a[3], C_LIGHT, rtol=1e-9)


def test_clock_discretisation_matches_closed_form_without_decay():
    """Van Loan discretisation of eq. 2 with beta = 0 equals the closed form
    Q = [[qb dt + qd dt^3/3, qd dt^2/2], [qd dt^2/2, qd dt]], Phi = [[1, dt], [0, 1]]."""
    qb, qd, dt = 0.3, 0.02, 2.5
    phi, q = clock_discrete(dt, 0.0, qb, qd)
    np.testing.assert_allclose(phi, [[1, dt], [0, 1]], atol=1e-12)
    np.testing.assert_allclose(q, [[qb * dt + qd * dt**3 / 3, qd * dt**2 / 2], [qd * dt**2 / 2, qd * dt]], rtol=1e-10)


def test_clock_discretisation_with_decay_matches_monte_carlo():
    """With beta > 0, the transition's drift decay is exp(-beta dt) and Q matches a finely integrated
    Monte Carlo of eq. 2 (20,000 paths; 4-sigma sample tolerance)."""
    qb, qd, dt, beta = 0.5, 0.2, 3.0, 0.4
    phi, q = clock_discrete(dt, beta, qb, qd)
    assert phi[1, 1] == pytest.approx(np.exp(-beta * dt))
    assert phi[0, 1] == pytest.approx((1 - np.exp(-beta * dt)) / beta)
    rng = np.random.default_rng(5)
    n, steps = 20000, 300
    h = dt / steps
    x = np.zeros((n, 2))
    for _ in range(steps):
        w = rng.standard_normal((n, 2)) * np.sqrt([qb * h, qd * h])
        x = x + h * np.stack([x[:, 1], -beta * x[:, 1]], 1) + w
    emp = np.cov(x.T)
    tol = 4 * np.sqrt(2.0 / n) * np.sqrt(np.outer(np.diag(q), np.diag(q)))
    assert np.all(np.abs(emp - q) < tol + 0.02 * np.abs(q)), f"Monte Carlo {emp} vs Van Loan {q}"


def test_clock_factor_error_is_the_eq2_mahalanobis_distance():
    qb, qd, dt, beta = 0.1, 0.01, 1.0, 1e-3
    f = clock_factor(0, 1, dt, beta, qb, qd)
    phi, q = clock_discrete(dt, beta, qb, qd)
    x0 = np.array([1.5e4, 2.0])
    e = np.array([0.4, -0.07])
    x1 = phi @ x0 + e
    vals = gtsam.Values()
    for key, val in ((C(0), x0[0]), (D(0), x0[1]), (C(1), x1[0]), (D(1), x1[1])):
        vals.insert(key, val / C_LIGHT)
    assert 2 * f.error(vals) == pytest.approx(e @ np.linalg.solve(q, e), rel=1e-6)


def test_bias_markov_keeps_the_stationary_variance():
    """phi^2 sigma^2 + Q = sigma^2 (first-order Gauss-Markov, exact discretisation), and a random walk
    (tau -> inf) would not: the factor is not a random walk."""
    sigma, tau, dt = 2e-4, 5400.0, 1.0
    phi, var = bias_markov_discrete(dt, sigma, tau)
    assert phi**2 * sigma**2 + var == pytest.approx(sigma**2, rel=1e-12)
    assert phi < 1.0
    # after 10 tau a bias has forgotten its start: 1000 steps of the factor's transition
    phi_n = phi ** int(10 * tau / dt)
    assert phi_n < 1e-4


def test_bias_markov_factor_residual():
    f = bias_markov_factor(0, 1, 1.0, 4.85e-7, 5400.0, 1.96e-4, 5400.0)
    b0 = gtsam.imuBias.ConstantBias(np.array([1e-4, -5e-5, 2e-5]), np.array([3e-7, 0.0, -1e-7]))
    phi_a, var_a = bias_markov_discrete(1.0, 1.96e-4, 5400.0)
    phi_g, var_g = bias_markov_discrete(1.0, 4.85e-7, 5400.0)
    w = np.array([1e-6, 0, 0, 0, 2e-9, 0])
    b1v = np.concatenate([phi_a * b0.accelerometer(), phi_g * b0.gyroscope()]) + w
    vals = gtsam.Values()
    vals.insert(B(0), b0)
    vals.insert(B(1), gtsam.imuBias.ConstantBias(b1v[:3], b1v[3:]))
    expected = 0.5 * (w[0] ** 2 / var_a + w[4] ** 2 / var_g)
    assert f.error(vals) == pytest.approx(expected, rel=1e-6)


def test_star_tracker_noise_is_rotated_into_body_frame():
    """A roll (boresight) error of 1 sigma_roll in the sensor frame whitens to 1 (not to
    sigma_roll/sigma_cross), whatever the mount."""
    rot_bs = rotvec_to_rotmat(np.array([[0.0, np.pi / 2, 0.0]]))[0]
    sx, sr = 1e-4, 6e-4
    cov_b = star_tracker_covariance_body(rotmat_to_quat(rot_bs), sx, sr)
    rot_ib = rotvec_to_rotmat(np.array([[0.1, 0.2, -0.3]]))[0]
    f = star_tracker_factor(0, rot_ib, gtsam.noiseModel.Gaussian.Covariance(cov_b))
    for axis, s in ((2, sr), (0, sx)):
        n_s = np.zeros(3)
        n_s[axis] = s
        rot_true = rot_ib @ rotvec_to_rotmat((rot_bs @ n_s)[None])[0]
        vals = gtsam.Values()
        vals.insert(X(0), gtsam.Pose3(gtsam.Rot3(rot_true), np.zeros(3)))
        assert 2 * f.error(vals) == pytest.approx(1.0, rel=1e-4)
