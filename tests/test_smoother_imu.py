"""IMU preintegration in orbit: the IMU-only chain against an integrated J2 orbit, the constant-gravity
shortcut failing, and the size of the gravity-gradient coupling the factors leave out."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from sensor_specs import imu_spec

from fgnav.attitude import rotmat_to_quat
from fgnav.gravity import EstimatorGravity
from fgnav.runlog import ImuLog
from fgnav.smoother.batch import qr_marginals, solve_batch
from fgnav.smoother.graph import Problem
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.output import covariance_blocks
from fgnav.smoother.preintegration import ImuNoise, propagate, rotvec_to_rotmat, segment_imu

GRAVITY = EstimatorGravity(1325037600, degree=2, rotation=np.eye(3))
R0 = np.array([6938e3, -17.032e3, 119.9e3])  # the paper's Table 3
V0 = np.array([-132.0, -1066.0, 7506.5])
W_B = np.array([2e-5, -1.1e-3, 1e-5])  # body rate close to an LVLH hold


def _truth(duration, t_out):
    sol = solve_ivp(lambda t, y: np.r_[y[3:], GRAVITY.accel(y[:3])], (0, duration), np.r_[R0, V0],
                    method="DOP853", rtol=1e-12, atol=1e-9, dense_output=True)
    y = sol.sol(t_out)
    return y[:3].T, y[3:].T


def _error_free_imu(duration, rate_hz):
    t_imu = np.arange(int(round(duration * rate_hz)) + 1) / rate_hz
    return t_imu, np.tile(W_B, (len(t_imu), 1)), np.zeros((len(t_imu), 3))


def _imu_only_log(duration, rate_hz, sigma_r=5.0, sigma_v=0.1):
    t_imu, gyro, accel = _error_free_imu(duration, rate_hz)
    initial = SimpleNamespace(
        r_eci=R0, v_eci=V0, q_ib=np.array([1.0, 0, 0, 0]), gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
        clock_bias=0.0, clock_drift=0.0, sigma_r=np.full(3, sigma_r), sigma_v=np.full(3, sigma_v),
        sigma_att=np.full(3, 1.7e-3), sigma_gyro_bias=np.full(3, 4.85e-7), sigma_accel_bias=np.full(3, 1.96e-4),
        sigma_clock_bias=100.0, sigma_clock_drift=1.0)
    imu = ImuLog(t=t_imu, gyro=gyro, accel=accel, spec=imu_spec(
        rate_hz=rate_hz, gyro_noise_sigma=4.85e-6, accel_noise_sigma=9.8e-4, gyro_bias_sigma=4.85e-7,
        gyro_bias_tau_s=5400.0, accel_bias_sigma=1.96e-4, accel_bias_tau_s=5400.0, accel_resolution=0.0))
    return SimpleNamespace(path=None, epoch_gps_s=1325037600, initial=initial, imu=imu, gnss=None, star=None,
                           star_vectors=None, ephemeris=None)


def _propagate(mode, duration=600.0, rate_hz=100.0):
    t_imu, gyro, accel = _error_free_imu(duration, rate_hz)
    t_key = np.arange(0, duration + 0.5, 1.0)
    seg = segment_imu(t_imu, t_key)
    noise = ImuNoise.from_sample_sigmas(4.85e-6, 9.8e-4, rate_hz)
    path = propagate(gyro, accel, seg, t_key, R0, V0, np.eye(3), np.zeros((len(t_key), 6)), GRAVITY, noise,
                       mode=mode)
    r_true, _ = _truth(duration, t_key)
    return np.linalg.norm(path.r - r_true, axis=1)


def test_imu_only_chain_reproduces_j2_orbit_over_600_s():
    """Error-free free-fall IMU data (100 Hz), 600 one-second intervals: the preintegrated chain with
    midpoint gravity + gravity variation along the path stays within 1 m of the DOP853 J2 orbit
    (measured 1.2e-4 m)."""
    err = _propagate("variation")
    assert err.max() < 1.0, f"IMU-only chain drifts {err.max():.3g} m from the J2 orbit in 600 s (bound 1 m)"
    assert err.max() < 1e-2, f"IMU-only chain error {err.max():.3g} m, expected ~1e-4 m"


def test_constant_gravity_shortcut_visibly_fails():
    """One constant gravity vector per interval taken at its start keyframe (the naive use of GTSAM's
    params) drifts hundreds of metres in 600 s (measured 783 m); midpoint-only gravity ~0.4 m."""
    err_start = _propagate("start")
    assert err_start.max() > 100.0, f"start-of-interval gravity drift {err_start.max():.3g} m, expected > 100 m"
    err_mid = _propagate("midpoint")
    assert 0.05 < err_mid.max() < 2.0, f"midpoint-only gravity drift {err_mid.max():.3g} m, expected ~0.4 m"


def test_graph_solution_of_imu_only_chain_matches_truth():
    """The IMU-only factor graph (priors at the truth, LM with outer gravity refresh, QR) solves to the
    J2 orbit within 1 m over 600 s (20 Hz data)."""
    log = _imu_only_log(600.0, 20.0)
    problem = Problem(log, SmootherOptions(use_pseudorange_rate=False), gravity=GRAVITY)
    state, _, _, _ = solve_batch(problem)
    r_true, _ = _truth(600.0, problem.t_key)
    err = np.linalg.norm(state.path.r - r_true, axis=1)
    assert err.max() < 1.0, f"IMU-only graph solution {err.max():.3g} m from the J2 orbit (bound 1 m)"
    np.testing.assert_allclose(rotmat_to_quat(state.path.rot[:1]), [[1, 0, 0, 0]], atol=1e-9)


def _linear_position_sigma(t_end, with_gradient, q_accel, p0_r, p0_v, sigma_ba, tau_a):
    """Linear covariance of [dr, dv, db_a] in free fall (paper eq. 4 with f = 0, so attitude does not
    couple): d(dv)/dt = E dr + R_ib db_a + n_a, Markov accel bias; E = dg/dr along the J2 orbit."""
    n = int(t_end)
    t = np.arange(n + 1, dtype=float)
    r_true, _ = _truth(t_end, t)
    grads = GRAVITY.gradient(r_true)
    p = np.diag([p0_r**2] * 3 + [p0_v**2] * 3 + [sigma_ba**2] * 3)
    sig = np.zeros(n + 1)
    sig[0] = np.sqrt(np.trace(p[:3, :3]))
    for k in range(n):
        rot = rotvec_to_rotmat((W_B * (k + 0.5))[None])[0]
        f = np.zeros((9, 9))
        f[:3, 3:6] = np.eye(3)
        if with_gradient:
            f[3:6, :3] = grads[k]
        f[3:6, 6:] = rot
        f[6:, 6:] = -np.eye(3) / tau_a
        qc = np.zeros((9, 9))
        qc[3:6, 3:6] = q_accel * np.eye(3)
        qc[6:, 6:] = 2 * sigma_ba**2 / tau_a * np.eye(3)
        m = np.zeros((18, 18))
        m[:9, :9], m[:9, 9:], m[9:, 9:] = -f, qc, f.T
        em = expm(m)
        phi = em[9:, 9:].T
        p = phi @ p @ phi.T + phi @ em[:9, 9:]
        sig[k + 1] = np.sqrt(np.trace(p[:3, :3]))
    return sig


def _smoother_sigma_after(duration, **opts):
    log = _imu_only_log(duration, 20.0)
    problem = Problem(log, SmootherOptions(use_pseudorange_rate=False, **opts), gravity=GRAVITY)
    state, graph, values, _ = solve_batch(problem)
    ks = [len(problem.t_key) - 1]
    cov_pose, cov_vel = qr_marginals(graph, values, ks)
    sig_r, _, _ = covariance_blocks(state.path.rot[ks], cov_pose, cov_vel).sigmas()
    return float(np.linalg.norm(sig_r[0]))


def test_gravity_gradient_coupling_is_in_the_graph():
    """Over an 800 s unaided arc from 5 m / 0.1 m/s with the paper's accelerometer (noise 100 ug at 20 Hz,
    bias 20 ug Markov 1.5 h), the smoother's 3-D position sigma against a linear covariance analysis
    (paper eq. 4 in free fall): with gravity variables tied to the model by the gradient (model error
    switched off) it matches the analysis *with* E = dg/dr; with gravity a constant of each IMU factor it
    matches the analysis without E (the coupling those factors leave out: 1.8 %, measured)."""
    duration = 800.0
    q_accel = 9.8e-4**2 / 20.0
    lin_no = _linear_position_sigma(duration, False, q_accel, 5.0, 0.1, 1.96e-4, 5400.0)[-1]
    lin_e = _linear_position_sigma(duration, True, q_accel, 5.0, 0.1, 1.96e-4, 5400.0)[-1]
    with_vars = _smoother_sigma_after(duration, gravity_variables=True, gravity_error_sigma=1e-9)
    without = _smoother_sigma_after(duration, gravity_variables=False, gravity_error_sigma=0.0)
    msg = (f"3-D position sigma after {duration:.0f} s: smoother with gravity variables {with_vars:.2f} m, "
           f"without {without:.2f} m; linear analysis with gradient {lin_e:.2f} m, without {lin_no:.2f} m")
    print(msg)
    assert with_vars == pytest.approx(lin_e, rel=0.005), msg
    assert without == pytest.approx(lin_no, rel=0.005), msg
    assert abs(lin_e / lin_no - 1.0) > 0.01, msg


def test_hermite_midpoint_form_is_the_cubic_at_the_midpoints_and_fits_a_kepler_arc():
    """The closed form at s = 1/2 equals the general cubic Hermite interpolation, and on a two-body orbit sampled
    every 10 s it is within centimetres of the true midpoint (the cubic's error is h^4 |r''''| / 384)."""
    from fgnav.smoother.preintegration import KeyframePath, hermite_midpoints, hermite_positions

    gm, a = 3.986004418e14, 7.0e6
    n = np.sqrt(gm / a**3)
    t = np.arange(0.0, 600.0, 10.0)
    t_mid = 0.5 * (t[:-1] + t[1:])

    def orbit(tt):
        return (a * np.stack([np.cos(n * tt), np.sin(n * tt), 0 * tt], axis=1),
                a * n * np.stack([-np.sin(n * tt), np.cos(n * tt), 0 * tt], axis=1))

    r, v = orbit(t)
    zeros = np.zeros((len(t), 3))
    path = KeyframePath(t=t, r=r, v=v, rot=np.tile(np.eye(3), (len(t), 1, 1)), gyro_bias=zeros, accel_bias=zeros)
    ks = np.arange(len(t) - 1)
    mid = hermite_midpoints(path, ks)
    np.testing.assert_allclose(mid, hermite_positions(path, ks, t_mid), rtol=0, atol=1e-8)
    np.testing.assert_allclose(hermite_midpoints(path, 7), mid[7], rtol=0, atol=0)
    error = np.linalg.norm(mid - orbit(t_mid)[0], axis=1)
    bound = 10.0**4 * a * n**4 / 384
    assert np.max(error) < 1.01 * bound
    assert np.max(error) > 0.5 * bound  # the bound is the cubic's own error, not a loose one

