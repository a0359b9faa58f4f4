"""Batch smoother on a short GPS/IMU/star run with a GPS outage: accuracy within its own sigmas."""

from __future__ import annotations

import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run, nees_with_bounds

from fgnav.attitude import quat_to_rotmat, rotmat_to_rotvec
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.smoother.batch import run_batch
from fgnav.smoother.graph import Problem
from fgnav.smoother.options import SmootherOptions


@pytest.fixture(scope="module")
def solved():
    log, truth, model = make_run(duration_s=300.0, gps_outage=(120.0, 200.0), star_outage=(120.0, 200.0))
    problem = Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)
    return run_batch(problem)["batch"], truth


def test_batch_errors_are_within_own_sigmas(solved):
    """Position, velocity and attitude errors per axis inside 4 of the smoother's own sigmas at > 99 % of
    keyframes, and the time-averaged NEES of each with its full 3x3 covariance block inside the two-sided
    99.8 % chi-square interval for the effective number of independent samples."""
    est, truth = solved
    e_r = est.r_eci - truth.r
    e_v = est.v_eci - truth.v
    rot_est = quat_to_rotmat(est.q_ib)
    e_att = rotmat_to_rotvec(np.einsum("nji,njk->nik", rot_est, truth.rot))
    cases = (("position", e_r, est.sigma_r), ("velocity", e_v, est.sigma_v), ("attitude", e_att, est.sigma_att))
    for name, e, s in cases:
        frac = np.mean(np.all(np.abs(e) < 4 * s, axis=1))
        assert frac > 0.99, f"{name}: only {frac:.3f} of keyframes inside 4 sigma (bound 0.99)"
    for name, e, cov in (("position", e_r, est.cov_r), ("velocity", e_v, est.cov_v), ("attitude", e_att, est.cov_att)):
        nees, lo, hi, dof = nees_with_bounds(e, cov)
        assert lo < nees < hi, f"{name} NEES {nees:.2f} outside [{lo:.2f}, {hi:.2f}] ({dof:.0f} effective dof)"


def test_batch_bridges_the_outage(solved):
    """Inside the 80 s GPS and star outage the smoothed position stays within 5 m (3-D), about twice the
    signal-window accuracy (15 m pseudoranges, 8 satellites); the clock is recovered to < 5 m outside."""
    est, truth = solved
    err = np.linalg.norm(est.r_eci - truth.r, axis=1)
    inside = (est.t >= 120) & (est.t < 200)
    assert err[inside].max() < 5.0, f"max position error in the outage {err[inside].max():.2f} m (bound 5 m)"
    clk = np.abs(est.clock_bias - truth.clock_m)[~inside]
    assert np.percentile(clk, 95) < 5.0, f"clock bias error p95 {np.percentile(clk, 95):.2f} m (bound 5 m)"


def test_batch_monitor_counts_measurements(solved):
    est, _ = solved
    mon = est.monitor
    assert mon["n_gnss_used"][(est.t >= 120) & (est.t < 200)].sum() == 0
    assert mon["n_gnss_used"][est.t < 120].min() == 8
    assert np.all(mon["cov_min_eig"] > 0), "pose marginals must be positive definite"
    used = mon["meas_status"] == MeasStatus.USED
    nis = mon["meas_nis"][used & (mon["meas_kind"] == MeasKind.PSEUDORANGE)]
    assert 0.7 < nis.mean() < 1.1, f"post-fit pseudorange NIS mean {nis.mean():.2f} (expected just below 1)"


def test_huber_loss_downweights_a_pseudorange_fault():
    """A 2 km fault on every pseudorange of one satellite over 20 s: with a Huber loss the smoother's
    position stays within 4 m there (2 m without the fault) and the monitor marks the faulty rows
    down-weighted (status DOWNWEIGHTED, applied Huber weight k sigma / |residual| below REJECT_WEIGHT) and
    counts them rejected, the clean rows keep weight 1; with plain least squares the error is larger
    (measured 128 m)."""
    log, truth, model = make_run(duration_s=120.0, gps_outage=None, seed=2)
    bad = (log.gnss.prn == 3) & (log.gnss.t >= 50) & (log.gnss.t < 70)
    log.gnss.pseudorange = log.gnss.pseudorange + np.where(bad, 2000.0, 0.0)
    window = (truth.t >= 50) & (truth.t < 70)
    errs = {}
    for robust in (None, "huber"):
        est = run_batch(Problem(log, SmootherOptions(robust=robust), gravity=GRAVITY, gnss_model=model))["batch"]
        errs[robust] = np.linalg.norm(est.r_eci - truth.r, axis=1)[window].max()
        if robust:
            mon = est.monitor
            rho = mon["meas_kind"] == MeasKind.PSEUDORANGE
            rows = rho & (mon["meas_prn"] == 3) & (mon["meas_t"] >= 50) & (mon["meas_t"] < 70)
            assert np.all(mon["meas_status"][rows] == MeasStatus.DOWNWEIGHTED), "faulty rows not down-weighted"
            whitened = np.abs(mon["meas_residual"][rows]) / 15.0
            np.testing.assert_allclose(mon["meas_weight"][rows], 3.0 / whitened, rtol=1e-12)
            assert mon["n_gnss_rejected"][(est.t >= 50) & (est.t < 70)].tolist() == [1] * 20
            clean = rho & ~rows & (mon["meas_status"] == MeasStatus.USED)
            assert np.sum(clean) > 0.99 * np.sum(rho & ~rows), "clean pseudoranges down-weighted"
    assert errs["huber"] < 4.0, f"Huber: max position error {errs['huber']:.2f} m in the fault window (bound 4 m)"
    assert errs[None] > errs["huber"], f"least squares {errs[None]:.2f} m not worse than Huber {errs['huber']:.2f} m"
