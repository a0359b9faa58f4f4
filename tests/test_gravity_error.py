"""Gravity-error statistics derived from the orbit (fgnav/gravity_error.py), checked against independent paths:
a DOP853 orbit at 2 s over 6000 s with its own autocorrelation (the measurement the old fixed constants came
from), the omitted spherical harmonics evaluated on their own, the sphere average of the degree variances, a
simulated Gauss-Markov sequence; and the two estimators deriving the same numbers for the same run."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scenario_cuts import cut_scenario

from fgnav.errors import FgnavInputError
from fgnav.gravity import EstimatorGravity, SphericalHarmonicGravity, egm2008_coefficients
from fgnav.gravity_error import (
    correlation_time,
    degree_variance_sigma,
    gravity_error_along,
    gravity_error_statistics,
    orbital_period,
)

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST, the paper scenarios' start
#: the paper's orbit (Table 3): 561 km, 98 deg
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])
V0 = np.array([-132.0, -1066.0, 7506.5])
#: a held-out orbit: 1000 km circular, 99.5 deg
R1000 = np.array([7378.0e3, 0.0, 0.0])
V1000 = np.array([0.0, -1213.2, 7249.5])


def _omitted_field(estimator_degree: int, reference_degree: int = 20) -> SphericalHarmonicGravity:
    """EGM2008 to ``reference_degree`` without the point mass and the zonal terms the estimator has."""
    c, s = egm2008_coefficients(reference_degree)
    c = c.copy()
    c[0, 0] = 0.0
    c[2:estimator_degree + 1, 0] = 0.0
    return SphericalHarmonicGravity(reference_degree, reference_degree, coefficients=(c, s))


def test_paper_orbit_statistics_match_the_field_measured_along_a_dop853_orbit():
    """One RK4 revolution at 10 s against the measurement behind the old constants (J2 orbit by DOP853 at 2 s
    over the 6000 s run, EGM2008 20x20 minus J2, autocorrelation by np.correlate): per-axis (7.0, 8.6, 6.3)e-5
    m/s^2, 1/e times 210-650 s. Pooled sigma within 10 %, pooled tau within 15 %; the per-axis RMS within 10 %."""
    from scipy.integrate import solve_ivp

    from fgnav.frames import EarthOrientation

    stats = gravity_error_statistics(EPOCH, R0, V0)
    j2 = EstimatorGravity(EPOCH)
    t = np.arange(0.0, 6001.0, 2.0)
    sol = solve_ivp(lambda _, y: np.concatenate([y[3:], j2.accel(y[:3])]), (0, t[-1]), np.concatenate([R0, V0]),
                    method="DOP853", t_eval=t, rtol=1e-10, atol=1e-4)
    r = sol.y[:3].T
    rot = EarthOrientation(EPOCH, -10.0, 6010.0).r_itrf_to_j2000(t)
    d = np.einsum("nij,nj->ni", rot, SphericalHarmonicGravity(20, 20).accel(np.einsum("nji,nj->ni", rot, r)))
    d -= j2.accel(r)
    rms_axes = np.sqrt(np.mean(d**2, axis=0))
    ac = sum(np.correlate(d[:, i], d[:, i], "full")[len(t) - 1:] for i in range(3))
    tau_ref = 2.0 * np.argmax(ac / ac[0] < np.exp(-1))
    sigma_ref = np.sqrt(np.mean(rms_axes**2))
    assert abs(stats.sigma / sigma_ref - 1) < 0.10, (stats.sigma, sigma_ref)
    assert np.all(np.abs(stats.sigma_axes / rms_axes - 1) < 0.10), (stats.sigma_axes, rms_axes)
    assert abs(stats.tau_s / tau_ref - 1) < 0.15, (stats.tau_s, tau_ref)
    # the figures the estimators were tuned to by hand: 7e-5 m/s^2, 1/e times of 230-570 s per axis
    assert 5e-5 < stats.sigma < 1e-4
    assert 230.0 / 2 < stats.tau_s < 2 * 570.0
    assert np.all((stats.tau_axes_s > 230.0 / 2) & (stats.tau_axes_s < 2 * 570.0)), stats.tau_axes_s
    assert stats.span_s == pytest.approx(orbital_period(R0, V0), abs=10.0)


def test_sigma_falls_with_altitude_as_the_degree_variances_say():
    """1000 km against 561 km: the sampled sigma ratio follows the sphere averages of the omitted degree
    variances (EGM2008's own within 5 %, Kaula's rule within 10 %); the omitted field falls as (R/r)^(n+2), but
    the degree-2 sectorial term dominates, so the ratio is about 0.7, not (R/r)^5."""
    low, high = gravity_error_statistics(EPOCH, R0, V0), gravity_error_statistics(EPOCH, R1000, V1000)
    assert high.sigma < low.sigma
    sampled = high.sigma / low.sigma
    r_low, r_high = np.linalg.norm(R0), np.linalg.norm(R1000)
    for rule, tol in (("egm2008", 0.05), ("kaula", 0.10)):
        model = degree_variance_sigma(r_high, rule=rule) / degree_variance_sigma(r_low, rule=rule)
        assert abs(sampled / model - 1) < tol, (rule, sampled, model)
    # and the field is slower seen from higher up (the same harmonics pass by at a lower angular rate)
    assert high.tau_s > low.tau_s


def test_degree_variance_sigma_is_the_sphere_average_of_the_omitted_field():
    """20,000 random points on a sphere of 6945 km, the omitted harmonics evaluated directly: the per-axis RMS
    (pooled) matches the degree-variance formula within 3 %, for J2 and for J2..J6 estimators."""
    rng = np.random.default_rng(3)
    u = rng.standard_normal((20000, 3))
    pts = 6945.0e3 * u / np.linalg.norm(u, axis=1, keepdims=True)
    for degree in (2, 6):
        a = _omitted_field(degree).accel(pts)
        mc = np.sqrt(np.mean(a**2))
        assert abs(mc / degree_variance_sigma(6945.0e3, degree) - 1) < 0.03, (degree, mc)


def test_field_difference_is_the_omitted_harmonics():
    """The sampled difference (EGM2008 20x20 rotated to J2000 minus the estimator's zonal field in J2000) equals
    the omitted harmonics evaluated alone in ITRF, to 1e-3 of its size (the zonal pole of date and the ITRF
    pole differ by the polar motion, ~1e-6 rad)."""
    from fgnav.frames import EarthOrientation

    t = np.array([0.0, 700.0, 2100.0, 4000.0])
    r = np.array([R0, [0.0, 6900.0e3, 900.0e3], [-3000.0e3, -2000.0e3, 6200.0e3], [4000.0e3, 4000.0e3, -4000.0e3]])
    for degree in (2, 4):
        d = gravity_error_along(EPOCH, t, r, degree)
        rot = EarthOrientation(EPOCH, 0.0, 4000.0).r_itrf_to_j2000(t)
        ref = np.einsum("nij,nj->ni", rot, _omitted_field(degree).accel(np.einsum("nji,nj->ni", rot, r)))
        assert np.max(np.linalg.norm(d - ref, axis=1) / np.linalg.norm(ref, axis=1)) < 1e-3, degree


def test_higher_estimator_degree_gives_smaller_sigma():
    sigmas = [gravity_error_statistics(EPOCH, R0, V0, degree).sigma for degree in (2, 3, 4, 6)]
    assert np.all(np.diff(sigmas) < 0), sigmas


def test_correlation_time_of_a_gauss_markov_sequence():
    """A simulated first-order Gauss-Markov sequence (tau 300 s, 10 s steps, 3 axes, 200,000 samples): 1/e time
    within 5 %; white noise: below one step."""
    rng = np.random.default_rng(11)
    phi = np.exp(-10.0 / 300.0)
    w = rng.standard_normal((200_000, 3)) * np.sqrt(1 - phi**2)
    x = np.empty_like(w)
    x[0] = rng.standard_normal(3)
    for k in range(1, len(w)):
        x[k] = phi * x[k - 1] + w[k]
    assert abs(correlation_time(x, 10.0) / 300.0 - 1) < 0.05
    assert correlation_time(rng.standard_normal(5000), 10.0) < 10.0


def test_unbound_initial_state_is_an_input_error():
    with pytest.raises(FgnavInputError, match="not a bound orbit"):
        gravity_error_statistics(EPOCH, R0, 1.5 * V0)
    with pytest.raises(FgnavInputError, match="not a bound orbit"):
        orbital_period([6000.0e3, 0.0, 0.0], [0.0, 7000.0, 0.0])


def test_both_estimators_derive_the_same_and_an_explicit_value_wins():
    from fgnav.baselines.ekf.filter import EkfOptions, with_empirical_accel
    from fgnav.smoother.options import SmootherOptions, with_gravity_error

    log = SimpleNamespace(epoch_gps_s=EPOCH, initial=SimpleNamespace(r_eci=R1000, v_eci=V1000))
    stats = gravity_error_statistics(EPOCH, R1000, V1000)
    ekf, smoother = with_empirical_accel(EkfOptions(), log), with_gravity_error(SmootherOptions(), log)
    assert (ekf.empirical_accel_sigma, ekf.empirical_accel_tau_s) == (stats.sigma, stats.tau_s)
    assert (smoother.gravity_error_sigma, smoother.gravity_error_tau_s) == (stats.sigma, stats.tau_s)
    j4 = with_gravity_error(SmootherOptions(gravity_degree=4), log)
    assert j4.gravity_error_sigma == gravity_error_statistics(EPOCH, R1000, V1000, 4).sigma
    # explicit values are used as given; an unset partner is still derived
    ekf = with_empirical_accel(EkfOptions(empirical_accel_sigma=2e-4), log)
    assert (ekf.empirical_accel_sigma, ekf.empirical_accel_tau_s) == (2e-4, stats.tau_s)
    smoother = with_gravity_error(SmootherOptions(gravity_error_tau_s=50.0), log)
    assert (smoother.gravity_error_sigma, smoother.gravity_error_tau_s) == (stats.sigma, 50.0)
    given = EkfOptions(empirical_accel_sigma=0.0, empirical_accel_tau_s=300.0)
    assert with_empirical_accel(given, log) is given


def test_estimates_carry_the_derived_values_from_the_initial_estimate(tmp_path):
    """A 20 s cut of the paper's scenario through the EKF and the batch smoother: both write the statistics of
    the orbit from the log's /initial (not the truth), and an explicit option reaches the estimate as given."""
    from fgnav.baselines.ekf import EkfOptions, run_ekf
    from fgnav.runlog import read_runlog
    from fgnav.sim import simulate_to_file
    from fgnav.smoother import run_batch

    path, _ = simulate_to_file(cut_scenario(tmp_path, "lu2011_continuous", 20.0), tmp_path / "run.h5")
    log = read_runlog(path)
    assert not np.allclose(log.initial.r_eci, log.truth.r_eci[0])  # the initial estimate is off the truth
    stats = gravity_error_statistics(log.epoch_gps_s, log.initial.r_eci, log.initial.v_eci)
    ekf = run_ekf(log)["ekf"]
    assert (ekf.attrs["empirical_accel_sigma"], ekf.attrs["empirical_accel_tau_s"]) == (stats.sigma, stats.tau_s)
    batch = run_batch(log)["batch"]
    assert (batch.attrs["gravity_error_sigma"], batch.attrs["gravity_error_tau_s"]) == (stats.sigma, stats.tau_s)
    given = run_ekf(log, EkfOptions(empirical_accel_sigma=1e-4, empirical_accel_tau_s=123.0))["ekf"]
    assert (given.attrs["empirical_accel_sigma"], given.attrs["empirical_accel_tau_s"]) == (1e-4, 123.0)
