"""Statistical consistency of an estimate: the effective number of independent samples of a correlated series
and the chi-square bounds of a time-averaged NEES built on it.

Errors of a navigation filter or smoother are correlated in time (a smoother's over hundreds of seconds), so
the N samples of a run are worth far fewer independent ones. For a stationary series with autocorrelation
rho_k the variance of its mean is (var / N) (1 + 2 sum_k rho_k), i.e. that of N_eff = N / (1 + 2 sum_k rho_k)
independent samples (Bartlett 1946; Geyer 1992 for the truncation of the sum at its first negative term).

Applied to the per-sample NEES series itself, N_eff is the one that sets the spread of the time-averaged NEES:
for Gaussian errors the autocorrelation of e_t^2 is rho_k^2 (Isserlis), and var(mean NEES) = 2 dof / N_eff.
The time-averaged NEES of a consistent estimator is then distributed about as chi2(dof N_eff) / N_eff
(Bar-Shalom, Li, Kirubarajan 2001, ch. 5.4, with N_eff runs in place of N independent ones).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2


def effective_samples(x: np.ndarray) -> float:
    """N / (1 + 2 sum_{k>=1} rho_k): the effective number of independent samples of the 1-D series ``x``, with
    rho_k its sample autocorrelation summed up to (not including) its first negative value (the
    initial-positive-sequence estimate, Geyer 1992). Between 1 and N."""
    y = np.asarray(x, dtype=float)
    y = y - y.mean()
    energy = float(y @ y)
    if y.size < 2 or energy == 0.0:
        return float(y.size)
    rho = np.correlate(y, y, "full")[len(y) - 1:] / energy
    stop = int(np.argmax(rho < 0)) if np.any(rho < 0) else len(rho)
    return len(y) / max(1.0, 1.0 + 2.0 * rho[1:stop].sum())


def nees_bounds_effective(n_eff: float, dof: int = 3, alpha: float = 0.05) -> tuple[float, float]:
    """Two-sided (1 - ``alpha``) bounds of a time-averaged NEES of ``dof``-dimensional errors worth ``n_eff``
    independent samples: ``(chi2.ppf(alpha/2, dof n_eff) / n_eff, chi2.ppf(1 - alpha/2, dof n_eff) / n_eff)``."""
    if not n_eff > 0:
        raise ValueError(f"effective sample size must be positive, got {n_eff}")
    k = dof * n_eff
    return float(chi2.ppf(alpha / 2, k) / n_eff), float(chi2.ppf(1 - alpha / 2, k) / n_eff)


def time_averaged_nees(nees: np.ndarray, dof: int = 3, alpha: float = 0.05) -> dict[str, float]:
    """Mean of a per-sample NEES series (NaNs dropped) with its effective sample size (of the NEES series, see
    the module docstring) and the two-sided chi-square bounds: ``{"mean", "n_eff", "lower", "upper"}``."""
    v = np.asarray(nees, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("no finite NEES sample")
    n_eff = effective_samples(v)
    lower, upper = nees_bounds_effective(n_eff, dof, alpha)
    return {"mean": float(v.mean()), "n_eff": n_eff, "lower": lower, "upper": upper}
