"""Timing benchmarks (JSON out): simulation and each estimator run, beside a native GTSAM anchor.

Each part runs in a fresh Python process so its wall time and peak resident memory are its own.
``fgnav bench`` runs them on the 6000 s paper outage scenario that ships with the package
(``fgnav/data/scenarios/lu2011_outage.toml``, the same text as the source tree's
``scenarios/lu2011_outage.toml``). ``python tools/bench.py`` adds the star-image pipeline from the source
tree (``extra_parts``: any command whose standard output ends with a JSON object) and the anchor
``../shared/bench/native_chain.py``.

Anchor: a command printing ``{"build_s", "lm_qr_s", ...}`` (a chain of native GTSAM factors of the paper
scenario's size). It runs before and after the parts; each estimator's wall time is reported as a ratio to the
mean of the two ``build_s + lm_qr_s`` (:data:`ANCHOR_GOALS` are the ratios aimed at), so figures from shared
machines whose speed moves by 2x can be compared.

Durations (:func:`run_scaling`): the same parts on the scenario with ``run.duration_s`` set to each duration;
time and peak memory are fitted as ``c * duration**p`` by least squares in log-log (:func:`power_fit`).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fgnav.atomic import write_text_atomic
from fgnav.errors import FgnavInputError

SCENARIO = Path(__file__).resolve().parent / "data" / "scenarios" / "lu2011_outage.toml"
#: Parts of the package: the simulation, every estimator run (``fgnav.methods.REGISTRY`` runs) and the shared pass
#: of ``isam2`` and ``fixedlag`` that ``fgnav compare`` runs (``fgnav.methods.SHARED_RUNS``; the anchor ratios of
#: those methods come from their own runs when both are measured).
PARTS = ("simulate", "ekf", "ekf-rts", "batch", "isam2", "fixedlag", "isam2+fixedlag")
#: Goals as ratios of a method's wall time to the anchor's build + QR solve, measured in the same run.
ANCHOR_GOALS = {"batch": 1.0, "isam2": 2.0, "fixedlag": 1.5, "ekf-rts": 0.5}


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _run_part(part: str, runlog: str, scenario: str) -> dict:
    """Run one part in this process and return its figures."""
    start = time.perf_counter()
    extra: dict = {}
    if part == "simulate":
        from fgnav.sim import simulate_to_file

        _, summary = simulate_to_file(scenario, runlog)
        extra = {"stage_times_s": summary.stage_times_s, "n_imu": summary.n_imu, "n_gnss": summary.n_gnss,
                 "n_star": summary.n_star, "sats_in_view_min_mean_max": summary.sats_in_view,
                 "runlog_mb": Path(runlog).stat().st_size / 1e6}
    else:
        from fgnav.methods import run_estimates

        for est in run_estimates(part, runlog).values():
            figures = {k: v for k, v in est.attrs.items() if "latency" in k or k.startswith("time_")}
            extra[est.method] = {"wall_time_s": est.wall_time_s,
                                 **{k: float(v) for k, v in figures.items() if np.ndim(v) == 0}}
    return {"wall_time_s": time.perf_counter() - start, "peak_rss_mb": _peak_rss_mb(), **extra}


def _json_output(stdout: str) -> dict:
    """The JSON object a part printed last (from its first line that opens an object)."""
    lines = stdout.strip().splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("{"))
    return json.loads("\n".join(lines[start:]))


def _run_command(cmd: list[str]) -> dict:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1:] or ["failed"]}
    return _json_output(proc.stdout)


def _check_parts(parts: list[str]) -> None:
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise FgnavInputError(f"bench parts {unknown}: valid parts are {', '.join(PARTS)}")


def _machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}


def _run_parts(parts: list[str], scenario: str | os.PathLike, folder: str) -> dict:
    """Simulate ``scenario`` into ``folder`` (always first when any part runs), then each part on that log."""
    runlog = str(Path(folder) / "run.h5")
    out = {}
    for part in (["simulate"] if parts else []) + [p for p in parts if p != "simulate"]:
        out[part] = _run_command([sys.executable, "-m", "fgnav.benchmark", "--part", part, "--runlog", runlog,
                                  "--scenario", str(scenario)])
    return out


def anchor_ratios(parts: dict, anchors: list[dict]) -> dict:
    """Each method's wall time over the anchor's mean ``build_s + lm_qr_s`` (with the goal where one is set)."""
    ok = [a for a in anchors if a and "build_s" in a and "lm_qr_s" in a]
    if not ok:
        return {}
    unit = float(np.mean([a["build_s"] + a["lm_qr_s"] for a in ok]))
    out = {"anchor_build_plus_qr_s": unit}
    for fig in parts.values():
        for method, m in fig.items():
            if isinstance(m, dict) and "wall_time_s" in m:
                entry = {"ratio": m["wall_time_s"] / unit}
                if method in ANCHOR_GOALS:
                    entry["goal"] = ANCHOR_GOALS[method]
                    entry["met"] = bool(entry["ratio"] <= ANCHOR_GOALS[method])
                out.setdefault(method, entry)
    return out


def run_benchmarks(parts: list[str] | None = None, output: str | os.PathLike | None = None,
                   scenario: str | os.PathLike = SCENARIO, extra_parts: dict[str, list[str]] | None = None,
                   anchor: list[str] | None = None) -> dict:
    """Run the benchmark parts (each in its own process); write JSON to ``output`` when given.

    ``parts``: names of :data:`PARTS` (default all). ``extra_parts``: {name: command} run the same way after
    them, each printing a JSON object. ``anchor``: the anchor command, run before and after (see the module
    docstring). The document names the scenario by its file name (no machine path)."""
    parts = list(PARTS) if parts is None else list(parts)
    _check_parts(parts)
    result = {"scenario": Path(scenario).name, "machine": _machine(), "parts": {}}
    anchors = [_run_command(anchor)] if anchor else []
    with tempfile.TemporaryDirectory() as tmp:
        result["parts"] = _run_parts(parts, scenario, tmp)
    for part, cmd in (extra_parts or {}).items():
        result["parts"][part] = _run_command(cmd)
    if anchor:
        anchors.append(_run_command(anchor))
        result["anchor"] = {"command": " ".join(Path(c).name for c in anchor), "before": anchors[0],
                            "after": anchors[1]}
        result["anchor_ratios"] = anchor_ratios(result["parts"], anchors)
    if output:
        write_text_atomic(output, json.dumps(result, indent=2))
    return result


def power_fit(x, y) -> dict:
    """Least-squares fit of ``y = c * x**p`` in log-log over positive pairs: {"exponent", "coefficient",
    "max_rel_residual"} (the largest |y / fit - 1|), or {} with fewer than two points."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = (x > 0) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return {}
    p, log_c = np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)
    fit = np.exp(log_c) * x[ok] ** p
    return {"exponent": float(p), "coefficient": float(np.exp(log_c)),
            "max_rel_residual": float(np.max(np.abs(y[ok] / fit - 1.0)))}


def _series(runs: dict, part: str, field: str, method: str | None = None) -> list[float]:
    out = []
    for fig in runs.values():
        entry = fig.get(part, {})
        if method is not None:
            entry = entry.get(method, {}) if isinstance(entry.get(method), dict) else {}
        out.append(float(entry.get(field, np.nan)))
    return out


def scenario_of_duration(path: str | os.PathLike, duration_s: float) -> str:
    """The scenario at ``path`` as TOML text with ``run.duration_s`` set: outages that start after the run are
    dropped and those that end after it end with it (the paper scenario's 4000-4800 s outage at 1500 s)."""
    import tomllib

    from fgnav.config import scenario_text_with

    raw = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    overrides: dict[str, object] = {"run.duration_s": float(duration_s)}
    if "outage" in raw:
        overrides["outage"] = [{**o, "end_s": min(float(o["end_s"]), float(duration_s))}
                               for o in raw["outage"] if float(o["start_s"]) < duration_s]
    text = scenario_text_with(path, overrides)
    if "outage" in raw and not overrides["outage"]:
        text = scenario_text_with(path, {"run.duration_s": float(duration_s)}, drop_tables=("outage",))
    return text


def run_scaling(durations: list[float], parts: list[str] | None = None, output: str | os.PathLike | None = None,
                scenario: str | os.PathLike = SCENARIO, anchor: list[str] | None = None) -> dict:
    """The parts at each duration (``run.duration_s`` of ``scenario`` overridden), with the power-law fit
    of each part's wall time (and of each estimator's own time) and peak memory against the duration."""
    parts = list(PARTS) if parts is None else list(parts)
    _check_parts(parts)
    if not durations or any(d <= 0 for d in durations):
        raise FgnavInputError(f"bench durations {durations}: give positive run lengths in seconds")
    result = {"scenario": Path(scenario).name, "machine": _machine(), "durations_s": list(durations),
              "runs": {}, "fit": {}}
    anchors = [_run_command(anchor)] if anchor else []
    for d in durations:
        with tempfile.TemporaryDirectory() as tmp:
            scen = Path(tmp) / f"scenario_{int(d)}s.toml"
            scen.write_text(scenario_of_duration(scenario, d), encoding="utf-8")
            result["runs"][str(int(d))] = _run_parts(parts, scen, tmp)
        if output:  # a long scaling run keeps what it has measured
            write_text_atomic(output, json.dumps(result, indent=2))
    runs = result["runs"]
    all_parts = (["simulate"] if parts else []) + [p for p in parts if p != "simulate"]
    for part in all_parts:
        fit = {"wall_time": power_fit(durations, _series(runs, part, "wall_time_s")),
               "peak_rss": power_fit(durations, _series(runs, part, "peak_rss_mb"))}
        methods = {m for fig in runs.values() for m, v in fig.get(part, {}).items() if isinstance(v, dict)}
        for method in sorted(methods):
            fit[f"{method}_wall_time"] = power_fit(durations, _series(runs, part, "wall_time_s", method))
        result["fit"][part] = fit
    if anchor:
        anchors.append(_run_command(anchor))
        result["anchor"] = {"before": anchors[0], "after": anchors[1]}
    if output:
        write_text_atomic(output, json.dumps(result, indent=2))
    return result


def _main() -> None:
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--part", required=True, choices=PARTS)
    p.add_argument("--runlog", required=True)
    p.add_argument("--scenario", default=str(SCENARIO))
    a = p.parse_args()
    print(json.dumps(_run_part(a.part, a.runlog, a.scenario)))


if __name__ == "__main__":
    _main()
