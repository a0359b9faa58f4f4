"""Attitude consistency over star-tracker gaps, over the seeds of a ``fgnav compare --seeds`` directory.

The ``outage`` window of metrics.json is the time when GNSS and the star tracker are both out, so a gap of the
star tracker alone (GNSS kept) does not appear there. This reads the run logs and estimate files of
``DIR/seed_*/`` and reports, per method, over the first star-tracker gap of each run that is 60 s or longer and
starts after the run's start (``fgnav.evaluate.metrics`` windows, the same gap rule; GNSS may be in or out):

- the attitude NEES e^T P^-1 e (3 dof) averaged over the gap, then over seeds (``nees_att_gap``), with the
  effective sample size of each seed's gap series (``fgnav.evaluate.consistency``: a dead-reckoned gap is worth
  a few independent samples, 3-4 over 600 s, so one seed's gap NEES ranges widely) and the 95 % bounds of the
  seed mean for their sum; the same over the whole run (``nees_att_all``);
- at the end of the gap, where the seeds' errors are independent draws: the mean NEES over seeds with its
  two-sided 95 % bounds chi2.ppf([0.025, 0.975], 3 N) / N, and per axis (roll, pitch, yaw) the mean of
  e_i^2 / P_ii with bounds chi2.ppf(., N) / N (``*_end``);
- per axis the RMS over seeds of the error and the RMS of the reported sigma at the end of the gap;
- the gyro-bias error (estimate minus /truth, deg/h) at the start of the gap, RMS over seeds, against the
  sigma in the estimate's full covariance when the file keeps one; also against the bias the estimator can
  see, b + (K - I) w (the gyro's scale factors and misalignments, /truth/imu_calibration, times the true
  body rate: a hold turns them into a constant rate offset that the bias states absorb);
- the attitude RMS (arcsec, roll / pitch / yaw) over the gap and over the run.

Usage: ``python tools/star_outage_consistency.py DIR [--methods ekf,ekf-rts,batch] [--json OUT]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from fgnav.attitude import attitude_error_body
from fgnav.estimate import read_estimate
from fgnav.evaluate.consistency import effective_samples, nees_bounds_effective
from fgnav.evaluate.metrics import match_times, measurement_windows
from fgnav.runlog import read_runlog

ARCSEC = np.pi / (180.0 * 3600.0)
DEG_PER_H = np.pi / 180.0 / 3600.0


def _bias_sigma(est, i: int) -> np.ndarray | None:
    """Gyro-bias sigmas (3,) rad/s at estimate row i from the full covariance, None when the file has none."""
    if est.cov is None or not est.state_order:
        return None
    names = est.state_order.split(",")
    if "bg_x" not in names:
        return None
    j = names.index("bg_x")
    return np.sqrt(np.diag(est.cov[i])[j:j + 3])


def seed_figures(run_dir: Path, method: str) -> dict | None:
    """Per-run figures of one method (None when its estimate file is missing or there is no star gap)."""
    path = run_dir / f"est_{method}.h5"
    if not path.exists():
        return None
    log = read_runlog(run_dir / "runlog.h5")
    est = read_estimate(path)
    i_e, i_t = match_times(est.t, log.truth.t)
    t = est.t[i_e]
    e = np.asarray(attitude_error_body(log.truth.q_ib[i_t], est.q_ib[i_e]), float)
    P = est.cov_att[i_e]
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(P), e)
    win = measurement_windows(log, t)
    gaps = [g for g in win.star_gaps if g[1] - g[0] >= 60.0 and g[0] > win.t_start]
    if not gaps:
        return None
    a, b = gaps[0]
    inside = (t >= a) & (t < b)
    end = np.flatnonzero(inside)[-1]
    start = np.flatnonzero(inside)[0]
    bias_err = est.gyro_bias[i_e[start]] - log.truth.gyro_bias[i_t[start]]
    k_gyro = log.truth.extra.get("imu_calibration", {}).get("gyro_k", np.eye(3))
    seen = (np.asarray(k_gyro, float) - np.eye(3)) @ log.truth.w_ib_b[i_t[start]]
    bias_sig = _bias_sigma(est, i_e[start])
    return {"gap": (a, b), "nees_gap": float(np.mean(nees[inside])), "nees_all": float(np.mean(nees)),
            "n_eff_gap": effective_samples(nees[inside]),
            "nees_end": float(nees[end]), "e_end": e[end], "var_end": np.diag(P[end]),
            "rms_gap": np.sqrt(np.mean(e[inside] ** 2, axis=0)), "rms_all": np.sqrt(np.mean(e ** 2, axis=0)),
            "bias_err": bias_err, "bias_err_seen": bias_err - seen, "bias_sigma": bias_sig}


def method_summary(root: Path, method: str) -> dict | None:
    """Figures of one method combined over the seeds of ``root``."""
    runs = [f for f in (seed_figures(d, method) for d in sorted(root.glob("seed_*"))) if f is not None]
    if not runs:
        return None
    n = len(runs)
    e_end = np.array([r["e_end"] for r in runs])
    var_end = np.array([r["var_end"] for r in runs])
    bias_err = np.array([r["bias_err"] for r in runs])
    bias_seen = np.array([r["bias_err_seen"] for r in runs])
    sig = [r["bias_sigma"] for r in runs]
    out = {
        "seeds": n, "gap_s": list(runs[0]["gap"]),
        "nees_att_gap": float(np.mean([r["nees_gap"] for r in runs])),
        "nees_att_gap_per_seed": [r["nees_gap"] for r in runs],
        "n_eff_gap_per_seed": [r["n_eff_gap"] for r in runs],
        # the seed mean of the gap averages: bounds for the seeds' effective samples together
        "nees_att_gap_bounds": list(nees_bounds_effective(float(np.sum([r["n_eff_gap"] for r in runs])))),
        "nees_att_all": float(np.mean([r["nees_all"] for r in runs])),
        "nees_att_end": float(np.mean([r["nees_end"] for r in runs])),
        "nees_att_end_bounds": (chi2.ppf([0.025, 0.975], 3 * n) / n).tolist(),
        "axis_nees_end": np.mean(e_end**2 / var_end, axis=0).tolist(),
        "axis_nees_end_bounds": (chi2.ppf([0.025, 0.975], n) / n).tolist(),
        "axis_err_rms_end_arcsec": (np.sqrt(np.mean(e_end**2, axis=0)) / ARCSEC).tolist(),
        "axis_sigma_end_arcsec": (np.sqrt(np.mean(var_end, axis=0)) / ARCSEC).tolist(),
        "att_rms_gap_arcsec": (np.sqrt(np.mean([r["rms_gap"] ** 2 for r in runs], axis=0)) / ARCSEC).tolist(),
        "att_rms_all_arcsec": (np.sqrt(np.mean([r["rms_all"] ** 2 for r in runs], axis=0)) / ARCSEC).tolist(),
        "gyro_bias_err_rms_at_gap_start_deg_per_h": (np.sqrt(np.mean(bias_err**2, axis=0)) / DEG_PER_H).tolist(),
        "gyro_bias_seen_err_rms_at_gap_start_deg_per_h": (np.sqrt(np.mean(bias_seen**2, axis=0))
                                                          / DEG_PER_H).tolist(),
    }
    if all(s is not None for s in sig):
        out["gyro_bias_sigma_at_gap_start_deg_per_h"] = (np.sqrt(np.mean(np.array(sig) ** 2, axis=0))
                                                         / DEG_PER_H).tolist()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="a compare output directory with seed_*/ subdirectories")
    parser.add_argument("--methods", default="ekf,ekf-rts,batch")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    args = parser.parse_args(argv)
    doc = {m: s for m in args.methods.split(",") if (s := method_summary(args.root, m)) is not None}
    text = json.dumps(doc, indent=1)
    if args.json is not None:
        args.json.write_text(text + "\n")
    print(text)
    return 0 if doc else 1


if __name__ == "__main__":
    sys.exit(main())
