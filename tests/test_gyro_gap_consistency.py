"""Attitude through a star-tracker gap: the estimators' gyro noise models predict the Monte Carlo spread of the
attitude error that the simulated gyro builds.

Without star frames the attitude is dead-reckoned from the gyro: the error grows from the gyro-bias error
(sigma_b T, 1 deg/h = 1 arcsec/s) and the angle random walk (sigma sqrt(dt T), sigma per sample), and the body
rate of an LVLH hold (orbit rate about -y) turns it between roll and yaw (dtheta' = -[w x] dtheta - db_g - n_g,
body frame). Here the gyro samples come from the simulator's IMU model (:func:`fgnav.sensors.imu.simulate_imu`,
the Markov bias and white noise of eq. 9) and are integrated as rotations by the test itself; the EKF's error
model (:mod:`fgnav.baselines.ekf.model`, process noise from the run log's ``ImuSpec``) and the smoother's GTSAM
preintegration (:class:`fgnav.smoother.preintegration.ImuNoise`) must predict the spread of the errors over
the runs: mean NEES within its chi-square(3 N) / N bounds and each axis's variance within chi-square(N) / N
(two-sided 99.9 %). A last test checks, through a simulated run log, that the specs the estimators read are the
noise the simulator drew (gyro white noise, star-tracker errors with the boresight as yaw).
"""

import functools

import gtsam
import numpy as np
import pytest
from scenario_cuts import cut_scenario
from scipy.stats import chi2
from sensor_specs import imu_spec

from fgnav import attitude as att
from fgnav.baselines.ekf import model
from fgnav.config import load_scenario
from fgnav.sensors.imu import ImuSpec as SimImuSpec
from fgnav.sensors.imu import simulate_imu
from fgnav.sensors.startracker import star_tracker_covariance_body
from fgnav.sim import build_runlog
from fgnav.smoother.preintegration import ImuNoise, make_params

DEG_PER_H = np.radians(1.0) / 3600.0
ARCSEC = np.radians(1.0) / 3600.0
ORBIT_RATE = np.array([0.0, -1.13e-3, 0.0])  # rad/s, body rate of an LVLH hold at 420 km
RATE_HZ = 10.0
GAP_S = 600.0
N_RUNS = 300
SEED = 11


# (gyro white noise per 10 Hz sample, stationary bias sigma, bias tau, initial bias sigma, initial attitude sigmas)
CASES = {
    # the gap of scenarios/leo420_star_outage.toml: 1 deg/h per 100 Hz sample (0.1 arcsec/sqrt(s)), the paper's
    # 0.1 deg/h Markov bias (1.5 h) known to 0.03 deg/h going in (what the EKF reaches there), yaw (the tracker
    # boresight) known to 60 arcsec, which the orbit rate turns into roll (39 deg in 600 s)
    "boresight_yaw_into_roll": (1.0 * DEG_PER_H * np.sqrt(10.0), 0.1 * DEG_PER_H, 5400.0, 0.03 * DEG_PER_H,
                                np.array([5.0, 5.0, 60.0]) * ARCSEC),
    # angle random walk alone: 20 deg/h per 10 Hz sample = 6.3 arcsec/sqrt(s), 155 arcsec after 600 s
    "angle_random_walk": (20.0 * DEG_PER_H, 0.0, 5400.0, 0.0, np.zeros(3)),
    # a fast Markov bias (tau = the gap) starting at zero: all of its share comes from the drive 2 sigma^2 / tau
    "markov_bias_drive": (1.0 * DEG_PER_H, 0.1 * DEG_PER_H, 600.0, 0.0, np.zeros(3)),
}


@functools.cache
def _dead_reckoning_errors(case: str) -> np.ndarray:
    """Body-frame attitude errors (N_RUNS, 3) after GAP_S of integrating the simulated gyro samples of CASES[case]
    (zero bias estimate), from initial errors drawn with its per-axis sigmas; truth turns at ORBIT_RATE."""
    gyro_noise, bias_sigma, tau, bias_sigma0, att_sigma0 = CASES[case]
    spec = SimImuSpec(rate_hz=RATE_HZ, gyro_noise_sigma=gyro_noise, gyro_bias_sigma=bias_sigma,
                      gyro_bias_tau_s=tau, gyro_bias_initial_sigma=bias_sigma0, accel_noise_sigma=0.0,
                      accel_bias_sigma=0.0, accel_bias_tau_s=tau)
    n = int(round(GAP_S * RATE_HZ))
    t = np.arange(n + 1) / RATE_HZ
    w = np.tile(ORBIT_RATE, (n + 1, 1))
    seeds = np.random.SeedSequence(SEED).spawn(N_RUNS + 1)
    gyro = np.stack([simulate_imu(t, w, np.zeros_like(w), spec, np.random.default_rng(s)).gyro for s in seeds[1:]])
    dtheta0 = np.random.default_rng(seeds[0]).standard_normal((N_RUNS, 3)) * att_sigma0
    q_est = att.quat_from_rotvec(-dtheta0)  # R_true(0) = I = R_est Exp(dtheta0)
    dt = 1.0 / RATE_HZ
    for k in range(n):  # zero-order hold of sample k over [t_k, t_k+1]
        q_est = att.quat_multiply(q_est, att.quat_from_rotvec(gyro[:, k] * dt))
    q_true = att.quat_from_rotvec(ORBIT_RATE * GAP_S)
    return att.attitude_error_body(np.broadcast_to(q_true, q_est.shape), att.quat_normalize(q_est))


def _ekf_attitude_covariance(case: str, body_rate: np.ndarray = ORBIT_RATE) -> np.ndarray:
    """The EKF's attitude covariance (3,3) after GAP_S without star frames for CASES[case]: its process noise
    from the run log's IMU spec (per-sample sigma at RATE_HZ), its error dynamics at ``body_rate``, P propagated
    in 1 s steps from diag(att_sigma0^2, bias_sigma0^2)."""
    gyro_noise, bias_sigma, tau, bias_sigma0, att_sigma0 = CASES[case]
    spec = imu_spec(rate_hz=RATE_HZ, gyro_noise_sigma=gyro_noise, gyro_bias_sigma=bias_sigma, gyro_bias_tau_s=tau)
    noise = model.noise_psd(spec, None, 1.0 / RATE_HZ, 0.0)
    F = model.error_dynamics(np.eye(3), np.zeros(3), body_rate, np.zeros((3, 3)), noise)
    phi, qd = model.discretize(F, model.noise_covariance_rate(np.eye(3), noise), 1.0)
    P = np.zeros((noise.n_state, noise.n_state))
    P[model.TH_IDX, model.TH_IDX] = np.diag(np.asarray(att_sigma0, float) ** 2)
    P[model.BG_IDX, model.BG_IDX] = np.eye(3) * bias_sigma0**2
    for _ in range(int(GAP_S)):
        P = phi @ P @ phi.T + qd
    return P[model.TH_IDX, model.TH_IDX]


def _assert_predicts(errors, cov, what):
    n = len(errors)
    nees = float(np.mean(np.einsum("ni,ij,nj->n", errors, np.linalg.inv(cov), errors)))
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n) / n
    assert lo < nees < hi, f"{what}: mean NEES {nees:.2f} over {n} runs outside [{lo:.2f}, {hi:.2f}]"
    ratio = np.mean(errors**2, axis=0) / np.diag(cov)
    lo1, hi1 = chi2.ppf([0.0005, 0.9995], n) / n
    assert np.all((ratio > lo1) & (ratio < hi1)), (
        f"{what}: Monte Carlo / predicted variance per axis {np.round(ratio, 2)} outside [{lo1:.2f}, {hi1:.2f}] "
        f"(predicted sigmas {np.round(np.sqrt(np.diag(cov)) / ARCSEC, 1)} arcsec)")


@pytest.mark.parametrize("case", list(CASES))
def test_ekf_covariance_predicts_gyro_dead_reckoning_spread(case):
    _assert_predicts(_dead_reckoning_errors(case), _ekf_attitude_covariance(case), f"EKF, {case}")


def test_a_wrong_turn_of_the_error_is_caught():
    """The check can fail: the same errors against the covariance propagated with the body rate reversed
    (the error turning the wrong way between yaw and roll) give a NEES far outside its bounds."""
    wrong = _ekf_attitude_covariance("boresight_yaw_into_roll", body_rate=-ORBIT_RATE)
    with pytest.raises(AssertionError, match="mean NEES"):
        _assert_predicts(_dead_reckoning_errors("boresight_yaw_into_roll"), wrong, "EKF, body rate reversed")


def test_smoother_preintegration_predicts_angle_random_walk_spread():
    """GTSAM's preintegrated rotation covariance over the gap, with the smoother's gyro PSD from the per-sample
    sigma (``ImuNoise.from_sample_sigmas``), predicts the spread of the simulated gyro's white noise
    integrated along the hold (no bias: the smoother carries the bias as its own variables)."""
    gyro_noise = CASES["angle_random_walk"][0]
    noise = ImuNoise.from_sample_sigmas(gyro_noise, 1e-4, RATE_HZ)
    pim = gtsam.PreintegratedImuMeasurements(make_params(np.zeros(3), noise), gtsam.imuBias.ConstantBias())
    dt = 1.0 / RATE_HZ
    for _ in range(int(round(GAP_S * RATE_HZ))):
        pim.integrateMeasurement(np.zeros(3), ORBIT_RATE, dt)
    cov = np.asarray(pim.preintMeasCov())[:3, :3]  # rotation block, body frame of the end (right perturbation)
    _assert_predicts(_dead_reckoning_errors("angle_random_walk"), cov, "smoother preintegration, angle random walk")


def test_run_log_gives_the_estimators_the_simulated_gyro_and_star_noise(tmp_path):
    """What the estimators read (the run log's IMU and star specs) is what the simulator drew: on a 300 s cut of
    scenarios/leo420_star_outage.toml, the gyro samples minus (I + S + M) w_true and the true bias scatter with
    the spec's per-sample sigma (30,000 samples per axis: within 3 %), and the star frames' body-frame errors with
    the covariance both estimators build from the star spec (``star_tracker_covariance_body``; each axis's
    variance within chi-square(N) / N, 99.9 %)."""
    sc = load_scenario(cut_scenario(tmp_path, "leo420_star_outage", 300.0))
    log, _ = build_runlog(sc)
    tr, imu, star = log.truth, log.imu, log.star
    assert imu.spec.gyro_noise_sigma == pytest.approx(sc.imu.gyro_noise_sigma, rel=1e-12)
    assert imu.spec.gyro_bias_sigma == pytest.approx(sc.imu.gyro_bias_sigma, rel=1e-12)
    assert imu.spec.gyro_bias_tau_s == pytest.approx(sc.imu.gyro_bias_tau_s, rel=1e-12)
    k_gyro = tr.extra["imu_calibration"]["gyro_k"]
    white = imu.gyro - tr.w_ib_b @ k_gyro.T - tr.gyro_bias
    ratio = white.std(axis=0) / imu.spec.gyro_noise_sigma
    assert np.all(np.abs(ratio - 1.0) < 0.03), f"gyro white noise / spec sigma per axis {np.round(ratio, 4)}"

    i_t = np.searchsorted(tr.t, star.t - 1e-9)
    e = att.attitude_error_body(tr.q_ib[i_t], star.q_ib)
    cov = star_tracker_covariance_body(star.spec.q_bs, star.spec.sigma_cross, star.spec.sigma_roll)
    n = len(e)
    var_ratio = np.mean(e**2, axis=0) / np.diag(cov)
    lo, hi = chi2.ppf([0.0005, 0.9995], n) / n
    assert np.all((var_ratio > lo) & (var_ratio < hi)), (
        f"star error variance / estimator model per axis {np.round(var_ratio, 2)} outside [{lo:.2f}, {hi:.2f}]")
    assert np.sqrt(cov[2, 2]) == pytest.approx(sc.star_tracker.sigma_roll, rel=1e-9), "yaw is the boresight"
