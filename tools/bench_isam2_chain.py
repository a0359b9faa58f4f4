"""Update time of GTSAM's own ISAM2 on a plain chain, against the number of poses already in it (JSON out).

A chain of Pose3 between factors (unit noise, one pose per update, default parameters), the simplest incremental
problem: in a solver whose updates touch only the top of the Bayes tree the time per update would not depend
on the chain's length. Its growth is the part of fgnav's ``isam2`` time that grows with the run (the fixed-lag
smoother's tree has the window's size). Used by ``tools/bench.py`` (part ``isam2_chain``).

Usage: python tools/bench_isam2_chain.py [n_poses] [block]
"""

import json
import sys
import time

import gtsam
import numpy as np


def chain_update_times(n_poses: int) -> np.ndarray:
    """Wall time (s) of each ISAM2 update adding pose k and the between factor k-1 -> k."""
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    noise = gtsam.noiseModel.Unit.Create(6)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), noise))
    values.insert(0, pose3=gtsam.Pose3())
    isam.update(graph, values)
    times = np.zeros(n_poses - 1)
    for k in range(1, n_poses):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.BetweenFactorPose3(k - 1, k, gtsam.Pose3(), noise))
        values.insert(k, pose3=gtsam.Pose3())
        t0 = time.perf_counter()
        isam.update(graph, values)
        times[k - 1] = time.perf_counter() - t0
    return times


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    block = int(sys.argv[2]) if len(sys.argv) > 2 else 4000
    ms = chain_update_times(n) * 1e3
    starts = list(range(0, len(ms), block))
    medians = [float(np.median(ms[a : a + block])) for a in starts]
    slope = float(np.polyfit(np.array(starts) + block / 2, medians, 1)[0]) * 1000.0
    print(json.dumps({"poses": n, "block": block, "block_start": starts, "median_update_ms": medians,
                      "growth_ms_per_1000_poses": slope}, indent=2))
