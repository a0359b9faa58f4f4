"""Navigation error metrics of an estimate file against the truth in its run log (reads files only).

Everything here is computed from what an estimator wrote (an estimate file) and what the simulator wrote (a run
log with ``/truth``), so any estimator is judged the same way.

Errors (SI units):

- position and velocity: ``d = x_est - x_true`` in J2000 axes, and the same vector in radial / in-track /
  cross-track axes of the true orbit (``frames.rot_j2000_to_ric``; the velocity error is rotated, no
  ``omega x r`` term);
- attitude: body-frame ``dtheta`` with ``R_true = R_est Exp(dtheta)`` (``attitude.attitude_error_body``),
  reported as roll / pitch / yaw about body x / y / z, ``total = |dtheta|``;
- clock: ``clock_bias_est - clock_bias_true`` (m).

Statistics per window: per-axis RMS ``sqrt(mean(d_i^2))`` and 3-D RMS ``sqrt(mean(|d|^2))``; max ``max|d_i|``
and ``max|d|``; 95th percentile of ``|d_i|`` and of ``|d|``. Lists are ``[x, y, z, 3d]`` (J2000),
``[radial, in-track, cross-track, 3d]`` (RIC) and ``[roll, pitch, yaw, total]`` (attitude).

Windows (from the run log's measurement times, never from a scenario file):

- a sensor is *out* during a gap between two consecutive measurement epochs longer than
  ``GAP_FACTOR`` (2.5) times its nominal (median) epoch spacing, and before its first / after its last epoch
  when that margin exceeds 1.5 spacings; a single missing sample is not an outage;
- ``signal``: GNSS and star tracker both available; ``outage``: both out (intervals shorter than
  ``min_outage_s`` are ignored); ``after_outage``: the first ``after_outage_s`` (300 s) after each outage
  ends (clipped at the next outage); ``signal_steady``: ``signal`` minus ``after_outage`` and minus the first
  ``after_outage_s`` of the run (the convergence from the initial estimate): the converged continuous-signal
  performance the paper's bounds are about; ``all``: every matched epoch.

Re-convergence after an outage ending at ``t_end``: the threshold is ``reconvergence_factor`` (2) times the
3-D position RMS of the ``signal_steady`` window (``signal`` if that is empty); the re-convergence time is the
first ``t >= t_end`` from which the 3-D position error stays below the threshold for ``settle_s`` (60 s, or
until the next outage / end of data), minus ``t_end``; ``None`` when it never does.

NEES: per sample ``e^T P^-1 e`` (3 dof) with ``P`` the estimate's 3x3 covariance block (``cov_r``, ``cov_v``,
``cov_att``, which every method writes), so every estimator is judged the same way. The time average is
compared with the two-sided 95 % bounds ``chi2.ppf([0.025, 0.975], 3 N_eff) / N_eff`` (Bar-Shalom, Li,
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, sec. 5.4), with ``N_eff`` the
effective number of independent samples of the correlated NEES series (:mod:`fgnav.evaluate.consistency`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fgnav.atomic import write_text_atomic
from fgnav.attitude import attitude_error_body
from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, read_estimate
from fgnav.evaluate.consistency import effective_samples, nees_bounds_effective
from fgnav.frames import rot_j2000_to_ric
from fgnav.runlog import RunLog, read_runlog

#: Estimate epochs must lie on a truth sample within this tolerance (s).
TIME_MATCH_TOL_S = 1e-6
#: A gap longer than GAP_FACTOR nominal spacings between two measurement epochs is an outage of that sensor.
GAP_FACTOR = 2.5
#: Margin (in nominal spacings) before the first / after the last epoch that counts as an outage.
EDGE_FACTOR = 1.5
DEFAULT_AFTER_OUTAGE_S = 300.0
DEFAULT_RECONVERGENCE_FACTOR = 2.0
DEFAULT_SETTLE_S = 60.0
DEFAULT_MIN_OUTAGE_S = 10.0
WINDOWS = ("all", "signal", "signal_steady", "outage", "after_outage")
#: The paper's figures (Lu et al. 2011, figs. 4-6): continuous-signal accuracy bounds, per axis.
PAPER_BOUNDS = {"pos_m": 10.0, "vel_mps": 0.2, "att_rad": 4e-4}

Interval = tuple[float, float]


# ----------------------------------------------------------------------------------------------- time matching
def match_times(t_est: np.ndarray, t_truth: np.ndarray, tol: float = TIME_MATCH_TOL_S) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i_est, i_truth)`` of estimate epochs that lie on a truth sample within ``tol`` seconds.

    ``t_truth`` must be sorted. Estimate epochs between truth samples (or outside the truth span) are dropped.
    """
    t_est = np.asarray(t_est, dtype=float)
    t_truth = np.asarray(t_truth, dtype=float)
    if t_est.size == 0 or t_truth.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    j = np.searchsorted(t_truth, t_est)
    lo = np.clip(j - 1, 0, t_truth.size - 1)
    hi = np.clip(j, 0, t_truth.size - 1)
    pick = np.where(np.abs(t_truth[hi] - t_est) < np.abs(t_truth[lo] - t_est), hi, lo)
    ok = np.abs(t_truth[pick] - t_est) <= tol
    return np.flatnonzero(ok), pick[ok]


# ----------------------------------------------------------------------------------------------- windows
def _nominal_spacing(t_epochs: np.ndarray) -> float:
    d = np.diff(t_epochs)
    d = d[d > 1e-9]
    return float(np.median(d)) if d.size else 1.0


def sensor_gaps(t_meas: np.ndarray | None, t_start: float, t_end: float) -> list[Interval]:
    """Intervals of ``[t_start, t_end]`` during which a sensor is out (see the module docstring).

    ``t_meas`` are the sensor's measurement times (repeated times, e.g. one row per satellite, are fine);
    ``None`` or empty means the sensor is out for the whole span. Each gap ``(a, b)`` runs from the last
    epoch before it to the first epoch after it (or to the span's edges).
    """
    if t_meas is None or len(t_meas) == 0:
        return [(float(t_start), float(t_end))]
    u = np.unique(np.asarray(t_meas, dtype=float))
    dt = _nominal_spacing(u)
    gaps: list[Interval] = []
    if u[0] - t_start > EDGE_FACTOR * dt:
        gaps.append((float(t_start), float(u[0])))
    d = np.diff(u)
    for k in np.flatnonzero(d > GAP_FACTOR * dt):
        gaps.append((float(u[k]), float(u[k + 1])))
    if t_end - u[-1] > EDGE_FACTOR * dt:
        gaps.append((float(u[-1]), float(t_end)))
    return gaps


def intersect_intervals(a: list[Interval], b: list[Interval]) -> list[Interval]:
    """Intersection of two sorted lists of disjoint intervals."""
    out: list[Interval] = []
    i = j = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def _in_intervals(t: np.ndarray, intervals: list[Interval], t_start: float) -> np.ndarray:
    """Mask of times strictly inside the intervals (the span's own start is inside a leading gap)."""
    mask = np.zeros(t.shape, dtype=bool)
    for a, b in intervals:
        lower = (t >= a) if a <= t_start else (t > a)
        mask |= lower & (t < b)
    return mask


@dataclass
class Windows:
    """Evaluation windows on a set of epochs ``t``, derived from the run log's measurement times."""

    t: np.ndarray
    masks: dict[str, np.ndarray]
    outages: list[Interval]
    gnss_gaps: list[Interval]
    star_gaps: list[Interval]
    after_outage_s: float
    t_start: float
    t_end: float


def run_span(log: RunLog) -> Interval:
    """Time span of a run: the IMU (else truth, else measurement) time range, s since epoch."""
    for g in (log.imu, log.truth):
        if g is not None and len(g.t):
            return float(g.t[0]), float(g.t[-1])
    ts = [g.t for g in (log.gnss, log.star) if g is not None and len(g.t)]
    if not ts:
        return 0.0, float(log.duration_s)
    return float(min(x[0] for x in ts)), float(max(x[-1] for x in ts))


def measurement_windows(
    log: RunLog,
    t: np.ndarray,
    after_outage_s: float = DEFAULT_AFTER_OUTAGE_S,
    min_outage_s: float = DEFAULT_MIN_OUTAGE_S,
) -> Windows:
    """Window masks on epochs ``t`` from the run log's GNSS and star-tracker measurement times."""
    t = np.asarray(t, dtype=float)
    t0, t1 = run_span(log)
    gnss_gaps = sensor_gaps(None if log.gnss is None else log.gnss.t, t0, t1)
    star_gaps = sensor_gaps(None if log.star is None else log.star.t, t0, t1)
    outages = [iv for iv in intersect_intervals(gnss_gaps, star_gaps) if iv[1] - iv[0] >= min_outage_s]
    gnss_out = _in_intervals(t, gnss_gaps, t0)
    star_out = _in_intervals(t, star_gaps, t0)
    outage = _in_intervals(t, outages, t0)
    after = np.zeros(t.shape, dtype=bool)
    for k, (_, b) in enumerate(outages):
        if b >= t1:
            continue
        stop = b + after_outage_s
        if k + 1 < len(outages):
            stop = min(stop, outages[k + 1][0])
        after |= (t >= b) & (t < stop)
    after &= ~outage
    signal = ~gnss_out & ~star_out
    masks = {
        "all": np.ones(t.shape, dtype=bool),
        "signal": signal,
        "signal_steady": signal & ~after & (t >= t0 + after_outage_s),
        "outage": outage,
        "after_outage": after,
    }
    return Windows(t=t, masks=masks, outages=outages, gnss_gaps=gnss_gaps, star_gaps=star_gaps,
                   after_outage_s=after_outage_s, t_start=t0, t_end=t1)


# ----------------------------------------------------------------------------------------------- errors
@dataclass
class NavErrors:
    """Estimation errors of one estimate against truth, on the matched epochs ``t`` (s since epoch)."""

    method: str
    t: np.ndarray
    r_true: np.ndarray
    v_true: np.ndarray
    dr_eci: np.ndarray
    dv_eci: np.ndarray
    dr_ric: np.ndarray
    dv_ric: np.ndarray
    datt: np.ndarray
    dclock: np.ndarray
    sigma_r: np.ndarray
    sigma_v: np.ndarray
    sigma_att: np.ndarray
    cov_blocks: dict[str, np.ndarray]
    wall_time_s: float = float("nan")
    n_unmatched: int = 0
    attrs: dict = field(default_factory=dict)


def navigation_errors(log: RunLog, est: Estimate, runlog_name: str = "", estimate_name: str = "") -> NavErrors:
    """Errors of ``est`` against ``log.truth`` on the estimate epochs that fall on truth samples.

    Raises FgnavInputError (naming both files) when the run log has no truth or when no estimate epoch lies
    on a truth sample within ``TIME_MATCH_TOL_S``.
    """
    runlog_name = runlog_name or str(log.path or "run log")
    estimate_name = estimate_name or "estimate"
    if log.truth is None:
        raise FgnavInputError(f"{runlog_name}: no '/truth' group, so {estimate_name} cannot be evaluated")
    t_est = est.t + float(int(est.epoch_gps_s) - int(log.epoch_gps_s))
    i_e, i_t = match_times(t_est, log.truth.t)
    if i_e.size < 0.5 * t_est.size and log.obs is not None:
        return _errors_off_grid(log, est, t_est)
    if i_e.size == 0:
        tt = log.truth.t
        span_e = f"{t_est[0]:.6f}..{t_est[-1]:.6f} s" if t_est.size else "empty"
        span_t = f"{tt[0]:.6f}..{tt[-1]:.6f} s" if tt.size else "empty"
        raise FgnavInputError(
            f"{estimate_name} (t = {span_e}) and {runlog_name} (/truth/t = {span_t}, epoch_gps_s "
            f"{log.epoch_gps_s}) do not overlap: no estimate epoch lies on a truth sample within "
            f"{TIME_MATCH_TOL_S:g} s"
        )
    tr = log.truth
    r_true, v_true = tr.r_eci[i_t], tr.v_eci[i_t]
    dr = est.r_eci[i_e] - r_true
    dv = est.v_eci[i_e] - v_true
    ric = rot_j2000_to_ric(r_true, v_true)
    datt = attitude_error_body(tr.q_ib[i_t], est.q_ib[i_e])
    blocks = {"pos": est.cov_r[i_e], "vel": est.cov_v[i_e], "att": est.cov_att[i_e]}
    return NavErrors(
        method=est.method,
        t=t_est[i_e],
        r_true=r_true,
        v_true=v_true,
        dr_eci=dr,
        dv_eci=dv,
        dr_ric=np.einsum("nij,nj->ni", ric, dr),
        dv_ric=np.einsum("nij,nj->ni", ric, dv),
        datt=np.asarray(datt, dtype=float),
        dclock=est.clock_bias[i_e] - tr.clock_bias[i_t],
        sigma_r=est.sigma_r[i_e],
        sigma_v=est.sigma_v[i_e],
        sigma_att=est.sigma_att[i_e],
        cov_blocks=blocks,
        wall_time_s=float(est.wall_time_s),
        n_unmatched=int(t_est.size - i_e.size),
        attrs=dict(est.attrs),
    )


def _errors_off_grid(log: RunLog, est: Estimate, t_est: np.ndarray) -> NavErrors:
    """Errors at estimate epochs between truth samples (GNSS receive times of a receiver clock: off the truth
    grid by its offset): position and velocity by cubic Hermite interpolation of the truth
    (:class:`fgnav.evaluate.reference.ReferenceTrajectory`, < 1 mm at 1 s spacing in LEO), attitude and clock
    from the nearest sample and linear interpolation."""
    from fgnav.evaluate.reference import ReferenceTrajectory

    tr = log.truth
    ref = ReferenceTrajectory(log.epoch_gps_s, tr.t, tr.r_eci, tr.v_eci, "run log /truth")
    r_true, v_true = ref.at(t_est)
    i_e = np.flatnonzero(np.all(np.isfinite(r_true), axis=1))
    r_true, v_true = r_true[i_e], v_true[i_e]
    nearest = np.clip(np.searchsorted(tr.t, t_est[i_e]), 0, len(tr.t) - 1)
    dr = est.r_eci[i_e] - r_true
    dv = est.v_eci[i_e] - v_true
    ric = rot_j2000_to_ric(r_true, v_true)
    return NavErrors(
        method=est.method, t=t_est[i_e], r_true=r_true, v_true=v_true, dr_eci=dr, dv_eci=dv,
        dr_ric=np.einsum("nij,nj->ni", ric, dr), dv_ric=np.einsum("nij,nj->ni", ric, dv),
        datt=np.asarray(attitude_error_body(tr.q_ib[nearest], est.q_ib[i_e]), dtype=float),
        dclock=est.clock_bias[i_e] - np.interp(t_est[i_e], tr.t, tr.clock_bias),
        sigma_r=est.sigma_r[i_e], sigma_v=est.sigma_v[i_e], sigma_att=est.sigma_att[i_e],
        cov_blocks={"pos": est.cov_r[i_e], "vel": est.cov_v[i_e], "att": est.cov_att[i_e]},
        wall_time_s=float(est.wall_time_s), n_unmatched=int(t_est.size - i_e.size), attrs=dict(est.attrs))


# ----------------------------------------------------------------------------------------------- statistics
def _finite_list(x) -> list:
    return [None if not math.isfinite(float(v)) else float(v) for v in np.atleast_1d(x)]


def error_stats(e: np.ndarray) -> dict[str, list]:
    """RMS, max and 95th percentile of an (N,3) error: ``{"rms", "max", "p95"}`` each ``[a1, a2, a3, 3d]``."""
    e = np.asarray(e, dtype=float)
    if e.shape[0] == 0:
        nan4 = [None] * 4
        return {"rms": nan4, "max": nan4, "p95": nan4}
    mag = np.linalg.norm(e, axis=1)
    a = np.abs(e)
    rms = np.concatenate([np.sqrt(np.mean(e**2, axis=0)), [np.sqrt(np.mean(mag**2))]])
    mx = np.concatenate([a.max(axis=0), [mag.max()]])
    p95 = np.concatenate([np.percentile(a, 95, axis=0), [np.percentile(mag, 95)]])
    return {"rms": _finite_list(rms), "max": _finite_list(mx), "p95": _finite_list(p95)}


def nees_samples(e: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Per-sample NEES ``e^T P^-1 e`` for (N,3) errors and (N,3,3) covariance blocks; NaN where P is not finite
    or singular."""
    e = np.asarray(e, dtype=float)
    out = np.full(e.shape[0], np.nan)
    ok = np.all(np.isfinite(cov), axis=(1, 2))
    ok[ok] = np.linalg.det(cov[ok]) > 0
    if np.any(ok):
        x = np.linalg.solve(cov[ok], e[ok][..., None])[..., 0]
        out[ok] = np.einsum("ni,ni->n", e[ok], x)
    return out


def nees_summary(values: np.ndarray, dof: int = 3) -> dict:
    """Time-averaged NEES with its two-sided 95 % chi-square bounds for the effective sample size of the NEES
    series (:mod:`fgnav.evaluate.consistency`): ``{"mean", "lower95", "upper95", "n", "n_eff", "dof", "within"}``."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "lower95": None, "upper95": None, "n": 0, "n_eff": None, "dof": dof, "within": None}
    n_eff = effective_samples(v)
    lo, hi = nees_bounds_effective(n_eff, dof, alpha=0.05)
    mean = float(np.mean(v))
    return {"mean": _finite_list(mean)[0], "lower95": _finite_list(lo)[0], "upper95": _finite_list(hi)[0],
            "n": int(v.size), "n_eff": float(n_eff), "dof": dof, "within": bool(lo <= mean <= hi)}


def _nees_all(err: NavErrors) -> dict[str, np.ndarray]:
    cb = err.cov_blocks
    return {"pos": nees_samples(err.dr_eci, cb["pos"]), "vel": nees_samples(err.dv_eci, cb["vel"]),
            "att": nees_samples(err.datt, cb["att"])}


def window_stats(err: NavErrors, mask: np.ndarray, nees: dict[str, np.ndarray] | None = None) -> dict:
    """All statistics of one window (see the module docstring for the keys and list layouts)."""
    out: dict = {"n_samples": int(np.count_nonzero(mask))}
    if out["n_samples"]:
        out["t_first_s"] = float(err.t[mask][0])
        out["t_last_s"] = float(err.t[mask][-1])
    for prefix, unit, e in (("pos", "m", err.dr_eci), ("vel", "mps", err.dv_eci), ("att", "rad", err.datt),
                            ("pos_ric", "m", err.dr_ric), ("vel_ric", "mps", err.dv_ric)):
        s = error_stats(e[mask])
        for stat in ("rms", "max", "p95"):
            out[f"{prefix}_{stat}_{unit}"] = s[stat]
    dc = err.dclock[mask]
    out["clock_rms_m"] = float(np.sqrt(np.mean(dc**2))) if dc.size else None
    if nees is not None:
        for key, values in nees.items():
            out[f"nees_{key}"] = nees_summary(values[mask])["mean"]
    return out


def reconvergence(err: NavErrors, windows: Windows, threshold_m: float,
                  settle_s: float = DEFAULT_SETTLE_S) -> list[dict]:
    """Per outage: its interval, error at its end, max error inside it, and the re-convergence time (s)."""
    e3 = np.linalg.norm(err.dr_eci, axis=1)
    t = err.t
    out = []
    for k, (a, b) in enumerate(windows.outages):
        inside = (t >= a) & (t < b)
        item = {"start_s": a, "end_s": b,
                "pos_err_at_end_m": None, "pos_max_in_outage_m": None,
                "threshold_m": _finite_list(threshold_m)[0], "reconvergence_s": None}
        if np.any(inside):
            item["pos_err_at_end_m"] = float(e3[inside][-1])
            item["pos_max_in_outage_m"] = float(e3[inside].max())
        stop = windows.outages[k + 1][0] if k + 1 < len(windows.outages) else math.inf
        after = np.flatnonzero((t >= b) & (t < stop))
        if after.size == 0 or not math.isfinite(threshold_m):
            out.append(item)
            continue
        ta, below = t[after], e3[after] <= threshold_m
        # runs of consecutive samples below the threshold; a run qualifies if it lasts settle_s or to the end
        edges = np.flatnonzero(np.diff(np.concatenate([[0], below.astype(np.int8), [0]])))
        for s0, s1 in zip(edges[::2], edges[1::2], strict=True):
            lasts = ta[s1 - 1] - ta[s0] >= settle_s or s1 == after.size
            if lasts:
                item["reconvergence_s"] = float(ta[s0] - b)
                break
        out.append(item)
    return out


def evaluate_estimate(
    log: RunLog,
    est: Estimate,
    runlog_name: str = "",
    estimate_name: str = "",
    after_outage_s: float = DEFAULT_AFTER_OUTAGE_S,
    reconvergence_factor: float = DEFAULT_RECONVERGENCE_FACTOR,
    settle_s: float = DEFAULT_SETTLE_S,
    min_outage_s: float = DEFAULT_MIN_OUTAGE_S,
) -> tuple[dict, NavErrors, Windows]:
    """Metrics of one estimate: ``({WINDOW: stats, "nees": ..., "outages": [...], "wall_time_s": ...}, errors,
    windows)``."""
    err = navigation_errors(log, est, runlog_name, estimate_name)
    win = measurement_windows(log, err.t, after_outage_s, min_outage_s)
    nees = _nees_all(err)
    result: dict = {name: window_stats(err, win.masks[name], nees) for name in WINDOWS}
    result["nees"] = {key: nees_summary(v) for key, v in nees.items()}
    ref = result["signal_steady"] if result["signal_steady"]["n_samples"] else result["signal"]
    rms3 = ref["pos_rms_m"][3]
    threshold = reconvergence_factor * rms3 if rms3 is not None else float("nan")
    result["outages"] = reconvergence(err, win, threshold, settle_s)
    result["wall_time_s"] = _finite_list(err.wall_time_s)[0]
    result["n_epochs"] = int(err.t.size)
    result["n_unmatched_epochs"] = err.n_unmatched
    for key in ("latency_median_ms", "latency_p99_ms"):
        if key in est.attrs:
            result[key] = _finite_list(est.attrs[key])[0]
    return result, err, win


def evaluate_files(runlog_path: str | os.PathLike, estimate_path: str | os.PathLike, **options) -> dict:
    """Metrics of the estimate file ``estimate_path`` against the truth in ``runlog_path`` (see evaluate_estimate)."""
    log = read_runlog(runlog_path)
    est = read_estimate(estimate_path)
    result, _, _ = evaluate_estimate(log, est, str(runlog_path), str(estimate_path), **options)
    return result


# ----------------------------------------------------------------------------------------------- seeds
def _combine(values: list, how) -> object:
    first = next((v for v in values if v is not None), None)
    if first is None:
        return None
    if isinstance(first, dict):
        keys = {k for v in values if isinstance(v, dict) for k in v}
        return {k: _combine([v.get(k) if isinstance(v, dict) else None for v in values], how) for k in sorted(keys)}
    if isinstance(first, bool) or isinstance(first, str):
        return first if all(v == first for v in values) else None
    if isinstance(first, (int, float)):
        arr = np.array([np.nan if v is None else float(v) for v in values])
        arr = arr[np.isfinite(arr)]
        return float(how(arr)) if arr.size else None
    if isinstance(first, list) and all(isinstance(v, list) and len(v) == len(first) for v in values if v):
        return [_combine([v[i] if v else None for v in values], how) for i in range(len(first))]
    return None


def aggregate_seeds(per_seed: dict[int, dict]) -> dict:
    """Combine one method's metrics over seeds: the mean over seeds in the usual layout (windows, nees, outages
    when every seed has the same number, wall_time_s), plus ``"max_over_seeds"`` (windows, outages) and
    ``"per_seed"`` ``{seed: metrics}``. A NEES ``within`` flag survives only when all seeds agree."""
    seeds = sorted(per_seed)
    if len(seeds) == 1:
        return per_seed[seeds[0]]
    runs = [per_seed[s] for s in seeds]
    out: dict = {}
    for key in list(WINDOWS) + ["nees", "outages", "wall_time_s", "n_epochs"]:
        out[key] = _combine([r.get(key) for r in runs], np.mean)
    out["max_over_seeds"] = {key: _combine([r.get(key) for r in runs], np.max) for key in list(WINDOWS) + ["outages"]}
    out["seeds"] = seeds
    out["per_seed"] = {str(s): per_seed[s] for s in seeds}
    return out


def write_json_atomic(path: str | os.PathLike, doc: dict) -> Path:
    """Write ``doc`` as indented JSON (NaN written as null) to a temporary name, then ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_jsonable(doc), indent=1, allow_nan=False)
    write_text_atomic(path, text + "\n")
    return path


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x
