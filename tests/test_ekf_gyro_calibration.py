"""The EKF's optional gyro calibration states (scale factors and misalignments of eq. 9,
w_meas = (I + S + M) w + b + n): their columns of F against eq. 9, the filter's transition against the exact
rotation of a constant body rate, a simulated run with slews where they converge to the simulator's draw
and cut the attitude error, and the default (off) leaving the filter as it was."""

from pathlib import Path

import numpy as np
import pytest
from scenario_cuts import SCENARIOS, state_errors

from fgnav import attitude as att
from fgnav.baselines.ekf import EkfOptions, model, run_ekf
from fgnav.baselines.ekf.engine import ErrorStateEkf
from fgnav.config import load_scenario, scenario_text_with
from fgnav.gravity import EstimatorGravity
from fgnav.runlog import InitialState
from fgnav.sensors.imu import _scale_misalignment, _streams
from fgnav.sim import _N_STREAMS, _STREAM_IMU, build_runlog

EPOCH = 1325037600
ARCSEC = np.pi / (180.0 * 3600.0)
OFF_DIAGONAL = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]


def _noise(scale_sigma: float, misalignment_sigma: float) -> model.NoiseModel:
    return model.NoiseModel(gyro_psd=1e-12, accel_psd=1e-8, gyro_bias_psd=1e-16, accel_bias_psd=1e-14,
                            gyro_bias_tau_s=5400.0, accel_bias_tau_s=5400.0, clock_q_bias=1e-2, clock_q_drift=1e-2,
                            clock_beta=0.0, gravity_psd=1e-8, empirical_sigma=7e-5,
                            gyro_scale_sigma=scale_sigma, gyro_misalignment_sigma=misalignment_sigma)


def test_calibration_columns_are_eq9_and_follow_the_existing_states():
    """F's columns of the calibration states give -dK w for dK = S + M built from the states (eq. 9), placed
    after the 20 states of the default filter, whose block of F they leave as it was."""
    rng = np.random.default_rng(3)
    w = rng.standard_normal(3) * 0.02
    ds, dm = rng.standard_normal(3) * 3e-4, rng.standard_normal(6) * 5e-5
    dK = np.diag(ds)
    for (i, j), m in zip(OFF_DIAGONAL, dm, strict=True):
        dK[i, j] = m
    rot = att.quat_to_rotmat(att.quat_from_rotvec([0.3, -0.2, 0.5]))
    f_b, E = np.array([0.0, 0.0, 0.01]), np.eye(3) * 1e-6
    noise = _noise(3e-4, 5e-5)
    assert noise.n_state == 29 and noise.scale_idx == slice(20, 23) and noise.misalignment_idx == slice(23, 29)
    F = model.error_dynamics(rot, f_b, w, E, noise)
    np.testing.assert_allclose(F[model.TH_IDX, 20:] @ np.concatenate([ds, dm]), -dK @ w, rtol=1e-12, atol=1e-20)
    assert not F[20:].any()  # random constants
    np.testing.assert_array_equal(F[:20, :20], model.error_dynamics(rot, f_b, w, E, _noise(0.0, 0.0)))
    order = model.state_order(True, True, True).split(",")
    assert len(order) == 29 and order[20:23] == ["sg_x", "sg_y", "sg_z"] and order[23] == "mg_xy"
    assert _noise(0.0, 1e-5).misalignment_idx == slice(20, 26) and _noise(1e-4, 0.0).n_state == 23


def _filter(gyro: np.ndarray, dt: float, noise: model.NoiseModel) -> ErrorStateEkf:
    initial = InitialState(
        r_eci=np.array([6938.0e3, 0.0, 0.0]), v_eci=np.array([0.0, 0.0, 7500.0]), q_ib=np.array([1.0, 0, 0, 0]),
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3), clock_bias=0.0, clock_drift=0.0, sigma_r=np.ones(3),
        sigma_v=np.ones(3), sigma_att=np.ones(3) * 1e-4, sigma_gyro_bias=np.ones(3) * 1e-7,
        sigma_accel_bias=np.ones(3) * 1e-4, sigma_clock_bias=1.0, sigma_clock_drift=1.0)
    return ErrorStateEkf(initial, np.arange(len(gyro)) * dt, gyro, np.zeros_like(gyro), dt, EstimatorGravity(EPOCH),
                         noise)


def test_transition_carries_a_calibration_error_into_the_attitude_as_the_exact_rotation():
    """A body turning at a constant 1 deg/s for 30 s under a gyro with calibration error dK: the filter, which
    takes K = 0, integrates w_meas = (I + dK) w; the truth is q0 Exp(w T). Its transition Phi (thirty 1 s
    steps) maps the calibration states onto the attitude error Log(q_est* q_true) to first order in dK
    (relative second-order terms ~ |dK| = 1e-3; measured 3.5e-4), including the -[w x] coupling
    (|w T| = 0.52 rad: 12 % of the error here)."""
    dt, n_steps = 0.01, 3000
    w = np.radians(1.0) * np.array([0.48, -0.6, 0.64])
    rng = np.random.default_rng(11)
    ds, dm = rng.standard_normal(3) * 3e-4, rng.standard_normal(6) * 3e-4
    dK = model.gyro_calibration_matrix(ds, dm)
    gyro = np.tile((np.eye(3) + dK) @ w, (n_steps + 1, 1))
    ekf = _filter(gyro, dt, _noise(3e-4, 3e-4))
    phi = np.eye(ekf.n_state)
    for k in range(100, n_steps + 1, 100):
        ekf.predict(k)
        phi = ekf.phi @ phi
    q_true = att.quat_from_rotvec(w * n_steps * dt)
    dtheta = att.attitude_error_body(q_true, ekf.q)
    predicted = phi[model.TH_IDX, 20:] @ np.concatenate([ds, dm])
    coupling_free = -dK @ w * n_steps * dt
    assert np.linalg.norm(predicted - coupling_free) > 0.05 * np.linalg.norm(dtheta)
    np.testing.assert_allclose(predicted, dtheta, atol=2e-3 * np.linalg.norm(dtheta))


def _slew_scenario(tmp_path: Path, seed: int = 1) -> Path:
    """The continuous paper scenario cut to 800 s with four 90 deg eigen-axis slews at 1 deg/s (about body x,
    then z, then y, then back to the LVLH hold) and a 300 ppm gyro scale factor sigma (misalignment: the
    paper's 10 arcsec)."""
    q0 = np.array([0.70535704, 0.04972671, -0.70610417, -0.03762444])  # the LVLH attitude at t = 0
    targets = []
    for axis in ([1, 0, 0], [0, 0, 1], [0, 1, 0]):
        q0 = att.quat_multiply(q0, att.quat_from_rotvec(np.radians(90.0) * np.asarray(axis, float)))
        targets.append([float(x) for x in q0])
    slew = {"max_rate_deg_per_s": 1.0, "max_accel_deg_per_s2": 0.1}
    slews = [{"start_s": start, "target": "inertial", "target_q_ib": q, **slew}
             for start, q in zip((60.0, 240.0, 420.0), targets, strict=True)]
    slews.append({"start_s": 600.0, "target": "lvlh", **slew})
    path = tmp_path / "slews.toml"
    path.write_text(scenario_text_with(SCENARIOS / "lu2011_continuous.toml",
                                       {"run.duration_s": 800.0, "run.seed": seed, "imu.gyro_scale_sigma_ppm": 300.0,
                                        "slew": slews}, drop_tables=("outage",)))
    return path


@pytest.fixture(scope="module")
def slew_log(tmp_path_factory):
    sc = load_scenario(_slew_scenario(tmp_path_factory.mktemp("gyrocal")))
    return sc, build_runlog(sc)[0]


def test_truth_holds_the_simulated_calibration(slew_log):
    """/truth/imu_calibration gyro_k is the matrix drawn from the IMU's first child stream (eq. 9)."""
    sc, log = slew_log
    imu_rng = np.random.default_rng(np.random.SeedSequence(sc.run.seed).spawn(_N_STREAMS)[_STREAM_IMU])
    K = _scale_misalignment(_streams(imu_rng)[0], 300e-6, 10.0 * ARCSEC)
    np.testing.assert_array_equal(log.truth.extra["imu_calibration"]["gyro_k"], K)
    assert np.max(np.abs(np.diag(K) - 1.0)) > 100e-6


def test_scale_factors_converge_through_slews_and_cut_the_attitude_error(slew_log):
    """Through the slews the estimated scale factors and misalignments lie within 3 sigma of the simulator's
    draw, with sigmas well inside the priors, and the attitude error (RMS after 100 s, filter and RTS) is smaller
    with the states than without them (measured on seed 1: filter 19.5 / 7.6 / 22.6 arcsec roll / pitch / yaw
    without, 2.4 / 3.4 / 9.9 with; RTS 10.0 / 5.7 / 22.2 and 1.6 / 1.7 / 4.9)."""
    _, log = slew_log
    K = log.truth.extra["imu_calibration"]["gyro_k"]
    plain = run_ekf(log, EkfOptions(), rts=True)
    cal = run_ekf(log, EkfOptions(gyro_scale_sigma=300e-6, gyro_misalignment_sigma=10.0 * ARCSEC), rts=True)
    for name in ("ekf", "ekf-rts"):
        est = cal[name]
        scale, sigma = est.attrs["gyro_scale_ppm"], est.attrs["gyro_scale_sigma_ppm"]
        assert np.all(np.abs(scale - (np.diag(K) - 1.0) * 1e6) < 3.0 * sigma)
        assert np.all(sigma < 0.1 * 300.0)
        mis, mis_sigma = est.attrs["gyro_misalignment_arcsec"], est.attrs["gyro_misalignment_sigma_arcsec"]
        assert np.all(np.abs(mis - np.array([K[i, j] for i, j in OFF_DIAGONAL]) / ARCSEC) < 3.0 * mis_sigma)
        assert np.all(mis_sigma < 0.7 * 10.0)
        rms = {}
        for label, run in (("plain", plain), ("cal", cal)):
            dtheta = state_errors(run[name], log)[2][run[name].t > 100.0]
            rms[label] = np.sqrt(np.mean(dtheta**2, axis=0))
        assert np.all(rms["cal"] < rms["plain"]), (name, rms)
        assert np.linalg.norm(rms["cal"]) < 0.6 * np.linalg.norm(rms["plain"]), (name, rms)
        assert est.cov.shape[1] == 29 and est.state_order.split(",")[-1] == "mg_zy"


def test_off_by_default_and_constant_without_measurements(slew_log):
    """Both sigmas 0 (the default): the 20-state filter with no calibration attributes. With the states on and no
    measurement, the nominal calibration stays zero, so the nominal trajectory is bit-identical to the default
    filter's; the calibration block of P stays its prior (random constants) and the rest of P only grows (the
    calibration uncertainty adds to the attitude's)."""
    _, log = slew_log
    blind = {"use_star": False, "use_pseudorange": False, "use_pseudorange_rate": False}
    default = run_ekf(log, EkfOptions(**blind))["ekf"]
    assert default.cov.shape[1] == 20 and default.state_order == model.STATE_ORDER_EMPIRICAL
    assert not any(k.startswith("gyro_") for k in default.attrs)
    on = run_ekf(log, EkfOptions(gyro_scale_sigma=300e-6, gyro_misalignment_sigma=10.0 * ARCSEC, **blind))["ekf"]
    for field in ("r_eci", "v_eci", "q_ib", "gyro_bias", "accel_bias", "clock_bias"):
        np.testing.assert_array_equal(getattr(on, field), getattr(default, field))
    prior = np.diag([300e-6**2] * 3 + [(10.0 * ARCSEC) ** 2] * 6)
    np.testing.assert_array_equal(on.cov[-1, 20:, 20:], prior)
    np.testing.assert_array_equal(on.attrs["gyro_scale_sigma_ppm"], np.full(3, 300.0))
    growth = on.cov[-1, :20, :20] - default.cov[-1]
    scale = np.sqrt(np.outer(np.diag(on.cov[-1, :20, :20]), np.diag(on.cov[-1, :20, :20])))
    assert np.linalg.eigvalsh(growth / scale).min() > -1e-9
    assert np.all(np.diag(growth)[model.TH_IDX] > 0.0)
