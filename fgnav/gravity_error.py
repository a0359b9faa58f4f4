"""Statistics of the estimators' gravity-model error along the orbit they are about to fly.

The estimators model gravity as the zonal field J2..J_d (:class:`fgnav.gravity.EstimatorGravity`, d their
``gravity_degree``) and the rest of the real field as a first-order Gauss-Markov acceleration in J2000 with a
stationary sigma and a correlation time. Both numbers depend on the orbit (the omitted field of degree n falls
as (R/r)^(n+2)), so they are derived here from the run's initial state instead of fixed once:

1. Predicted orbit: the initial estimate (r0, v0) propagated in the estimator's own field by the classical
   4th-order Runge-Kutta formula at ``step_s`` (10 s; the orbit serves only as the place to sample the field,
   its 10 s RK4 error is far below a metre) over one revolution, T = 2 pi sqrt(a^3 / GM) with the vis-viva
   semi-major axis 1/a = 2/r0 - v0^2/GM.
2. Field error at the N samples: d_k = R(t_k) g_ref(R(t_k)^T r_k) - g_est(r_k), with g_ref EGM2008 to degree
   and order ``reference_degree`` (20) in ITRF, R(t) ITRF -> J2000 (:class:`fgnav.frames.EarthOrientation`) and
   g_est the estimator's zonal field in J2000; one vectorised call per field.
3. Sigma: the RMS about zero (the Gauss-Markov model has zero mean), per J2000 axis sigma_i = sqrt(mean_k d_ki^2)
   and pooled over the axes sigma = sqrt(mean_i sigma_i^2) (the estimators take one sigma for the three axes).
4. Correlation time: the 1/e crossing of the normalised autocorrelation rho(j) = c(j) / c(0) with
   c(j) = (1/N) sum_k d_k . d_(k+j) (pooled: summed over the axes; per axis: one component), linearly
   interpolated between lags: the tau of the exponential rho(j dt) = exp(-j dt / tau) of a Gauss-Markov process.

Cross-check (:func:`degree_variance_sigma`): the per-axis RMS over a sphere of radius r of the omitted field,
from its degree variances. For the fully normalised coefficients of degree n the potential's mean square over
the sphere is (GM/r)^2 (R/r)^(2n) s_n^2 with s_n^2 = sum_m (Cbar_nm^2 + Sbar_nm^2), and its gradient's is
(n+1)(2n+1) / r^2 times that (radial (n+1)^2, horizontal n(n+1)), so

    sigma_axis^2 = (1/3) sum_n (GM/r^2)^2 (R/r)^(2n) (n+1)(2n+1) s_n^2,

summed over the omitted degrees (n = 2..reference_degree, without the zonal terms n <= d), with s_n^2 from
EGM2008 or from Kaula's rule s_n^2 = (2n+1) (1e-5 / n^2)^2 (the zonal share 1/(2n+1) left out for n <= d).
An orbit samples the sphere unevenly (a polar orbit over-samples the poles, where the sectorial C22 term is
weak), so the sampled sigma is below this sphere average (0.76 of it on the paper's orbit); the ratio between
two altitudes follows it to a few per cent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import GM_EGM2008, RADIUS_EGM2008
from fgnav.errors import FgnavInputError
from fgnav.gravity import EstimatorGravity, SphericalHarmonicGravity, egm2008_coefficients

#: EGM2008 degree and order of the field the estimator's model is compared with (the simulator's default truth;
#: degrees 21-90 add 0.1 % to the sigma at 561 km).
REFERENCE_DEGREE = 20
#: Step of the predicted orbit and of the field samples, s.
SAMPLE_STEP_S = 10.0
_KAULA_CONSTANT = 1.0e-5


@dataclass(frozen=True)
class GravityErrorStatistics:
    """Gauss-Markov statistics of the estimator's gravity error along a predicted orbit (SI units).

    ``sigma`` (m/s^2) and ``tau_s`` (s): pooled over the three J2000 axes, what the estimators use;
    ``sigma_axes`` (3,) and ``tau_axes_s`` (3,): per axis; ``span_s``, ``step_s``: the sampled span and step;
    ``estimator_degree``, ``reference_degree``: the two fields compared."""

    sigma: float
    tau_s: float
    sigma_axes: np.ndarray
    tau_axes_s: np.ndarray
    span_s: float
    step_s: float
    estimator_degree: int
    reference_degree: int


def orbital_period(r0_eci: ArrayLike, v0_eci: ArrayLike, gm: float = GM_EGM2008) -> float:
    """Keplerian period T = 2 pi sqrt(a^3 / GM) (s) of the state (r0 m, v0 m/s), 1/a = 2/|r0| - |v0|^2 / GM.

    Raises FgnavInputError for a state that is not a bound orbit above the Earth's surface."""
    r0, v0 = np.asarray(r0_eci, dtype=float).reshape(3), np.asarray(v0_eci, dtype=float).reshape(3)
    r = float(np.linalg.norm(r0))
    inv_a = 2.0 / r - float(v0 @ v0) / gm if r > 0 else -1.0
    if not (r > RADIUS_EGM2008 and inv_a > 0):
        raise FgnavInputError(f"gravity error statistics: initial state r0 = {r0.tolist()} m, v0 = {v0.tolist()} m/s "
                              f"is not a bound orbit above the Earth; set the gravity-error sigma and tau explicitly")
    return 2.0 * math.pi * math.sqrt(inv_a**-3 / gm)


def predicted_orbit(gravity, r0_eci: ArrayLike, v0_eci: ArrayLike, step_s: float, n_steps: int) -> np.ndarray:
    """Positions (n_steps + 1, 3) m at t = 0, step_s, ... of r'' = g(r) from (r0, v0), classical RK4 with
    ``gravity.accel`` (a (3,) -> (3,) J2000 field, e.g. :class:`fgnav.gravity.EstimatorGravity`)."""
    r = np.asarray(r0_eci, dtype=float).reshape(3).copy()
    v = np.asarray(v0_eci, dtype=float).reshape(3).copy()
    h = float(step_s)
    out = np.empty((n_steps + 1, 3))
    out[0] = r
    accel = gravity.accel
    for k in range(n_steps):
        a1 = accel(r)
        a2 = accel(r + 0.5 * h * v)
        a3 = accel(r + 0.5 * h * v + 0.25 * h * h * a1)
        a4 = accel(r + h * v + 0.5 * h * h * a2)
        r = r + h * v + h * h / 6.0 * (a1 + a2 + a3)
        v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        out[k + 1] = r
    return out


def gravity_error_along(epoch_gps_s: int, t: ArrayLike, r_eci: ArrayLike, estimator_degree: int = 2,
                        reference_degree: int = REFERENCE_DEGREE) -> np.ndarray:
    """The field the estimator omits, (N,3) m/s^2 in J2000, at positions r_eci (N,3) m and times t (N,) s since
    ``epoch_gps_s``: EGM2008 ``reference_degree`` x ``reference_degree`` (ITRF, rotated) minus the estimator's
    zonal J2..J_estimator_degree (:class:`fgnav.gravity.EstimatorGravity`)."""
    from fgnav.frames import EarthOrientation

    t = np.asarray(t, dtype=float).reshape(-1)
    r = np.asarray(r_eci, dtype=float).reshape(-1, 3)
    if len(t) != len(r) or len(t) == 0:
        raise FgnavInputError(f"gravity_error_along: need as many times as positions, got {len(t)} and {len(r)}")
    rot = EarthOrientation(epoch_gps_s, float(t.min()), float(t.max())).r_itrf_to_j2000(t)
    r_itrf = np.einsum("nji,nj->ni", rot, r)
    g_ref = np.einsum("nij,nj->ni", rot, SphericalHarmonicGravity(reference_degree, reference_degree).accel(r_itrf))
    return g_ref - EstimatorGravity(epoch_gps_s, degree=estimator_degree).accel(r)


def correlation_time(x: ArrayLike, step_s: float) -> float:
    """1/e time (s) of the normalised autocorrelation rho(j) = c(j)/c(0), c(j) = (1/N) sum_k x_k . x_(k+j), of
    samples x (N,) or (N,m) (components pooled) at spacing step_s; linear between lags; inf if it never
    falls below 1/e."""
    x = np.asarray(x, dtype=float)
    x = x[:, None] if x.ndim == 1 else x
    n = len(x)
    spec = np.fft.rfft(x, 2 * n, axis=0)
    c = np.fft.irfft(np.sum(np.abs(spec) ** 2, axis=1), 2 * n)[:n]
    if not c[0] > 0:
        return 0.0
    rho = c / c[0]
    below = np.flatnonzero(rho < math.exp(-1.0))
    if below.size == 0:
        return math.inf
    j = int(below[0])
    frac = (rho[j - 1] - math.exp(-1.0)) / (rho[j - 1] - rho[j])
    return float(step_s * (j - 1 + frac))


def gravity_error_statistics(epoch_gps_s: int, r0_eci: ArrayLike, v0_eci: ArrayLike, estimator_degree: int = 2,
                             *, reference_degree: int = REFERENCE_DEGREE, span_s: float | None = None,
                             step_s: float = SAMPLE_STEP_S) -> GravityErrorStatistics:
    """Sigma and correlation time of the estimator's gravity error along the orbit predicted from (r0, v0) at
    t = 0 of the run (module docstring, steps 1-4). ``span_s``: sampled span (default one revolution)."""
    key = (int(epoch_gps_s), tuple(np.asarray(r0_eci, float).reshape(3)), tuple(np.asarray(v0_eci, float).reshape(3)),
           int(estimator_degree), int(reference_degree), None if span_s is None else float(span_s), float(step_s))
    return _statistics(*key)


@lru_cache(maxsize=16)
def _statistics(epoch_gps_s: int, r0: tuple, v0: tuple, estimator_degree: int, reference_degree: int,
                span_s: float | None, step_s: float) -> GravityErrorStatistics:
    if not step_s > 0:
        raise FgnavInputError(f"gravity error statistics: step_s = {step_s!r} must be positive")
    span = orbital_period(r0, v0) if span_s is None else span_s
    n_steps = int(math.ceil(span / step_s))
    if n_steps < 10:
        raise FgnavInputError(f"gravity error statistics: span_s = {span!r} gives {n_steps} steps of {step_s} s; "
                              f"need at least 10")
    r = predicted_orbit(EstimatorGravity(epoch_gps_s, degree=estimator_degree), r0, v0, step_s, n_steps)
    t = step_s * np.arange(n_steps + 1)
    d = gravity_error_along(epoch_gps_s, t, r, estimator_degree, reference_degree)
    sigma_axes = np.sqrt(np.mean(d**2, axis=0))
    tau_axes = np.array([correlation_time(d[:, i], step_s) for i in range(3)])
    return GravityErrorStatistics(float(np.sqrt(np.mean(sigma_axes**2))), correlation_time(d, step_s), sigma_axes,
                                  tau_axes, float(n_steps * step_s), float(step_s), estimator_degree, reference_degree)


def degree_variance_sigma(radius_m: float, estimator_degree: int = 2, reference_degree: int = REFERENCE_DEGREE,
                          rule: str = "egm2008") -> float:
    """Per-axis RMS (m/s^2) over the sphere of radius ``radius_m`` of the field beyond the estimator's zonal
    J2..J_estimator_degree up to ``reference_degree`` (module docstring), with the degree variances of EGM2008
    (``rule="egm2008"``) or Kaula's rule (``rule="kaula"``)."""
    if rule not in ("egm2008", "kaula"):
        raise FgnavInputError(f"degree_variance_sigma: rule = {rule!r}; use 'egm2008' or 'kaula'")
    n = np.arange(2, reference_degree + 1)
    zonal_kept = n <= estimator_degree
    if rule == "egm2008":
        c, s = egm2008_coefficients(reference_degree)
        power = np.sum(c[2:] ** 2 + s[2:] ** 2, axis=1) - np.where(zonal_kept, c[2:, 0] ** 2, 0.0)
    else:
        power = (2 * n + 1 - zonal_kept) * (_KAULA_CONSTANT / n**2) ** 2
    g0 = GM_EGM2008 / radius_m**2
    ms = g0**2 * (RADIUS_EGM2008 / radius_m) ** (2 * n) * (n + 1) * (2 * n + 1) * power
    return float(np.sqrt(np.sum(ms) / 3.0))
