"""Subsystem evaluations (GPS alone, CNS alone, SINS alone) against analytic and by-hand truths."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_specs import GNSS_SPEC, star_spec
from test_evaluate_metrics import EPOCH, circular_orbit, make_runlog, quat_exp, quat_mul

from fgnav.evaluate import subsystems
from fgnav.runlog import GnssLog, read_runlog, write_runlog


def _visible_pseudoranges(log, t_epochs, clock_bias=150.0, clock_drift=0.3, sigma=0.0, seed=0):
    """Pseudoranges of satellites whose line of sight clears the local horizon, from the shared model."""
    from fgnav.frames import EarthOrientation
    from fgnav.gnss.constellation import builtin_constellation
    from fgnav.gnss.geometry import predict_pseudorange, transmit_states_eci

    eph = builtin_constellation(EPOCH)
    prns = np.asarray(eph.prns)
    t_rows = np.repeat(t_epochs, prns.size)
    prn_rows = np.tile(prns, t_epochs.size)
    r, v = circular_orbit(t_rows)
    earth = EarthOrientation(EPOCH, -1.0, float(t_epochs[-1]) + 1.0)
    sats = transmit_states_eci(eph, earth, EPOCH, t_rows, prn_rows, r)
    rho, rate, los = predict_pseudorange(r, v, clock_bias, clock_drift, sats)
    up = np.einsum("ni,ni->n", los, r / np.linalg.norm(r, axis=1, keepdims=True)) > 0.05
    keep = up & sats.valid
    rng = np.random.default_rng(seed)
    noise = rng.normal(0, sigma, keep.sum()) if sigma else 0.0
    gnss = GnssLog(t=t_rows[keep], prn=prn_rows[keep], pseudorange=rho[keep] + noise,
                   pseudorange_rate=rate[keep], spec=GNSS_SPEC)
    return gnss, eph.to_datasets(), los[keep]


@pytest.fixture(scope="module")
def gps_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("gps") / "run.h5"
    log = make_runlog(path, t_end=200.0, truth_dt=0.5, gaps=(), star_only_gaps=())
    return path, log


def test_point_solution_recovers_noise_free_position_clock_and_velocity(gps_log, tmp_path):
    path, log = gps_log
    log.gnss, log.ephemeris, los = _visible_pseudoranges(log, np.arange(0.0, 200.5, 20.0))
    write_runlog(tmp_path / "g.h5", log)
    sol = subsystems.gps_point_solution(read_runlog(tmp_path / "g.h5"))
    assert np.all(sol.n_sats >= 6), sol.n_sats
    assert np.max(np.abs(sol.pos_err)) < 1e-3, f"noise-free position error {np.max(np.abs(sol.pos_err))} m > 1 mm"
    np.testing.assert_allclose(sol.clock_bias_m, 150.0, atol=1e-3)
    assert np.max(np.abs(sol.vel_err)) < 1e-4, f"velocity error {np.max(np.abs(sol.vel_err))} m/s > 0.1 mm/s"
    np.testing.assert_allclose(sol.clock_drift_mps, 0.3, atol=1e-4)
    # GDOP / PDOP by hand at the first epoch: H = [-u, 1], G = (H^T H)^-1
    first = log.gnss.t == 0.0
    h = np.concatenate([-los[first], np.ones((first.sum(), 1))], axis=1)
    g = np.linalg.inv(h.T @ h)
    np.testing.assert_allclose(sol.gdop[0], np.sqrt(np.trace(g)), rtol=1e-6)
    np.testing.assert_allclose(sol.pdop[0], np.sqrt(np.trace(g[:3, :3])), rtol=1e-6)


def test_point_solution_error_scales_with_pdop_and_sigma(gps_log, tmp_path):
    path, log = gps_log
    sigma = 15.0
    log.gnss, log.ephemeris, _ = _visible_pseudoranges(log, np.arange(0.0, 200.5, 1.0), sigma=sigma, seed=4)
    sol = subsystems.gps_point_solution(log)
    rms3 = np.sqrt(np.mean(np.sum(sol.pos_err**2, axis=1)))
    expected = sigma * np.sqrt(np.mean(sol.pdop**2))  # E|e|^2 = sigma^2 PDOP^2
    # 201 epochs of 3-D errors: relative sampling error of the RMS about 1/sqrt(2*603) = 3 %
    assert abs(rms3 / expected - 1) < 0.15, f"3-D RMS {rms3:.2f} m vs sigma*PDOP {expected:.2f} m (15 %)"
    s = sol.summary()
    assert s["n_solved"] == 201 and s["pos_rms_m"][3] == pytest.approx(rms3)


def test_star_tracker_errors_in_body_and_sensor_axes(gps_log, tmp_path):
    path, log = gps_log
    q_bs = quat_exp(np.array([[0.0, np.pi / 2, 0.0]]))[0]  # sensor boresight z along body -x
    d_s = np.array([1e-4, 2e-4, 6e-4])
    w, x, y, z = q_bs
    r_bs = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    d_b = r_bs @ d_s
    q_true = log.truth.q_ib[::4]
    log.star.t = log.truth.t[::4]
    log.star.q_ib = quat_mul(q_true, quat_exp(-np.tile(d_b, (q_true.shape[0], 1))))
    log.star.spec = star_spec(q_bs=q_bs, sigma_cross=5e-5, sigma_roll=3e-4)
    err = subsystems.star_tracker_errors(log)
    np.testing.assert_allclose(err.datt_body, np.tile(d_b, (err.t.size, 1)), atol=1e-10)
    np.testing.assert_allclose(err.datt_sensor, np.tile(d_s, (err.t.size, 1)), atol=1e-10)
    s = err.summary()
    np.testing.assert_allclose(s["att_sensor_rms_rad"], [*d_s, np.linalg.norm(d_s)], rtol=1e-6)


def test_free_inertial_drift_from_initial_velocity_error_is_dv_times_t(tmp_path):
    from fgnav.ins import InsState, propagate

    path = tmp_path / "run.h5"
    log = make_runlog(path, t_end=60.0, truth_dt=0.1, gaps=(), star_only_gaps=())
    tr = log.truth
    traj = propagate(InsState(tr.r_eci[0], tr.v_eci[0], tr.q_ib[0]), log.imu.gyro, log.imu.accel, 0.1,
                     epoch_gps_s=EPOCH)
    tr.r_eci, tr.v_eci, tr.q_ib = traj.r_eci, traj.v_eci, traj.q_ib
    dv0 = np.array([0.0, 0.1, 0.0])
    log.initial.r_eci, log.initial.v_eci, log.initial.q_ib = tr.r_eci[0], tr.v_eci[0] + dv0, tr.q_ib[0]
    err = subsystems.free_inertial(log)
    at_end = err.dr_eci[-1]
    # over 60 s the gravity gradient changes dv0 * t by about (n t)^2 / 2 ~ 0.2 %
    np.testing.assert_allclose(at_end, dv0 * 60.0, atol=0.05, err_msg="free-inertial drift dv0 * t after 60 s")
    assert np.max(np.abs(err.datt)) < 1e-9
    assert err.summary()["at"]["end"]["pos_3d_m"] == pytest.approx(6.0, rel=0.01)
