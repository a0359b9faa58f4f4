"""Options of the free-fall (orbit-only) estimators shared by the filter and the smoothers: section ``[orbit]``.

When a run log has no ``/imu`` the estimators fly the orbit on a force model
(:class:`fgnav.orbitdet.forces.OrbitForceModel`) with first-order Gauss-Markov empirical accelerations in the
radial / along-track / cross-track axes absorbing what it leaves out (drag, radiation pressure, the field
beyond its degree), and a receiver clock per epoch.

Defaults, chosen on GRACE-B (480 km, 2010-07-27, solar minimum): degree 70 (the degree-70 field differs from
degree 90 by 3.7e-7 m/s^2 RMS along that orbit, 6 cm after a revolution), Sun and Moon, solid Earth tides
(5 m over 12 h if left out: docs/gravity_truncation.json); empirical accelerations of 20 nm/s^2 radial and
cross-track, 50 nm/s^2 along track (drag at 480 km near solar minimum is some 10-50 nm/s^2, radiation
pressure ~30 nm/s^2 on GRACE) with a 600 s correlation time (on GRACE-B 00:00-12:00, twice these values
leave the code-only smoother where it is, 0.12 m, and the phase filter at 0.24 m instead of 0.18 m); code
errors correlated over 150 s (GRACE-B's residuals: multipath repeats with the slowly turning geometry; with
white weights the smoothed orbit's NEES is 90 instead of 3); the clock white (re-estimated at every epoch:
GRACE-B's oscillator is steered, and nothing is lost when the clock carries no information between 10 s
epochs) or a random walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgnav.errors import FgnavInputError

CLOCK_MODELS = ("white", "random-walk")


def correlated_variance_inflation(interval_s: float, correlation_s: float) -> float:
    """(1 + rho) / (1 - rho), rho = exp(-interval / correlation_s): the variance of the mean of n first-order
    Gauss-Markov samples at this spacing is that factor times sigma^2 / n (large n), so white-noise weights
    divided by it give the right covariance of a dynamic estimate that averages many epochs. 1 for white
    errors (correlation_s <= 0)."""
    if correlation_s <= 0.0:
        return 1.0
    rho = float(np.exp(-interval_s / correlation_s))
    return (1.0 + rho) / (1.0 - rho)


@dataclass(frozen=True)
class OrbitOptions:
    """Free-fall dynamics, clock and code weighting (section ``[orbit]``)."""

    geopotential_degree: int = 70
    sun_moon: bool = True
    solid_tides: bool = True
    #: Optional drag (exponential atmosphere, fgnav.orbit.ExponentialDrag) and cannonball radiation pressure:
    #: C_D A / m and C_R A / m in m^2/kg, 0 = off (the empirical accelerations absorb them by default).
    drag_cd_area_over_mass: float = 0.0
    srp_cr_area_over_mass: float = 0.0
    #: Degree of the gravity gradient in the transition matrices.
    gradient_degree: int = 8
    empirical_sigma_radial: float = 2.0e-8
    empirical_sigma_along: float = 5.0e-8
    empirical_sigma_cross: float = 2.0e-8
    empirical_tau_s: float = 600.0
    clock_model: str = "white"
    #: White clock: the a-priori sigma of each epoch's clock (m). Random walk: the PSD (m^2/s).
    clock_sigma_m: float = 3.0e5
    clock_psd: float = 1.0e2
    #: Ionosphere-free code pair: auto, P1P2 or C1P2 (:mod:`fgnav.gnssobs.code`).
    code_pair: str = "auto"
    #: Smoothers: code rows beyond this many sigmas are left out; Huber weights beyond code_huber_k sigmas.
    code_gate_sigma: float = 6.0
    code_huber_k: float = 2.5
    #: Correlation time of the code errors (s; 0: white). Multipath and antenna effects repeat with the slowly
    #: changing geometry, so consecutive epochs are not independent; a dynamic estimator that treats them as
    #: independent is overconfident by the factor below, applied to the code variances.
    code_correlation_s: float = 150.0
    #: Receiver code time-tag offset (s): each code range was measured at t + offset. GRACE-B's BlackJack
    #: tags its code 16-18 us off its phase (the POD's timeline): 0.13 m of range through the range rate,
    #: and an along-track shift of the orbit by v * offset.
    code_time_offset_s: float = 0.0
    #: Batch smoother: estimate the receiver antenna offset (body frame) as one constant, with this a-priori
    #: sigma per axis (m) about the log's value.
    estimate_antenna_offset: bool = False
    antenna_offset_sigma_m: float = 0.3
    #: A-priori sigmas of the first state from the single-point solution.
    initial_sigma_r: float = 10.0
    initial_sigma_v: float = 0.5

    def __post_init__(self) -> None:
        if self.clock_model not in CLOCK_MODELS:
            raise FgnavInputError(f"[orbit] clock_model = {self.clock_model!r}; expected one of "
                                  f"{', '.join(CLOCK_MODELS)}")

    def code_variance_inflation(self, interval_s: float) -> float:
        """The code's :func:`correlated_variance_inflation` at this epoch spacing."""
        return correlated_variance_inflation(interval_s, self.code_correlation_s)

    @property
    def empirical_sigma(self) -> tuple[float, float, float]:
        """Steady-state sigma of the empirical acceleration per RTN axis (m/s^2)."""
        return (self.empirical_sigma_radial, self.empirical_sigma_along, self.empirical_sigma_cross)


PHASE_USE = ("auto", "on", "off")


@dataclass(frozen=True)
class PhaseOptions:
    """Carrier phase in the free-fall estimators (section ``[phase]``).

    Each continuous arc of a satellite's ionosphere-free phase (:mod:`fgnav.gnssobs.arcs`) gets one float
    ambiguity (m, with the receiver and satellite phase biases in it), tied to every epoch of the arc:
    y_phase = |s - r_ant| + b + N_arc + noise (:mod:`fgnav.gnssobs.phase`).

    Defaults, chosen on GRACE-B: phase errors sigma(e)^2 = floor^2 + (horizon / sin e)^2 with 30 mm and 4 mm,
    correlated over 150 s. The BlackJack's iono-free phase noise is a few millimetres, but the phase residuals
    against the POD orbit are 4.5 cm, most of it the interpolation of the 15-min SP3 satellite clocks, which is
    smooth over minutes: with white 30-mm weights the smoothed orbit is at 0.11 m with a NEES of 100, with the
    correlation time at 0.08 m with a NEES of 8 (00:00-12:00).
    """

    #: ``auto``: use the phase when the log has dual-frequency phase (L1 and L2); ``on``: require it; ``off``.
    use: str = "auto"
    phase_sigma_floor: float = 0.03
    phase_sigma_horizon: float = 0.004
    #: Correlation time of the phase errors (s; 0: white), the same variance inflation as the code's
    #: (:meth:`OrbitOptions.code_variance_inflation`).
    correlation_s: float = 150.0
    #: Smoothers: rows beyond gate_sigma standardised residuals are left out, Huber weights beyond huber_k.
    gate_sigma: float = 6.0
    huber_k: float = 2.5
    #: Model the carrier-phase wind-up (:mod:`fgnav.gnss.windup`).
    windup: bool = True
    #: A-priori sigma of each arc's ambiguity about its single-point value (m).
    ambiguity_sigma_m: float = 10.0

    def __post_init__(self) -> None:
        if self.use not in PHASE_USE:
            raise FgnavInputError(f"[phase] use = {self.use!r}; expected one of {', '.join(PHASE_USE)}")

    def variance_inflation(self, interval_s: float) -> float:
        """The phase's :func:`correlated_variance_inflation` at this epoch spacing."""
        return correlated_variance_inflation(interval_s, self.correlation_s)
