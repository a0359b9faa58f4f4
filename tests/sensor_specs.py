"""Sensor specifications for hand-built run logs in tests (the paper's Table 1 values, SI)."""

import dataclasses

import numpy as np

from fgnav.runlog import GnssSpec, ImuSpec, StarSpec

ARCSEC = np.radians(1.0 / 3600.0)

IMU_SPEC = ImuSpec(rate_hz=100.0, gyro_noise_sigma=np.radians(1.0) / 3600.0, accel_noise_sigma=100e-6 * 9.80665,
                   gyro_bias_sigma=np.radians(0.1) / 3600.0, gyro_bias_tau_s=5400.0,
                   accel_bias_sigma=20e-6 * 9.80665, accel_bias_tau_s=5400.0, gyro_range=np.radians(2.0),
                   accel_resolution=10e-6 * 9.80665)
GNSS_SPEC = GnssSpec(rate_hz=1.0, pseudorange_sigma=15.0, pseudorange_rate_sigma=0.2, lever_arm_b=np.zeros(3),
                     clock_q_bias=0.018, clock_q_drift=7.9e-4, clock_beta=0.0, ephemeris_source="builtin")
STAR_SPEC = StarSpec(rate_hz=1.0, sigma_cross=20 * ARCSEC, sigma_roll=100 * ARCSEC, q_bs=np.array([1.0, 0, 0, 0]))


def imu_spec(**changes) -> ImuSpec:
    """IMU_SPEC with some fields changed."""
    return dataclasses.replace(IMU_SPEC, **changes)


def gnss_spec(**changes) -> GnssSpec:
    """GNSS_SPEC with some fields changed."""
    return dataclasses.replace(GNSS_SPEC, **changes)


def star_spec(**changes) -> StarSpec:
    """STAR_SPEC with some fields changed."""
    return dataclasses.replace(STAR_SPEC, **changes)
