"""Errors and wall time of the batch smoother plain, with Huber and with graduated non-convexity, on a simulated
run log with faults injected into its arrays.

    python tools/smoother_robust_faults.py --duration 300 --seed 1

Simulates a cut of scenarios/lu2011_continuous.toml, then for each case edits the read log (fault-free; 5 % of
the pseudoranges +-10 sigma; 2 % of the star frames rotated by 5 deg about random axes) and prints, per
method, position and attitude RMS / maximum, the measurement rows down-weighted or gated, and the wall time.
"plain" is the default options (star attitudes screened against their neighbours), "unscreened" the same
without that screening; "huber" and "gnc" run without it too, so that their own handling of the star faults
shows.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fgnav import attitude as att
from fgnav.config import scenario_text_with
from fgnav.estimate import MeasStatus
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.batch import run_batch
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.preintegration import rotvec_to_rotmat

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "lu2011_continuous.toml"
METHODS = {
    "plain": SmootherOptions(),
    "unscreened": SmootherOptions(star_screen=False),
    "huber": SmootherOptions(robust="huber", star_robust="huber", star_screen=False),
    "gnc": SmootherOptions(robust="gnc", star_screen=False),
}


def _inject(log, case: str, rng: np.random.Generator) -> None:
    if case == "pseudorange_5pct_10sigma":
        g = log.gnss
        bad = rng.random(len(g.t)) < 0.05
        size = 10.0 * float(g.spec.pseudorange_sigma) * rng.choice([-1.0, 1.0], len(g.t))
        g.pseudorange = g.pseudorange + np.where(bad, size, 0.0)
    elif case == "star_2pct_5deg":
        s = log.star
        bad = rng.random(len(s.t)) < 0.02
        axes = rng.normal(size=(int(bad.sum()), 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        q = np.array(s.q_ib, dtype=float)
        q[bad] = att.rotmat_to_quat(att.quat_to_rotmat(q[bad]) @ rotvec_to_rotmat(np.radians(5.0) * axes))
        s.q_ib = q


def _row(est, log, wall_s: float) -> str:
    tr = log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    pos = np.linalg.norm(est.r_eci - tr.r_eci[k], axis=1)
    ang = np.linalg.norm(att.attitude_error_body(tr.q_ib[k], est.q_ib), axis=1) * 206264.8
    status = est.monitor["meas_status"]
    excluded = int(np.sum((status == MeasStatus.DOWNWEIGHTED) | (status == MeasStatus.GATED)))
    return (f"{np.sqrt(np.mean(pos**2)):.2f} / {pos.max():.2f} | {np.sqrt(np.mean(ang**2)):.1f} / {ang.max():.1f} | "
            f"{excluded} | {wall_s:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "cut.toml"
        scenario.write_text(scenario_text_with(SCENARIO, {"run.duration_s": args.duration, "run.seed": args.seed},
                                               drop_tables=("outage",)))
        path, _ = simulate_to_file(scenario, Path(tmp) / "run.h5")
        print("| case | method | position RMS / max, m | attitude RMS / max, arcsec | rows down-weighted or gated "
              "| wall, s |")
        print("|---|---|---|---|---|---|")
        for case in ("fault_free", "pseudorange_5pct_10sigma", "star_2pct_5deg"):
            for name, options in METHODS.items():
                log = read_runlog(path)
                _inject(log, case, np.random.default_rng(0))
                start = time.perf_counter()
                est = run_batch(log, options)["batch"]
                print(f"| {case} | {name} | {_row(est, log, time.perf_counter() - start)} |", flush=True)


if __name__ == "__main__":
    main()
