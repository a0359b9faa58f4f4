"""Benchmark: time and peak memory of simulation, every estimator and the star-image pipeline on the 6000 s
paper scenario, the real-data path on the GRACE-B day and GTSAM's own ISAM2 update time on a plain chain
against its length (JSON out), beside the native GTSAM anchor
``../shared/bench/native_chain.py`` run before and after them (ratios in ``anchor_ratios``).

Usage: python tools/bench.py [-o bench.json] [--parts simulate,ekf,ekf-rts,batch,isam2,fixedlag,star,grace,isam2_chain]
       python tools/bench.py --durations 1500,6000,24000 [--parts ...] [-o scaling.json]
       python tools/bench.py --scenario scenarios/lu2011_day.toml --parts ekf,fixedlag,batch [-o day.json]

``--durations``: the package parts at each run length (the paper scenario with ``run.duration_s`` set), and the
fit of their time and peak memory as a power of the duration (``fit``).
"""

import argparse
import json
import sys
from pathlib import Path

from fgnav.benchmark import PARTS, SCENARIO, run_benchmarks, run_scaling

TOOLS = Path(__file__).resolve().parent
EXTRA_PARTS = {"star": [sys.executable, str(TOOLS / "bench_star.py")],
               "grace": [sys.executable, str(TOOLS / "bench_grace.py")],
               "isam2_chain": [sys.executable, str(TOOLS / "bench_isam2_chain.py")]}
ANCHOR = TOOLS.parents[1] / "shared" / "bench" / "native_chain.py"

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", default="bench.json")
    p.add_argument("--parts", default=None, help="comma list (default: all)")
    p.add_argument("--durations", default=None, help="comma list of run lengths in seconds")
    p.add_argument("--scenario", default=None, help="scenario TOML (default: the paper's 6000 s outage scenario)")
    p.add_argument("--no-anchor", action="store_true", help="skip the native GTSAM anchor")
    args = p.parse_args()
    anchor = None if args.no_anchor or not ANCHOR.is_file() else [sys.executable, str(ANCHOR)]
    scenario = Path(args.scenario) if args.scenario else SCENARIO
    if args.durations:
        parts = args.parts.split(",") if args.parts else list(PARTS)
        result = run_scaling([float(d) for d in args.durations.split(",")], parts, args.output, scenario, anchor)
    else:
        parts = args.parts.split(",") if args.parts else [*PARTS, *EXTRA_PARTS]
        result = run_benchmarks([x for x in parts if x not in EXTRA_PARTS], args.output, scenario,
                                extra_parts={k: v for k, v in EXTRA_PARTS.items() if k in parts}, anchor=anchor)
    print(json.dumps(result, indent=2))
