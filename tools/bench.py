"""Benchmark: time and peak memory of simulation and every estimator on the 6000 s paper scenario (JSON out).

Usage: python tools/bench.py [-o bench.json] [--parts simulate,ekf,batch,isam2,fixedlag,star]
"""

import argparse
import json

from fgnav.benchmark import PARTS, run_benchmarks

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("-o", "--output", default="bench.json")
    p.add_argument("--parts", default=",".join(PARTS))
    args = p.parse_args()
    print(json.dumps(run_benchmarks(args.parts.split(","), args.output), indent=2))
