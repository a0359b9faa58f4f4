"""Benchmark: a Monte Carlo campaign of the 6000 s paper outage scenario with ``ekf`` and ``batch`` on a
dask LocalCluster, with 2 workers then 1 worker on the same machine in the same run: total time, runs per
minute, the speed-up, and the ANEES of each method over the runs with its 95 % chi-square bounds. The
native GTSAM anchor (``../shared/bench/native_chain.py``) is timed beside it when it is there.

    python tools/bench_campaign.py [--runs 100] [--serial-runs 100] [--workers 2] [--runs-dir out/bench_campaign]
                                   [-o docs/campaign_bench.json]

``--serial-runs``: runs of the 1-worker campaign (the first ones of the same campaign; its speed-up is the
ratio of runs per minute). The run folders are kept (``--runs-dir``): a rerun resumes them and times only what
it computes.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from fgnav.atomic import write_text_atomic
from fgnav.campaign.engine import run_campaign
from fgnav.campaign.report import write_campaign_report

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "lu2011_outage.toml"
ANCHOR = ROOT.parent / "shared" / "bench" / "native_chain.py"
METHODS = ("ekf", "batch")


def _anchor() -> dict | None:
    if not ANCHOR.is_file():
        return None
    out = subprocess.run([sys.executable, str(ANCHOR)], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _campaign(folder: Path, runs: int, workers: int) -> dict:
    start = time.perf_counter()
    outcome = run_campaign(SCENARIO, folder, runs, list(METHODS), workers=workers, progress=True)
    total = time.perf_counter() - start
    summary = write_campaign_report(folder)
    n = len(outcome.computed)
    return {"workers": workers, "runs": runs, "runs_computed": n, "failed": len(outcome.failed),
            "total_s": total, "runs_per_min": n / total * 60 if n else None,
            "run_wall_time_s": summary["run_wall_time_s"],
            "anees": {m: e["anees"] for m, e in summary["methods"].items()},
            "outage_window_anees": {m: {b: e["windows"].get("outage", {}).get(f"anees_{b}")
                                        for b in ("pos", "vel", "att")} for m, e in summary["methods"].items()},
            "inconsistent_runs": {m: len(e["inconsistent_runs"]) for m, e in summary["methods"].items()},
            "final_rms": {m: e["final"] for m, e in summary["methods"].items()}}


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--serial-runs", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs-dir", default="out/bench_campaign")
    p.add_argument("-o", "--output", default="campaign_bench.json")
    args = p.parse_args()
    base = Path(args.runs_dir)
    result = {"scenario": SCENARIO.name, "methods": list(METHODS), "anchor_before": _anchor()}
    result["parallel"] = _campaign(base / f"workers{args.workers}", args.runs, args.workers)
    result["serial"] = _campaign(base / "workers1", args.serial_runs, 1) if args.serial_runs else None
    result["anchor_after"] = _anchor()
    par, ser = result["parallel"], result["serial"]
    if ser and par["runs_per_min"] and ser["runs_per_min"]:
        result["speedup_runs_per_min"] = par["runs_per_min"] / ser["runs_per_min"]
    write_text_atomic(args.output, json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
