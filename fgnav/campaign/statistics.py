"""Statistics over the runs of a campaign: per-time error RMS against the predicted sigma, ANEES with its
chi-square bounds, per-window spreads, the runs that break their bounds, and the error budget.

ANEES (Bar-Shalom, Li, Kirubarajan 2001, ch. 5.4): at each time, the mean over the N runs of the NEES of an
n-dimensional error. For a consistent estimator N * ANEES ~ chi2(N n), so the two-sided 95 % bounds are
chi2.ppf(0.025, N n) / N and chi2.ppf(0.975, N n) / N ([2.54, 3.50] for n = 3 over 100 runs). The overall
figure is the mean over time of ANEES(t); its spread is at most that of one time (time-averaging correlated
samples narrows it), so the N-run bounds are the conservative test for it; the share of times whose ANEES(t)
lies inside its bounds is reported beside it (about 95 % for a consistent estimator). A single run is judged
by its own time-averaged NEES and the bounds of its effective sample size (:mod:`fgnav.evaluate.consistency`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from fgnav.errors import FgnavInputError

BLOCKS = ("pos", "vel", "att")
#: Per-window figures spread over runs: name -> (metrics key, index into its list or None).
WINDOW_FIGURES = {"pos_rms_m": ("pos_rms_m", 3), "vel_rms_mps": ("vel_rms_mps", 3), "att_rms_rad": ("att_rms_rad", 3),
                  "pos_max_m": ("pos_max_m", 3), "nees_pos": ("nees_pos", None), "nees_vel": ("nees_vel", None),
                  "nees_att": ("nees_att", None)}
WINDOW_NAMES = ("all", "signal", "outage", "after_outage")
#: Windows of one sensor out while the other works, from the series and each run's sensor gaps (s, at least
#: MIN_GAP_S long): a star-tracker gap under GNSS, a GNSS gap under the star tracker.
GAP_WINDOWS = {"star_only_outage": ("star_gaps", "gnss_gaps"), "gnss_only_outage": ("gnss_gaps", "star_gaps")}
MIN_GAP_S = 10.0


def anees_bounds(n_runs: int | np.ndarray, dof: int = 3, alpha: float = 0.05) -> tuple:
    """Two-sided (1 - alpha) bounds of the ANEES of ``n_runs`` independent runs of a ``dof``-dimensional error."""
    n = np.asarray(n_runs, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(n > 0, chi2.ppf(alpha / 2, np.maximum(n, 1) * dof) / np.maximum(n, 1), np.nan)
        hi = np.where(n > 0, chi2.ppf(1 - alpha / 2, np.maximum(n, 1) * dof) / np.maximum(n, 1), np.nan)
    return (float(lo), float(hi)) if lo.ndim == 0 else (lo, hi)


def load_campaign_runs(out: str | Path) -> list[dict]:
    """Every run file of ``out/runs`` (:func:`fgnav.campaign.run.read_run_file`), sorted by index and case."""
    from fgnav.campaign.run import read_run_file

    folder = Path(out) / "runs"
    paths = sorted(folder.glob("run_*.h5")) if folder.is_dir() else []
    if not paths:
        raise FgnavInputError(f"{folder}: no run files (run_*.h5); run `fgnav campaign` into {out} first")
    return [read_run_file(p) for p in paths]


def _stack(runs: list[dict], method: str, name: str) -> np.ndarray:
    return np.stack([r["methods"][method]["series"][name] for r in runs])


def _finite(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _rms3(err: np.ndarray) -> np.ndarray:
    """Per time: sqrt of the mean over runs of |e|^2 (NaN runs left out), of (R, T, 3) errors."""
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.nanmean(np.sum(err**2, axis=2), axis=0))


def time_series(runs: list[dict], method: str) -> dict[str, np.ndarray]:
    """Per-time statistics of ``method`` over ``runs``: for each block its 3-D error RMS, per-axis mean error,
    predicted 3-D sigma (sqrt of the mean predicted variance), ANEES with the number of runs and bounds."""
    out: dict[str, np.ndarray] = {"t": runs[0]["grid_t"]}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN times (no estimate there) stay NaN
        for block in BLOCKS:
            err, sig, nees = (_stack(runs, method, f"{kind}_{block}") for kind in ("err", "sig", "nees"))
            out[f"rms_{block}"] = _rms3(err)
            out[f"mean_err_{block}"] = np.nanmean(err, axis=0)
            out[f"sigma_{block}"] = np.sqrt(np.nanmean(np.sum(sig**2, axis=2), axis=0))
            n = np.sum(np.isfinite(nees), axis=0)
            out[f"n_{block}"] = n
            out[f"anees_{block}"] = np.nanmean(nees, axis=0)
            out[f"anees_{block}_lower"], out[f"anees_{block}_upper"] = anees_bounds(n)
    return out


def _spread(values: list) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def _with_anees(table: dict) -> dict:
    """A window's table with, per block, the ANEES (mean over runs of the runs' window NEES) and its N-run
    bounds."""
    for block in BLOCKS:
        st = table[f"nees_{block}"]
        lo, hi = anees_bounds(st["n"]) if st["n"] else (None, None)
        table[f"anees_{block}"] = {"value": st["mean"], "lower95": lo, "upper95": hi,
                                   "within": None if st["mean"] is None else bool(lo <= st["mean"] <= hi)}
    return table


def window_tables(runs: list[dict], method: str) -> dict:
    """Per window: the spread over runs (mean, median, 95th percentile, max) of each :data:`WINDOW_FIGURES`,
    and the window's ANEES (mean over runs of each run's window NEES) with its N-run bounds."""
    out = {}
    for window in WINDOW_NAMES:
        per_run = [r["methods"][method]["metrics"].get(window, {}) for r in runs]
        if not any(w.get("n_samples") for w in per_run):
            continue
        table = {}
        for name, (key, idx) in WINDOW_FIGURES.items():
            vals = [w.get(key) if idx is None else (w.get(key) or [None] * 4)[idx]
                    for w in per_run if w.get("n_samples")]
            table[name] = _spread([v for v in vals if v is not None])
        out[window] = _with_anees(table)
    return out


def _in_gaps(t: np.ndarray, gaps) -> np.ndarray:
    mask = np.zeros(t.shape, dtype=bool)
    for a, b in gaps or []:
        mask |= (t >= a) & (t < b)
    return mask


def gap_window_tables(runs: list[dict], method: str) -> dict:
    """:data:`GAP_WINDOWS` from the series: per run the 3-D error RMS and mean NEES over its grid times in the
    window, then their spread over runs and the window's ANEES with its N-run bounds (as :func:`window_tables`)."""
    out = {}
    for window, (out_key, in_key) in GAP_WINDOWS.items():
        per_run: dict[str, list] = {}
        for r in runs:
            t = r["grid_t"]
            long_gaps = [g for g in r["attrs"].get(out_key, []) if g[1] - g[0] >= MIN_GAP_S]
            mask = _in_gaps(t, long_gaps) & ~_in_gaps(t, r["attrs"].get(in_key, []))
            s = r["methods"][method]["series"]
            if not np.any(mask):
                continue
            for block, unit in (("pos", "m"), ("vel", "mps"), ("att", "rad")):
                e = s[f"err_{block}"][mask]
                e = e[np.all(np.isfinite(e), axis=1)]
                per_run.setdefault(f"{block}_rms_{unit}", []).append(
                    float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if e.size else None)
                nees = s[f"nees_{block}"][mask]
                nees = nees[np.isfinite(nees)]
                per_run.setdefault(f"nees_{block}", []).append(float(nees.mean()) if nees.size else None)
        if not per_run:
            continue
        table = {name: _spread([v for v in vals if v is not None]) for name, vals in per_run.items()}
        out[window] = _with_anees(table)
    return out


def overall_anees(series: dict) -> dict:
    """Per block: mean over time of ANEES(t), the N-run bounds (N: the median runs per time), and the share of
    times inside their bounds."""
    out = {}
    for block in BLOCKS:
        a, n = series[f"anees_{block}"], series[f"n_{block}"]
        ok = np.isfinite(a) & (n > 0)
        if not np.any(ok):
            out[block] = {"value": None}
            continue
        n_runs = int(np.median(n[ok]))
        lo, hi = anees_bounds(n_runs)
        inside = (a[ok] >= series[f"anees_{block}_lower"][ok]) & (a[ok] <= series[f"anees_{block}_upper"][ok])
        value = float(np.mean(a[ok]))
        out[block] = {"value": value, "lower95": lo, "upper95": hi, "n_runs": n_runs, "within": bool(lo <= value <= hi),
                      "share_of_times_within": float(np.mean(inside))}
    pv = [out[b]["value"] for b in ("pos", "vel")]
    if all(v is not None for v in pv):
        n_runs = out["pos"]["n_runs"]
        lo, hi = anees_bounds(n_runs, dof=6)
        out["pos_vel"] = {"value": float(sum(pv)), "lower95": lo, "upper95": hi, "n_runs": n_runs,
                          "within": bool(lo <= sum(pv) <= hi),
                          "note": "sum of the position and velocity block NEES (6 dof; cross-covariance not used)"}
    return out


def inconsistent_runs(runs: list[dict], method: str) -> list[dict]:
    """Runs whose own time-averaged NEES (any block, whole run) lies outside its 95 % bounds."""
    out = []
    for r in runs:
        nees = r["methods"][method]["metrics"].get("nees", {})
        broken = {b: _finite(nees[b]["mean"]) for b in BLOCKS
                  if b in nees and nees[b].get("within") is False}
        if broken:
            out.append({"index": int(r["attrs"]["index"]), "nees": broken})
    return out


def campaign_statistics(runs: list[dict]) -> tuple[dict, dict]:
    """(summary, per-time series by method): what ``fgnav campaign-report`` writes for a campaign's runs (no
    budget cases)."""
    grids = {r["grid_t"].size for r in runs}
    if len(grids) != 1:
        raise FgnavInputError(f"campaign runs have different time grids ({sorted(grids)} points): runs of one "
                              "campaign share the scenario's duration and [campaign].grid_s")
    methods = list(runs[0]["methods"])
    doc: dict = {"n_runs": len(runs), "indices": [int(r["attrs"]["index"]) for r in runs], "methods": {}}
    series = {}
    for m in methods:
        have = [r for r in runs if m in r["methods"]]
        s = time_series(have, m)
        series[m] = s
        doc["methods"][m] = {
            "n_runs": len(have),
            "anees": overall_anees(s),
            "windows": window_tables(have, m) | gap_window_tables(have, m),
            "inconsistent_runs": inconsistent_runs(have, m),
            "final": {f"rms_{b}": _finite(s[f"rms_{b}"][-1]) for b in BLOCKS}
            | {f"sigma_{b}": _finite(s[f"sigma_{b}"][-1]) for b in BLOCKS},
        }
    doc["run_wall_time_s"] = _spread([r["attrs"]["wall_time_s"] for r in runs])
    return doc, series


def pooled_rms(runs: list[dict], method: str, window: str) -> dict[str, float]:
    """sqrt of the mean over runs of each run's mean square 3-D error in ``window``: ``pos_m``, ``vel_mps``,
    ``att_rad``."""
    out = {}
    for fig, key in (("pos_m", "pos_rms_m"), ("vel_mps", "vel_rms_mps"), ("att_rad", "att_rms_rad")):
        vals = [(r["methods"][method]["metrics"].get(window, {}).get(key) or [None] * 4)[3] for r in runs]
        vals = [v for v in vals if v is not None]
        if vals:
            out[fig] = float(np.sqrt(np.mean(np.square(vals))))
    return out


def superposition_residual(by_case: dict[str, list[dict]], method: str) -> dict[str, float | None]:
    """RMS over runs and time of (e_all - e_none - sum_s (e_s - e_none)) over the RMS of e_all, per block: how
    far the estimator is from adding up the single-source errors (0 for a linear estimator)."""
    from fgnav.campaign.budget import SOURCES

    out: dict[str, float | None] = {}
    runs_all = {r["attrs"]["index"]: r for r in by_case.get("all", [])}
    singles = {s: {r["attrs"]["index"]: r for r in by_case.get(s, [])} for s in SOURCES}
    runs_none = {r["attrs"]["index"]: r for r in by_case.get("none", [])}
    common = [i for i in runs_all if i in runs_none and all(i in singles[s] for s in SOURCES)]
    for block in BLOCKS:
        num = den = 0.0
        for i in common:
            e_all = runs_all[i]["methods"][method]["series"][f"err_{block}"]
            e_none = runs_none[i]["methods"][method]["series"][f"err_{block}"]
            e_sum = e_none + sum(singles[s][i]["methods"][method]["series"][f"err_{block}"] - e_none for s in SOURCES)
            ok = np.all(np.isfinite(e_all), axis=1) & np.all(np.isfinite(e_sum), axis=1)
            num += float(np.sum((e_all[ok] - e_sum[ok]) ** 2))
            den += float(np.sum(e_all[ok] ** 2))
        out[block] = math.sqrt(num / den) if den > 0 else None
    return out


def budget_statistics(runs: list[dict]) -> dict:
    """The error budget of a ``--budget`` campaign: per method and window, :func:`fgnav.campaign.budget.budget_table`
    of the pooled RMS of every case, and the superposition residual."""
    from fgnav.campaign.budget import budget_table

    by_case: dict[str, list[dict]] = {}
    for r in runs:
        by_case.setdefault(r["attrs"]["case"], []).append(r)
    methods = list(runs[0]["methods"])
    doc: dict = {"cases": {c: len(v) for c, v in by_case.items()}, "methods": {}}
    for m in methods:
        entry = {}
        for window in WINDOW_NAMES:
            pooled = {c: pooled_rms(v, m, window) for c, v in by_case.items()}
            if any(pooled.values()):
                entry[window] = budget_table(pooled)
        entry["superposition_residual"] = superposition_residual(by_case, m)
        doc["methods"][m] = entry
    return doc
