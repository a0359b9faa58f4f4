"""One self-contained HTML report comparing estimators against truth (the paper's figs. 3-9 and more).

Contents: run summary; a table of every estimator against the paper's continuous-signal bounds (position
< 10 m, velocity < 0.2 m/s, attitude < 4e-4 rad, per axis, judged on the maximum error in the converged
signal window ``signal_steady``) with pass/fail; the orbit projected on the equatorial plane (fig. 3);
position, velocity and attitude errors per axis with each estimator's +-3 sigma bounds, every estimator on
the same axes, outages shaded (figs. 4-9), plus the 3-D error on a log scale; metrics per window; outages
with re-convergence times; the subsystem sections (GPS alone, CNS alone, SINS alone); the status monitors
(satellites used and rejected per epoch, NIS, covariance health).

A comparison against a reference trajectory (a real log) shows the sections of
:mod:`fgnav.evaluate.realdata_report` in place of the truth sections.

Plots are PNG images embedded as base64 ``data:`` URIs, drawn with matplotlib's Agg canvas (no pyplot, no
global backend change); curves are decimated to at most ``MAX_POINTS`` points. The page loads nothing
from outside (no scripts, no stylesheets, no fonts).
"""

from __future__ import annotations

import html
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fgnav.atomic import write_text_atomic
from fgnav.constants import RADIUS_WGS84
from fgnav.evaluate.embed import CSS as _CSS
from fgnav.evaluate.embed import color as _color
from fgnav.evaluate.embed import fmt as _fmt
from fgnav.evaluate.embed import img as _img
from fgnav.evaluate.embed import set_margins as _set_margins
from fgnav.evaluate.embed import step as _step
from fgnav.evaluate.fault_report import fault_sections
from fgnav.evaluate.metrics import PAPER_BOUNDS, NavErrors, Windows
from fgnav.evaluate.realdata_report import realdata_sections
from fgnav.evaluate.reference_metrics import ReferenceErrors
from fgnav.evaluate.subsystems import Subsystems
from fgnav.runlog import RunLog


@dataclass
class MethodResult:
    """What the report needs of one estimator: its errors (against truth, or against a reference), windows,
    metrics, monitor arrays and receiver clock estimate (``clock_t`` s, ``clock_bias_m`` m)."""

    method: str
    errors: NavErrors | None
    windows: Windows
    metrics: dict
    monitor: dict | None = None
    reference_errors: ReferenceErrors | None = None
    clock_t: np.ndarray | None = None
    clock_bias_m: np.ndarray | None = None


def _shade(ax, windows: Windows | None) -> None:
    if windows is None:
        return
    for a, b in windows.outages:
        ax.axvspan(a, b, color="0.6", alpha=0.35, lw=0)
    for gaps, color in ((windows.gnss_gaps, "#f4c27a"), (windows.star_gaps, "#a6c8e8")):
        for a, b in _subtract(gaps, windows.outages):
            ax.axvspan(a, b, color=color, alpha=0.3, lw=0)


def _subtract(intervals: list[tuple[float, float]], remove: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out = []
    for a, b in intervals:
        pieces = [(a, b)]
        for ra, rb in remove:
            pieces = [p for lo, hi in pieces for p in ((lo, min(hi, ra)), (max(lo, rb), hi)) if p[1] - p[0] > 1e-9]
        out.extend(pieces)
    return out


# ----------------------------------------------------------------------------------------------- figures
def figure_ground_track(log: RunLog, results: list[MethodResult], windows: Windows | None) -> str:
    """Fig. 3: the truth orbit projected on the J2000 equatorial plane (x, y), outage arcs highlighted."""
    fig = Figure(figsize=(6.2, 5.6))
    ax = fig.add_subplot(1, 1, 1)
    tr = log.truth
    k = np.arange(0, tr.t.size, _step(tr.t.size))
    x, y = tr.r_eci[k, 0] / 1e3, tr.r_eci[k, 1] / 1e3
    th = np.linspace(0, 2 * np.pi, 361)
    ax.fill(RADIUS_WGS84 / 1e3 * np.cos(th), RADIUS_WGS84 / 1e3 * np.sin(th), color="#d8e6f3", zorder=0)
    ax.plot(x, y, color="k", lw=1.2, label="truth")
    if windows is not None:
        for j, (a, b) in enumerate(windows.outages):
            sel = (tr.t[k] >= a) & (tr.t[k] < b)
            ax.plot(x[sel], y[sel], color="#d62728", lw=3, alpha=0.6, label="outage" if j == 0 else None)
    for i, res in enumerate(results):
        e = res.errors
        if e is None:
            continue
        s = np.arange(0, e.t.size, _step(e.t.size) * 4)
        r = e.r_true[s] + e.dr_eci[s]
        ax.plot(r[:, 0] / 1e3, r[:, 1] / 1e3, ".", ms=2, color=_color(res.method, i), label=res.method)
    ax.plot(x[0], y[0], "o", color="g", label="start")
    ax.set_aspect("equal")
    ax.set_xlabel("x J2000 [km]")
    ax.set_ylabel("y J2000 [km]")
    ax.set_title("Orbit projected on the equatorial plane (fig. 3)")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)
    _set_margins(fig, left=0.8, right=0.15)
    return _img(fig, "orbit projected on the equatorial plane")


def _ric_sigma(e: NavErrors, s: np.ndarray) -> np.ndarray:
    """1-sigma position in RIC axes: sqrt(diag(R P R^T)), P the position covariance block."""
    from fgnav.frames import rot_j2000_to_ric

    rot = rot_j2000_to_ric(e.r_true[s], e.v_true[s])
    return np.sqrt(np.abs(np.einsum("nij,njk,nik->ni", rot, e.cov_blocks["pos"][s], rot)))


def figure_errors(results: list[MethodResult], kind: str, windows: Windows | None) -> str:
    """Per-axis errors of every estimator on shared axes with +-3 sigma (dashed), plus the 3-D norm (log)."""
    spec = {
        "pos": ("dr_eci", "sigma_r", 1.0, "m", ("x", "y", "z"), "Position error, J2000 (figs. 5, 7)"),
        "vel": ("dv_eci", "sigma_v", 1.0, "m/s", ("x", "y", "z"), "Velocity error, J2000 (figs. 4, 8)"),
        "att": ("datt", "sigma_att", 1.0, "rad", ("roll", "pitch", "yaw"), "Attitude error, body (figs. 6, 9)"),
        "pos_ric": ("dr_ric", None, 1.0, "m", ("radial", "in-track", "cross-track"),
                    "Position error, radial / in-track / cross-track"),
    }[kind]
    field, sig_field, scale, unit, axes_names, title = spec
    fig = Figure(figsize=(13.0, 8.4))
    axs = fig.subplots(4, 1, sharex=True)
    for i, res in enumerate(results):
        e = res.errors
        s = np.arange(0, e.t.size, _step(e.t.size))
        t = e.t[s]
        err = getattr(e, field)[s] * scale
        sig = getattr(e, sig_field)[s] * scale if sig_field else _ric_sigma(e, s)
        c = _color(res.method, i)
        for a in range(3):
            axs[a].plot(t, err[:, a], color=c, lw=0.9, label=res.method)
            axs[a].plot(t, 3 * sig[:, a], color=c, lw=0.7, ls="--", alpha=0.7)
            axs[a].plot(t, -3 * sig[:, a], color=c, lw=0.7, ls="--", alpha=0.7)
        norm = np.linalg.norm(err, axis=1)
        axs[3].semilogy(t, np.maximum(norm, 1e-12), color=c, lw=0.9, label=res.method)
    # keep the axes on the errors: +-3 sigma curves of a diverging estimator must not flatten the others
    for a in range(3):
        lim = 0.0
        for res in results:
            v = np.abs(getattr(res.errors, field)[:, a]) * scale
            if v.size:
                lim = max(lim, float(np.max(v)))
        if lim > 0:
            axs[a].set_ylim(-1.3 * lim, 1.3 * lim)
        axs[a].set_ylabel(f"{axes_names[a]} [{unit}]")
        axs[a].grid(alpha=0.3)
        _shade(axs[a], windows)
    bound = {"pos": PAPER_BOUNDS["pos_m"], "vel": PAPER_BOUNDS["vel_mps"], "att": PAPER_BOUNDS["att_rad"],
             "pos_ric": PAPER_BOUNDS["pos_m"]}[kind]
    axs[3].axhline(bound, color="k", lw=0.8, ls=":", label="paper bound")
    axs[3].set_ylabel(f"|error| [{unit}]")
    axs[3].grid(alpha=0.3, which="both")
    _shade(axs[3], windows)
    axs[3].set_xlabel("time since epoch [s]")
    axs[0].legend(loc="upper right", fontsize=7, ncol=min(6, len(results)))
    axs[3].legend(loc="upper right", fontsize=7, ncol=min(7, len(results) + 1))
    axs[0].set_title(f"{title}; dashed: +-3 sigma; grey: GNSS and star outage")
    _set_margins(fig)
    return _img(fig, title)


def figure_monitor(results: list[MethodResult], windows: Windows | None) -> str | None:
    """Satellites used / rejected per epoch, pseudorange NIS, covariance health, for every estimator."""
    with_mon = [(i, r) for i, r in enumerate(results) if r.monitor]
    if not with_mon:
        return None
    fig = Figure(figsize=(13.0, 11.0))
    axs = fig.subplots(6, 1, sharex=True, gridspec_kw={"height_ratios": [2, 2, 2, 2, 2, 1]})
    for i, res in with_mon:
        m = res.monitor
        c = _color(res.method, i)
        if "t" in m and len(m["t"]):
            s = np.arange(0, len(m["t"]), _step(len(m["t"])))
            t = np.asarray(m["t"])[s]
            if "n_gnss_used" in m:
                axs[0].plot(t, np.asarray(m["n_gnss_used"])[s], color=c, lw=0.9, drawstyle="steps-post",
                            label=f"{res.method} used")
            if "star_used" in m:
                axs[5].plot(t, np.asarray(m["star_used"], dtype=float)[s] * (1 - 0.04 * i), color=c, lw=0.9,
                            drawstyle="steps-post", label=res.method)
            if "n_gnss_rejected" in m:
                rej = np.asarray(m["n_gnss_rejected"])[s]
                axs[0].plot(t, -rej, color=c, lw=0.9, ls=":", drawstyle="steps-post")
            for key, ax, style in (("cov_min_eig", axs[2], "-"), ("cov_condition", axs[3], "-"),
                                   ("cov_asymmetry", axs[4], "-")):
                if key in m:
                    v = np.abs(np.asarray(m[key], dtype=float)[s])
                    ax.semilogy(t, np.maximum(v, 1e-30), color=c, lw=0.8, ls=style,
                                label=f"{res.method} {key.replace('cov_', '')}")
        if "meas_nis" in m and len(m["meas_nis"]):
            kind = np.asarray(m.get("meas_kind", np.zeros(len(m["meas_nis"]))))
            sel = np.flatnonzero(kind == 0)
            sel = sel[:: _step(sel.size)]
            nis = np.asarray(m["meas_nis"], dtype=float)[sel]
            status = np.asarray(m.get("meas_status", np.zeros(len(m["meas_nis"]))))[sel]
            tm = np.asarray(m["meas_t"])[sel]
            ok = status == 0
            axs[1].semilogy(tm[ok], np.maximum(nis[ok], 1e-6), ".", ms=1.5, color=c, label=f"{res.method}")
            if np.any(~ok):
                axs[1].semilogy(tm[~ok], np.maximum(nis[~ok], 1e-6), "x", ms=4, color=c)
    axs[1].axhline(3.84, color="k", lw=0.8, ls=":", label="chi2(1) 95 %")
    axs[0].set_ylabel("GNSS used (+) / rejected (-)")
    axs[1].set_ylabel("pseudorange NIS")
    axs[2].set_ylabel("cov min eigenvalue")
    axs[3].set_ylabel("cov condition number")
    axs[4].set_ylabel("cov asymmetry")
    axs[5].set_ylabel("star used")
    axs[5].set_xlabel("time since epoch [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
        _shade(ax, windows)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=6, ncol=3)
    axs[0].set_title("Status monitors (x: rejected or down-weighted measurements)")
    _set_margins(fig)
    return _img(fig, "status monitors")


def figure_gps(sub: Subsystems, windows: Windows | None) -> str | None:
    """GPS-alone point solution: position error per axis, PDOP/GDOP and satellites per epoch."""
    g = sub.gps
    if g is None:
        return None
    fig = Figure(figsize=(13.0, 6.0))
    axs = fig.subplots(3, 1, sharex=True)
    s = np.arange(0, g.t.size, _step(g.t.size))
    if g.pos_err is not None:
        for a, (name, c) in enumerate(zip("xyz", ("#1f77b4", "#2ca02c", "#d62728"), strict=True)):
            axs[0].plot(g.t[s], g.pos_err[s, a], ".", ms=1.5, color=c, label=name)
        axs[0].set_ylabel("position error [m]")
        axs[0].legend(loc="upper right", fontsize=7, ncol=3)
    else:
        axs[0].plot(g.t[s], g.residual_rms_m[s], ".", ms=1.5)
        axs[0].set_ylabel("residual RMS [m] (no truth)")
    axs[1].plot(g.t[s], g.pdop[s], ".", ms=1.5, label="PDOP")
    axs[1].plot(g.t[s], g.gdop[s], ".", ms=1.5, label="GDOP")
    axs[1].set_ylabel("DOP")
    axs[1].legend(loc="upper right", fontsize=7)
    axs[2].plot(g.t[s], g.n_sats[s], drawstyle="steps-post")
    axs[2].set_ylabel("satellites")
    axs[2].set_xlabel("time since epoch [s]")
    axs[0].set_title("GPS receiver alone: epoch-wise least-squares point solution")
    for ax in axs:
        ax.grid(alpha=0.3)
        _shade(ax, windows)
    _set_margins(fig)
    return _img(fig, "GPS alone")


def figure_cns(sub: Subsystems) -> str | None:
    """Star-tracker errors in sensor axes with the log's 1-sigma noise figures."""
    c = sub.cns
    if c is None:
        return None
    fig = Figure(figsize=(13.0, 3.4))
    ax = fig.add_subplot(1, 1, 1)
    s = np.arange(0, c.t.size, _step(c.t.size))
    arcsec = 180 / np.pi * 3600
    for a, name in enumerate(("x (cross)", "y (cross)", "z (boresight)")):
        ax.plot(c.t[s], c.datt_sensor[s, a] * arcsec, ".", ms=1.5, label=name)
    for sig, style in ((c.sigma_cross, "--"), (c.sigma_roll, ":")):
        if sig:
            ax.axhline(3 * sig * arcsec, color="k", lw=0.7, ls=style)
            ax.axhline(-3 * sig * arcsec, color="k", lw=0.7, ls=style)
    ax.set_ylabel("error [arcsec]")
    ax.set_xlabel("time since epoch [s]")
    ax.set_title("CNS alone: star-tracker attitude error, sensor axes (lines: +-3 sigma cross --, roll :)")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    _set_margins(fig)
    return _img(fig, "CNS alone")


def figure_sins(sub: Subsystems) -> str | None:
    """Free-inertial drift from the initial estimate: 3-D position, velocity, attitude error (log scale)."""
    f = sub.sins
    if f is None:
        return None
    fig = Figure(figsize=(13.0, 3.4))
    axs = fig.subplots(1, 3)
    s = np.arange(0, f.t.size, _step(f.t.size))
    for ax, e, label in ((axs[0], f.dr_eci, "|position error| [m]"), (axs[1], f.dv_eci, "|velocity error| [m/s]"),
                         (axs[2], f.datt, "|attitude error| [rad]")):
        ax.semilogy(f.t[s], np.maximum(np.linalg.norm(e[s], axis=1), 1e-12))
        ax.set_xlabel("time since epoch [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    axs[1].set_title("SINS alone: free inertial navigation from the initial estimate")
    _set_margins(fig, left=1.0, wgap=1.15)
    return _img(fig, "SINS alone")


# ----------------------------------------------------------------------------------------------- tables
def _judge(value, bound) -> str:
    if value is None:
        return '<td class="na">&ndash;</td>'
    ok = value < bound
    return f'<td class="{"pass" if ok else "fail"}">{_fmt(value)} {"PASS" if ok else "FAIL"}</td>'


def summary_table(methods: dict[str, dict]) -> str:
    """Every estimator against the paper's bounds: per-axis max error in ``signal_steady`` (else ``signal``)."""
    rows = []
    for name, m in methods.items():
        w = m.get("signal_steady") or {}
        win = "signal_steady"
        if not w.get("n_samples"):
            w, win = m.get("signal") or {}, "signal"
        pos = max((v for v in (w.get("pos_max_m") or [None])[:3] if v is not None), default=None)
        vel = max((v for v in (w.get("vel_max_mps") or [None])[:3] if v is not None), default=None)
        att = max((v for v in (w.get("att_max_rad") or [None])[:3] if v is not None), default=None)
        out = [o for o in m.get("outages", []) if o.get("pos_err_at_end_m") is not None]
        end_err = max((o["pos_err_at_end_m"] for o in out), default=None)
        rec = [o.get("reconvergence_s") for o in m.get("outages", [])]
        rec_txt = ", ".join(_fmt(r) for r in rec) if rec else "&ndash;"
        nees = m.get("nees", {})
        nees_txt = " / ".join(
            f'<span class="{"ok" if (nees.get(k) or {}).get("within") else "off"}">'
            f'{_fmt((nees.get(k) or {}).get("mean"))}</span>' for k in ("pos", "vel", "att"))
        rows.append(
            f"<tr><th>{html.escape(name)}</th><td>{win}</td>{_judge(pos, PAPER_BOUNDS['pos_m'])}"
            f"{_judge(vel, PAPER_BOUNDS['vel_mps'])}{_judge(att, PAPER_BOUNDS['att_rad'])}"
            f"<td>{_fmt((w.get('pos_rms_m') or [None] * 4)[3])}</td>"
            f"<td>{_fmt((w.get('vel_rms_mps') or [None] * 4)[3])}</td>"
            f"<td>{_fmt((w.get('att_rms_rad') or [None] * 4)[3])}</td>"
            f"<td>{_fmt(end_err)}</td><td>{rec_txt}</td><td>{nees_txt}</td>"
            f"<td>{_fmt(m.get('wall_time_s'))}</td></tr>")
    head = ("<tr><th>method</th><th>window</th><th>position max per axis [m] &lt; 10</th>"
            "<th>velocity max per axis [m/s] &lt; 0.2</th><th>attitude max per axis [rad] &lt; 4e-4</th>"
            "<th>pos RMS 3-D [m]</th><th>vel RMS 3-D [m/s]</th><th>att RMS total [rad]</th>"
            "<th>pos error at outage end [m]</th><th>re-convergence [s]</th>"
            "<th>NEES pos / vel / att (3 = ideal; green inside the 95 % bounds)</th>"
            "<th>wall time [s]</th></tr>")
    return f'<table id="summary-table" class="summary">{head}{"".join(rows)}</table>'


def window_table(methods: dict[str, dict]) -> str:
    """3-D RMS / max of position, velocity and attitude per window and estimator, plus RIC position RMS."""
    head = ("<tr><th>method</th><th>window</th><th>n</th><th>pos RMS x, y, z, 3-D [m]</th>"
            "<th>pos RMS R, I, C [m]</th><th>pos max 3-D [m]</th><th>pos p95 3-D [m]</th>"
            "<th>vel RMS 3-D [m/s]</th><th>vel max 3-D [m/s]</th><th>att RMS r, p, y, total [rad]</th>"
            "<th>att max total [rad]</th><th>NEES pos</th></tr>")
    rows = []
    for name, m in methods.items():
        for win in ("all", "signal", "signal_steady", "outage", "after_outage"):
            w = m.get(win) or {}
            if not w.get("n_samples"):
                continue
            rows.append(
                f"<tr><th>{html.escape(name)}</th><td>{win}</td><td>{w['n_samples']}</td>"
                f"<td>{', '.join(_fmt(v) for v in w['pos_rms_m'])}</td>"
                f"<td>{', '.join(_fmt(v) for v in w['pos_ric_rms_m'][:3])}</td>"
                f"<td>{_fmt(w['pos_max_m'][3])}</td><td>{_fmt(w['pos_p95_m'][3])}</td>"
                f"<td>{_fmt(w['vel_rms_mps'][3])}</td><td>{_fmt(w['vel_max_mps'][3])}</td>"
                f"<td>{', '.join(_fmt(v) for v in w['att_rms_rad'])}</td><td>{_fmt(w['att_max_rad'][3])}</td>"
                f"<td>{_fmt(w.get('nees_pos'))}</td></tr>")
    return f'<table class="windows">{head}{"".join(rows)}</table>'


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and all(isinstance(x, dict) for x in v.values()) and v:
            for kk, vv in v.items():
                out.update(_flatten(vv, f"{prefix}{k} {kk}: "))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _kv_table(d: dict) -> str:
    rows = []
    for k, v in _flatten(d).items():
        if isinstance(v, dict):
            v = "; ".join(f"{kk}: {_fmt(vv) if not isinstance(vv, dict) else _inline(vv)}" for kk, vv in v.items())
        elif isinstance(v, list):
            v = ", ".join(_fmt(x) for x in v)
        else:
            v = _fmt(v) if not isinstance(v, str) else html.escape(v)
        rows.append(f"<tr><th>{html.escape(str(k))}</th><td>{v}</td></tr>")
    return f'<table class="kv">{"".join(rows)}</table>'


def _inline(d: dict) -> str:
    return "{" + ", ".join(f"{k}={_fmt(v)}" for k, v in d.items()) + "}"




def build_report(log: RunLog, results: list[MethodResult], metrics_doc: dict, subsystems: Subsystems | None = None,
                 title: str = "fgnav estimator comparison") -> str:
    """The report's HTML text (self-contained)."""
    windows = results[0].windows if results else None
    with_errors = [r for r in results if r.errors is not None]
    methods = metrics_doc.get("methods", {})
    scen = metrics_doc.get("scenario") or {}
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    info = {"scenario": scen.get("name") if isinstance(scen, dict) else scen,
            "run log": str(metrics_doc.get("run_log", log.path or "")),
            "epoch (GPS s)": log.epoch_gps_s, "duration [s]": log.duration_s,
            "seeds": metrics_doc.get("seeds"), "methods": ", ".join(methods)}
    seeds = metrics_doc.get("seeds") or []
    if len(seeds) > 1:
        info["figures / tables"] = (f"figures: seed {seeds[0]}; tables: mean over {len(seeds)} seeds "
                                    "(max over seeds and each seed in metrics.json)")
    if windows is not None:
        spans = "; ".join(f"{a:.1f} - {b:.1f}" for a, b in windows.outages)
        info["outages (GNSS and star) [s]"] = (
            f"{spans} (from the last measurement before each gap to the first after it)" if spans else "none")
    reference = metrics_doc.get("reference")
    if reference or any(r.reference_errors is not None for r in results):
        info["evaluated against"] = f"reference: {reference}" if reference else "reference"
        parts.append(_kv_table({k: v for k, v in info.items() if v is not None}))
        parts.extend(realdata_sections(results, methods, reference, log.truth is not None))
        _append_common_tail(parts, log, results, metrics_doc, subsystems, windows)
        return "".join(parts)
    parts.append(_kv_table({k: v for k, v in info.items() if v is not None}))
    parts.append("<h2>Summary against the paper's figures</h2>")
    parts.append(summary_table(methods))
    parts.append(
        "<p class='note'>Pass/fail: the largest per-axis error in the converged continuous-signal window "
        "(<i>signal_steady</i>: GNSS and star tracker available, excluding the first "
        f"{_fmt(windows.after_outage_s if windows else 300.0)} s of the run and after each outage) against the paper's "
        "figs. 4-6 (position 10 m, velocity 0.2 m/s, attitude 4e-4 rad). Re-convergence: time after each outage "
        "until the 3-D position error stays below twice its steady RMS for 60 s. NEES is time-averaged; 3 is "
        "ideal for a consistent estimator (bounds in metrics.json).</p>")
    if log.truth is not None:
        parts.append("<h2>Orbit</h2>")
        parts.append(figure_ground_track(log, results, windows))
    if results and not with_errors:
        parts.append("<p class='note'>The run log has no truth: no navigation errors (estimator monitors only).</p>")
    if with_errors:
        parts.append("<h2>Navigation errors of every estimator</h2>")
        for kind in ("pos", "vel", "att", "pos_ric"):
            parts.append(figure_errors(with_errors, kind, windows))
        parts.append("<h2>Metrics per window</h2>")
        parts.append(window_table(methods))
        parts.append("<h2>Outages and re-convergence</h2>")
        rows = []
        for name, m in methods.items():
            for o in m.get("outages", []):
                rows.append(f"<tr><th>{html.escape(name)}</th><td>{_fmt(o['start_s'])} - {_fmt(o['end_s'])}</td>"
                            f"<td>{_fmt(o['pos_max_in_outage_m'])}</td><td>{_fmt(o['pos_err_at_end_m'])}</td>"
                            f"<td>{_fmt(o['threshold_m'])}</td><td>{_fmt(o['reconvergence_s'])}</td></tr>")
        parts.append("<table><tr><th>method</th><th>outage [s]</th><th>max 3-D pos error [m]</th>"
                     "<th>3-D pos error at end [m]</th><th>threshold [m]</th><th>re-convergence [s]</th></tr>"
                     + "".join(rows) + "</table>")
    parts.extend(fault_sections(log, results, methods))
    _append_common_tail(parts, log, results, metrics_doc, subsystems, windows)
    return "".join(parts)


def _append_common_tail(parts: list[str], log: RunLog, results: list[MethodResult], metrics_doc: dict,
                        subsystems: Subsystems | None, windows: Windows | None) -> None:
    """The subsystem, status-monitor and timing sections and the end of the page."""
    if subsystems is not None:
        summ = subsystems.summary()
        parts.append("<h2>Subsystem: GPS receiver alone</h2>")
        img = figure_gps(subsystems, windows)
        if img:
            parts.append(img)
        parts.append(_kv_table(summ["gps"]) if summ["gps"] else
                     f"<p class='note'>{html.escape(summ['notes'].get('gps', 'not evaluated'))}</p>")
        parts.append("<h2>Subsystem: CNS (star tracker) alone</h2>")
        img = figure_cns(subsystems)
        if img:
            parts.append(img)
        parts.append(_kv_table(summ["cns"]) if summ["cns"] else
                     f"<p class='note'>{html.escape(summ['notes'].get('cns', 'not evaluated'))}</p>")
        parts.append("<h2>Subsystem: SINS alone (free inertial)</h2>")
        img = figure_sins(subsystems)
        if img:
            parts.append(img)
        parts.append(_kv_table(summ["sins"]) if summ["sins"] else
                     f"<p class='note'>{html.escape(summ['notes'].get('sins', 'not evaluated'))}</p>")
    mon = figure_monitor(results, windows)
    parts.append("<h2>Status monitoring</h2>")
    parts.append(mon if mon else "<p class='note'>No estimate file carries a monitor group.</p>")
    timing = {k: v for k, v in (metrics_doc.get("timing_s") or {}).items() if v not in (None, {}, [])}
    if timing:
        parts.append("<h2>Timing</h2>")
        parts.append(_kv_table(timing))
    parts.append("</body></html>")


def write_report(path: str | os.PathLike, log: RunLog, results: list[MethodResult], metrics_doc: dict,
                 subsystems: Subsystems | None = None, title: str = "fgnav estimator comparison") -> Path:
    """Build the report and write it atomically to ``path``."""
    return write_text_atomic(path, build_report(log, results, metrics_doc, subsystems, title))


def report_from_files(path: str | os.PathLike, runlog_path: str | os.PathLike,
                      estimate_paths: list[str | os.PathLike], with_subsystems: bool = True) -> Path:
    """Evaluate estimate files against a run log and write the report (metrics computed on the way)."""
    from fgnav.estimate import read_estimate
    from fgnav.evaluate.metrics import evaluate_estimate
    from fgnav.evaluate.subsystems import evaluate_subsystems
    from fgnav.runlog import read_runlog

    log = read_runlog(runlog_path)
    results = []
    methods = {}
    for p in estimate_paths:
        est = read_estimate(p)
        m, err, win = evaluate_estimate(log, est, str(runlog_path), str(p))
        results.append(MethodResult(est.method, err, win, m, est.monitor))
        methods[est.method] = m
    doc = {"scenario": None, "run_log": str(runlog_path), "methods": methods}
    sub = evaluate_subsystems(log) if with_subsystems else None
    return write_report(path, log, results, doc, sub)
