"""Benchmark: time and peak memory of simulation, every estimator and the star-image pipeline on the 6000 s
paper scenario (JSON out).

Usage: python tools/bench.py [-o bench.json] [--parts simulate,ekf,ekf-rts,batch,isam2,fixedlag,star]
"""

import argparse
import json
import sys
from pathlib import Path

from fgnav.benchmark import PARTS, run_benchmarks

STAR_PART = {"star": [sys.executable, str(Path(__file__).resolve().parent / "bench_star.py")]}

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("-o", "--output", default="bench.json")
    p.add_argument("--parts", default=",".join((*PARTS, "star")))
    args = p.parse_args()
    parts = args.parts.split(",")
    result = run_benchmarks([x for x in parts if x != "star"], args.output,
                            extra_parts=STAR_PART if "star" in parts else None)
    print(json.dumps(result, indent=2))
