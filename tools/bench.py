"""Benchmark: time and peak memory of simulation, every estimator and the star-image pipeline on the 6000 s
paper scenario, and the real-data path on the GRACE-B day (JSON out).

Usage: python tools/bench.py [-o bench.json] [--parts simulate,ekf,ekf-rts,batch,isam2,fixedlag,star,grace]
"""

import argparse
import json
import sys
from pathlib import Path

from fgnav.benchmark import PARTS, run_benchmarks

EXTRA_PARTS = {"star": [sys.executable, str(Path(__file__).resolve().parent / "bench_star.py")],
               "grace": [sys.executable, str(Path(__file__).resolve().parent / "bench_grace.py")]}

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("-o", "--output", default="bench.json")
    p.add_argument("--parts", default=",".join((*PARTS, *EXTRA_PARTS)))
    args = p.parse_args()
    parts = args.parts.split(",")
    result = run_benchmarks([x for x in parts if x not in EXTRA_PARTS], args.output,
                            extra_parts={k: v for k, v in EXTRA_PARTS.items() if k in parts})
    print(json.dumps(result, indent=2))
