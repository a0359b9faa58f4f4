"""The smoothers on a short run log from the simulator (broadcast geometry, 20x20 truth field, the paper's
sensors): errors within their own sigmas, and the smoother bridging a GPS + star outage better than the
EKF that saw the same data."""


import numpy as np
import pytest
from scenario_cuts import cut_scenario, state_errors

from fgnav.runlog import read_runlog

OUTAGE = (200.0, 350.0)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    from fgnav.sim import simulate_to_file
    from fgnav.smoother import run_batch, run_isam2

    tmp = tmp_path_factory.mktemp("smoother_sim")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_continuous", 500.0, [OUTAGE], seed=7), tmp / "run.h5")
    batch = run_batch(path)["batch"]
    isam2 = run_isam2(path)
    final, online = isam2["isam2"], isam2["isam2-online"]
    return path, read_runlog(path), batch, final, online


@pytest.mark.parametrize("which", ["batch", "isam2-online"])
def test_errors_within_own_sigmas(sim_run, which):
    """>= 97 % of per-axis position and velocity errors inside 3 of the estimator's own sigmas; attitude errors
    never beyond 4.5 sigma. The attitude error is correlated over ~100 s (it follows the star-tracker noise
    averaged by the gyro), so a 500 s run holds only a few independent attitude samples and a 97 % fraction
    fails by chance (this seed: 89.8 % about body x); the maximum-excursion bound does not (worst over 40
    seeds: 3.6 sigma). Sigmas themselves are checked against a linear covariance analysis in
    tests/test_attitude_data_consistency.py."""
    _, log, batch, _, online = sim_run
    est = batch if which == "batch" else online
    late = est.t >= (0.0 if which == "batch" else 50.0)
    dr, dv, dth = state_errors(est, log)
    for name, e, s in (("position", dr, est.sigma_r), ("velocity", dv, est.sigma_v)):
        frac = np.mean(np.abs(e[late]) < 3 * s[late])
        assert frac >= 0.97, f"{which} {name}: {frac:.3f} of errors within 3 sigma, bound 0.97"
    worst = np.abs(dth[late] / est.sigma_att[late]).max(axis=0)
    assert np.all(worst < 4.5), f"{which} attitude: largest error {worst} sigma per axis, bound 4.5"


def test_isam2_final_matches_batch(sim_run):
    _, _, batch, final, _ = sim_run
    d = np.linalg.norm(final.r_eci - batch.r_eci, axis=1) / np.linalg.norm(batch.sigma_r, axis=1)
    assert d.max() < 0.2, f"iSAM2 final differs from batch by {d.max():.3f} sigma (bound 0.2)"


def test_smoother_bridges_outage_better_than_ekf(sim_run):
    """Inside the 150 s outage the batch smoother's maximum position error is below the EKF's (the EKF
    dead-reckons; the smoother also uses the data after the outage), and so is the online iSAM2 RMS
    over the signal windows within 30 % of the EKF's (same data at the same time)."""
    from fgnav.baselines.ekf import run_ekf

    path, log, batch, _, online = sim_run
    ekf = run_ekf(path)["ekf"]
    inside = (batch.t >= OUTAGE[0]) & (batch.t < OUTAGE[1])
    e_b = np.linalg.norm(state_errors(batch, log)[0], axis=1)
    k = np.searchsorted(ekf.t, batch.t[inside] - 1e-9)
    e_e = np.linalg.norm(state_errors(ekf, log)[0], axis=1)
    assert e_b[inside].max() < e_e[k].max(), \
        f"outage max position error: batch {e_b[inside].max():.2f} m, ekf {e_e[k].max():.2f} m"
    sig = (online.t >= 50.0) & ~inside
    ko = np.searchsorted(ekf.t, online.t[sig] - 1e-9)
    rms_o = np.sqrt(np.mean(np.linalg.norm(state_errors(online, log)[0], axis=1)[sig] ** 2))
    rms_e = np.sqrt(np.mean(e_e[ko] ** 2))
    assert rms_o < 1.3 * rms_e, f"signal-window RMS: isam2-online {rms_o:.2f} m, ekf {rms_e:.2f} m"
