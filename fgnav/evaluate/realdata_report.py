"""Report sections for a log judged against a reference trajectory (a real receiver log, no ``/truth``).

Sections: the errors of every estimate against the reference in radial / along-track / cross-track over
time with its 1-sigma band (``sqrt(diag(R P R^T))``, ``P`` the estimate's ``cov_r``, ``R`` the RTN axes
of the reference state); the table of RTN RMS / max / mean and 3-D RMS with the NEES per method and window;
code residuals per satellite (box per PRN) and against elevation (scatter with the std in 10-deg bins)
from the estimate's monitor (:mod:`fgnav.evaluate.residuals`); screened arcs; with carrier phase, its residuals
per arc, the breaks found inside passes and the worst arcs; the receiver clock estimate.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from matplotlib.figure import Figure

from fgnav.evaluate.embed import color, fmt, img, step
from fgnav.evaluate.reference_metrics import ReferenceErrors
from fgnav.evaluate.residuals import phase_arcs, residual_std_by_elevation, screened_arcs, used_code_residuals

_AXES = ("radial", "along-track", "cross-track")


class ReferenceResult(Protocol):
    """What these sections read of one method's result (``fgnav.evaluate.report.MethodResult`` has it)."""

    method: str
    reference_errors: ReferenceErrors | None
    monitor: dict | None
    clock_t: np.ndarray | None
    clock_bias_m: np.ndarray | None


def figure_reference_errors(results: Sequence[ReferenceResult]) -> str | None:
    """R/A/C position errors against the reference over time, every method, with its +-1 sigma band."""
    items = [(k, r) for k, r in enumerate(results) if r.reference_errors is not None]
    if not items:
        return None
    fig = Figure(figsize=(13.0, 8.4))
    axs = fig.subplots(4, 1, sharex=True)
    lim = np.zeros(3)
    for k, res in items:
        e = res.reference_errors
        s = np.arange(0, e.t.size, step(e.t.size))
        t_h = e.t[s] / 3600.0
        sig = np.sqrt(np.abs(np.einsum("nii->ni", e.cov_r_rtn[s])))
        c = color(res.method, k)
        for a in range(3):
            axs[a].plot(t_h, e.dr_rtn[s, a], color=c, lw=0.8, label=res.method)
            if np.any(np.isfinite(sig[:, a])):
                axs[a].fill_between(t_h, -sig[:, a], sig[:, a], color=c, alpha=0.15, lw=0)
        axs[3].semilogy(t_h, np.maximum(np.linalg.norm(e.dr_rtn[s], axis=1), 1e-6), color=c, lw=0.8,
                        label=res.method)
        lim = np.maximum(lim, np.nanmax(np.abs(e.dr_rtn), axis=0))
    for a in range(3):
        if lim[a] > 0:
            axs[a].set_ylim(-1.2 * lim[a], 1.2 * lim[a])
        axs[a].set_ylabel(f"{_AXES[a]} [m]")
        axs[a].grid(alpha=0.3)
    axs[3].set_ylabel("|error| 3-D [m]")
    axs[3].grid(alpha=0.3, which="both")
    axs[3].set_xlabel("time since the log's epoch [h]")
    axs[0].legend(loc="upper right", fontsize=7, ncol=min(6, len(items)))
    axs[0].set_title("Position error against the reference, RTN of the reference state; band: +-1 sigma (cov_r)")
    fig.tight_layout()
    return img(fig, "position errors against the reference")


def reference_table(methods: dict[str, dict]) -> str:
    """Per method and window (``all`` and the named windows): n, RTN RMS / max / mean, 3-D RMS and max, NEES."""
    head = ("<tr><th>method</th><th>window</th><th>n</th><th>RMS R, T, N [m]</th><th>RMS 3-D [m]</th>"
            "<th>max R, T, N [m]</th><th>max 3-D [m]</th><th>mean R, T, N [m]</th><th>vel RMS 3-D [m/s]</th>"
            "<th>NEES pos</th><th>NEES vel</th></tr>")
    rows = []
    for name, m in methods.items():
        if "against" not in m:
            continue
        for win, w in [("all", m.get("all") or {})] + list((m.get("windows") or {}).items()):
            if not w.get("n_samples"):
                continue
            ric_rms, ric_max = w["pos_ric_rms_m"], w["pos_ric_max_m"]
            rows.append(
                f"<tr><th>{html.escape(name)}</th><td>{html.escape(win)}</td><td>{w['n_samples']}</td>"
                f"<td>{', '.join(fmt(v) for v in ric_rms[:3])}</td><td>{fmt(ric_rms[3])}</td>"
                f"<td>{', '.join(fmt(v) for v in ric_max[:3])}</td><td>{fmt(ric_max[3])}</td>"
                f"<td>{', '.join(fmt(v) for v in w['pos_ric_mean_m'])}</td><td>{fmt(w['vel_rms_mps'][3])}</td>"
                f"<td>{fmt(w.get('nees_pos'))}</td><td>{fmt(w.get('nees_vel'))}</td></tr>")
    return f'<table id="reference-table" class="windows">{head}{"".join(rows)}</table>'


def figure_residuals(results: Sequence[ReferenceResult]) -> str | None:
    """Used code residuals: a box per PRN (top) and against elevation with the binned std (bottom), per method."""
    items = [(k, r, used_code_residuals(r.monitor)) for k, r in enumerate(results)]
    items = [(k, r, u) for k, r, u in items if u is not None and u["residual_m"].size]
    if not items:
        return None
    fig = Figure(figsize=(13.0, 4.2 * len(items)))
    axs = fig.subplots(len(items), 2, squeeze=False, gridspec_kw={"width_ratios": [3, 2]})
    for row, (k, res, used) in enumerate(items):
        prns = np.unique(used["prn"])
        box = axs[row, 0].boxplot([used["residual_m"][used["prn"] == p] for p in prns], showfliers=False,
                                  patch_artist=True)
        for patch in box["boxes"]:
            patch.set_facecolor(color(res.method, k))
            patch.set_alpha(0.4)
        axs[row, 0].set_xticks(np.arange(1, prns.size + 1), [str(int(p)) for p in prns], fontsize=7)
        axs[row, 0].set_xlabel("PRN")
        axs[row, 0].set_ylabel(f"{res.method}: code residual [m]")
        axs[row, 0].grid(alpha=0.3)
        ax = axs[row, 1]
        elev = np.degrees(used["elevation_rad"])
        if np.any(np.isfinite(elev)):
            s = np.arange(0, elev.size, max(1, elev.size // 20000))
            ax.plot(elev[s], used["residual_m"][s], ".", ms=1, color=color(res.method, k), alpha=0.4)
            bins = residual_std_by_elevation(res.monitor)
            mid = [0.5 * (b["elev_lo_deg"] + b["elev_hi_deg"]) for b in bins]
            std = [np.nan if b["std_m"] is None else b["std_m"] for b in bins]
            ax.plot(mid, std, "o-", color="k", label="std per 10 deg")
            ax.plot(mid, [-x for x in std], "o-", color="k")
            ax.legend(loc="upper right", fontsize=7)
        else:
            ax.text(0.5, 0.5, "no meas_elevation in the monitor", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("elevation [deg]")
        ax.grid(alpha=0.3)
    axs[0, 0].set_title("Code residuals of the used pseudoranges per satellite (box: quartiles, whiskers 1.5 IQR)")
    axs[0, 1].set_title("Code residuals against elevation")
    fig.tight_layout()
    return img(fig, "code residuals per satellite and against elevation")


def elevation_table(results: Sequence[ReferenceResult]) -> str:
    """Std and mean of the used code residuals per 10-deg elevation bin, per method."""
    rows = []
    for res in results:
        for b in residual_std_by_elevation(res.monitor):
            rows.append(f"<tr><th>{html.escape(res.method)}</th><td>{fmt(b['elev_lo_deg'])} - "
                        f"{fmt(b['elev_hi_deg'])}</td><td>{b['n']}</td><td>{fmt(b['mean_m'])}</td>"
                        f"<td>{fmt(b['std_m'])}</td></tr>")
    if not rows:
        return "<p class='note'>No estimate monitor carries meas_elevation.</p>"
    return ("<table><tr><th>method</th><th>elevation [deg]</th><th>n</th><th>mean [m]</th><th>std [m]</th></tr>"
            + "".join(rows) + "</table>")


def arcs_table(results: Sequence[ReferenceResult]) -> str:
    """Screened arcs (GATED or UNUSED pseudoranges grouped by PRN and contiguous time), per method."""
    rows = []
    for res in results:
        for a in screened_arcs(res.monitor):
            rows.append(f"<tr><th>{html.escape(res.method)}</th><td>{a['prn']}</td><td>{fmt(a['start_s'])}</td>"
                        f"<td>{fmt(a['end_s'])}</td><td>{a['count']}</td><td>{fmt(a['median_residual_m'])}</td></tr>")
    if not rows:
        return "<p class='note'>No pseudorange was screened (or no estimate carries a measurement monitor).</p>"
    return ("<table id='screened-arcs'><tr><th>method</th><th>PRN</th><th>start [s]</th><th>end [s]</th>"
            "<th>count</th><th>median residual [m]</th></tr>" + "".join(rows) + "</table>")


#: Arcs listed per method in the phase table (the worst by residual RMS).
WORST_ARCS = 10


def phase_arcs_table(results: Sequence[ReferenceResult]) -> str | None:
    """Carrier phase per method: arcs, breaks found inside passes, used rows and their RMS; then the arcs with the
    largest residual RMS. None when no estimate carries phase rows."""
    summary, worst = [], []
    for res in results:
        arcs = phase_arcs(res.monitor)
        if not arcs:
            continue
        used = sum(a["used"] for a in arcs)
        sq = sum(a["used"] * a["rms_m"] ** 2 for a in arcs if a["used"])
        summary.append(f"<tr><th>{html.escape(res.method)}</th><td>{len(arcs)}</td>"
                       f"<td>{sum(a['after_slip'] for a in arcs)}</td><td>{used}</td>"
                       f"<td>{fmt(float(np.sqrt(sq / used)) if used else float('nan'))}</td></tr>")
        ranked = sorted((a for a in arcs if a["used"]), key=lambda a: -a["rms_m"])[:WORST_ARCS]
        worst += [f"<tr><th>{html.escape(res.method)}</th><td>{a['prn']}</td><td>{fmt(a['start_s'])}</td>"
                  f"<td>{fmt(a['end_s'])}</td><td>{a['used']}/{a['rows']}</td><td>{fmt(a['rms_m'])}</td>"
                  f"<td>{fmt(a['mean_m'])}</td><td>{'yes' if a['after_slip'] else ''}</td></tr>" for a in ranked]
    if not summary:
        return None
    return ("<table id='phase-arcs'><tr><th>method</th><th>arcs</th><th>arcs after a break inside a pass</th>"
            "<th>phase rows used</th><th>residual RMS [m]</th></tr>" + "".join(summary) + "</table>"
            f"<p class='note'>The {WORST_ARCS} arcs with the largest phase residual RMS per method.</p>"
            "<table id='worst-phase-arcs'><tr><th>method</th><th>PRN</th><th>start [s]</th><th>end [s]</th>"
            "<th>used/rows</th><th>RMS [m]</th><th>mean [m]</th><th>after a break</th></tr>" + "".join(worst)
            + "</table>")


def figure_clock(results: Sequence[ReferenceResult]) -> str | None:
    """The receiver clock estimate (m) of every method that has one, over time."""
    items = [(k, r) for k, r in enumerate(results)
             if r.clock_bias_m is not None and np.any(np.isfinite(r.clock_bias_m))]
    if not items:
        return None
    fig = Figure(figsize=(13.0, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    for k, res in items:
        s = np.arange(0, res.clock_t.size, step(res.clock_t.size))
        ax.plot(res.clock_t[s] / 3600.0, res.clock_bias_m[s], color=color(res.method, k), lw=0.8, label=res.method)
    ax.set_xlabel("time since the log's epoch [h]")
    ax.set_ylabel("receiver clock [m]")
    ax.set_title("Receiver clock estimate")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return img(fig, "receiver clock estimate")


def realdata_sections(results: Sequence[ReferenceResult], methods: dict[str, dict], reference: str | None,
                      truth_present: bool) -> list[str]:
    """The HTML parts of the real-data sections, in order."""
    parts = ["<h2>Errors against the reference</h2>"]
    if reference:
        note = f"Errors against the reference {html.escape(reference)}"
        if truth_present:
            note += " (the run log's /truth is not used: the reference wins)"
        parts.append(f"<p class='note'>{note}.</p>")
    parts.append(reference_table(methods))
    fig = figure_reference_errors(results)
    parts.append(fig or "<p class='note'>No estimate overlaps the reference.</p>")
    parts.append("<h2>Code residuals</h2>")
    fig = figure_residuals(results)
    parts.append(fig or "<p class='note'>No estimate carries pseudorange residuals in its monitor.</p>")
    parts.append(elevation_table(results))
    parts.append("<h2>Screened arcs</h2>")
    parts.append(arcs_table(results))
    phase = phase_arcs_table(results)
    if phase is not None:
        parts.append("<h2>Carrier-phase arcs</h2>")
        parts.append(phase)
    parts.append("<h2>Receiver clock</h2>")
    parts.append(figure_clock(results) or "<p class='note'>No estimate has a receiver clock.</p>")
    return parts
