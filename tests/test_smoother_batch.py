"""Batch smoother on a short GPS/IMU/star run with a GPS outage: accuracy within its own sigmas."""

from __future__ import annotations

import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run

from fgnav.smoother.batch import run_batch
from fgnav.smoother.graph import Problem, SmootherOptions
from fgnav.smoother.preintegration import rotmat_to_rotvec


@pytest.fixture(scope="module")
def solved():
    log, truth, model = make_run(duration_s=300.0, gps_outage=(120.0, 200.0), star_outage=(120.0, 200.0))
    problem = Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)
    return run_batch(problem), truth


def test_batch_errors_are_within_own_sigmas(solved):
    """Position, velocity and attitude errors per axis inside 4 of the smoother's own sigmas at > 99 % of
    keyframes, and the time-averaged position NEES within the 99 % chi-square band of a 3-dof average
    (correlated in time: a loose band [1, 6])."""
    est, truth = solved
    e_r = est.r_eci - truth.r
    e_v = est.v_eci - truth.v
    from fgnav.smoother.graph import _quat_to_rotmat

    rot_est = _quat_to_rotmat(est.q_ib)
    e_att = rotmat_to_rotvec(np.einsum("nji,njk->nik", rot_est, truth.rot))
    cases = (("position", e_r, est.sigma_r), ("velocity", e_v, est.sigma_v), ("attitude", e_att, est.sigma_att))
    for name, e, s in cases:
        frac = np.mean(np.all(np.abs(e) < 4 * s, axis=1))
        assert frac > 0.99, f"{name}: only {frac:.3f} of keyframes inside 4 sigma (bound 0.99)"
    nees = np.mean(np.sum((e_r / est.sigma_r) ** 2, axis=1))
    assert 1.0 < nees < 6.0, f"position NEES {nees:.2f} outside [1, 6] for 3 dof"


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
    used = mon["meas_status"] == 0
    nis = mon["meas_nis"][used & (mon["meas_kind"] == 0)]
    assert 0.7 < nis.mean() < 1.1, f"post-fit pseudorange NIS mean {nis.mean():.2f} (expected just below 1)"


def test_huber_loss_downweights_a_pseudorange_fault():
    """A 2 km fault on every pseudorange of one satellite over 20 s: with a Huber loss the smoother's
    position stays within 4 m there (2 m without the fault) and the monitor marks the faulty rows
    down-weighted (status 2); with plain least squares the error is larger (measured 128 m)."""
    log, truth, model = make_run(duration_s=120.0, gps_outage=None, seed=2)
    bad = (log.gnss.prn == 3) & (log.gnss.t >= 50) & (log.gnss.t < 70)
    log.gnss.pseudorange = log.gnss.pseudorange + np.where(bad, 2000.0, 0.0)
    window = (truth.t >= 50) & (truth.t < 70)
    errs = {}
    for robust in (None, "huber"):
        est = run_batch(Problem(log, SmootherOptions(robust=robust), gravity=GRAVITY, gnss_model=model))
        errs[robust] = np.linalg.norm(est.r_eci - truth.r, axis=1)[window].max()
        if robust:
            mon = est.monitor
            rows = (mon["meas_kind"] == 0) & (mon["meas_prn"] == 3) & (mon["meas_t"] >= 50) & (mon["meas_t"] < 70)
            assert np.all(mon["meas_status"][rows] == 2), "faulty pseudoranges not marked down-weighted"
    assert errs["huber"] < 4.0, f"Huber: max position error {errs['huber']:.2f} m in the fault window (bound 4 m)"
    assert errs[None] > errs["huber"], f"least squares {errs[None]:.2f} m not worse than Huber {errs['huber']:.2f} m"
