"""Errors of ekf, ekf-robust and ekf-robust-rts with faults injected into a simulated run log, and the filter's
time with RAIM and iterations (relative to the plain filter).

    python tools/ekf_robust_faults.py --duration 600 --seed 1

Simulates a cut of scenarios/lu2011_continuous.toml, then for each case edits the read log's /gnss arrays
(fault-free; 2 km on the busiest satellite for 60 s; a satellite clock failure of 100 m + 1 m/s for 180 s; a
1 ms receiver clock jump) and prints position / velocity RMS and maximum after the first 60 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from fgnav import attitude as att
from fgnav.baselines.ekf import EkfOptions, EkfRobustOptions, run_ekf
from fgnav.config import scenario_text_with
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "lu2011_continuous.toml"
C = 299792458.0


def _inject(log, case: str, t0: float) -> None:
    g = log.gnss
    prns, counts = np.unique(g.prn, return_counts=True)
    prn = prns[np.argmax(counts)]
    if case == "pr_2km":
        bad = (g.prn == prn) & (g.t >= t0) & (g.t < t0 + 60.0)
        g.pseudorange[bad] += 2000.0
    elif case == "sat_clock":
        bad = (g.prn == prn) & (g.t >= t0) & (g.t < t0 + 180.0)
        g.pseudorange[bad] += 100.0 + (g.t[bad] - t0)
        g.pseudorange_rate[bad] += 1.0
    elif case == "rx_clock_1ms":
        g.pseudorange[g.t >= t0] += 1e-3 * C


def _errors(est, log) -> str:
    tr = log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    s = est.t >= 60.0
    pos = np.linalg.norm(est.r_eci[s] - tr.r_eci[k][s], axis=1)
    vel = np.linalg.norm(est.v_eci[s] - tr.v_eci[k][s], axis=1)
    att_err = np.linalg.norm(att.attitude_error_body(tr.q_ib[k][s], est.q_ib[s]), axis=1)
    return (f"pos rms {np.sqrt(np.mean(pos**2)):7.2f} max {pos.max():7.2f} m   vel rms {np.sqrt(np.mean(vel**2)):.4f} "
            f"max {vel.max():.4f} m/s   att rms {np.degrees(np.sqrt(np.mean(att_err**2))) * 3600:5.1f} arcsec")


def _cpu(log, options: EkfOptions, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.process_time()
        run_ekf(log, options)
        best = min(best, time.process_time() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--fault-start", type=float, default=200.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenario = Path(tmp) / "cut.toml"
        scenario.write_text(scenario_text_with(SCENARIO, {"run.duration_s": args.duration, "run.seed": args.seed},
                                               drop_tables=("outage",)))
        path, _ = simulate_to_file(scenario, Path(tmp) / "run.h5")
        for case in ("fault_free", "pr_2km", "sat_clock", "rx_clock_1ms"):
            log = read_runlog(path)
            _inject(log, case, args.fault_start)
            ests = {**run_ekf(log, EkfOptions()),
                    **run_ekf(log, EkfRobustOptions(), rts=True, method="ekf-robust")}
            for name, est in ests.items():
                print(f"{case:13s} {name:15s} {_errors(est, log)}")
        log = read_runlog(path)
        plain = _cpu(log, EkfOptions(), args.repeats)
        for label, opts in (("raim", dataclasses.replace(EkfOptions(), raim=True)),
                            ("raim + 3 iterations", dataclasses.replace(EkfOptions(), raim=True, iterations=3)),
                            ("ekf-robust", EkfRobustOptions())):
            print(f"filter CPU time {label:20s} {_cpu(log, opts, args.repeats) / plain:.2f} x the plain filter "
                  f"({plain:.2f} s)")


if __name__ == "__main__":
    main()
