"""An index page and a combined metrics file over several comparisons (e.g. the paper's two modes).

``fgnav compare A.toml B.toml -o OUT`` runs each input into ``OUT/<name>/`` (its own ``metrics.json``,
``report.html``, ``recording.rrd``) and writes ``OUT/index.html`` (one summary table per mode, links to the
reports) and ``OUT/metrics.json`` = ``{"modes": {name: <that mode's metrics.json>}}``.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

from fgnav.atomic import write_text_atomic
from fgnav.evaluate.metrics import PAPER_BOUNDS as _PAPER

#: The paper's bounds (metrics.PAPER_BOUNDS) keyed by the per-axis maxima they judge.
PAPER_BOUNDS = {"pos_max_m": _PAPER["pos_m"], "vel_max_mps": _PAPER["vel_mps"], "att_max_rad": _PAPER["att_rad"]}


def _cell(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return html.escape(str(value))


def _mode_table(name: str, doc: dict) -> str:
    rows = []
    for method, m in doc.get("methods", {}).items():
        if "error" in m:
            rows.append(f"<tr><td>{html.escape(method)}</td><td colspan='7'>failed: {html.escape(str(m['error']))}"
                        "</td></tr>")
            continue
        steady = m.get("signal_steady") or m.get("signal") or m.get("all") or {}
        outage = m.get("outage") or {}

        def val(d: dict, key: str, k: int = 3):
            v = d.get(key)
            return v[k] if isinstance(v, list) and len(v) > k else None

        maxima = [steady.get(key) for key in PAPER_BOUNDS]
        if any(not isinstance(v, list) or any(x is None for x in v[:3]) for v in maxima):
            verdict = "-"  # no steady-signal samples (a run shorter than the convergence margins)
        else:
            ok = all(max(v[:3]) < bound for v, bound in zip(maxima, PAPER_BOUNDS.values(), strict=True))
            verdict = "PASS" if ok else "FAIL"
        rows.append(
            "<tr>" + "".join(f"<td>{c}</td>" for c in (
                html.escape(method), _cell(val(steady, "pos_rms_m")), _cell(val(steady, "vel_rms_mps")),
                _cell(val(steady, "att_rms_rad")), _cell(val(outage, "pos_max_m")), _cell(val(outage, "pos_rms_m")),
                verdict, _cell(m.get("wall_time_s")))) + "</tr>")
    head = ("<tr><th>method</th><th>pos RMS 3-D [m]</th><th>vel RMS 3-D [m/s]</th><th>att RMS total [rad]</th>"
            "<th>outage pos max 3-D [m]</th><th>outage pos RMS 3-D [m]</th><th>paper bounds (per axis, steady)</th>"
            "<th>wall time [s]</th></tr>")
    link = f"{html.escape(name)}/report.html"
    return (f"<h2>{html.escape(name)}</h2><p><a href='{link}'>full report</a> &middot; "
            f"<a href='{html.escape(name)}/metrics.json'>metrics.json</a></p>"
            f"<table>{head}{''.join(rows)}</table>")


def write_index(out_dir: str | os.PathLike, names: list[str]) -> Path:
    """Write ``OUT/index.html`` and ``OUT/metrics.json`` from the per-mode ``OUT/<name>/metrics.json`` files."""
    out = Path(out_dir)
    docs = {name: json.loads((out / name / "metrics.json").read_text()) for name in names}
    style = ("body{font-family:sans-serif;margin:2em;max-width:1100px}table{border-collapse:collapse;margin:1em 0}"
             "td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}th{background:#eee}"
             "td:first-child{text-align:left}")
    body = "".join(_mode_table(name, docs[name]) for name in names)
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>fgnav comparison</title><style>{style}"
            f"</style></head><body><h1>fgnav: estimator comparison by mode</h1>"
            f"<p>Steady signal window: GNSS and star tracker available, excluding the first 300 s after each outage "
            f"and after the start. Paper bounds: position &lt; 10 m, velocity &lt; 0.2 m/s, attitude &lt; 4e-4 rad "
            f"per axis (maximum).</p>{body}</body></html>")
    write_text_atomic(out / "index.html", page)
    write_text_atomic(out / "metrics.json", json.dumps({"modes": docs}, indent=1))
    return out / "index.html"
