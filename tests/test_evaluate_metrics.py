"""Metrics against an independent numpy recomputation on small synthetic run-log / estimate pairs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2
from sensor_specs import GNSS_SPEC, STAR_SPEC, imu_spec

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, read_estimate, write_estimate
from fgnav.evaluate import metrics
from fgnav.runlog import GnssLog, ImuLog, InitialState, RunLog, StarLog, Truth, write_runlog

EPOCH = 1325037600
MU = 3.986004418e14


# ----------------------------------------------------------------------------------------------- by-hand helpers
def quat_mul(p, q):
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([pw * qw - px * qx - py * qy - pz * qz, pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx, pw * qz + px * qy - py * qx + pz * qw], axis=-1)


def quat_exp(phi):
    phi = np.atleast_2d(phi)
    a = np.linalg.norm(phi, axis=-1, keepdims=True)
    s = np.where(a > 0, np.sin(a / 2) / np.where(a > 0, a, 1), 0.5)
    return np.concatenate([np.cos(a / 2), s * phi], axis=-1)


def circular_orbit(t, a=6938e3, inc=1.7118):
    n = np.sqrt(MU / a**3)
    u = n * t
    r = a * np.stack([np.cos(u), np.sin(u) * np.cos(inc), np.sin(u) * np.sin(inc)], axis=1)
    v = a * n * np.stack([-np.sin(u), np.cos(u) * np.cos(inc), np.cos(u) * np.sin(inc)], axis=1)
    return r, v


def ric_by_hand(r, v):
    rad = r / np.linalg.norm(r, axis=1, keepdims=True)
    h = np.cross(r, v)
    cross = h / np.linalg.norm(h, axis=1, keepdims=True)
    intrack = np.cross(cross, rad)
    return np.stack([rad, intrack, cross], axis=1)


def _epochs_without(t_end, step, gaps):
    t = np.arange(0.0, t_end + 1e-9, step)
    keep = np.ones(t.size, dtype=bool)
    for a, b in gaps:
        keep &= ~((t >= a) & (t < b))
    return t[keep]


def make_runlog(path: Path, t_end=1200.0, truth_dt=0.1, gaps=((0.0, 200.0), (700.0, 800.0)),
                star_only_gaps=((1000.0, 1050.0),), star_dt=0.5, n_sats=6) -> RunLog:
    """A run log with a circular orbit truth, a slowly spinning body and GNSS / star epochs with gaps."""
    t = np.round(np.arange(0.0, t_end + 1e-9, truth_dt), 9)
    r, v = circular_orbit(t)
    w = np.array([1e-3, -2e-3, 1.1e-3])
    q = quat_exp(t[:, None] * w)
    t_gnss = _epochs_without(t_end, 1.0, gaps)
    t_star = _epochs_without(t_end, star_dt, tuple(gaps) + tuple(star_only_gaps))
    rows = np.repeat(t_gnss, n_sats)
    zeros3 = np.zeros(3)
    log = RunLog(
        epoch_gps_s=EPOCH,
        initial=InitialState(r[0] + 5.0, v[0] + 0.1, q[0], zeros3, zeros3, 0.0, 0.0, np.full(3, 5.0),
                             np.full(3, 0.1), np.full(3, 1.7e-3), np.full(3, 1e-6), np.full(3, 2e-4), 100.0, 1.0),
        imu=ImuLog(t=t, gyro=np.tile(w, (t.size, 1)), accel=np.zeros((t.size, 3)),
                   spec=imu_spec(rate_hz=1 / truth_dt)),
        gnss=GnssLog(t=rows, prn=np.tile(np.arange(1, n_sats + 1), t_gnss.size), pseudorange=np.zeros(rows.size),
                     pseudorange_rate=np.zeros(rows.size), spec=GNSS_SPEC),
        star=StarLog(t=t_star, q_ib=quat_exp(t_star[:, None] * w), spec=STAR_SPEC),
        truth=Truth(t=t, r_eci=r, v_eci=v, q_ib=q, w_ib_b=np.tile(w, (t.size, 1)), gyro_bias=np.zeros((t.size, 3)),
                    accel_bias=np.zeros((t.size, 3)), clock_bias=np.zeros(t.size), clock_drift=np.zeros(t.size)),
        attrs={"duration_s": t_end},
    )
    write_runlog(path, log)
    return log


def _diag_blocks(sigma: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ij->nij", np.asarray(sigma, float) ** 2, np.eye(3))


def make_estimate(path: Path, log: RunLog, dr, dv, dtheta, t=None, sigma_r=1.0, sigma_v=0.01, sigma_att=1e-4,
                  method="ekf", cov_r=None, wall_time_s=1.5) -> Estimate:
    """Estimate = truth + known errors at truth epochs ``t`` (default 1 Hz); dtheta: R_true = R_est Exp(dtheta).
    Covariance blocks diag(sigma^2), or the position block ``cov_r`` (3,3) when given."""
    tr = log.truth
    t = np.arange(0.0, tr.t[-1] + 1e-9, 1.0) if t is None else t
    idx = np.searchsorted(tr.t, t - 1e-9)
    n = t.size
    dr, dv, dtheta = (np.broadcast_to(np.asarray(x, float), (n, 3)) for x in (dr, dv, dtheta))
    q_est = quat_mul(tr.q_ib[idx], quat_exp(-dtheta))
    est = Estimate(method=method, epoch_gps_s=EPOCH, t=t, r_eci=tr.r_eci[idx] + dr, v_eci=tr.v_eci[idx] + dv,
                   q_ib=q_est, gyro_bias=np.zeros((n, 3)), accel_bias=np.zeros((n, 3)), clock_bias=np.full(n, 2.0),
                   clock_drift=np.zeros(n), sigma_r=np.broadcast_to(sigma_r, (n, 3)),
                   sigma_v=np.broadcast_to(sigma_v, (n, 3)), sigma_att=np.broadcast_to(sigma_att, (n, 3)),
                   cov_r=_diag_blocks(np.broadcast_to(sigma_r, (n, 3))) if cov_r is None else np.tile(cov_r, (n, 1, 1)),
                   cov_v=_diag_blocks(np.broadcast_to(sigma_v, (n, 3))),
                   cov_att=_diag_blocks(np.broadcast_to(sigma_att, (n, 3))), run_log=str(path),
                   wall_time_s=wall_time_s)
    write_estimate(path, est)
    return est


@pytest.fixture(scope="module")
def runlog(tmp_path_factory):
    path = tmp_path_factory.mktemp("metrics") / "run.h5"
    return path, make_runlog(path)


# ----------------------------------------------------------------------------------------------- tests
def test_constant_x_error_gives_unit_rms_and_known_rotation_gives_roll_pitch_yaw(runlog, tmp_path):
    path, log = runlog
    dtheta = np.array([1e-4, -2e-4, 3e-4])
    make_estimate(tmp_path / "e.h5", log, dr=[1.0, 0, 0], dv=[0, 0.05, 0], dtheta=dtheta)
    m = metrics.evaluate_files(path, tmp_path / "e.h5")
    a = m["all"]
    np.testing.assert_allclose(a["pos_rms_m"], [1, 0, 0, 1], atol=1e-6, err_msg="1 m x error: RMS [1,0,0,1]")
    np.testing.assert_allclose(a["pos_max_m"], [1, 0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(a["vel_rms_mps"], [0, 0.05, 0, 0.05], atol=1e-9)
    np.testing.assert_allclose(a["att_rms_rad"], [1e-4, 2e-4, 3e-4, np.linalg.norm(dtheta)], rtol=1e-6,
                               err_msg="body-frame attitude error roll/pitch/yaw/total")
    np.testing.assert_allclose(a["clock_rms_m"], 2.0)
    assert a["n_samples"] == 1201
    assert m["wall_time_s"] == 1.5


def test_random_errors_match_numpy_recomputation_j2000_and_ric(runlog, tmp_path):
    path, log = runlog
    rng = np.random.default_rng(7)
    n = 1201
    dr = rng.normal(0, [3.0, 1.0, 0.5], (n, 3))
    dv = rng.normal(0, 0.02, (n, 3))
    dth = rng.normal(0, [1e-4, 2e-4, 5e-5], (n, 3))
    make_estimate(tmp_path / "e.h5", log, dr=dr, dv=dv, dtheta=dth)
    m = metrics.evaluate_files(path, tmp_path / "e.h5")["all"]
    rms = np.sqrt(np.mean(dr**2, axis=0))
    mag = np.linalg.norm(dr, axis=1)
    np.testing.assert_allclose(m["pos_rms_m"], [*rms, np.sqrt(np.mean(mag**2))], rtol=1e-7)
    np.testing.assert_allclose(m["pos_max_m"], [*np.abs(dr).max(axis=0), mag.max()], rtol=1e-7)
    np.testing.assert_allclose(m["pos_p95_m"], [*np.percentile(np.abs(dr), 95, axis=0), np.percentile(mag, 95)],
                               rtol=1e-7)
    r_t, v_t = circular_orbit(np.arange(0.0, 1200.5, 1.0))
    dr_ric = np.einsum("nij,nj->ni", ric_by_hand(r_t, v_t), dr)
    np.testing.assert_allclose(m["pos_ric_rms_m"][:3], np.sqrt(np.mean(dr_ric**2, axis=0)), rtol=1e-6)
    np.testing.assert_allclose(m["pos_ric_rms_m"][3], m["pos_rms_m"][3], rtol=1e-9)
    np.testing.assert_allclose(m["att_rms_rad"][:3], np.sqrt(np.mean(dth**2, axis=0)), rtol=1e-5)


def test_windows_follow_measurement_gaps(runlog, tmp_path):
    path, log = runlog
    t = np.arange(0.0, 1200.5, 1.0)
    win = metrics.measurement_windows(log, t)
    # outages: both sensors absent before 200 s and after the last star epoch 699.5 s until 800 s
    assert win.outages == [(0.0, 200.0), (699.5, 800.0)], win.outages
    expect_outage = (t < 200) | ((t >= 700) & (t < 800))
    star_out = (t >= 1000) & (t < 1050)
    expect_signal = ~expect_outage & ~star_out
    expect_after = ((t >= 200) & (t < 500)) | ((t >= 800) & (t < 1100))
    np.testing.assert_array_equal(win.masks["outage"], expect_outage)
    np.testing.assert_array_equal(win.masks["signal"], expect_signal)
    np.testing.assert_array_equal(win.masks["after_outage"], expect_after)
    np.testing.assert_array_equal(win.masks["signal_steady"], expect_signal & ~expect_after)
    assert int(win.masks["signal_steady"].sum()) == 200 + 101


def test_single_missing_sample_is_not_an_outage():
    gaps = metrics.sensor_gaps(np.array([0.0, 1, 2, 4, 5, 6, 10, 11]), 0.0, 11.0)
    assert gaps == [(6.0, 10.0)], gaps


def test_window_statistics_and_reconvergence_time(runlog, tmp_path):
    path, log = runlog
    t = np.arange(0.0, 1200.5, 1.0)
    rng = np.random.default_rng(3)
    e = rng.normal(0, 0.5, (t.size, 3))
    grow = (t >= 700) & (t < 800)
    e[grow, 0] += 0.5 * (t[grow] - 700)
    decay = t >= 800
    e[decay, 0] += 50.0 * np.exp(-(t[decay] - 800) / 20.0)
    make_estimate(tmp_path / "e.h5", log, dr=e, dv=0.0, dtheta=0.0)
    m = metrics.evaluate_files(path, tmp_path / "e.h5")
    outage = (t < 200) | grow
    np.testing.assert_allclose(m["outage"]["pos_rms_m"][0], np.sqrt(np.mean(e[outage, 0] ** 2)), rtol=1e-7)
    steady = ((t >= 500) & (t < 700)) | (t >= 1100)
    rms_steady = np.sqrt(np.mean(np.sum(e[steady] ** 2, axis=1)))
    np.testing.assert_allclose(m["signal_steady"]["pos_rms_m"][3], rms_steady, rtol=1e-7)
    # by hand: first t >= 800 from which |e| stays below 2 x steady RMS for 60 s
    mag = np.linalg.norm(e, axis=1)
    thr = 2 * rms_steady
    after = np.flatnonzero(t >= 800)
    t_conv = next(t[k] for k in after if np.all(mag[(t >= t[k]) & (t <= t[k] + 60)] <= thr))
    second = m["outages"][1]
    assert second["start_s"] == 699.5 and second["end_s"] == 800.0
    np.testing.assert_allclose(second["threshold_m"], thr, rtol=1e-9)
    assert second["reconvergence_s"] == pytest.approx(t_conv - 800), (second, t_conv)
    assert 40 < second["reconvergence_s"] < 120, "50 m decaying with 20 s time constant to ~1.7 m: ~70 s"
    np.testing.assert_allclose(second["pos_err_at_end_m"], mag[t == 799][0], rtol=1e-9)


def test_nees_of_errors_drawn_from_stated_sigmas_within_chi2_bounds(runlog, tmp_path):
    path, log = runlog
    rng = np.random.default_rng(11)
    n = 1201
    sr, sv, sa = np.array([2.0, 1.0, 0.5]), 0.02, 5e-5
    make_estimate(tmp_path / "e.h5", log, dr=rng.normal(0, sr, (n, 3)), dv=rng.normal(0, sv, (n, 3)),
                  dtheta=rng.normal(0, sa, (n, 3)), sigma_r=sr, sigma_v=sv, sigma_att=sa)
    nees = metrics.evaluate_files(path, tmp_path / "e.h5")["nees"]
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n  # white errors: N_eff ~ N, so about the independent bounds
    for key in ("pos", "vel", "att"):
        assert nees[key]["n"] == n
        assert 0.8 * n < nees[key]["n_eff"] <= n, nees[key]
        np.testing.assert_allclose([nees[key]["lower95"], nees[key]["upper95"]], [lo, hi], rtol=0.01)
        assert lo <= nees[key]["mean"] <= hi, f"NEES {key} = {nees[key]['mean']:.3f} outside [{lo:.3f}, {hi:.3f}]"
        assert nees[key]["within"] is True
    # the same errors judged with sigmas half as large: NEES about 4, outside the bounds
    make_estimate(tmp_path / "f.h5", log, dr=rng.normal(0, sr, (n, 3)), dv=0.0, dtheta=0.0, sigma_r=sr / 2)
    bad = metrics.evaluate_files(path, tmp_path / "f.h5")["nees"]["pos"]
    assert bad["mean"] > hi and bad["within"] is False, bad


def test_nees_of_correlated_errors_within_effective_sample_bounds(runlog, tmp_path):
    """Errors with a 20 s correlation time (AR(1), rho = 0.95) drawn from the stated sigmas: the metric's NEES
    lies inside the 99.8 % chi-square bounds of the NEES series' effective sample size (about N/20), and the same errors
    judged with the position covariance 2x too small (sigma / sqrt 2) or 2x too large lie outside them."""
    from scipy.signal import lfilter

    from fgnav.evaluate.consistency import time_averaged_nees

    path, log = runlog
    n, rho, sr = 1201, 0.95, np.array([2.0, 1.0, 0.5])
    w = np.random.default_rng(12).normal(size=(n, 3))
    dr = lfilter([np.sqrt(1 - rho**2)], [1.0, -rho], w, axis=0) * sr
    by_hand = time_averaged_nees(np.sum((dr / sr) ** 2, axis=1), alpha=0.002)
    assert by_hand["n_eff"] < 0.2 * n, by_hand
    for name, scale, inside in (("right", 1.0, True), ("2x small", 1 / np.sqrt(2), False),
                                ("2x large", np.sqrt(2), False)):
        make_estimate(tmp_path / "c.h5", log, dr=dr, dv=0.0, dtheta=0.0, sigma_r=sr * scale)
        mean = metrics.evaluate_files(path, tmp_path / "c.h5")["nees"]["pos"]["mean"]
        assert mean == pytest.approx(by_hand["mean"] / scale**2, rel=1e-9)
        within = by_hand["lower"] <= mean <= by_hand["upper"]
        assert within is inside, (f"covariance {name}: NEES {mean:.2f}, bounds [{by_hand['lower']:.2f}, "
                                  f"{by_hand['upper']:.2f}] for {by_hand['n_eff']:.0f} effective samples")


def test_nees_uses_the_full_position_block(runlog, tmp_path):
    """Correlated position errors judged with their full 3x3 covariance: the NEES is e^T P^-1 e per sample; the
    same errors with only the diagonal of P give the sum of squares over the sigmas instead."""
    path, log = runlog
    rng = np.random.default_rng(5)
    n = 1201
    a = rng.normal(size=(3, 3))
    p_pos = a @ a.T + np.eye(3)
    dr = rng.multivariate_normal(np.zeros(3), p_pos, n)
    make_estimate(tmp_path / "e.h5", log, dr=dr, dv=0.0, dtheta=0.0, sigma_r=np.sqrt(np.diag(p_pos)), cov_r=p_pos)
    nees = metrics.evaluate_files(path, tmp_path / "e.h5")["nees"]
    by_hand = np.mean(np.einsum("ni,ij,nj->n", dr, np.linalg.inv(p_pos), dr))
    np.testing.assert_allclose(nees["pos"]["mean"], by_hand, rtol=1e-9)
    diagonal_only = np.mean(np.sum(dr**2 / np.diag(p_pos), axis=1))
    make_estimate(tmp_path / "d.h5", log, dr=dr, dv=0.0, dtheta=0.0, sigma_r=np.sqrt(np.diag(p_pos)))
    diag_nees = metrics.evaluate_files(path, tmp_path / "d.h5")["nees"]["pos"]["mean"]
    np.testing.assert_allclose(diag_nees, diagonal_only, rtol=1e-9)
    assert abs(diag_nees - by_hand) > 1e-3, "the off-diagonal terms must change the NEES"


def test_non_overlapping_files_refused_naming_both(runlog, tmp_path):
    path, log = runlog
    est = tmp_path / "late.h5"
    make_estimate(tmp_path / "ok.h5", log, dr=0.0, dv=0.0, dtheta=0.0)
    good = read_estimate(tmp_path / "ok.h5")
    good.t = good.t + 5000.0
    write_estimate(est, good)
    with pytest.raises(FgnavInputError) as exc:
        metrics.evaluate_files(path, est)
    assert str(est) in str(exc.value) and str(path) in str(exc.value), str(exc.value)
    good.t = good.t - 5000.0 + 0.05  # between truth samples (0.1 s grid): off-grid by 0.05 s
    write_estimate(est, good)
    with pytest.raises(FgnavInputError, match="do not overlap"):
        metrics.evaluate_files(path, est)


def test_seed_aggregation_mean_and_max(runlog, tmp_path):
    path, log = runlog
    per_seed = {}
    for seed, x in ((1, 1.0), (2, 3.0)):
        make_estimate(tmp_path / f"e{seed}.h5", log, dr=[x, 0, 0], dv=0.0, dtheta=0.0, wall_time_s=seed)
        per_seed[seed] = metrics.evaluate_files(path, tmp_path / f"e{seed}.h5")
    agg = metrics.aggregate_seeds(per_seed)
    np.testing.assert_allclose(agg["all"]["pos_rms_m"], [2, 0, 0, 2], atol=1e-9)
    np.testing.assert_allclose(agg["max_over_seeds"]["all"]["pos_rms_m"], [3, 0, 0, 3], atol=1e-9)
    assert agg["wall_time_s"] == 1.5 and set(agg["per_seed"]) == {"1", "2"}
    out = metrics.write_json_atomic(tmp_path / "m.json", {"scenario": None, "methods": {"ekf": agg}})
    doc = json.loads(out.read_text())
    assert doc["methods"]["ekf"]["per_seed"]["2"]["all"]["pos_rms_m"][0] == pytest.approx(3.0)


def test_seed_aggregation_of_outages_elementwise():
    a = {"all": {"pos_rms_m": [1.0, 0, 0, 1.0]}, "outages": [{"start_s": 0.0, "reconvergence_s": 10.0}]}
    b = {"all": {"pos_rms_m": [3.0, 0, 0, 3.0]}, "outages": [{"start_s": 0.0, "reconvergence_s": 30.0}]}
    agg = metrics.aggregate_seeds({1: a, 2: b})
    assert agg["outages"][0]["reconvergence_s"] == 20.0
    assert agg["max_over_seeds"]["outages"][0]["reconvergence_s"] == 30.0


def test_steady_window_skips_the_initial_convergence_of_a_continuous_run(tmp_path):
    log = make_runlog(tmp_path / "cont.h5", t_end=600.0, truth_dt=1.0, gaps=(), star_only_gaps=())
    t = np.arange(0.0, 600.5, 1.0)
    win = metrics.measurement_windows(log, t)
    assert win.outages == [] and win.masks["signal"].all() and not win.masks["after_outage"].any()
    np.testing.assert_array_equal(win.masks["signal_steady"], t >= 300.0)
