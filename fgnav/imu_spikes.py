"""Single-sample IMU spikes: found against both neighbours and replaced by their mean.

A real gyro or accelerometer sample differs from its neighbours by the sensor noise (sigma sqrt 2 for the
difference) plus what the body does in one sample interval (angular acceleration times dt: 1.7e-5 rad/s for a
0.1 deg/s^2 slew at 100 Hz). A spike (a bit error, an electrical transient) differs from *both* neighbours, in
the same direction, by far more. A step (a burn starting, a slew's rate step) differs from one neighbour only,
so it is never taken for a spike. Sample k is a spike on an axis when

    d_prev = x_k - x_{k-1},  d_next = x_k - x_{k+1},  sign(d_prev) = sign(d_next),  min(|d_prev|, |d_next|) > thr,

with thr = k_sigma * max(sigma, resolution); it is then replaced on that axis by (x_{k-1} + x_{k+1}) / 2. With
k_sigma = 20 a Gaussian sample passes both tests by chance with probability far below 1e-80.
"""

from __future__ import annotations

import numpy as np

__all__ = ["despike"]


def despike(x: np.ndarray, sigma: float, k_sigma: float, resolution: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(x with its single-sample spikes replaced, (N,) True where a sample was replaced on any axis) for IMU
    samples x (N, 3) with white-noise sigma and resolution per sample (same units as x)."""
    x = np.asarray(x, dtype=float)
    found = np.zeros(x.shape[0], dtype=bool)
    thr = float(k_sigma) * max(float(sigma), float(resolution))
    if x.shape[0] < 3 or not thr > 0:
        return x, found
    d_prev = x[1:-1] - x[:-2]
    d_next = x[1:-1] - x[2:]
    spike = (np.sign(d_prev) == np.sign(d_next)) & (np.minimum(np.abs(d_prev), np.abs(d_next)) > thr)
    if not spike.any():
        return x, found
    out = x.copy()
    mid = 0.5 * (x[:-2] + x[2:])
    out[1:-1] = np.where(spike, mid, x[1:-1])
    found[1:-1] = spike.any(axis=1)
    return out, found
