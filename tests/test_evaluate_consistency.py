"""Effective sample size and time-averaged NEES bounds (fgnav.evaluate.consistency) on series of known law.

Truths: white noise is worth N independent samples; a first-order autoregressive series x_t = rho x_{t-1} + w_t
is worth N (1 - rho) / (1 + rho) for its mean (Bartlett 1946); the NEES of Gaussian errors with a correlation
time passes the chi-square bounds built on its effective sample size, and the same errors judged with a
covariance 2x too large or 2x too small fail them.

Sampling spread of the estimate N_eff / N_expected, measured over 100 seeds of 20000 samples each: white
0.987 +- 0.019 (min 0.90: the sum to the first negative lag only adds positive noise, so the tail is low),
rho = 0.5 0.986 +- 0.047, rho = 0.9 0.982 +- 0.092. The bounds below are about 5 of those standard deviations.
"""

import numpy as np
import pytest
from scipy.signal import lfilter

from fgnav.evaluate.consistency import effective_samples, nees_bounds_effective, time_averaged_nees

N = 20000


def _ar1(rho: float, shape, seed: int) -> np.ndarray:
    """x_t = rho x_{t-1} + sqrt(1 - rho^2) w_t: unit variance, autocorrelation rho^k."""
    w = np.random.default_rng(seed).normal(size=shape)
    return lfilter([np.sqrt(1.0 - rho**2)], [1.0, -rho], w, axis=0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_white_series_worth_all_its_samples(seed):
    ratio = effective_samples(_ar1(0.0, N, seed)) / N
    assert 0.85 <= ratio <= 1.0, f"white noise: N_eff / N = {ratio:.3f}, expected in [0.85, 1]"


@pytest.mark.parametrize(("rho", "low", "high"), [(0.5, 0.75, 1.25), (0.9, 0.55, 1.45)])
def test_ar1_series_worth_n_one_minus_rho_over_one_plus_rho(rho, low, high):
    expected = N * (1 - rho) / (1 + rho)
    ratio = effective_samples(_ar1(rho, N, 7)) / expected
    assert low <= ratio <= high, f"AR(1) rho={rho}: N_eff / (N (1-rho)/(1+rho)) = {ratio:.3f}, bounds [{low}, {high}]"


def test_bounds_are_the_chi_square_quantiles_of_dof_times_n_eff():
    """chi2(k) has mean k and variance 2k: for large dof N_eff the bounds approach 3 +- 1.96 sqrt(2 3 / N_eff)."""
    lo, hi = nees_bounds_effective(1e4, dof=3, alpha=0.05)
    half_width = 1.959964 * np.sqrt(6.0 / 1e4)
    assert lo == pytest.approx(3.0 - half_width, abs=2e-3) and hi == pytest.approx(3.0 + half_width, abs=2e-3)
    lo_small, hi_small = nees_bounds_effective(10.0, dof=3)
    assert lo_small < lo and hi_small > hi, "fewer effective samples must widen the bounds"
    with pytest.raises(ValueError):
        nees_bounds_effective(0.0)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_correlated_nees_within_bounds_and_2x_wrong_covariance_outside(seed):
    """Errors with a 20-sample correlation time (rho = 0.95), unit covariance, 3 dof: the time-averaged NEES
    lies inside the 95 % bounds; judged with the covariance doubled (NEES halves) or halved (NEES doubles) it
    lies outside. With N_eff ~ 0.05 N the bounds are 3 +- 0.2, far wider than those of N independent samples
    (3 +- 0.05), which a correlated consistent estimator would fail."""
    e = _ar1(0.95, (N, 3), seed)
    nees = np.sum(e**2, axis=1)
    ok = time_averaged_nees(nees)
    assert ok["lower"] <= ok["mean"] <= ok["upper"], ok
    assert ok["n_eff"] < 0.2 * N, f"N_eff {ok['n_eff']:.0f}: the correlation was not seen"
    for scale, name in ((0.5, "covariance 2x too large"), (2.0, "covariance 2x too small")):
        bad = time_averaged_nees(nees * scale)
        assert not bad["lower"] <= bad["mean"] <= bad["upper"], f"{name} passed: {bad}"
