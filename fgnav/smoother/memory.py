"""The batch smoother's memory, estimated before it starts: a run that would not fit is refused up front.

The batch smoother holds every factor of the run, its linearisation and its elimination at once, so its peak
memory grows with the keyframes and the IMU samples. Peak resident memory is modelled as

    M = BASE_BYTES + PER_KEYFRAME_BYTES * n_keyframes + PER_SAMPLE_BYTES * n_imu_samples

with coefficients for the paper scenario's kind of run (1 s keyframes, 100 Hz IMU, 9-15 satellites per epoch),
set above the measured peaks of ``python tools/bench.py --durations 1500,6000,24000`` (0.30, 0.66, 2.25 GB,
docs/scaling.json) and of the day (8.0 GB, docs/day.json): 92 kB per second of run between 6000 s and a day
(keyframe and IMU together), modelled as 98 kB, so the estimate is 9-31 % above each measured peak
(tests/test_benchmark.py checks it). The peaks are those of the factors, their linearisation and one QR
elimination (the marginals come from that elimination, ``fgnav.smoother.tree_covariance``).
A run that needs more than the limit (``[smoother] memory_limit_gb``, or the memory available when it starts) is
refused with what it would need; the fixed-lag smoother reads a long log window by window instead.
"""

from __future__ import annotations

import os

from fgnav.errors import FgnavInputError

__all__ = ["batch_memory_bytes", "check_batch_memory", "available_bytes"]

#: Imports, the gravity and ephemeris models and the output (the fixed part of a batch process)
BASE_BYTES = 250e6
#: Per keyframe: the factors of one interval and epoch (IMU, gravity tie, process, ~9 pseudoranges and rates,
#: a star frame), their Jacobians in the linearised graph and the multifrontal QR elimination
PER_KEYFRAME_BYTES = 72e3
#: Per IMU sample: the samples, despiked copies, segments and the strapdown initial guess (float64 rows)
PER_SAMPLE_BYTES = 260.0
#: The estimate is refused above this share of the limit (fragmentation, the allocator's slack)
HEADROOM = 0.9


def batch_memory_bytes(n_keyframes: int, n_imu_samples: int) -> float:
    """Estimated peak resident memory (bytes) of a batch solve (module docstring)."""
    return BASE_BYTES + PER_KEYFRAME_BYTES * n_keyframes + PER_SAMPLE_BYTES * n_imu_samples


def available_bytes() -> float:
    """Memory available to a new allocation now (bytes)."""
    import psutil

    return float(psutil.virtual_memory().available)


def check_batch_memory(path: str | os.PathLike, keyframe_interval_s: float, limit_gb: float = 0.0) -> float:
    """Refuse a batch solve of the run log at ``path`` that would need more than ``limit_gb`` GB (0: the memory
    available now), with an error naming the file, the run's size, what it needs and what there is; returns the
    estimate (bytes) otherwise. Reads only the time span and the IMU rate."""
    from fgnav.runlog import log_span, read_runlog

    t0, t1 = log_span(path)
    head = read_runlog(path, load_truth=False, window=(-float("inf"), -float("inf")), imu_samples=False)
    rate = float(head.imu.spec.rate_hz) if head.imu is not None else 0.0
    n_key = int((t1 - t0) / keyframe_interval_s) + 1
    n_imu = int(round((t1 - t0) * rate)) + 1
    need = batch_memory_bytes(n_key, n_imu)
    limit = limit_gb * 1e9 if limit_gb > 0 else available_bytes()
    if need > HEADROOM * limit:
        source = f"[smoother] memory_limit_gb = {limit_gb:g}" if limit_gb > 0 else "available now"
        raise FgnavInputError(
            f"{path}: the batch smoother over {(t1 - t0) / 3600:.1f} h ({n_key} keyframes, {n_imu} IMU samples) "
            f"needs about {need / 1e9:.1f} GB of memory; {limit / 1e9:.1f} GB {source} (it is refused above "
            f"{HEADROOM:.0%} of that). Use fixedlag, which reads a long log window by window, or cut the run")
    return need
