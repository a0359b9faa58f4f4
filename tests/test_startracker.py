"""Star tracker noise statistics (sensor and body frames), decimation, exclusion geometry, Sun direction."""

import numpy as np
import pytest
from scipy import stats

from fgnav import attitude as att
from fgnav.ephemerides import sun_direction_j2000
from fgnav.errors import FgnavInputError
from fgnav.sensors.startracker import (
    ARCSEC,
    StarTrackerSpec,
    angle_above_earth_limb,
    simulate_star_tracker,
    star_tracker_covariance_body,
)

ALPHA = 1e-6
Z = stats.norm.ppf(1 - ALPHA / 2)
Q_BS = tuple(att.rotmat_to_quat(att.euler_rpy_to_rotmat(np.radians([30.0, -50.0, 110.0]))))


def _run(n=100_000, **over):
    spec = StarTrackerSpec(rate_hz=1.0, sigma_cross=20 * ARCSEC, sigma_roll=150 * ARCSEC, q_bs=Q_BS, **over)
    t = np.arange(n, dtype=float)
    q_true = att.quat_normalize(np.random.default_rng(5).normal(size=(n, 4)))
    t_k, q_meas = simulate_star_tracker(t, q_true, spec, np.random.default_rng(6))
    e_b = att.attitude_error_body(q_meas, q_true)  # R_meas = R_true Exp(e_b)
    return spec, t_k, e_b


def test_sensor_frame_errors_match_sigmas_chi_square():
    spec, _, e_b = _run()
    n = e_b.shape[0]
    r_bs = att.quat_to_rotmat(np.array(spec.q_bs))
    e_s = e_b @ r_bs  # R_bs^T e_b
    sig = np.array([spec.sigma_cross, spec.sigma_cross, spec.sigma_roll])
    lo, hi = stats.chi2.ppf(ALPHA / 2, n) / n, stats.chi2.ppf(1 - ALPHA / 2, n) / n
    ratio = np.mean(e_s**2, axis=0) / sig**2
    assert np.all((ratio > lo) & (ratio < hi)), f"sensor-axis power/sigma^2 = {ratio}, bounds [{lo:.4f}, {hi:.4f}]"
    corr = np.corrcoef(e_s.T)[np.triu_indices(3, 1)]
    assert np.all(np.abs(corr) < Z / np.sqrt(n)), f"sensor-axis correlations {corr}"


def test_body_frame_covariance_is_rotated_sensor_covariance():
    spec, _, e_b = _run()
    n = e_b.shape[0]
    cov = star_tracker_covariance_body(spec.q_bs, spec.sigma_cross, spec.sigma_roll)
    sample = e_b.T @ e_b / n
    # sampling sd of a Gaussian second moment: sqrt((S_ii S_jj + S_ij^2) / n)
    sd = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    dev = np.abs(sample - cov) / sd
    assert dev.max() < Z, f"body covariance off by {dev.max():.1f} sd (bound {Z:.1f})"
    # the mounting matters: the unrotated sensor covariance is rejected by the same statistic
    unrotated = np.diag([spec.sigma_cross, spec.sigma_cross, spec.sigma_roll]) ** 2
    assert (np.abs(sample - unrotated) / sd).max() > 10 * Z


def test_body_covariance_from_the_boresight_alone():
    """Axially symmetric noise: Sigma_b = sc^2 I + (sr^2 - sc^2) z z^T with z the boresight in body axes,
    built from the mount's boresight vector only (no rotation matrix)."""
    sc, sr = 20.0 * ARCSEC, 100.0 * ARCSEC
    for q_bs in (Q_BS, (0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)):
        z = att.quat_rotate(np.asarray(q_bs), np.array([0.0, 0.0, 1.0]))
        expected = sc**2 * np.eye(3) + (sr**2 - sc**2) * np.outer(z, z)
        got = star_tracker_covariance_body(q_bs, sc, sr)
        err = np.max(np.abs(got - expected)) / sr**2
        assert err < 1e-14, f"body covariance for q_bs {q_bs} off by {err:.1e} of sigma_roll^2"


def test_angle_above_limb_zero_along_the_tangent_line():
    """The line from the spacecraft to a tangent point of the sphere grazes the limb (angle 0); nadir is
    -asin(R/r) and zenith pi - asin(R/r)."""
    radius, r = 6378137.0, np.array([[7.0e6, 0.0, 0.0]])
    theta = np.arccos(radius / 7.0e6)  # tangent point seen from the centre
    tangent = radius * np.array([np.cos(theta), np.sin(theta), 0.0])
    line = (tangent - r[0]) / np.linalg.norm(tangent - r[0])
    assert abs(angle_above_earth_limb(line[None], r, radius)[0]) < 1e-12
    half = np.arcsin(radius / 7.0e6)
    nadir, zenith = np.array([[-1.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    assert abs(angle_above_earth_limb(nadir, r, radius)[0] + half) < 1e-12
    assert abs(angle_above_earth_limb(zenith, r, radius)[0] - (np.pi - half)) < 1e-12


def test_sensor_frame_errors_are_white_and_zero_mean():
    """Autocorrelation at lags 1..20 inside Z/sqrt(n); 100-sample window means zero-mean with variance
    sigma^2/100 (chi-square over the windows): the tracker adds no slowly varying error of its own."""
    spec, _, e_b = _run()
    e_s = e_b @ att.quat_to_rotmat(np.array(spec.q_bs))
    sig = np.array([spec.sigma_cross, spec.sigma_cross, spec.sigma_roll])
    x = e_s / sig
    n = x.shape[0]
    acf = np.array([np.mean(x[lag:] * x[:-lag], axis=0) for lag in range(1, 21)])
    bound = Z / np.sqrt(n)
    assert np.abs(acf).max() < bound, f"max |autocorrelation| {np.abs(acf).max():.4f}, bound {bound:.4f}"
    m = 100
    means = x[: n // m * m].reshape(-1, m, 3).mean(axis=1) * np.sqrt(m)  # N(0, 1) for white noise
    k = means.shape[0]
    lo, hi = stats.chi2.ppf(ALPHA / 2, k) / k, stats.chi2.ppf(1 - ALPHA / 2, k) / k
    ratio = np.mean(means**2, axis=0)
    assert np.all((ratio > lo) & (ratio < hi)), \
        f"window-mean power / (sigma^2/{m}) = {ratio}, bounds [{lo:.3f}, {hi:.3f}]"
    assert np.all(np.abs(x.mean(axis=0)) < Z / np.sqrt(n)), f"mean / sigma = {x.mean(axis=0)}"


def test_rate_decimation_from_imu_rate():
    t = np.arange(0, 10.0, 0.01)
    q = np.tile([1.0, 0, 0, 0], (t.size, 1))
    spec = StarTrackerSpec(rate_hz=4.0)
    t_k, q_m = simulate_star_tracker(t, q, spec, np.random.default_rng(0))
    np.testing.assert_allclose(t_k, np.arange(0, 10.0, 0.25), atol=1e-12)
    assert q_m.shape == (40, 4)


def test_exclusion_drops_constructed_epochs():
    # spacecraft on +x at 7000 km; boresight swept in the x-y plane at angle a from +x (zenith); Sun on +y.
    # Earth half-angle asin(6378.137/7000) = 65.69 deg about nadir (-x): the boresight is 180 - a from nadir.
    a = np.radians(np.arange(0.25, 360.0, 0.5))  # no sample exactly on a cone edge
    n = a.size
    r = np.tile([7.0e6, 0.0, 0.0], (n, 1))
    # body z (boresight, q_bs = identity) = (cos a, sin a, 0): body = rotation about x by -90 deg, then z by a
    r_ib = att.rotmat_from_rotvec(np.stack([np.zeros(n), np.zeros(n), a], 1)) @ att.rotmat_from_rotvec(
        [0.0, np.pi / 2, 0.0]
    )
    q = att.rotmat_to_quat(r_ib)
    spec = StarTrackerSpec(rate_hz=1.0, sun_exclusion=np.radians(30.0), earth_exclusion=np.radians(20.0))
    t_k, _ = simulate_star_tracker(
        np.arange(n, dtype=float), q, spec, np.random.default_rng(1), r_eci=r, sun_dir_eci=np.array([0.0, 1.0, 0.0])
    )
    deg = np.degrees(a)
    half = np.degrees(np.arcsin(6378.137 / 7000.0))
    from_nadir = 180.0 - np.abs(((deg + 180.0) % 360.0) - 180.0)
    from_sun = np.abs(((deg - 90.0 + 180.0) % 360.0) - 180.0)
    expected = (from_nadir - half >= 20.0) & (from_sun >= 30.0)
    np.testing.assert_array_equal(np.isin(np.arange(n), t_k.astype(int)), expected)
    # the sweep must exercise both cones and keep some epochs
    assert 0 < expected.sum() < n and np.any(from_sun < 30) and np.any(from_nadir - half < 20)


def test_exclusion_never_changes_noise_of_kept_epochs():
    n = 50
    t = np.arange(n, dtype=float)
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    sun = np.tile([0.0, 0.0, 1.0], (n, 1))
    sun[::2] = [1.0, 0.0, 0.0]  # boresight (z) points at the Sun on odd epochs only
    t_all, q_all = simulate_star_tracker(t, q, StarTrackerSpec(rate_hz=1.0), np.random.default_rng(3))
    spec = StarTrackerSpec(rate_hz=1.0, sun_exclusion=0.5)
    t_k, q_k = simulate_star_tracker(t, q, spec, np.random.default_rng(3), sun_dir_eci=sun)
    np.testing.assert_array_equal(t_k, t[::2])
    np.testing.assert_array_equal(q_k, q_all[::2])


def test_sun_exclusion_from_run_epoch_and_zero_is_off():
    # Sun direction computed from the epoch: pointing the boresight at it must drop every epoch
    epoch = 1325037600
    t = np.arange(5.0)
    sun = sun_direction_j2000(epoch, t)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, sun)
    angle = np.arccos(sun @ z)
    q = att.quat_from_rotvec(axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle[:, None])
    spec = StarTrackerSpec(rate_hz=1.0, sun_exclusion=np.radians(30.0))
    t_k, _ = simulate_star_tracker(t, q, spec, np.random.default_rng(0), epoch_gps_s=epoch)
    assert t_k.size == 0
    off = StarTrackerSpec(rate_hz=1.0, sun_exclusion=0.0, earth_exclusion=0.0)
    t_k, _ = simulate_star_tracker(t, q, off, np.random.default_rng(0), r_eci=-7e6 * z * np.ones((5, 1)))
    assert t_k.size == 5


def test_exclusion_needs_geometry():
    spec = StarTrackerSpec(rate_hz=1.0, sun_exclusion=0.5)
    with pytest.raises(FgnavInputError, match="sun_dir_eci"):
        simulate_star_tracker(np.arange(3.0), np.tile([1.0, 0, 0, 0], (3, 1)), spec, np.random.default_rng(0))
