"""``fgnav info FILE``: what a run log or an estimate file holds, as lines of text.

Run log: the run's epoch and span, then each group (``/imu``, ``/gnss``, ``/star``, ``/star_vectors``,
``/initial``, ``/truth``, ...): its datasets with their shapes, its time span and rate, its attributes (the
sensor specification), and for the measurement groups the outages found as gaps in their time stamps
(:func:`fgnav.evaluate.metrics.sensor_gaps`: a gap is longer than twice the nominal spacing). Estimate:
method, run log, epochs and span, the datasets, the attributes (``options``: the resolved estimator options).
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.h5io import read_attrs

#: Groups whose missing rows are outages.
MEASUREMENT_GROUPS = ("gnss", "obs", "star", "star_vectors")


def _shown(value) -> str:
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=6, threshold=8, max_line_width=100)
    if isinstance(value, str) and len(value) > 300:
        return f"{value[:300]}... ({len(value)} characters)"
    return repr(value) if isinstance(value, str) else str(value)


def _span_lines(t: np.ndarray) -> list[str]:
    if t.size == 0:
        return ["  no samples"]
    u = np.unique(t)
    rate = f", {1.0 / np.median(np.diff(u)):.6g} Hz" if u.size > 1 else ""
    rows = f", {t.size} rows at {u.size} epochs" if u.size != t.size else f", {t.size} samples"
    return [f"  span {u[0]:.3f} .. {u[-1]:.3f} s{rows}{rate}"]


def _group_lines(name: str, g: h5py.Group, span: tuple[float, float] | None) -> list[str]:
    from fgnav.evaluate.metrics import sensor_gaps

    datasets = {k: v for k, v in g.items() if isinstance(v, h5py.Dataset)}
    lines = [f"/{name}: " + ", ".join(f"{k} {v.shape}" for k, v in datasets.items())]
    subgroups = [k for k, v in g.items() if isinstance(v, h5py.Group)]
    if subgroups:
        lines.append(f"  subgroups: {', '.join(subgroups)}")
    if "t" in datasets:
        t = datasets["t"][()]
        lines += _span_lines(t)
        if name in MEASUREMENT_GROUPS and span is not None:
            gaps = sensor_gaps(t, *span)
            lines.append("  outages (gaps): " + (", ".join(f"{a:.1f}-{b:.1f} s" for a, b in gaps) or "none"))
    if name == "obs":
        lines += _observation_lines(g)
    lines += [f"  {k} = {_shown(v)}" for k, v in read_attrs(g).items()]
    return lines


def _observation_lines(g: h5py.Group) -> list[str]:
    """Satellites per system and, per observation code, how many rows hold a value."""
    lines = []
    if "system" in g and "prn" in g:
        system, prn = g["system"][()], g["prn"][()]
        per_system = []
        for letter in np.unique(system):
            sats = np.unique(prn[system == letter])
            per_system.append(f"{chr(int(letter))} {sats.size} ({', '.join(str(int(k)) for k in sats)})")
        lines.append("  satellites: " + ("; ".join(per_system) or "none"))
    if "values" in g:
        counts = [f"{code} {int(np.count_nonzero(np.isfinite(col[()])))}" for code, col in g["values"].items()]
        lines.append("  codes (rows with a value): " + (", ".join(counts) or "none"))
    return lines


def describe_file(path: str | os.PathLike) -> list[str]:
    """Lines describing a run log or an estimate file; FgnavInputError for anything else."""
    path = Path(path)
    try:
        h5 = h5py.File(path, "r")
    except OSError:
        raise FgnavInputError(f"{path}: not an HDF5 file (expected an fgnav run log or estimate)") from None
    with h5:
        attrs = read_attrs(h5)
        fmt = attrs.get("format")
        if fmt == "fgnav-runlog":
            return _runlog_lines(path, h5, attrs)
        if fmt == "fgnav-estimate":
            return _estimate_lines(path, h5, attrs)
        raise FgnavInputError(f"{path}: root attribute 'format' is {fmt!r}, expected 'fgnav-runlog' or "
                              "'fgnav-estimate'")


def _runlog_lines(path: Path, h5: h5py.File, attrs: dict) -> list[str]:
    ends = [float(h5[g]["t"][-1]) for g in h5 if isinstance(h5[g], h5py.Group) and "t" in h5[g] and h5[g]["t"].size]
    duration = float(attrs.get("duration_s", max(ends, default=0.0)))
    lines = [f"{path}: fgnav run log, version {attrs.get('version')}, epoch {attrs.get('epoch_gps_s')} GPS s, "
             f"duration {duration:g} s, seed {attrs.get('seed', '-')}"]
    if "scenario" in attrs:
        lines.append(f"  scenario: {len(str(attrs['scenario']).splitlines())} lines of TOML (root attribute)")
    for name, g in h5.items():
        if isinstance(g, h5py.Group):
            lines += _group_lines(name, g, (0.0, duration))
    absent = [g for g in ("imu", "gnss", "star", "truth") if g not in h5]
    if absent:
        lines.append(f"absent groups: {', '.join('/' + g for g in absent)}")
    return lines


def _estimate_lines(path: Path, h5: h5py.File, attrs: dict) -> list[str]:
    t = h5["t"][()] if "t" in h5 else np.zeros(0)
    lines = [f"{path}: fgnav estimate, method {attrs.get('method')}, run log {attrs.get('run_log')}, "
             f"epoch {attrs.get('epoch_gps_s')} GPS s, wall time {float(attrs.get('wall_time_s', np.nan)):.2f} s"]
    lines += _span_lines(t)
    lines.append("  datasets: " + ", ".join(f"{k} {v.shape}" for k, v in h5.items() if isinstance(v, h5py.Dataset)))
    if "monitor" in h5:
        lines.append("  /monitor: " + ", ".join(h5["monitor"]))
    core = ("format", "method", "run_log", "epoch_gps_s", "wall_time_s")
    lines += [f"  {k} = {_shown(v)}" for k, v in attrs.items() if k not in core]
    return lines
