"""Errors of an estimate against a reference trajectory (real logs, no ``/truth``): RTN and 3-D, per window.

At every estimate epoch that the reference covers (:meth:`ReferenceTrajectory.covers`) and that lies in the
evaluation window: ``d = x_est - x_ref`` in J2000, and ``R d`` in radial / along-track / cross-track axes of
the reference state (``frames.rot_j2000_to_ric``: R = r/|r|, N = h/|h|, T = N x R; the velocity error is
rotated, no ``omega x r`` term), as in :mod:`fgnav.evaluate.metrics`.

Statistics per window (``all`` = the evaluation window, by default the reference's span; further named
windows, e.g. the hours of the log's day): the keys of :func:`fgnav.evaluate.metrics.window_stats` that
apply (``pos_rms_m``, ``pos_max_m``, ``pos_p95_m`` as ``[x, y, z, 3d]``; ``pos_ric_*`` as
``[radial, along, cross, 3d]``; the same for ``vel_*_mps``), plus the means (biases) ``pos_ric_mean_m`` and
``vel_ric_mean_mps`` ``[radial, along, cross]`` and the NEES means ``nees_pos``, ``nees_vel`` (3 dof, from
``cov_r`` and ``cov_v``; NaN where the block is NaN).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate
from fgnav.evaluate.metrics import error_stats, nees_samples, nees_summary
from fgnav.evaluate.reference import ReferenceTrajectory
from fgnav.frames import rot_j2000_to_ric

Interval = tuple[float, float]
_DAY_S = 86400


@dataclass
class ReferenceErrors:
    """Errors of one estimate against a reference on the covered epochs ``t`` (s since the estimate's epoch)."""

    method: str
    t: np.ndarray
    r_ref: np.ndarray
    v_ref: np.ndarray
    dr_eci: np.ndarray
    dv_eci: np.ndarray
    dr_rtn: np.ndarray
    dv_rtn: np.ndarray
    cov_r: np.ndarray
    cov_v: np.ndarray
    cov_r_rtn: np.ndarray
    window: Interval
    n_outside: int
    reference: str


def reference_errors(est: Estimate, ref: ReferenceTrajectory, window: Interval | None = None) -> ReferenceErrors:
    """Errors of ``est`` against ``ref`` at the estimate's epochs inside ``window`` (s since the estimate's
    epoch; None: the reference's span) that the reference covers. ``n_outside`` counts the estimate epochs
    inside the window that the reference does not cover (beyond its span or in a gap). Raises
    FgnavInputError when no epoch remains."""
    shift = float(int(ref.epoch_gps_s) - int(est.epoch_gps_s))
    lo, hi = window if window is not None else (ref.span[0] + shift, ref.span[1] + shift)
    in_window = (est.t >= lo) & (est.t <= hi)
    covered = ref.covers(est.t - shift)
    keep = in_window & covered
    if not np.any(keep):
        raise FgnavInputError(f"estimate {est.method!r} (t = {est.t[0]:.1f}..{est.t[-1]:.1f} s) has no epoch in the "
                              f"window {lo:.1f}..{hi:.1f} s covered by the reference {ref.source}")
    t = est.t[keep]
    r_ref, v_ref = ref.at(t - shift)
    rot = rot_j2000_to_ric(r_ref, v_ref)
    dr = est.r_eci[keep] - r_ref
    dv = est.v_eci[keep] - v_ref
    cov_r = est.cov_r[keep]
    return ReferenceErrors(
        method=est.method, t=t, r_ref=r_ref, v_ref=v_ref, dr_eci=dr, dv_eci=dv,
        dr_rtn=np.einsum("nij,nj->ni", rot, dr), dv_rtn=np.einsum("nij,nj->ni", rot, dv),
        cov_r=cov_r, cov_v=est.cov_v[keep], cov_r_rtn=np.einsum("nij,njk,nlk->nil", rot, cov_r, rot),
        window=(float(lo), float(hi)), n_outside=int(np.count_nonzero(in_window & ~covered)), reference=ref.source)


def _mean_list(e: np.ndarray) -> list:
    if e.shape[0] == 0:
        return [None] * 3
    return [float(x) for x in np.mean(e, axis=0)]


def reference_window_stats(err: ReferenceErrors, mask: np.ndarray, nees: dict[str, np.ndarray]) -> dict:
    """Statistics of one window (module docstring for the keys)."""
    out: dict = {"n_samples": int(np.count_nonzero(mask))}
    if out["n_samples"]:
        out["t_first_s"] = float(err.t[mask][0])
        out["t_last_s"] = float(err.t[mask][-1])
    for prefix, unit, e in (("pos", "m", err.dr_eci), ("vel", "mps", err.dv_eci), ("pos_ric", "m", err.dr_rtn),
                            ("vel_ric", "mps", err.dv_rtn)):
        s = error_stats(e[mask])
        for stat in ("rms", "max", "p95"):
            out[f"{prefix}_{stat}_{unit}"] = s[stat]
    out["pos_ric_mean_m"] = _mean_list(err.dr_rtn[mask])
    out["vel_ric_mean_mps"] = _mean_list(err.dv_rtn[mask])
    for key, values in nees.items():
        out[f"nees_{key}"] = nees_summary(values[mask])["mean"]
    return out


def evaluate_against_reference(est: Estimate, ref: ReferenceTrajectory, reference_name: str,
                               window: Interval | None = None,
                               windows: dict[str, Interval] | None = None) -> tuple[dict, ReferenceErrors]:
    """Metrics of one estimate against a reference: ``{"against": "reference: NAME", "all": stats,
    "windows": {name: stats}, "nees": {"pos", "vel"}, "reference": {...}, "n_epochs", "n_outside_reference",
    "wall_time_s"}`` (the layout of :func:`fgnav.evaluate.metrics.evaluate_estimate` where they overlap)."""
    err = reference_errors(est, ref, window)
    nees = {"pos": nees_samples(err.dr_eci, err.cov_r), "vel": nees_samples(err.dv_eci, err.cov_v)}
    result: dict = {"against": f"reference: {reference_name}",
                    "all": reference_window_stats(err, np.ones(err.t.size, dtype=bool), nees)}
    result["windows"] = {name: reference_window_stats(err, (err.t >= a) & (err.t < b), nees)
                         for name, (a, b) in (windows or {}).items()}
    result["nees"] = {key: nees_summary(v) for key, v in nees.items()}
    result["reference"] = {"file": reference_name, "source": ref.source, "frame": ref.frame_notes,
                           "window_s": list(err.window), "gaps_s": [list(g) for g in ref.gaps]}
    result["n_epochs"] = int(err.t.size)
    result["n_outside_reference"] = err.n_outside
    wall = float(est.wall_time_s)
    result["wall_time_s"] = wall if math.isfinite(wall) else None
    return result, err


_CLOCK = re.compile(r"^(\d{1,2}):(\d{2})$")


def _time_of_day(text: str, epoch_gps_s: int, flag: str) -> float:
    m = _CLOCK.match(text.strip())
    if not m or int(m.group(2)) >= 60 or int(m.group(1)) > 24:
        raise FgnavInputError(f"{flag} {text!r}: expected HH:MM")
    day_start = int(epoch_gps_s) - int(epoch_gps_s) % _DAY_S
    return float(day_start + 3600 * int(m.group(1)) + 60 * int(m.group(2)) - int(epoch_gps_s))


def parse_window(text: str, epoch_gps_s: int, flag: str = "--window") -> Interval:
    """``START,END`` in seconds of the log (since ``epoch_gps_s``) or ``HH:MM-HH:MM`` of the log's GPS day ->
    ``(start, end)`` s since ``epoch_gps_s``; FgnavInputError naming the flag and value otherwise."""
    text = text.strip()
    try:
        if ":" in text:
            a, b = text.split("-", 1)
            lo, hi = _time_of_day(a, epoch_gps_s, flag), _time_of_day(b, epoch_gps_s, flag)
        else:
            a, b = text.split(",", 1)
            lo, hi = float(a), float(b)
    except ValueError:
        raise FgnavInputError(f"{flag} {text!r}: expected START,END (s of the log) or HH:MM-HH:MM") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise FgnavInputError(f"{flag} {text!r}: the end must come after the start")
    return lo, hi


def hour_windows(window: Interval, epoch_gps_s: int) -> dict[str, Interval]:
    """The whole hours of the log's GPS day that overlap ``window``, named ``HH:00-HH:00`` and clipped to it."""
    lo, hi = window
    day_start = int(epoch_gps_s) - int(epoch_gps_s) % _DAY_S
    offset = day_start - int(epoch_gps_s)
    first = math.floor((lo - offset) / 3600.0)
    last = math.ceil((hi - offset) / 3600.0)
    out = {}
    for h in range(first, last):
        a, b = offset + 3600.0 * h, offset + 3600.0 * (h + 1)
        if min(b, hi) > max(a, lo):
            out[f"{h:02d}:00-{h + 1:02d}:00"] = (max(a, lo), min(b, hi))
    return out
