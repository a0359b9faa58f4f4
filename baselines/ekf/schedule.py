"""Filter epochs: which IMU samples the EKF stops at, and which measurements each of them carries.

An epoch is every IMU sample that carries a measurement (a GNSS receive time, a star-tracker frame, a frame of
star directions) or an output time (multiples of ``output_step_s``), with at most ``cov_step_s`` between
epochs, plus the first and last samples. A measurement belongs to the IMU sample at or just before its time
(within one IMU interval; the filter extrapolates over the offset); one off the IMU span is never applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EpochSchedule:
    """Epoch IMU indices ``k`` (E,) ascending, and per IMU index the measurement groups it carries
    (indices into the GNSS receive times, the star frames and the star-direction frames)."""

    k: np.ndarray
    gnss_at: dict[int, list[int]]
    star_at: dict[int, list[int]]
    vectors_at: dict[int, list[int]]


def imu_sample_before(t_imu: np.ndarray, t_meas: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """IMU sample index at or just before each measurement time, and the offset t_meas - t_imu[k] (s)."""
    tol = 1e-6 * dt
    k = np.searchsorted(t_imu, t_meas + tol, side="right") - 1
    return k, t_meas - t_imu[np.clip(k, 0, len(t_imu) - 1)]


def _grouped(k: np.ndarray) -> dict[int, list[int]]:
    """{IMU index: [measurement group indices]} for the groups on the IMU grid (k >= 0)."""
    at: dict[int, list[int]] = {}
    for i, ki in enumerate(k):
        if ki >= 0:
            at.setdefault(int(ki), []).append(i)
    return at


def schedule_epochs(t_imu: np.ndarray, dt: float, gnss_t: np.ndarray, star_t: np.ndarray, vectors_t: np.ndarray,
                    output_step_s: float, cov_step_s: float, k_offset: int = 0) -> EpochSchedule:
    """Epochs of a run: IMU times ``t_imu`` (uniform step ``dt``), GNSS receive times, star-tracker frame
    times and star-direction frame times (each sorted; empty when the sensor is not used).

    ``k_offset``: the run's index of ``t_imu[0]`` when ``t_imu`` is a window of a longer run (the longest-step
    epochs stay on the run's grid of ``cov_step_s``; the window's first and last samples are epochs)."""
    n_imu = len(t_imu)
    epochs_k = [np.array([0])]

    def on_imu_grid(t: np.ndarray) -> np.ndarray:
        """IMU sample index of each time (-1 when off the IMU span or grid); kept ones join the epochs."""
        k, off = imu_sample_before(t_imu, t, dt)
        keep = (k >= 0) & (k < n_imu) & (off < dt)
        epochs_k.append(k[keep])
        return np.where(keep, k, -1)

    gnss_k = on_imu_grid(gnss_t)
    star_k = on_imu_grid(star_t)
    vec_k = on_imu_grid(vectors_t)
    t_out = np.arange(np.ceil(t_imu[0] / output_step_s), np.floor(t_imu[-1] / output_step_s) + 1) * output_step_s
    k_out, off_out = imu_sample_before(t_imu, t_out, dt)
    epochs_k.append(k_out[(k_out >= 0) & (np.abs(off_out) < 1e-6 * dt)])
    step = max(1, int(round(cov_step_s / dt)))
    epochs_k.append(np.arange((-k_offset) % step, n_imu, step))
    epochs_k.append(np.array([n_imu - 1]))
    return EpochSchedule(np.unique(np.concatenate(epochs_k)), _grouped(gnss_k), _grouped(star_k), _grouped(vec_k))
