"""Timing benchmarks (JSON out): simulation and each estimator run.

Each part runs in a fresh Python process so its wall time and peak resident memory are its own.
``fgnav bench`` runs them on the 6000 s paper outage scenario that ships with the package
(``fgnav/data/scenarios/lu2011_outage.toml``, the same text as the source tree's
``scenarios/lu2011_outage.toml``). ``python tools/bench.py`` adds the star-image pipeline from the source
tree (``extra_parts``: any command whose standard output ends with a JSON object).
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

from fgnav.atomic import write_text_atomic
from fgnav.errors import FgnavInputError

SCENARIO = Path(__file__).resolve().parent / "data" / "scenarios" / "lu2011_outage.toml"
#: Parts of the package: the simulation and every estimator run (``fgnav.methods.REGISTRY`` runs).
PARTS = ("simulate", "ekf", "ekf-rts", "batch", "isam2", "fixedlag")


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
                 "n_star": summary.n_star, "sats_in_view_min_mean_max": summary.sats_in_view}
    else:
        from fgnav.methods import run_estimates

        for est in run_estimates(part, runlog).values():
            lat = {k: v for k, v in est.attrs.items() if "latency" in k}
            extra[est.method] = {"wall_time_s": est.wall_time_s, **lat}
    return {"wall_time_s": time.perf_counter() - start, "peak_rss_mb": _peak_rss_mb(), **extra}


def _json_output(stdout: str) -> dict:
    """The JSON object a part printed last (from its first line that opens an object)."""
    lines = stdout.strip().splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("{"))
    return json.loads("\n".join(lines[start:]))


def run_benchmarks(parts: list[str] | None = None, output: str | os.PathLike | None = None,
                   scenario: str | os.PathLike = SCENARIO, extra_parts: dict[str, list[str]] | None = None) -> dict:
    """Run the benchmark parts (each in its own process); write JSON to ``output`` when given.

    ``parts``: names of :data:`PARTS` (default all). ``extra_parts``: {name: command} run the same way after
    them, each printing a JSON object. The document names the scenario by its file name (no machine path)."""
    parts = list(PARTS) if parts is None else list(parts)
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise FgnavInputError(f"bench parts {unknown}: valid parts are {', '.join(PARTS)}")
    result = {"scenario": Path(scenario).name, "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                                          "platform": platform.platform()},
              "parts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        runlog = str(Path(tmp) / "run.h5")
        commands = {part: [sys.executable, "-m", "fgnav.benchmark", "--part", part, "--runlog", runlog,
                           "--scenario", str(scenario)] for part in (["simulate"] if parts else []) + parts}
        commands.update(extra_parts or {})
        for part, cmd in commands.items():
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                result["parts"][part] = {"error": proc.stderr.strip().splitlines()[-1:] or ["failed"]}
                continue
            result["parts"][part] = _json_output(proc.stdout)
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
