"""Campaign statistics on a linear case with a known answer: a Kalman filter of a constant-velocity target
with position fixes, run 200 times. Tuned, its ANEES lies inside the chi-square bounds for 200 runs; told a
fix noise four times too small, it is caught outside them; the run files carry the series unchanged."""

import numpy as np
import pytest

from fgnav.campaign.run import SERIES, write_run_file
from fgnav.campaign.statistics import anees_bounds, campaign_statistics, load_campaign_runs
from fgnav.evaluate.metrics import nees_summary

DT, STEPS, Q, R = 1.0, 60, 0.01, 4.0


def _kalman_errors(rng: np.random.Generator, n_runs: int, r_assumed: float) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (N, T, 3) of a per-axis constant-velocity filter fed fixes of variance R, that assumes
    ``r_assumed``, and its predicted position variance (T,)."""
    f = np.array([[1.0, DT], [0.0, 1.0]])
    qm = Q * np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    p = np.diag([25.0, 1.0])
    e = rng.multivariate_normal(np.zeros(2), p, size=(n_runs, 3))  # (N, 3, 2): initial error drawn from P0
    chol = np.linalg.cholesky(qm)
    errs, var = np.zeros((n_runs, STEPS, 3)), np.zeros(STEPS)
    for k in range(STEPS):
        e = e @ f.T + rng.standard_normal((n_runs, 3, 2)) @ chol.T
        p = f @ p @ f.T + qm
        gain = p[:, 0] / (p[0, 0] + r_assumed)
        v = rng.normal(0.0, np.sqrt(R), (n_runs, 3))
        e = e - gain * (e[..., 0] - v)[..., None]  # e+ = e- - K (H e- - v): innovation H x - z = H e - v
        p = p - np.outer(gain, p[0])
        errs[:, k], var[k] = e[..., 0], p[0, 0]
    return errs, var


def _run_files(tmp_path, errs: np.ndarray, var: np.ndarray) -> None:
    n_runs = errs.shape[0]
    t = np.arange(STEPS) * DT
    sig = np.broadcast_to(np.sqrt(var)[:, None], (STEPS, 3))
    for i in range(n_runs):
        nees = np.sum(errs[i] ** 2, axis=1) / var
        series = {name: np.zeros((STEPS, 3)) if not name.startswith("nees") else np.zeros(STEPS) for name in SERIES}
        series.update({"err_pos": errs[i], "sig_pos": sig, "nees_pos": nees, "err_vel": errs[i] / 10,
                       "sig_vel": sig / 10, "nees_vel": nees, "err_att": errs[i] * 1e-5, "sig_att": sig * 1e-5,
                       "nees_att": nees})
        rms3 = float(np.sqrt(np.mean(np.sum(errs[i] ** 2, axis=1))))
        window = {"n_samples": STEPS, "pos_rms_m": [0, 0, 0, rms3], "vel_rms_mps": [0, 0, 0, rms3 / 10],
                  "att_rms_rad": [0, 0, 0, rms3 * 1e-5], "pos_max_m": [0, 0, 0, rms3 * 3],
                  "nees_pos": float(nees.mean()), "nees_vel": float(nees.mean()), "nees_att": float(nees.mean())}
        metrics = {"all": window, "nees": {b: nees_summary(nees) for b in ("pos", "vel", "att")}}
        write_run_file(tmp_path / "runs" / f"run_{i:05d}.h5",
                       {"attrs": {"index": i, "case": "", "wall_time_s": 0.1, "star_gaps": [[20.0, 40.0]],
                                  "gnss_gaps": [[30.0, 35.0]]}, "grid_t": t,
                        "methods": {"kf": {"series": series, "metrics": metrics}}})


def test_anees_bounds_match_bar_shalom():
    lo, hi = anees_bounds(100, dof=6)
    assert (lo, hi) == pytest.approx((5.34, 6.70), abs=0.01)
    lo3, hi3 = anees_bounds(100, dof=3)
    assert (lo3, hi3) == pytest.approx((2.54, 3.50), abs=0.01)


def test_tuned_filter_inside_and_mistuned_outside(tmp_path):
    rng = np.random.default_rng(12)
    errs, var = _kalman_errors(rng, 200, R)
    _run_files(tmp_path / "tuned", errs, var)
    runs = load_campaign_runs(tmp_path / "tuned")
    doc, series = campaign_statistics(runs)
    t = np.arange(STEPS) * DT
    a = doc["methods"]["kf"]["anees"]["pos"]
    assert a["n_runs"] == 200 and a["within"], a
    assert abs(a["value"] - 3.0) < 0.15
    assert a["share_of_times_within"] > 0.85
    np.testing.assert_allclose(series["kf"]["sigma_pos"], np.sqrt(3 * var))
    # the Monte Carlo RMS follows the predicted sigma at every time within the spread of 200 runs
    ratio = series["kf"]["rms_pos"] / series["kf"]["sigma_pos"]
    assert np.all(np.abs(ratio - 1.0) < 4 * np.sqrt(1.0 / (2 * 3 * 200)))
    w = doc["methods"]["kf"]["windows"]["all"]
    assert w["anees_pos"]["within"]
    gap = doc["methods"]["kf"]["windows"]["star_only_outage"]  # 20-30 s and 35-40 s of every run
    assert gap["nees_pos"]["n"] == 200 and gap["anees_pos"]["within"]
    in_gap = (t >= 20) & (t < 40) & ~((t >= 30) & (t < 35))
    own = [np.mean(np.sum(e[in_gap] ** 2, axis=1) / var[in_gap]) for e in errs]
    assert gap["anees_pos"]["value"] == pytest.approx(np.mean(own))
    assert "gnss_only_outage" not in doc["methods"]["kf"]["windows"]  # 5 s: shorter than a gap window's minimum
    n_bad = len(doc["methods"]["kf"]["inconsistent_runs"])
    assert n_bad <= 200 * 0.05 + 4 * np.sqrt(200 * 0.05)  # about 5 % of consistent runs break 95 % bounds

    errs, var = _kalman_errors(np.random.default_rng(13), 200, R / 4.0)
    _run_files(tmp_path / "mistuned", errs, var)
    doc, _ = campaign_statistics(load_campaign_runs(tmp_path / "mistuned"))
    a = doc["methods"]["kf"]["anees"]["pos"]
    assert not a["within"] and a["value"] > a["upper95"]
    assert len(doc["methods"]["kf"]["inconsistent_runs"]) > 40
