"""The report's fault section: injected faults (from the scenario and ``/truth``) against what each estimator
excluded or down-weighted, as a timeline and a table (:mod:`fgnav.evaluate.detections`)."""

from __future__ import annotations

import html
import tomllib

import numpy as np
from matplotlib.figure import Figure

from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.detections import fault_rows, fault_windows
from fgnav.evaluate.embed import color, fmt, img

__all__ = ["fault_sections", "scenario_fault_tables"]

_KIND_LABEL = {int(MeasKind.PSEUDORANGE): "pseudorange", int(MeasKind.PSEUDORANGE_RATE): "rate",
               int(MeasKind.STAR): "star"}


def scenario_fault_tables(log) -> list[dict]:
    """The ``[[fault]]`` tables of the scenario the log was simulated from (empty when none or not simulated)."""
    text = (log.attrs or {}).get("scenario") if hasattr(log, "attrs") else None
    if not isinstance(text, str) or not text:
        return []
    try:
        return list(tomllib.loads(text).get("fault", []))
    except tomllib.TOMLDecodeError:
        return []


def _label(tables: list[dict], index: int, prn: int) -> str:
    kind = tables[index].get("type", f"fault {index}") if 0 <= index < len(tables) else f"fault {index}"
    return f"{index}: {kind}" + (f" G{prn:02d}" if prn > 0 else "")


def _timeline(log, results, tables: list[dict]) -> str | None:
    win = fault_windows(log)
    rows = fault_rows(log)
    extra = (log.truth.extra if log.truth is not None else None) or {}
    jumps, burns = extra.get("clock_jumps"), extra.get("burns")
    with_mon = [(i, r) for i, r in enumerate(results) if r.monitor and "meas_status" in r.monitor]
    if win is None and not with_mon:
        return None
    n_win = 0 if win is None else len(win["fault"])
    fig = Figure(figsize=(13.0, 2.0 + 0.35 * (n_win + len(with_mon))))
    ax = fig.subplots(1, 1)
    y_labels = []
    for j in range(n_win):
        start, end = float(win["start_s"][j]), float(win["end_s"][j])
        if end - start < 1.0:  # an instant (a receiver clock jump)
            ax.plot([start], [j], "D", ms=6, color="tab:red")
        else:
            ax.plot([start, end], [j, j], lw=6, color="tab:red", solid_capstyle="butt")
        y_labels.append(_label(tables, int(win["fault"][j]), int(win["prn"][j])))
    if isinstance(jumps, dict):
        for tj in np.atleast_1d(jumps["t"]):
            ax.axvline(float(tj), color="tab:purple", lw=0.8, ls="--")
    if isinstance(burns, dict):
        for a, b in zip(np.atleast_1d(burns["start_s"]), np.atleast_1d(burns["end_s"]), strict=True):
            ax.axvspan(float(a), float(b), color="tab:orange", alpha=0.15)
    faulty_keys = set()
    if rows is not None:
        faulty_keys = set(zip(np.rint(rows["t"] * 1e6).astype(np.int64).tolist(),
                              np.asarray(rows["prn"], int).tolist(), strict=True))
    for n, (i, res) in enumerate(with_mon):
        m = res.monitor
        status = np.asarray(m["meas_status"], int)
        out = np.isin(status, (int(MeasStatus.GATED), int(MeasStatus.DOWNWEIGHTED)))
        t = np.asarray(m["meas_t"], float)[out]
        prn = np.asarray(m["meas_prn"], int)[out]
        kind = np.asarray(m["meas_kind"], int)[out]
        prn = np.where(kind == int(MeasKind.STAR), 0, prn)
        true = np.array([(k, p) in faulty_keys for k, p in zip(np.rint(t * 1e6).astype(np.int64).tolist(),
                                                                 prn.tolist(), strict=True)], bool)
        y = n_win + n
        ax.plot(t[true], np.full(true.sum(), y), "|", ms=8, color=color(res.method, i))
        ax.plot(t[~true], np.full((~true).sum(), y), "x", ms=4, color="0.4")
        y_labels.append(f"{res.method}: {int(true.sum())} on faults, {int((~true).sum())} clean")
    ax.set_yticks(range(len(y_labels)), y_labels, fontsize=7)
    ax.set_ylim(-0.7, len(y_labels) - 0.3)
    ax.invert_yaxis()
    ax.set_xlabel("time since epoch [s]")
    ax.grid(alpha=0.3, axis="x")
    ax.set_title("Injected faults (red bars; dashed: receiver clock jumps; orange: burns) against the "
                 "measurements each estimator left out (|: faulty rows, x: clean rows)", fontsize=9)
    fig.tight_layout()
    return img(fig, "fault timeline")


def _table(methods: dict[str, dict]) -> str:
    head = ("<tr><th>method</th><th>measurement</th><th>rows</th><th>faulty (significant)</th>"
            "<th>found</th><th>missed (significant)</th><th>false</th><th>epochs with a false exclusion</th></tr>")
    body = []
    for name, m in methods.items():
        det = m.get("detections") or {}
        for kind in ("pseudorange", "pseudorange_rate", "star"):
            d = det.get(kind)
            if not d:
                continue
            body.append(f"<tr><th>{html.escape(name)}</th><td>{kind}</td><td>{d['n_rows']}</td>"
                        f"<td>{d['n_faulty']} ({d['n_faulty_significant']})</td><td>{d['true']}</td>"
                        f"<td>{d['missed']} ({d['missed_significant']})</td><td>{d['false']}</td>"
                        f"<td>{fmt(100.0 * d['false_epoch_fraction'])} %</td></tr>")
        cj = det.get("clock_jumps")
        if cj:
            body.append(f"<tr><th>{html.escape(name)}</th><td>receiver clock jumps</td><td></td>"
                        f"<td>{cj['n_true']}</td><td>{cj['found']}</td><td>{cj['missed']}</td>"
                        f"<td>{cj['false']}</td><td></td></tr>")
    return f"<table>{head}{''.join(body)}</table>" if body else ""


def fault_sections(log, results, methods: dict[str, dict]) -> list[str]:
    """HTML parts of the "Faults and detections" section (empty for a log without faults or monitors)."""
    tables = scenario_fault_tables(log)
    has_faults = fault_windows(log) is not None or bool(tables)
    table = _table(methods)
    if not has_faults and not table:
        return []
    parts = ["<h2>Faults and detections</h2>"]
    if tables:
        items = "".join(f"<li>{html.escape(', '.join(f'{k} = {v}' for k, v in t.items()))}</li>" for t in tables)
        parts.append(f"<p class='note'>Injected by the scenario (the run log's measurements carry no mark of "
                     f"them):</p><ul>{items}</ul>")
    fig = _timeline(log, results, tables)
    if fig:
        parts.append(fig)
    if table:
        parts.append(table)
        parts.append("<p class='note'>Found: a corrupted measurement the estimator excluded (gate, FDE) or "
                     "down-weighted below the reject weight; missed: one it used; significant: an error of at "
                     "least 5 sigma. False: a clean measurement left out.</p>")
    return parts
