"""Timing benchmarks (JSON out): simulation, each estimator, the star-image pipeline.

Each part runs in a fresh Python process so its wall time and peak resident memory are its own.
``python tools/bench.py`` (or ``fgnav bench``) runs them all on the 6000 s paper outage scenario.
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

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "lu2011_outage.toml"
PARTS = ("simulate", "ekf", "ekf-rts", "batch", "isam2", "fixedlag", "star")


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
    elif part == "star":
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
        from bench_star import bench_star_pipeline

        extra = bench_star_pipeline()
    else:
        from fgnav.methods import run_producer

        ests = run_producer(part, runlog)
        for est in ests:
            lat = {k: v for k, v in est.attrs.items() if "latency" in k}
            extra[est.method] = {"wall_time_s": est.wall_time_s, **lat}
    return {"wall_time_s": time.perf_counter() - start, "peak_rss_mb": _peak_rss_mb(), **extra}


def run_benchmarks(parts: list[str] | None = None, output: str | os.PathLike | None = None,
                   scenario: str | os.PathLike = SCENARIO) -> dict:
    """Run the benchmark parts (each in its own process); write JSON to ``output`` when given."""
    parts = list(parts or PARTS)
    result = {"scenario": str(scenario), "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                                     "platform": platform.platform()},
              "parts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        runlog = str(Path(tmp) / "run.h5")
        order = (["simulate"] if "simulate" in parts or any(p not in ("star",) for p in parts) else []) + [
            p for p in parts if p != "simulate"]
        for part in order:
            cmd = [sys.executable, "-m", "fgnav.benchmark", "--part", part, "--runlog", runlog,
                   "--scenario", str(scenario)]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                result["parts"][part] = {"error": proc.stderr.strip().splitlines()[-1:] or ["failed"]}
                continue
            result["parts"][part] = json.loads(proc.stdout.strip().splitlines()[-1])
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
