"""Benchmark of the real-data path on the GRACE-B day (2010-07-27, 8640 epochs of 10 s): import, then every
free-fall method on the whole day, with the 3-D RMS against the POD orbit on 00:00-12:00 (JSON on stdout).

Needs ../shared/data beside the repository (the import recipe scenarios/grace_b_2010-07-27.toml names the
files). Usage: python tools/bench_grace.py [--methods spp,ekf-rts,batch,isam2,fixedlag]
"""

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from fgnav.evaluate.reference import read_reference
from fgnav.evaluate.reference_metrics import evaluate_against_reference
from fgnav.importer import import_obs
from fgnav.methods import run_estimates
from fgnav.recipe import read_recipe

RECIPE = Path(__file__).resolve().parents[1] / "scenarios" / "grace_b_2010-07-27.toml"

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--methods", default="spp,ekf-rts,batch,isam2,fixedlag")
    args = p.parse_args()
    recipe = read_recipe(RECIPE)
    out = {"recipe": str(RECIPE), "parts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        runlog = import_obs(recipe.inputs, Path(tmp) / "grace_b.h5")
        out["parts"]["import"] = {"wall_s": time.perf_counter() - start}
        ref = read_reference(recipe.reference)
        for method in args.methods.split(","):
            start = time.perf_counter()
            ests = run_estimates(method, runlog, recipe.nav)
            entry = {"wall_s": time.perf_counter() - start}
            for name, est in ests.items():
                metrics, _ = evaluate_against_reference(est, ref, "POD")
                entry[f"{name}_pos_rms_3d_m"] = metrics["all"]["pos_rms_m"][3]
                if "update_p99_ms" in est.attrs:
                    entry[f"{name}_update_p99_ms"] = float(est.attrs["update_p99_ms"])
            out["parts"][method] = entry
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps(out))
