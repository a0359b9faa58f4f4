"""Single-sample IMU spikes (fgnav.imu_spikes) against injected spikes, steps and slews."""

from __future__ import annotations

import numpy as np

from fgnav.imu_spikes import despike

SIGMA = 4.8e-6  # 1 deg/h per 100 Hz sample, rad/s


def _gyro(n=200_000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    w = np.column_stack([np.zeros(n), np.full(n, -1.09e-3), np.zeros(n)])
    # a slew: rate ramps at 0.1 deg/s^2 to 1 deg/s and back, and a rate step of 1e-3 rad/s at its start
    ramp = np.clip((t - 500.0) * np.radians(0.1), 0.0, np.radians(1.0))
    ramp = np.where(t > 700.0, np.clip(np.radians(1.0) - (t - 700.0) * np.radians(0.1), 0.0, None), ramp)
    w[:, 2] += ramp + np.where(t >= 500.0, 1e-3, 0.0)
    return w, w + rng.normal(0.0, SIGMA, w.shape)


def test_noise_steps_and_slews_are_not_spikes():
    _, meas = _gyro()
    out, found = despike(meas, SIGMA, 20.0)
    assert not found.any()
    assert out is meas or np.array_equal(out, meas)


def test_injected_spikes_are_replaced_by_the_neighbours_mean():
    truth, meas = _gyro()
    rng = np.random.default_rng(1)
    where = np.sort(rng.choice(np.arange(2, len(meas) - 2, 3), 300, replace=False))  # isolated samples
    axis = rng.integers(0, 3, where.size)
    size = np.radians(1.0) * rng.choice([-1.0, 1.0], where.size)
    spiked = meas.copy()
    spiked[where, axis] += size
    out, found = despike(spiked, SIGMA, 20.0)
    np.testing.assert_array_equal(np.flatnonzero(found), where)
    # the replaced samples are within the noise of the truth (mean of two neighbours: sigma / sqrt 2, plus
    # the slew's change over one sample)
    err = out[where, axis] - truth[where, axis]
    assert np.max(np.abs(err)) < 6 * SIGMA + np.radians(0.1) * 0.01
    # every other sample is untouched
    keep = np.ones(len(meas), bool)
    keep[where] = False
    np.testing.assert_array_equal(out[keep], spiked[keep])


def test_short_input_and_zero_threshold():
    x = np.ones((2, 3))
    assert not despike(x, SIGMA, 20.0)[1].any()
    assert not despike(np.ones((10, 3)), 0.0, 20.0)[1].any()
