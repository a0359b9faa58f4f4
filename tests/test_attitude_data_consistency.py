"""The simulated attitude data against their truth, end to end through the simulator: without noise the gyro
and the star tracker reproduce the truth attitude (no hidden systematic from the truth rate, mount, time tags or
the strapdown integration), and the estimators' attitude sigmas are the exact covariance of the gyro + star
tracker information (an independent 6-state linear covariance analysis: attitude and gyro bias)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from fgnav import attitude as att
from fgnav.config import load_scenario
from fgnav.ins import integrate_attitude
from fgnav.sensors.startracker import ARCSEC

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _scenario(tmp_path: Path, duration_s: float, replace: dict[str, str], outage: tuple[float, float] | None = None,
              seed: int = 7) -> Path:
    """The continuous paper scenario cut to ``duration_s`` with some ``key = value`` lines replaced."""
    lines = []
    for line in (SCENARIOS / "lu2011_continuous.toml").read_text().splitlines():
        key = line.split("=")[0].strip()
        if key in replace:
            line = f"{key} = {replace[key]}"
        lines.append(line)
    text = "\n".join(lines).replace("duration_s = 6000.0", f"duration_s = {duration_s}")
    text = text.replace("seed = 1", f"seed = {seed}")
    if outage is not None:
        text += f'\n[[outage]]\nstart_s = {outage[0]}\nend_s = {outage[1]}\nsensors = ["gnss", "star_tracker"]\n'
    path = tmp_path / "attitude.toml"
    path.write_text(text)
    return path


def test_noise_free_gyro_and_star_tracker_reproduce_truth_attitude(tmp_path):
    """Gyro without noise, bias, scale or misalignment, star tracker at 1e-3 arcsec: the strapdown attitude from
    the gyro and every star-tracker attitude equal the truth to 0.01 arcsec per body axis over 300 s (a one-sample
    time-tag slip would show 2.3 arcsec about body y, a mount error its angle, a wrong body rate its integral)."""
    from fgnav.sim import build_runlog

    quiet = {"gyro_noise_sigma_deg_per_h": "0.0", "gyro_bias_sigma_deg_per_h": "0.0", "gyro_scale_sigma_ppm": "0.0",
             "gyro_misalignment_sigma_arcsec": "0.0", "noise_cross_arcsec": "0.001", "noise_roll_arcsec": "0.001"}
    log, _ = build_runlog(load_scenario(_scenario(tmp_path, 300.0, quiet)))
    tr = log.truth
    dt = 1.0 / log.imu.spec.rate_hz
    q_ins = integrate_attitude(tr.q_ib[0], log.imu.gyro, dt)
    e_ins = np.abs(att.attitude_error_body(tr.q_ib, q_ins)).max(axis=0) / ARCSEC
    assert np.all(e_ins < 0.01), f"strapdown attitude from the gyro vs truth: max {e_ins} arcsec, bound 0.01"
    k = np.rint(log.star.t / dt).astype(int)
    assert np.allclose(tr.t[k], log.star.t, rtol=0, atol=1e-9)
    e_star = np.abs(att.attitude_error_body(tr.q_ib[k], log.star.q_ib)).max(axis=0) / ARCSEC
    assert np.all(e_star < 0.01), f"star tracker vs truth: max {e_star} arcsec, bound 0.01"
    e_cross = np.abs(att.attitude_error_body(q_ins[k], log.star.q_ib)).max(axis=0) / ARCSEC
    assert np.all(e_cross < 0.01), f"star tracker vs gyro-propagated attitude: max {e_cross} arcsec, bound 0.01"


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def attitude_covariance(log, dt: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filter and RTS-smoother 1-sigma (n,3) rad of the body-frame attitude error at t = 0, dt, ...: states
    dtheta (right perturbation) and gyro bias, dtheta' = -[w x] dtheta - db - n_g, db' = -db/tau + w_b (PSDs
    sigma_g^2/rate, 2 sigma_b^2/tau; Van Loan discretisation), star updates dtheta + e_b, e_b ~ N(0, R_bs diag
    R_bs^T) at the /star epochs. The accelerometer senses no specific force in free fall, so nothing else
    couples into attitude to first order (the 1 m GNSS lever arm against 15 m pseudoranges is negligible)."""
    a, sa, ini = log.imu.spec, log.star.spec, log.initial
    tau = a.gyro_bias_tau_s
    qc = np.diag([a.gyro_noise_sigma ** 2 / a.rate_hz] * 3 + [2.0 * a.gyro_bias_sigma ** 2 / tau] * 3)
    t = np.arange(0.0, log.truth.t[-1] + 1e-9, dt)
    w = log.truth.w_ib_b[np.rint(t * a.rate_hz).astype(int)]
    measured = np.isin(np.rint(t / dt).astype(int), np.rint(log.star.t / dt).astype(int))
    r_bs = att.quat_to_rotmat(sa.q_bs)
    r = r_bs @ np.diag([sa.sigma_cross ** 2, sa.sigma_cross ** 2, sa.sigma_roll ** 2]) @ r_bs.T
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    g = np.diag([-1.0] * 3 + [1.0] * 3)
    p = np.diag(np.r_[ini.sigma_att**2, ini.sigma_gyro_bias**2])
    n = len(t)
    p_pred, p_filt, phis = np.zeros((n, 6, 6)), np.zeros((n, 6, 6)), np.zeros((n, 6, 6))
    for k in range(n):
        if k > 0:
            f = np.zeros((6, 6))
            f[:3, :3], f[:3, 3:], f[3:, 3:] = -_skew(w[k - 1]), -np.eye(3), -np.eye(3) / tau
            m = np.zeros((12, 12))
            m[:6, :6], m[:6, 6:], m[6:, 6:] = -f, g @ qc @ g.T, f.T
            e = expm(m * dt)
            phis[k] = e[6:, 6:].T
            p = phis[k] @ p @ phis[k].T + phis[k] @ e[:6, 6:]
        p_pred[k] = p
        if measured[k]:
            gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
            i_kh = np.eye(6) - gain @ h
            p = i_kh @ p @ i_kh.T + gain @ r @ gain.T
        p_filt[k] = p
    p_smooth = p_filt.copy()
    for k in range(n - 2, -1, -1):
        c = p_filt[k] @ phis[k + 1].T @ np.linalg.inv(p_pred[k + 1])
        p_smooth[k] = p_filt[k] + c @ (p_smooth[k + 1] - p_pred[k + 1]) @ c.T

    def sig(pk):
        return np.sqrt(np.einsum("nii->ni", pk[:, :3, :3]))

    return t, sig(p_filt), sig(p_smooth)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    from fgnav.runlog import read_runlog
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("attitude_cov")
    path, _ = simulate_to_file(_scenario(tmp, 240.0, {}, outage=(100.0, 150.0)), tmp / "run.h5")
    return path, read_runlog(path)


@pytest.mark.parametrize("method", ["ekf", "batch"])
def test_estimator_attitude_sigmas_equal_gyro_star_linear_covariance(short_run, method):
    """EKF sigma_att = the filter covariance, batch sigma_att = the RTS-smoother covariance of the 6-state
    attitude/gyro-bias model, to 0.5 % per axis at every second, including a 50 s star outage (they agree to 1e-4;
    a 1.5x gyro PSD moves the batch sigmas by 2.4 %, a 1.2x star variance every sigma by 8 %)."""
    path, log = short_run
    if method == "ekf":
        from fgnav.baselines.ekf import run_ekf

        est = run_ekf(path)["ekf"]
    else:
        from fgnav.smoother import run_batch

        est = run_batch(path)["batch"]
    t, s_filt, s_smooth = attitude_covariance(log)
    k = np.searchsorted(t, est.t - 1e-9)
    ratio = est.sigma_att / (s_filt if method == "ekf" else s_smooth)[k]
    worst = np.max(np.abs(ratio - 1.0), axis=0)
    assert np.all(worst < 0.005), f"{method}: sigma_att / linear-covariance sigma off by up to {worst} (bound 0.005)"
