"""``fgnav campaign-report DIR``: the statistics of a campaign's run files as ``DIR/summary.json`` and a
self-contained ``DIR/report.html`` (error RMS against predicted sigma and ANEES with its bounds over time,
per-window spreads, the runs that break their bounds with the command that re-runs them, the error budget
table and bar chart of a ``--budget`` campaign)."""

from __future__ import annotations

import html
import json
import shlex
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fgnav.campaign.statistics import BLOCKS, budget_statistics, campaign_statistics, load_campaign_runs
from fgnav.evaluate.embed import CSS, color, fmt, img

_UNITS = {"pos": ("position", "m"), "vel": ("velocity", "m/s"), "att": ("attitude", "rad")}


def _manifest(out: Path) -> dict:
    from fgnav.campaign.engine import MANIFEST

    path = out / MANIFEST
    return json.loads(path.read_text()) if path.is_file() else {}


def rerun_command(manifest: dict, indices: list[int], out: Path) -> str | None:
    """The ``fgnav campaign`` command that recomputes ``indices`` and keeps their run logs and estimates."""
    if not indices or "scenario" not in manifest:
        return None
    parts = ["fgnav", "campaign", manifest["scenario"], "--only", ",".join(str(i) for i in indices),
             "--methods", ",".join(manifest["methods"]), "--keep", "-o", str(out / "rerun")]
    if manifest.get("nav_config_path"):
        parts[3:3] = ["--config", manifest["nav_config_path"]]
    return shlex.join(parts)


def _series_figure(series: dict, block: str) -> Figure:
    fig = Figure(figsize=(11, 5.2))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    name, unit = _UNITS[block]
    for k, (method, s) in enumerate(series.items()):
        c = color(method, k)
        ax1.semilogy(s["t"], s[f"rms_{block}"], color=c, label=f"{method} RMS over runs")
        ax1.semilogy(s["t"], s[f"sigma_{block}"], color=c, ls="--", label=f"{method} predicted sigma")
        ax2.plot(s["t"], s[f"anees_{block}"], color=c, label=f"{method} ANEES")
        if k == 0:
            ax2.fill_between(s["t"], s[f"anees_{block}_lower"], s[f"anees_{block}_upper"], color="#999", alpha=0.3,
                             label="95 % bounds")
    ax1.set_ylabel(f"3-D {name} error, {unit}")
    ax2.set_ylabel(f"{name} ANEES (3 dof)")
    ax2.set_xlabel("time, s")
    ax2.set_yscale("log")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


def _budget_figure(budget: dict, window: str) -> Figure:
    from fgnav.campaign.budget import SOURCES

    methods = [m for m in budget["methods"] if window in budget["methods"][m]]
    fig = Figure(figsize=(11, 3.6))
    axes = np.atleast_1d(fig.subplots(1, 3))
    for ax, (figname, label) in zip(axes, (("pos_m", "position RMS, m"), ("vel_mps", "velocity RMS, m/s"),
                                           ("att_rad", "attitude RMS, rad")), strict=True):
        width = 0.8 / max(1, len(methods))
        x = np.arange(len(SOURCES) + 1)
        for k, m in enumerate(methods):
            rms = budget["methods"][m][window].get(figname, {}).get("rms", {})
            vals = [rms.get(s) or 0.0 for s in SOURCES] + [rms.get("all") or 0.0]
            ax.bar(x + k * width, vals, width, color=color(m, k), label=m)
        ax.set_xticks(x + 0.4 - width / 2, [*SOURCES, "all"], rotation=60, ha="right", fontsize=7)
        ax.set_yscale("log")
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _anees_row(method: str, a: dict) -> str:
    cells = []
    for block in (*BLOCKS, "pos_vel"):
        e = a.get(block, {})
        if e.get("value") is None:
            cells.append('<td class="na">-</td>')
            continue
        cls = "pass" if e["within"] else "fail"
        cells.append(f'<td class="{cls}">{fmt(e["value"])} [{fmt(e["lower95"])}, {fmt(e["upper95"])}]</td>')
    return f"<tr><th>{html.escape(method)}</th>{''.join(cells)}</tr>"


def _windows_html(method: str, windows: dict) -> str:
    rows = []
    for window, table in windows.items():
        for fig in ("pos_rms_m", "vel_rms_mps", "att_rms_rad", "nees_pos", "nees_vel", "nees_att"):
            if fig not in table:
                continue
            s = table[fig]
            rows.append(f"<tr><th>{window}</th><th>{fig}</th>" + "".join(
                f"<td>{fmt(s[k])}</td>" for k in ("median", "p95", "max", "mean")) + f"<td>{s['n']}</td></tr>")
    return (f"<h3>{html.escape(method)}</h3><table><tr><th>window</th><th>figure</th><th>median</th><th>95th pct"
            f"</th><th>max</th><th>mean</th><th>runs</th></tr>{''.join(rows)}</table>")


def _budget_html(budget: dict) -> str:
    from fgnav.campaign.budget import SOURCES

    parts = ["<h2>Error budget (each source alone)</h2>"]
    for m, entry in budget["methods"].items():
        res = entry.get("superposition_residual", {})
        parts.append(f"<h3>{html.escape(m)}</h3><p class='note'>superposition residual |e_all - sum e_s| / |e_all|: "
                     + ", ".join(f"{b} {fmt(v)}" for b, v in res.items()) + "</p>")
        for window in ("all", "outage"):
            if window not in entry:
                continue
            t = entry[window]
            head = "".join(f"<th>{s}</th>" for s in (*SOURCES, "all", "none", "sqrt(sum sq)", "sum/all"))
            rows = []
            for fig, e in t.items():
                cells = [fmt(e["rms"].get(s)) for s in (*SOURCES, "all", "none")]
                cells += [fmt(e["sum_of_squares_rms"]), fmt(e["sum_over_all"])]
                rows.append(f"<tr><th>{fig}</th>{''.join(f'<td>{c}</td>' for c in cells)}</tr>")
            parts.append(f"<p>window {window}</p><table><tr><th></th>{head}</tr>{''.join(rows)}</table>")
        parts.append(img(_budget_figure(budget, "all"), "error budget"))
    return "".join(parts)


def write_campaign_report(out_dir: str | Path) -> dict:
    """Read ``out_dir/runs``, write ``summary.json`` and ``report.html`` (atomically); returns the summary."""
    from fgnav.atomic import write_text_atomic
    from fgnav.evaluate.metrics import write_json_atomic

    out = Path(out_dir)
    runs = load_campaign_runs(out)
    manifest = _manifest(out)
    budget_runs = [r for r in runs if r["attrs"].get("case")]
    plain = [r for r in runs if not r["attrs"].get("case")] or [r for r in budget_runs if r["attrs"]["case"] == "all"]
    summary, series = campaign_statistics(plain)
    summary["campaign"] = manifest
    for entry in summary["methods"].values():
        entry["rerun"] = rerun_command(manifest, [r["index"] for r in entry["inconsistent_runs"]], out)
    if budget_runs:
        summary["budget"] = budget_statistics(budget_runs)
    write_json_atomic(out / "summary.json", summary)
    body = [f"<h1>Campaign: {html.escape(str(manifest.get('scenario', out)))}</h1>",
            f"<p>{summary['n_runs']} runs; methods {', '.join(summary['methods'])}; campaign seed "
            f"{manifest.get('campaign_seed')}</p><h2>ANEES (mean over time; 95 % bounds for the number of runs)</h2>",
            "<table><tr><th>method</th><th>position</th><th>velocity</th><th>attitude</th><th>pos+vel (6)</th></tr>",
            *(_anees_row(m, e["anees"]) for m, e in summary["methods"].items()), "</table>"]
    for block in BLOCKS:
        body.append(img(_series_figure(series, block), f"{block} over runs"))
    body.append("<h2>Per-window spread over runs</h2>")
    body += [_windows_html(m, e["windows"]) for m, e in summary["methods"].items()]
    body.append("<h2>Runs outside their own NEES bounds</h2>")
    for m, e in summary["methods"].items():
        bad = e["inconsistent_runs"]
        body.append(f"<p>{html.escape(m)}: {len(bad)} of {e['n_runs']} runs"
                    + (f" ({', '.join(str(b['index']) for b in bad[:40])}{' ...' if len(bad) > 40 else ''});"
                       f" re-run: <code>{html.escape(e['rerun'])}</code>" if bad and e["rerun"] else "") + "</p>")
    if budget_runs:
        body.append(_budget_html(summary["budget"]))
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fgnav campaign</title><style>{CSS}</style>"
            f"</head><body>{''.join(body)}</body></html>")
    write_text_atomic(out / "report.html", page)
    return summary
