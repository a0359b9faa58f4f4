"""Injected faults against what an estimator excluded or down-weighted: true, false and missed detections.

The simulator lists every measurement it corrupted in ``/truth/fault_rows`` (t, prn, kind, fault, error) and
the fault windows in ``/truth/fault_windows``; an estimate's monitor says, per measurement, what the estimator
did with it (``meas_status``: GATED and DOWNWEIGHTED are "not used"). Per measurement kind (pseudorange,
pseudorange rate, star frame):

- true detection: a corrupted row the estimator did not use;
- missed: a corrupted row used with a weight of at least ``REJECT_WEIGHT``, split into all of them and the
  *significant* ones, whose error is at least ``significant_sigma`` times the measurement's sigma (a
  satellite clock ramp starts below the noise: its first rows cannot be found and do no harm);
- false detection: a clean row not used (for a rate, ``false_with_faulty_pseudorange`` counts those left out
  with their satellite's faulty pseudorange); ``false_epoch_fraction`` is the fraction of measurement epochs with
  at least one (the fault-free rate a user signs off).

Receiver clock jumps are matched separately: ``/truth/clock_jumps`` against the estimate's attributes
``clock_jump_t`` / ``clock_jump_m`` (a jump found within ``jump_match_s``).
"""

from __future__ import annotations

import numpy as np

from fgnav.estimate import REJECT_WEIGHT, MeasKind, MeasStatus

__all__ = ["detection_summary", "fault_rows", "fault_windows"]

_NOT_USED = (int(MeasStatus.GATED), int(MeasStatus.DOWNWEIGHTED))
_KIND_NAMES = {int(MeasKind.PSEUDORANGE): "pseudorange", int(MeasKind.PSEUDORANGE_RATE): "pseudorange_rate",
               int(MeasKind.STAR): "star"}
_TIME_TOL_S = 1e-6


def fault_rows(log) -> dict[str, np.ndarray] | None:
    """The run log's ``/truth/fault_rows`` columns (None for a log without injected faults)."""
    extra = getattr(log.truth, "extra", None) if log.truth is not None else None
    rows = (extra or {}).get("fault_rows")
    return {k: np.asarray(v) for k, v in rows.items()} if isinstance(rows, dict) else None


def fault_windows(log) -> dict[str, np.ndarray] | None:
    """The run log's ``/truth/fault_windows`` columns (None without)."""
    extra = getattr(log.truth, "extra", None) if log.truth is not None else None
    win = (extra or {}).get("fault_windows")
    return {k: np.asarray(v) for k, v in win.items()} if isinstance(win, dict) else None


def _row_keys(t: np.ndarray, prn: np.ndarray) -> np.ndarray:
    """A sortable key per (time, PRN): time in microseconds and the PRN."""
    return np.rint(np.asarray(t, float) / _TIME_TOL_S).astype(np.int64) * 1000 + np.asarray(prn, np.int64)


def _sigma_of_kind(log, kind: int) -> float:
    if kind == int(MeasKind.PSEUDORANGE) and log.gnss is not None:
        return float(log.gnss.spec.pseudorange_sigma)
    if kind == int(MeasKind.PSEUDORANGE_RATE) and log.gnss is not None:
        return float(log.gnss.spec.pseudorange_rate_sigma)
    if kind == int(MeasKind.STAR) and log.star is not None:
        return float(log.star.spec.sigma_cross)
    return float("nan")


def _kind_summary(log, faults: dict, mon: dict, kind: int, significant_sigma: float) -> dict | None:
    sel = np.asarray(mon["meas_kind"]) == kind
    if not np.any(sel):
        return None
    t, prn = np.asarray(mon["meas_t"])[sel], np.asarray(mon["meas_prn"])[sel]
    if kind == int(MeasKind.STAR):
        prn = np.zeros_like(prn)  # one frame per time; the fault rows name no star
    status = np.asarray(mon["meas_status"])[sel].astype(int)
    weight = np.asarray(mon.get("meas_weight", np.ones(sel.sum())))[sel]
    not_used = np.isin(status, _NOT_USED)
    processed = status != int(MeasStatus.UNUSED)
    keys = _row_keys(t, prn)
    f_sel = faults["kind"].astype(int) == kind
    f_keys = _row_keys(faults["t"][f_sel], faults["prn"][f_sel] if kind != int(MeasKind.STAR)
                       else np.zeros(int(f_sel.sum()), int))
    f_err = np.abs(faults["error"][f_sel].astype(float))
    faulty = np.isin(keys, f_keys)
    sigma = _sigma_of_kind(log, kind)
    err_of_row = np.zeros(keys.size)
    if f_keys.size:
        order = np.argsort(f_keys)
        pos = np.clip(np.searchsorted(f_keys[order], keys), 0, f_keys.size - 1)
        err_of_row = np.where(faulty, f_err[order][pos], 0.0)
    significant = faulty & (err_of_row >= significant_sigma * sigma)
    used_fully = processed & ~not_used & (weight >= REJECT_WEIGHT)
    false_rows = ~faulty & not_used
    epochs = np.unique(t[processed])
    false_epochs = np.unique(t[false_rows])
    with_satellite = 0
    if kind == int(MeasKind.PSEUDORANGE_RATE):
        # a clean rate left out at a time its satellite's pseudorange was faulty: excluded with its satellite
        pr = faults["kind"].astype(int) == int(MeasKind.PSEUDORANGE)
        with_satellite = int(np.isin(keys[false_rows], _row_keys(faults["t"][pr], faults["prn"][pr])).sum())
    return {
        "n_rows": int(processed.sum()),
        "false_with_faulty_pseudorange": with_satellite,
        "n_faulty": int((faulty & processed).sum()),
        "n_faulty_significant": int((significant & processed).sum()),
        "true": int((faulty & not_used).sum()),
        "missed": int((faulty & used_fully).sum()),
        "missed_significant": int((significant & used_fully).sum()),
        "false": int(false_rows.sum()),
        "false_rate": float(false_rows.sum() / max(int((~faulty & processed).sum()), 1)),
        "false_epoch_fraction": float(false_epochs.size / max(epochs.size, 1)),
        "significant_sigma": significant_sigma,
    }


def detection_summary(log, est, significant_sigma: float = 5.0, jump_match_s: float = 1.5) -> dict:
    """Per kind {true, missed, missed_significant, false, false_rate, false_epoch_fraction, ...} and the
    receiver clock jumps {n_true, found, missed, false} of one estimate against the log's fault truth (an empty
    fault table when the log has none: every exclusion is then false)."""
    mon = est.monitor or {}
    faults = fault_rows(log) or {"t": np.zeros(0), "prn": np.zeros(0, int), "kind": np.zeros(0, int),
                                 "fault": np.zeros(0, int), "error": np.zeros(0)}
    out: dict = {}
    if "meas_kind" in mon and len(mon["meas_kind"]):
        for kind, name in _KIND_NAMES.items():
            summary = _kind_summary(log, faults, mon, kind, significant_sigma)
            if summary is not None:
                out[name] = summary
    extra = (log.truth.extra if log.truth is not None else None) or {}
    jumps = extra.get("clock_jumps")
    t_true = np.asarray(jumps["t"], float) if isinstance(jumps, dict) else np.zeros(0)
    t_found = np.atleast_1d(np.asarray(est.attrs.get("clock_jump_t", np.zeros(0)), float))
    if t_true.size or t_found.size:
        hit = np.array([np.any(np.abs(t_found - tj) <= jump_match_s) for tj in t_true], bool)
        real = np.array([np.any(np.abs(t_true - tf) <= jump_match_s) for tf in t_found], bool)
        out["clock_jumps"] = {"n_true": int(t_true.size), "found": int(hit.sum()), "missed": int((~hit).sum()),
                              "false": int((~real).sum())}
    return out
