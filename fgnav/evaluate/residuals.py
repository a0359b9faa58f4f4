"""Code residuals of an estimate's measurement monitor: per satellite, against elevation, and screened arcs.

Reads the per-measurement monitor rows of :mod:`fgnav.estimate` (``meas_t``, ``meas_prn``, ``meas_kind``,
``meas_status``, ``meas_residual`` in m, optional ``meas_elevation`` in rad) of pseudorange rows only
(``MeasKind.PSEUDORANGE``). Residual statistics use the rows the estimator used (``MeasStatus.USED``).

A screened arc is a run of GATED pseudoranges of one PRN whose consecutive times are at most
``max_gap_s`` apart (default: ``ARC_GAP_FACTOR`` times the median spacing of the monitor's epochs): a bias
that persists over a pass shows as one long arc, a single outlier as an arc of one row.
"""

from __future__ import annotations

import math

import numpy as np

from fgnav.estimate import MeasKind, MeasStatus

#: Consecutive screened rows of one PRN further apart than this many epoch spacings start a new arc.
ARC_GAP_FACTOR = 2.5


def _code_rows(monitor: dict | None) -> np.ndarray | None:
    if not monitor or "meas_residual" not in monitor or "meas_kind" not in monitor:
        return None
    return np.flatnonzero(np.asarray(monitor["meas_kind"]) == int(MeasKind.PSEUDORANGE))


def used_code_residuals(monitor: dict | None) -> dict[str, np.ndarray] | None:
    """Used pseudorange rows: ``{"t", "prn", "residual_m", "elevation_rad" (NaN when absent)}``; None without
    a measurement monitor."""
    rows = _code_rows(monitor)
    if rows is None:
        return None
    status = np.asarray(monitor["meas_status"])[rows]
    rows = rows[(status == int(MeasStatus.USED)) & np.isfinite(np.asarray(monitor["meas_residual"], float)[rows])]
    elev = (np.asarray(monitor["meas_elevation"], dtype=float)[rows] if "meas_elevation" in monitor
            else np.full(rows.size, np.nan))
    return {"t": np.asarray(monitor["meas_t"], dtype=float)[rows], "prn": np.asarray(monitor["meas_prn"])[rows],
            "residual_m": np.asarray(monitor["meas_residual"], dtype=float)[rows], "elevation_rad": elev}


def residuals_by_prn(monitor: dict | None) -> list[dict]:
    """Per PRN of the used code residuals: ``{"prn", "n", "mean_m", "std_m"}``, sorted by PRN."""
    used = used_code_residuals(monitor)
    if used is None:
        return []
    out = []
    for prn in np.unique(used["prn"]):
        r = used["residual_m"][used["prn"] == prn]
        out.append({"prn": int(prn), "n": int(r.size), "mean_m": float(r.mean()),
                    "std_m": float(r.std(ddof=1)) if r.size > 1 else None})
    return out


def residual_std_by_elevation(monitor: dict | None, bin_deg: float = 10.0) -> list[dict]:
    """Used code residuals binned by elevation: ``{"elev_lo_deg", "elev_hi_deg", "n", "mean_m", "std_m"}`` for
    every non-empty bin of ``bin_deg`` from 0 to 90 deg; empty without ``meas_elevation``."""
    used = used_code_residuals(monitor)
    if used is None:
        return []
    elev = np.degrees(used["elevation_rad"])
    ok = np.isfinite(elev)
    elev, res = elev[ok], used["residual_m"][ok]
    edges = np.arange(0.0, 90.0 + bin_deg, bin_deg)
    idx = np.clip(np.digitize(elev, edges) - 1, 0, edges.size - 2)
    out = []
    for k in range(edges.size - 1):
        r = res[(idx == k) & (elev >= 0.0)]
        if r.size:
            out.append({"elev_lo_deg": float(edges[k]), "elev_hi_deg": float(min(edges[k + 1], 90.0)),
                        "n": int(r.size), "mean_m": float(r.mean()),
                        "std_m": float(r.std(ddof=1)) if r.size > 1 else None})
    return out


def screened_arcs(monitor: dict | None, max_gap_s: float | None = None) -> list[dict]:
    """Arcs of GATED pseudoranges, the rows an estimator screened out (UNUSED rows, never processed, are not
    screened; module docstring): ``{"prn", "start_s", "end_s", "count",
    "median_residual_m"}`` sorted by start time (median NaN-free residuals; None when none is finite)."""
    rows = _code_rows(monitor)
    if rows is None or rows.size == 0:
        return []
    t_all = np.asarray(monitor["meas_t"], dtype=float)
    if max_gap_s is None:
        u = np.unique(t_all[rows])
        d = np.diff(u)
        max_gap_s = ARC_GAP_FACTOR * float(np.median(d)) if d.size else math.inf
    status = np.asarray(monitor["meas_status"])[rows]
    rows = rows[status == int(MeasStatus.GATED)]
    prn_all = np.asarray(monitor["meas_prn"])
    res_all = np.asarray(monitor["meas_residual"], dtype=float)
    arcs = []
    for prn in np.unique(prn_all[rows]):
        sel = rows[prn_all[rows] == prn]
        sel = sel[np.argsort(t_all[sel], kind="stable")]
        t = t_all[sel]
        breaks = np.flatnonzero(np.diff(t) > max_gap_s) + 1
        for part in np.split(np.arange(sel.size), breaks):
            r = res_all[sel[part]]
            r = r[np.isfinite(r)]
            arcs.append({"prn": int(prn), "start_s": float(t[part[0]]), "end_s": float(t[part[-1]]),
                         "count": int(part.size), "median_residual_m": float(np.median(r)) if r.size else None})
    return sorted(arcs, key=lambda a: (a["start_s"], a["prn"]))


#: An arc that starts within this many seconds of the previous arc of its satellite ends a slip inside a pass.
SLIP_GAP_S = 35.0


def phase_arcs(monitor: dict | None) -> list[dict]:
    """Carrier-phase residuals per arc (``MeasKind.CARRIER_PHASE`` rows with ``meas_arc``): ``{"arc", "prn",
    "start_s", "end_s", "rows", "used", "rms_m", "mean_m", "after_slip"}`` in arc order; ``after_slip`` is True
    for an arc that starts within :data:`SLIP_GAP_S` of its satellite's previous arc (a break found inside a
    pass: loss of lock, a gap of an epoch or two, or a slip test). Empty without phase rows."""
    if not monitor or "meas_arc" not in monitor or "meas_kind" not in monitor:
        return []
    kind = np.asarray(monitor["meas_kind"])
    rows = np.flatnonzero(kind == int(MeasKind.CARRIER_PHASE))
    if rows.size == 0:
        return []
    arc = np.asarray(monitor["meas_arc"])[rows]
    t = np.asarray(monitor["meas_t"])[rows]
    prn = np.asarray(monitor["meas_prn"])[rows]
    res = np.asarray(monitor["meas_residual"])[rows]
    used = np.asarray(monitor["meas_status"])[rows] == int(MeasStatus.USED)
    out = []
    for a in np.unique(arc):
        k = arc == a
        u = k & used & np.isfinite(res)
        out.append({"arc": int(a), "prn": int(prn[k][0]), "start_s": float(t[k].min()), "end_s": float(t[k].max()),
                    "rows": int(k.sum()), "used": int(u.sum()),
                    "rms_m": float(np.sqrt(np.mean(res[u] ** 2))) if u.any() else math.nan,
                    "mean_m": float(np.mean(res[u])) if u.any() else math.nan, "after_slip": False})
    by_prn: dict[int, float] = {}
    for item in sorted(out, key=lambda d: (d["prn"], d["start_s"])):
        previous_end = by_prn.get(item["prn"])
        item["after_slip"] = previous_end is not None and item["start_s"] - previous_end <= SLIP_GAP_S
        by_prn[item["prn"]] = item["end_s"]
    return out
