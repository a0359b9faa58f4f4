"""Options of the factor-graph smoothers, as data (one dataclass per scope, defaults stated once).

``SmootherOptions`` applies to every smoother (batch, iSAM2, fixed lag); ``Isam2Options`` and
``FixedLagOptions`` hold what only the incremental solvers read. All SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from fgnav.errors import FgnavInputError
from fgnav.gravity_error import gravity_error_statistics

#: Default ``imu_rebuild_m`` with gravity variables. An IMU factor then depends on the path only through the
#: gravity variation about its interval's midpoint, dg(t) = Gamma (r(t) - r_mid). Moving the path by dr changes
#: it by (dr . grad Gamma)(r(t) - r_mid), |grad Gamma| ~ 6 mu / r^4 = 1.1e-12 /(m s^2) at 7000 km: odd about
#: the midpoint, so the preintegrated velocity is unchanged to first order and the position changes by
#: ~ |grad Gamma| dr |v| h^3 / 12 = 7e-6 m for 10 km at 7.6 km/s and h = 1 s, an eighth of the position sigma of
#: the accelerometer white noise over the interval (5.7e-5 m for the paper IMU). Measured: the 6000 s paper
#: outage run solved without any rebuild after a 5.2 km first step equals the fully rebuilt one to 8e-5 m.
IMU_REBUILD_GRAVITY_VARIABLES_M = 10_000.0


@dataclass
class SmootherOptions:
    """Options shared by the batch, iSAM2 and fixed-lag smoothers (SI units).

    keyframe_interval_s: keyframe spacing. outer_iterations: gravity/light-time refresh passes (batch).
    use_pseudorange_rate: add the (linearised, inertial) pseudorange-rate factors.
    robust: None, "huber" or "cauchy" on pseudoranges and rates, with threshold ``robust_k`` sigmas; "gnc"
    (batch only): graduated non-convexity with a truncated-least-squares loss on the pseudoranges and star
    factors, inlier threshold ``robust_k`` sigmas (``fgnav.smoother.gnc``).
    star_robust: None, "huber" or "cauchy" on the star attitude (and direction) factors, threshold
    ``star_robust_k`` sigmas of the whitened residual norm.
    clock_jumps: detect receiver clock jumps (``fgnav.gnss.clock_jumps``, threshold ``clock_jump_threshold_m``)
    and take them out of the pseudoranges; the output clock gets them back.
    imu_despike_sigma: replace single-sample IMU spikes larger than this many noise sigmas against both
    neighbours (``fgnav.imu_spikes``; 0: off).
    gravity_degree: zonal degree of the estimator gravity (fgnav.gravity.EstimatorGravity).
    gravity_mode: "variation" (default) | "midpoint" | "start" | "zero" (see preintegration).
    accel_extra_psd: white acceleration density (m/s^2)^2/Hz added to the accelerometer noise.
    gravity_variables: one gravity vector variable per interval (``ImuFactorWithGravityVector``) tied to
    the model by a linear factor with the gravity gradient (``factors.gravity_tie_factor``): the gradient
    coupling is in the graph and the model error is a Gauss-Markov acceleration in J2000. If False, gravity
    is a constant of each IMU factor, refreshed by outer iterations, and the model error is folded into
    the accelerometer-bias process noise.
    gravity_error_sigma, gravity_error_tau_s: the estimator gravity's error against the real field (m/s^2 per
    J2000 axis, s); unset (None), each is derived from the orbit of the run's initial estimate
    (:func:`with_gravity_error`). star_max_offset_s: star measurements farther than this from a keyframe are
    not used (default half an interval). imu_rebuild_m: between outer iterations (and in the incremental
    smoothers' final pass, with gravity variables) rebuild an IMU factor when an end point of its interval
    moved this far (default 10 km with gravity variables, 3 m without).
    use_star_vectors: one direction factor per star from /star_vectors instead of the /star attitudes
    (when the log has them). use_star_cov: star attitudes with the per-frame /star/cov when present.
    star_gate_probability: chi-square acceptance probability of the star screenings (2 dof per star direction
    against its frame; 3 dof per star attitude against its neighbours through the gyro, with ``star_screen``).
    star_screen: screen the star attitudes against their neighbours (``association.screen_star_neighbours``).
    memory_limit_gb: the batch smoother refuses a run whose estimated peak memory exceeds 90 % of this
    (``fgnav.smoother.memory``; 0: the memory available when it starts).
    """

    keyframe_interval_s: float = 1.0
    outer_iterations: int = 3
    outer_tol_m: float = 0.02
    use_pseudorange_rate: bool = True
    robust: str | None = None
    robust_k: float = 3.0
    star_robust: str | None = None
    star_robust_k: float = 3.0
    clock_jumps: bool = True
    clock_jump_threshold_m: float = 1000.0
    imu_despike_sigma: float = 0.0
    gravity_degree: int = 2
    gravity_mode: str = "variation"
    accel_extra_psd: float = 0.0
    gravity_error_sigma: float | None = None
    gravity_error_tau_s: float | None = None
    gravity_variables: bool = True
    star_max_offset_s: float | None = None
    use_star_vectors: bool = False
    use_star_cov: bool = True
    star_gate_probability: float = 0.99999
    star_screen: bool = True
    lm_max_iterations: int = 30
    imu_rebuild_m: float | None = None
    covariance: bool = True
    memory_limit_gb: float = 0.0

    def __post_init__(self) -> None:
        if self.robust not in (None, "huber", "cauchy", "gnc"):
            raise FgnavInputError(f"smoother option robust={self.robust!r}: use None, 'huber', 'cauchy' or 'gnc'")
        if self.star_robust not in (None, "huber", "cauchy"):
            raise FgnavInputError(f"smoother option star_robust={self.star_robust!r}: use None, 'huber' or 'cauchy'")
        if self.imu_rebuild_m is None:
            self.imu_rebuild_m = IMU_REBUILD_GRAVITY_VARIABLES_M if self.gravity_variables else 3.0


def with_gravity_error(options: SmootherOptions, log) -> SmootherOptions:
    """``options`` with ``gravity_error_sigma`` / ``gravity_error_tau_s`` derived where unset (None): the pooled
    J2000 sigma and 1/e time of the field beyond ``gravity_degree`` along the orbit predicted from the run log's
    initial estimate (:func:`fgnav.gravity_error.gravity_error_statistics`); set values are kept."""
    if options.gravity_error_sigma is not None and options.gravity_error_tau_s is not None:
        return options
    stats = gravity_error_statistics(log.epoch_gps_s, log.initial.r_eci, log.initial.v_eci, options.gravity_degree)
    return replace(options,
                   gravity_error_sigma=stats.sigma if options.gravity_error_sigma is None
                   else options.gravity_error_sigma,
                   gravity_error_tau_s=stats.tau_s if options.gravity_error_tau_s is None
                   else options.gravity_error_tau_s)


@dataclass
class Isam2Options:
    """iSAM2 only. refresh_every: keyframes between gravity/light-time refresh checks while running;
    running_rebuild_m: at a check, rebuild an IMU factor when an end point of its interval moved this far
    since it was built; correction_check_m: an update that moves the newest keyframe this far from its
    prediction (GPS back after an outage) brings the next check forward. Both None: the default for the
    gravity model, inf with gravity variables (the factors hardly depend on the path: nothing is rebuilt
    while running), else 10 m (2.4e-5 m/s^2 of gravity). online_covariance: marginal covariance of the
    newest keyframe at every update (the ``isam2-online`` sigmas). reject_sigma: online rejection of GNSS
    rows before they enter (``fgnav.smoother.online_rejection``): a row whose pseudorange or rate, less the
    epoch's median (the receiver clock), is more than this many predicted sigmas off is left out, pseudorange
    and rate together (0: off). online_window_s: the updates run on a window of the newest this many seconds
    when nothing relinearises (no robust loss) and nothing is rebuilt while running (gravity variables): the
    online estimate is the same, each update costs the window's size instead of the run's, and every factor is
    kept for the final pass (``fgnav.smoother.incremental.WindowedIsam2Backend``; 0: one ISAM2 over the whole
    run)."""

    refresh_every: int = 500
    running_rebuild_m: float | None = None
    correction_check_m: float | None = None
    online_covariance: bool = True
    reject_sigma: float = 0.0
    online_window_s: float = 10.0

    def __post_init__(self) -> None:
        _check_reject_sigma("isam2", self.reject_sigma)
        if not self.online_window_s >= 0.0:
            raise FgnavInputError(f"[isam2] online_window_s = {self.online_window_s!r}: use 0 (one ISAM2 over the "
                                  "whole run) or a window length in seconds")


@dataclass
class FixedLagOptions:
    """Fixed lag only. lag_s: smoother window (s); refresh_every, running_rebuild_m, correction_check_m: as
    :class:`Isam2Options`; marginalise: False keeps every keyframe in the window (the exact reference of the
    same read-out); reject_sigma: as :class:`Isam2Options`; stream_window_s: a run log file longer than this (s)
    has its IMU read window by window of this length (:mod:`fgnav.smoother.imu_stream`: memory bounded by the
    window; 0: always whole)."""

    lag_s: float = 60.0
    refresh_every: int = 500
    running_rebuild_m: float | None = None
    correction_check_m: float | None = None
    marginalise: bool = True
    reject_sigma: float = 0.0
    stream_window_s: float = 7200.0

    def __post_init__(self) -> None:
        _check_reject_sigma("fixedlag", self.reject_sigma)


def _check_reject_sigma(section: str, value: float) -> None:
    if not value >= 0.0:
        raise FgnavInputError(f"[{section}] reject_sigma = {value!r}: use 0 (off) or a positive number of sigmas")


def options_from_kwargs(opts: dict, *classes: type) -> tuple:
    """One instance of each options dataclass in ``classes`` from keyword options, each name going to the
    class that has the field; a name no class has is an input error naming the valid ones."""
    known = {name: cls for cls in reversed(classes) for name in cls.__dataclass_fields__}
    bad = sorted(k for k in opts if k not in known)
    if bad:
        raise FgnavInputError(f"options {bad} do not apply here; valid: {sorted(known)}")
    return tuple(cls(**{k: v for k, v in opts.items() if known[k] is cls}) for cls in classes)
