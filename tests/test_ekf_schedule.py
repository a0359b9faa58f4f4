"""Filter epochs: a measurement rides on the IMU sample at or just before its time (within one IMU interval),
one off the IMU span is never applied, and output times and covariance steps are epochs too."""

import numpy as np

from fgnav.baselines.ekf.schedule import schedule_epochs


def test_measurements_ride_on_the_sample_at_or_before_their_time():
    dt = 0.01
    t_imu = np.arange(301) * dt  # 0 .. 3 s
    gnss_t = np.array([0.5037, 1.0, 2.9999, 5.0])  # off grid, on a sample, just before the end, after the end
    star_t = np.array([1.0 - 1e-9, 2.5])  # 1 ns before a sample (within the time tolerance), on a sample
    sched = schedule_epochs(t_imu, dt, gnss_t, star_t, np.zeros(0), output_step_s=1.0, cov_step_s=0.5)
    assert sched.gnss_at == {50: [0], 100: [1], 299: [2]}, sched.gnss_at
    assert sched.star_at == {100: [0], 250: [1]}, sched.star_at
    assert sched.vectors_at == {}
    expected = {0, 50, 100, 150, 200, 250, 299, 300}  # measurements, outputs (0, 1, 2, 3 s), 0.5 s steps, last
    assert set(sched.k.tolist()) == expected, sorted(set(sched.k.tolist()) ^ expected)
    assert np.all(np.diff(sched.k) > 0)
