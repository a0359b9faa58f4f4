"""EKF error model: F and Qd against numerical truths, measurement Jacobians against finite differences."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm
from sensor_specs import gnss_spec, imu_spec

from fgnav import attitude as att
from fgnav import ins
from fgnav.baselines.ekf import model
from fgnav.baselines.ekf.model import BA_IDX, BG_IDX, CB_IDX, CD_IDX, EA_IDX, N_STATE, R_IDX, TH_IDX, V_IDX
from fgnav.gravity import EstimatorGravity
from fgnav.sensors.startracker import star_tracker_covariance_body

EPOCH = 1325037600
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])
V0 = np.array([-132.0, -1066.0, 7506.5])
Q0 = np.array([0.7, 0.2, -0.5, 0.3]) / np.linalg.norm([0.7, 0.2, -0.5, 0.3])
NOISE = model.NoiseModel(gyro_psd=1e-13, accel_psd=1e-8, gyro_bias_psd=1e-16, accel_bias_psd=1e-12,
                         gyro_bias_tau_s=5400.0, accel_bias_tau_s=300.0, clock_q_bias=1e-2, clock_q_drift=4e-2,
                         clock_beta=1e-2, gravity_psd=1e-7)
# perturbation sizes per error state (m, m/s, rad, rad/s, m/s^2, m, m/s)
STEPS = np.array([1.0] * 3 + [1e-2] * 3 + [1e-4] * 3 + [1e-6] * 3 + [1e-4] * 3 + [1.0, 0.1])


def _imu(n, dt):
    t = np.arange(n) * dt
    gyro = np.stack([1e-3 + 2e-4 * np.sin(0.3 * t), -1.1e-3 + 0 * t, 5e-4 * np.cos(0.2 * t)], axis=1)
    # a thrust-like specific force, large enough that D = -R [f x] is exercised
    accel = np.stack([0.3 + 0.05 * t, -0.2 + 0 * t, 0.1 + 0 * t], axis=1)
    return gyro, accel


NOISE_EA = dataclasses.replace(NOISE, empirical_sigma=7e-5, empirical_tau_s=300.0)


def _propagate(x, gyro, accel, dt, grav, noise=NOISE):
    """Nonlinear propagation of the full state x = (r, v, q, bg, ba, cb, cd[, ea]) over the samples."""
    r, v, q, bg, ba, cb, cd = x[:7]
    ea = x[7] if len(x) > 7 else None
    span = (len(gyro) - 1) * dt
    traj = ins.propagate(ins.InsState(r, v, q), gyro, accel, dt, grav, gyro_bias=bg, accel_bias=ba,
                         extra_accel_eci=ea)
    decay = np.exp(-noise.clock_beta * span)
    out = (traj.r_eci[-1], traj.v_eci[-1], traj.q_ib[-1], bg * np.exp(-span / noise.gyro_bias_tau_s),
           ba * np.exp(-span / noise.accel_bias_tau_s), cb + cd * (1 - decay) / noise.clock_beta, cd * decay)
    return out if ea is None else out + (ea * np.exp(-span / noise.empirical_tau_s),)


def _plus(x, d):
    r, v, q, bg, ba, cb, cd = x[:7]
    out = (r + d[R_IDX], v + d[V_IDX], att.quat_multiply(q, att.quat_from_rotvec(d[TH_IDX])), bg + d[BG_IDX],
           ba + d[BA_IDX], cb + d[CB_IDX], cd + d[CD_IDX])
    return out if len(x) == 7 else out + (x[7] + d[EA_IDX],)


def _minus(x, y):
    """Error state d with x = y (+) d."""
    d = np.zeros(N_STATE + 3 * (len(x) > 7))
    if len(x) > 7:
        d[EA_IDX] = x[7] - y[7]
    d[R_IDX] = x[0] - y[0]
    d[V_IDX] = x[1] - y[1]
    d[TH_IDX] = att.quat_to_rotvec(att.quat_multiply(y[2] * [1, -1, -1, -1], x[2]))
    d[BG_IDX] = x[3] - y[3]
    d[BA_IDX] = x[4] - y[4]
    d[CB_IDX] = x[5] - y[5]
    d[CD_IDX] = x[6] - y[6]
    return d


def _phi_model(x0, gyro, accel, dt, grav, noise=NOISE):
    n = len(gyro)
    traj = ins.propagate(ins.InsState(x0[0], x0[1], x0[2]), gyro, accel, dt, grav, gyro_bias=x0[3],
                         accel_bias=x0[4])
    m = (n - 1) // 2
    F = model.error_dynamics(att.quat_to_rotmat(traj.q_ib[m]), accel.mean(axis=0) - x0[4],
                             gyro.mean(axis=0) - x0[3], grav.gradient(traj.r_eci[m]), noise)
    return model.discretize(F, model.noise_covariance_rate(np.eye(3), noise), (n - 1) * dt)[0]


@pytest.mark.parametrize(("span_s", "empirical"), [(0.5, False), (1.0, False), (1.0, True)])
def test_transition_matches_numerical_differentiation_of_mechanization(span_s, empirical):
    """Phi from F (eq. 13, body-frame attitude error; with the empirical accelerations) equals d(error
    after)/d(error before) of the nonlinear strapdown propagation, by central differences, column by column
    (scaled by the perturbation sizes)."""
    dt = 0.01
    n = round(span_s / dt) + 1
    gyro, accel = _imu(n, dt)
    grav = EstimatorGravity(EPOCH)
    noise = NOISE_EA if empirical else NOISE
    x0 = (R0, V0, Q0, np.array([1e-6, -2e-6, 3e-6]), np.array([1e-4, 2e-4, -1e-4]), 100.0, 2.0)
    steps = STEPS
    if empirical:
        x0 = x0 + (np.array([3e-5, -5e-5, 2e-5]),)
        steps = np.concatenate([STEPS, [1e-4] * 3])
    ns = len(steps)
    ref = _propagate(x0, gyro, accel, dt, grav, noise)
    J = np.zeros((ns, ns))
    for j in range(ns):
        d = np.zeros(ns)
        d[j] = steps[j]
        up = _minus(_propagate(_plus(x0, d), gyro, accel, dt, grav, noise), ref)
        dn = _minus(_propagate(_plus(x0, -d), gyro, accel, dt, grav, noise), ref)
        J[:, j] = (up - dn) / (2 * steps[j])
    phi = _phi_model(x0, gyro, accel, dt, grav, noise)
    scaled = (J - phi) * steps[None, :] / steps[:, None]
    worst = np.unravel_index(np.argmax(np.abs(scaled)), scaled.shape)
    assert np.max(np.abs(scaled)) < 2e-4, (
        f"Phi differs from the numerical Jacobian by {scaled[worst]:.2e} (scaled) at {worst}; bound 2e-4")
    # the check has teeth: the attitude -> velocity block D dt is of order one in these units
    assert np.max(np.abs(phi[V_IDX, TH_IDX] * STEPS[6] / STEPS[3])) > 1e-3
    if empirical:
        assert np.max(np.abs(phi[V_IDX, EA_IDX] * steps[17] / steps[3])) > 1e-3


def test_discrete_noise_matches_van_loan():
    """Qd of the third-order expansion equals Van Loan's matrix exponential (1978) over 1 s."""
    F = model.error_dynamics(att.quat_to_rotmat(Q0), np.array([0.3, -0.2, 0.1]), np.array([1e-3, -1e-3, 5e-4]),
                             EstimatorGravity(EPOCH).gradient(R0), NOISE)
    Qc = model.noise_covariance_rate(np.eye(3), NOISE)
    dt = 1.0
    A = np.zeros((2 * N_STATE, 2 * N_STATE))
    A[:N_STATE, :N_STATE] = -F
    A[:N_STATE, N_STATE:] = Qc
    A[N_STATE:, N_STATE:] = F.T
    B = expm(A * dt)
    phi_ref = B[N_STATE:, N_STATE:].T
    qd_ref = phi_ref @ B[:N_STATE, N_STATE:]
    phi, qd = model.discretize(F, Qc, dt)
    d = np.sqrt(np.diag(qd_ref))
    err_q = np.max(np.abs((qd - qd_ref) / np.outer(d, d)))
    assert err_q < 1e-5, f"Qd correlation-scaled error {err_q:.2e}, bound 1e-5"
    err_phi = np.max(np.abs((phi - phi_ref) * STEPS[None, :] / STEPS[:, None]))
    assert err_phi < 1e-6, f"Phi scaled error {err_phi:.2e}, bound 1e-6"


def test_markov_drive_gives_stationary_sigma():
    """With drive PSD 2 sigma^2 / tau, the bias variance propagated for 10 tau stays at sigma^2."""
    imu = imu_spec(gyro_noise_sigma=4.8e-6, accel_noise_sigma=1e-3, gyro_bias_sigma=4.8e-7, gyro_bias_tau_s=5400.0,
                   accel_bias_sigma=2e-4, accel_bias_tau_s=5400.0)
    noise = model.noise_psd(imu, gnss_spec(clock_q_bias=1e-2, clock_q_drift=1e-2, clock_beta=0.0), 0.01, 0.0)
    F = model.error_dynamics(np.eye(3), np.zeros(3), np.zeros(3), np.zeros((3, 3)), noise)
    phi, qd = model.discretize(F, model.noise_covariance_rate(np.eye(3), noise), 10.0)
    p = imu.gyro_bias_sigma ** 2
    for _ in range(5400):
        p = phi[9, 9] ** 2 * p + qd[9, 9]
    assert abs(np.sqrt(p) / imu.gyro_bias_sigma - 1) < 1e-3, f"sigma ratio {np.sqrt(p) / 4.8e-7}"
    assert noise.accel_psd == pytest.approx(1e-8), "white-noise PSD must be sigma^2 dt"


def _gnss_setup():
    from fgnav.frames import EarthOrientation
    from fgnav.gnss.constellation import builtin_constellation

    return builtin_constellation(EPOCH), EarthOrientation(EPOCH, 0.0, 200.0)


def _predict(x, d, source, earth, prn, t_rx, lever, w_meas):
    """Pseudorange and rate of the perturbed state x (+) d through the shared geometry model."""
    from fgnav.gnss.geometry import predict_pseudorange, transmit_states_eci

    r, v, q, bg, ba, cb, cd = _plus(x, d)
    rot = att.quat_to_rotmat(q)
    r_ant, v_ant = model.antenna_state(r, v, rot, w_meas - bg, lever)
    sats = transmit_states_eci(source, earth, EPOCH, np.full(len(prn), t_rx), prn, r_ant)
    rho, rate, los = predict_pseudorange(r_ant, v_ant, cb, cd, sats)
    return rho, rate, los, sats, r_ant, v_ant


@pytest.mark.parametrize("lever", [np.zeros(3), np.array([0.3, -0.5, 2.0])])
def test_pseudorange_and_rate_jacobians_match_finite_differences(lever):
    """H rows of eq. 1 and of the pseudorange rate against central differences of the shared light-time
    model (fgnav.gnss.geometry), at two lever arms, for 8 satellites."""
    source, earth = _gnss_setup()
    prn = np.arange(1, 9)
    t_rx = 100.0
    w_meas = np.array([1e-3, -1.1e-3, 5e-4])
    x0 = (R0, V0, Q0, np.array([1e-6, -2e-6, 3e-6]), np.zeros(3), 1500.0, 3.0)
    rho, rate, los, sats, r_ant, v_ant = _predict(x0, np.zeros(N_STATE), source, earth, prn, t_rx, lever, w_meas)
    rng = np.linalg.norm(sats.sat_pos_eci - r_ant, axis=1)
    H_rho, H_rate = model.pseudorange_jacobians(los, rng, sats.sat_vel_eci, v_ant, att.quat_to_rotmat(Q0),
                                                w_meas - x0[3], lever)
    steps = STEPS.copy()
    steps[BG_IDX] = 1e-4  # large enough for the lever-arm velocity term to stand above rounding
    for j in range(N_STATE):
        d = np.zeros(N_STATE)
        d[j] = steps[j]
        up = _predict(x0, d, source, earth, prn, t_rx, lever, w_meas)
        dn = _predict(x0, -d, source, earth, prn, t_rx, lever, w_meas)
        num_rho = (up[0] - dn[0]) / (2 * steps[j])
        num_rate = (up[1] - dn[1]) / (2 * steps[j])
        # tolerances: rounding (the light time tau ~ 0.07 s resolves 1.4e-17 s, 4e-9 m of range), and for
        # the rate the neglected light-time coupling of the satellite acceleration (|a_sat| / c ~ 2e-9
        # (m/s)/m), far below the line-of-sight term (~1e-4)
        tol_rho = 1e-8 / steps[j] + 1e-6 * np.max(np.abs(num_rho))
        tol_rate = 1e-9 / steps[j] + 1e-8 + 1e-5 * np.max(np.abs(num_rate))
        assert np.max(np.abs(H_rho[:, j] - num_rho)) < tol_rho, (
            f"pseudorange column {j}: {H_rho[:, j]} vs numerical {num_rho}")
        assert np.max(np.abs(H_rate[:, j] - num_rate)) < tol_rate, (
            f"pseudorange-rate column {j}: {H_rate[:, j]} vs numerical {num_rate}")


def test_star_tracker_jacobian_is_identity_to_residual_order():
    """The star innovation Log(q_est^-1 q_meas) with q_meas = q_true (x) Exp(n) has d/d dtheta = I + O(|n|)."""
    rng = np.random.default_rng(3)
    n = 1e-4 * rng.standard_normal(3)
    q_meas = att.quat_multiply(Q0, att.quat_from_rotvec(n))

    def innovation(dtheta):
        q_est = att.quat_multiply(Q0, att.quat_from_rotvec(-dtheta))  # the estimate off the truth by -dtheta
        return att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(q_est), q_meas))

    J = np.stack([(innovation(e * 1e-6) - innovation(-e * 1e-6)) / 2e-6 for e in np.eye(3)], axis=1)
    H = np.zeros((3, N_STATE))
    H[:, TH_IDX] = np.eye(3)
    assert np.max(np.abs(J - H[:, TH_IDX])) < 1e-3, f"star Jacobian {J} not identity to 1e-3"


def test_star_tracker_noise_in_body_frame_matches_sensor_model():
    """Monte Carlo: sensor-frame noise (cross 20", roll 100") mapped through q_bs has covariance R_bs S R_bs^T.

    20,000 samples: the sample variance of each diagonal entry is within 5 % (binomial-free bound: the
    relative standard error of a variance is sqrt(2/N) = 1 %)."""
    q_bs = att.rotmat_to_quat(att.euler_rpy_to_rotmat(np.radians([180.0, 30.0, 10.0])))
    sc, sr = np.radians(20 / 3600), np.radians(100 / 3600)
    R_body = star_tracker_covariance_body(q_bs, sc, sr)
    rng = np.random.default_rng(7)
    n_s = rng.standard_normal((20000, 3)) * [sc, sc, sr]
    q_true = np.broadcast_to(Q0, (20000, 4))
    # sensor attitude q_is = q_ib (x) q_bs, noise on the right in sensor axes, body attitude back out
    q_is = att.quat_multiply(att.quat_multiply(q_true, q_bs), att.quat_from_rotvec(n_s))
    q_meas = att.quat_multiply(q_is, att.quat_conjugate(q_bs))
    z = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(q_true), q_meas))
    C = np.cov(z.T)
    scale = np.sqrt(np.outer(np.diag(R_body), np.diag(R_body)))
    assert np.max(np.abs(C - R_body) / scale) < 0.05, f"sample covariance {C} vs model {R_body}"
