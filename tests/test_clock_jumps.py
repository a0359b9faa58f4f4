"""Receiver clock jumps found in the pseudoranges (fgnav.gnss.clock_jumps) against injected jumps."""

from __future__ import annotations

import numpy as np
import pytest

from fgnav.gnss.clock_jumps import detect_clock_jumps

C_MS = 299_792.458  # one millisecond of clock in metres


def _rows(rng, n_epochs=600, n_sats=9, sigma_rho=15.0, sigma_rate=0.2, jumps=(), drop_rates=False, dt=1.0):
    """Pseudorange rows of a LEO-like geometry: range rate up to 7 km/s, range acceleration a few m/s^2,
    jerk 1e-2 m/s^3, a receiver clock drifting at 3 m/s, and the clock jumps (time, metres)."""
    t_ep = np.arange(n_epochs) * dt
    coef = np.column_stack([rng.uniform(2.0e7, 2.6e7, n_sats), rng.uniform(-7000, 7000, n_sats),
                            rng.uniform(-3, 3, n_sats), rng.uniform(-1e-2, 1e-2, n_sats)])
    tt = t_ep[:, None]
    rng_true = coef[:, 0] + coef[:, 1] * tt + coef[:, 2] * tt**2 + coef[:, 3] * tt**3
    rate_true = coef[:, 1] + 2 * coef[:, 2] * tt + 3 * coef[:, 3] * tt**2
    clock = 1500.0 + 3.0 * t_ep
    for tj, size in jumps:
        clock = clock + np.where(t_ep >= tj, size, 0.0)
    rho = rng_true + clock[:, None] + rng.normal(0, sigma_rho, rng_true.shape)
    rate = rate_true + 3.0 + rng.normal(0, sigma_rate, rng_true.shape)
    if drop_rates:
        rate[:] = np.nan
    t = np.repeat(t_ep, n_sats)
    prn = np.tile(np.arange(1, n_sats + 1), n_epochs)
    return t, prn, rho.ravel(), rate.ravel()


@pytest.mark.parametrize("drop_rates", [False, True])
def test_injected_millisecond_jumps_are_found_with_their_size(drop_rates):
    rng = np.random.default_rng(3)
    jumps = ((120.0, C_MS), (400.0, -C_MS), (401.0, 2 * C_MS))
    t, prn, rho, rate = _rows(rng, jumps=jumps, drop_rates=drop_rates)
    found = detect_clock_jumps(t, prn, rho, rate)
    np.testing.assert_array_equal(found.t, [j[0] for j in jumps])
    sigma_d = 15.0 * (np.sqrt(6.0) if drop_rates else np.sqrt(2.0))
    # the size is a mean over 9 satellites: within 5 sigma of the mean
    np.testing.assert_allclose(found.size_m, [j[1] for j in jumps], atol=5 * sigma_d / 3.0)
    assert np.all(found.sigma_m < 3 * sigma_d / 3.0)
    assert found.cumulative_at([0.0, 120.0, 399.0, 400.0, 1000.0]) == pytest.approx(
        [0.0, C_MS, C_MS, 0.0, 2 * C_MS], abs=50.0)


def test_no_jump_no_detection_over_many_epochs():
    rng = np.random.default_rng(4)
    t, prn, rho, rate = _rows(rng, n_epochs=20000)
    assert len(detect_clock_jumps(t, prn, rho, rate)) == 0
    t, prn, rho, rate = _rows(rng, n_epochs=5000, drop_rates=True)
    assert len(detect_clock_jumps(t, prn, rho, rate)) == 0


def test_one_satellite_fault_is_not_a_clock_jump():
    """A 5 km step on one satellite (a satellite fault) is not common to the epoch: no jump."""
    rng = np.random.default_rng(5)
    t, prn, rho, rate = _rows(rng)
    rho[(prn == 4) & (t >= 200.0)] += 5000.0
    assert len(detect_clock_jumps(t, prn, rho, rate)) == 0


def test_small_jump_below_threshold_and_gaps_are_not_tested():
    rng = np.random.default_rng(6)
    t, prn, rho, rate = _rows(rng, jumps=((100.0, 500.0),))
    # a 500 m step is under the 1 km threshold; found with a lower threshold
    assert list(detect_clock_jumps(t, prn, rho, rate).t) == []
    assert list(detect_clock_jumps(t, prn, rho, rate, threshold_m=300.0).t) == [100.0]
    # a jump inside a 60 s data gap is not tested
    keep = (t < 280.0) | (t >= 340.0)
    t2, prn2, rho2, rate2 = _rows(np.random.default_rng(7), jumps=((300.0, C_MS),))
    assert len(detect_clock_jumps(t2[keep], prn2[keep], rho2[keep], rate2[keep])) == 0


def test_tracking_changes_and_too_few_satellites():
    rng = np.random.default_rng(8)
    t, prn, rho, rate = _rows(rng, n_sats=3, jumps=((50.0, C_MS),))
    assert list(detect_clock_jumps(t, prn, rho, rate).t) == [50.0]
    # with one satellite dropping out at the jump epoch only two remain: not enough (min_sats = 3)
    keep = ~((prn == 2) & (t == 50.0))
    assert len(detect_clock_jumps(t[keep], prn[keep], rho[keep], rate[keep])) == 0
    assert len(detect_clock_jumps(np.zeros(0), np.zeros(0, int), np.zeros(0), None)) == 0
