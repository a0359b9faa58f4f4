"""The reference GPS/SINS/CNS error-state EKF in J2000 (Lu, Yang, Zhou 2011, eqs. 1-16), closed loop: the loop.

For each filter epoch (:mod:`fgnav.baselines.ekf.schedule`): predict (mechanization and covariance over the span,
:class:`fgnav.baselines.ekf.engine.ErrorStateEkf`), the measurement updates of that epoch in the order GNSS (each
pseudorange, then each pseudorange rate, scalar), star tracker (one 3-dof quaternion per frame, or one 2-dof
direction per identified star with ``use_star_vectors``), each through the filter's one chi-square gated
Joseph update (models: :mod:`fgnav.baselines.ekf.measurements`; the scalar GNSS rows of an epoch computed as one
block, :func:`fgnav.baselines.ekf.engine.sequential_scalar_updates`), then the closed-loop feedback, then the observers
record (:mod:`fgnav.baselines.ekf.observers`: history for the output and the RTS smoother, monitors, live view).

The stars of one frame carry the same information as the frame's Wahba solution with its covariance, but in
vector mode a single misidentified star is gated on its own instead of biasing the whole quaternion.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from fgnav.baselines.ekf import model
from fgnav.baselines.ekf.engine import ErrorStateEkf
from fgnav.baselines.ekf.measurements import (
    GnssMeasurements,
    Measurement,
    gnss_rows,
    star_directions,
    star_quaternion,
)
from fgnav.baselines.ekf.observers import (
    FilterObserver,
    MeasurementBlock,
    MeasurementRecord,
    MonitorArrays,
    ProgressBar,
)
from fgnav.baselines.ekf.robust_update import gnss_block_update, innovation_clock_jump, iterated_star_update
from fgnav.baselines.ekf.schedule import EpochSchedule, schedule_epochs
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.gravity_error import gravity_error_statistics
from fgnav.imu_spikes import despike
from fgnav.sensors.startracker import star_tracker_covariance_body

_JUMP_GAP_S = 10.0
"""Longest GNSS gap (s) across which the log's clock-jump detector compares epochs (its ``max_gap_s``)."""
DEFAULT_GRAVITY_PSD = 1.0e-8
"""White acceleration PSD (m^2/s^3) on dv beside the empirical accelerations: the faster part of the field
mismatch that one Markov process of a few hundred seconds misses, of the order of the accelerometer white noise
(9.6e-9 for 100 ug per 100 Hz sample).

Without empirical accelerations (``empirical_accel_sigma=0``, the paper's 17 states) use about 1e-7: a white
process matching the velocity error that the measured mismatch builds over 10-30 s (5e-8 to 1.6e-7); it
then underestimates the error growth over an 800 s outage, where the equivalent white PSD is ~1e-6.
"""


@dataclass
class EkfOptions:
    """Filter options (SI). ``gate_probability``: chi-square acceptance probability of the innovation gate.

    ``use_star_vectors``: star-direction updates from ``/star_vectors`` instead of the ``/star`` quaternions
    (when the log has them; else the quaternions). ``use_star_cov``: in quaternion mode, the per-frame
    covariance ``/star/cov`` when present instead of the ``/star`` spec sigmas (``sigma_cross``, ``sigma_roll``).

    Robust options (all off by default; :mod:`fgnav.baselines.ekf.robust_update`): ``raim`` screens each GNSS
    epoch's pseudoranges (and then rates) as a set, global chi-square test at false-alarm probability
    ``raim_false_alarm`` per epoch beside the one-row w-test at ``gate_probability``, excluding one satellite
    at a time while more than ``raim_min_sats`` remain (:mod:`fgnav.baselines.ekf.fde`); ``clock_jumps``
    detects receiver clock jumps in the log (:func:`fgnav.gnss.clock_jumps.detect_clock_jumps`) and adds each
    to the clock bias at its epoch; ``iterations`` > 1 relinearises the GNSS and star updates at the updated
    state (IEKF); ``robust = "huber"`` inflates each GNSS row's variance by 1 / w, w = min(1, k / |nu / sqrt(S)|)
    with k = ``robust_k``. The per-row gate at ``gate_probability`` (1e-5 outside per row, about 1e-4 per
    epoch of ~10 satellites) stays the local test; ``raim_false_alarm`` is the global test's per epoch.
        ``star_lockout_reset_s``: when every star frame has been gated for this long (s), widen the attitude
    covariance by the frame's innovation (nu nu^T) and take the frame: the filter trusts the tracker again
    instead of refusing it for ever after its own attitude went wrong (a clipped gyro, a missed gyro fault);
    a star-tracker fault shorter than this stays refused (0: never).
    ``empirical_accel_sigma`` (m/s^2 per J2000 axis; 0: the paper's 17 states) and ``empirical_accel_tau_s`` (s):
    the Gauss-Markov empirical accelerations standing for the field beyond the filter's ``gravity_degree``;
    unset (None), each is derived from the run's initial state (:func:`with_empirical_accel`).
    ``stream_window_s``: a run log file longer than this (s) is read and filtered window by window of this length
    (:mod:`fgnav.baselines.ekf.stream`: memory bounded by the window; 0: always whole); the RTS smoother reads
    the log whole.
    ``imu_despike_sigma``: replace single-sample IMU spikes larger than this many noise sigmas against both
    neighbours (:mod:`fgnav.imu_spikes`; 0: off).

    Gyro calibration (off by default): ``gyro_scale_sigma`` (dimensionless) and ``gyro_misalignment_sigma``
    (rad), 1-sigma priors of the scale factors and the six misalignments of eq. 9, estimated as random
    constants appended to the error state when > 0 (:mod:`fgnav.baselines.ekf.model`). They are seen through
    slews: in an attitude hold the bias states absorb them.
    """

    gravity_degree: int = 2
    gravity_psd: float = DEFAULT_GRAVITY_PSD
    gate_probability: float = 0.99999
    cov_step_s: float = 1.0
    output_step_s: float = 1.0
    use_pseudorange: bool = True
    use_pseudorange_rate: bool = True
    use_star: bool = True
    use_star_vectors: bool = False
    use_star_cov: bool = True
    pseudorange_sigma: float | None = None
    pseudorange_rate_sigma: float | None = None
    store_cov: bool = True
    light_time_block_s: float = 10.0
    empirical_accel_sigma: float | None = None
    empirical_accel_tau_s: float | None = None
    raim: bool = False
    raim_false_alarm: float = 1.0e-5
    raim_min_sats: int = 4
    clock_jumps: bool = False
    iterations: int = 1
    robust: str | None = None
    robust_k: float = 2.0
    imu_despike_sigma: float = 0.0
    star_lockout_reset_s: float = 0.0
    gyro_scale_sigma: float = 0.0
    gyro_misalignment_sigma: float = 0.0
    stream_window_s: float = 7200.0

    @property
    def block_gnss(self) -> bool:
        """True when a GNSS epoch is updated as one block (RAIM, IEKF or a robust loss) instead of row by row."""
        return self.raim or self.iterations > 1 or self.robust is not None


@dataclass
class EkfRobustOptions(EkfOptions):
    """The strongest set of the filter's options (methods ``ekf-robust``, ``ekf-robust-rts``; section
    ``[ekf_robust]``): RAIM/FDE, clock-jump handling and Huber-weighted updates; every other option as
    :class:`EkfOptions`.

    One iteration: relinearising does not pay on these measurements. The pseudorange's curvature error is
    |dr|^2 / (2 rho) (0.25 mm for a 100 m position error at 20,000 km); measured on the paper's orbit after a
    600 s GNSS and star outage, three iterations moved the positions by at most 3e-5 m and the velocities by
    7e-8 m/s against one, for 1.5 times the update time."""

    raim: bool = True
    clock_jumps: bool = True
    iterations: int = 1
    robust: str | None = "huber"
    imu_despike_sigma: float = 20.0
    star_lockout_reset_s: float = 60.0


def with_empirical_accel(options: EkfOptions, log) -> EkfOptions:
    """``options`` with ``empirical_accel_sigma`` / ``empirical_accel_tau_s`` derived where unset (None): the
    pooled J2000 sigma and 1/e time of the field beyond ``gravity_degree`` along the orbit predicted from the
    run log's initial estimate (:func:`fgnav.gravity_error.gravity_error_statistics`); set values are kept."""
    if options.empirical_accel_sigma is not None and options.empirical_accel_tau_s is not None:
        return options
    stats = gravity_error_statistics(log.epoch_gps_s, log.initial.r_eci, log.initial.v_eci, options.gravity_degree)
    return replace(options,
                   empirical_accel_sigma=stats.sigma if options.empirical_accel_sigma is None
                   else options.empirical_accel_sigma,
                   empirical_accel_tau_s=stats.tau_s if options.empirical_accel_tau_s is None
                   else options.empirical_accel_tau_s)


@dataclass
class FilterHistory:
    """What the filter stores at every epoch for the output and the RTS smoother (E epochs)."""

    t: np.ndarray
    k: np.ndarray
    r: np.ndarray
    v: np.ndarray
    q: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    cb: np.ndarray
    cd: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    phi: np.ndarray
    dx: np.ndarray
    ea: np.ndarray
    kg: np.ndarray | None = None
    state_order: str = model.STATE_ORDER
    scale_idx: slice | None = None
    misalignment_idx: slice | None = None
    monitor: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    star_coupling: str = "none"
    clock_jump_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clock_jump_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    star_reset_t: np.ndarray = field(default_factory=lambda: np.zeros(0))


class HistoryRecorder(FilterObserver):
    """Stores every epoch's nominal state, covariances, transition and correction (:class:`FilterHistory`);
    the gyro calibration K (E,3,3) only when the filter estimates it."""

    def __init__(self, t_imu: np.ndarray, epoch_k: np.ndarray, noise: model.NoiseModel):
        n, n_state = len(epoch_k), noise.n_state
        self.calibrated = noise.n_calibration > 0
        self.history = FilterHistory(
            t=t_imu[epoch_k].copy(), k=epoch_k, r=np.empty((n, 3)), v=np.empty((n, 3)), q=np.empty((n, 4)),
            bg=np.empty((n, 3)), ba=np.empty((n, 3)), cb=np.empty(n), cd=np.empty(n),
            P_prior=np.empty((n, n_state, n_state)), P_post=np.empty((n, n_state, n_state)),
            phi=np.empty((n, n_state, n_state)), dx=np.zeros((n, n_state)), ea=np.zeros((n, 3)),
            kg=np.zeros((n, 3, 3)) if self.calibrated else None,
            state_order=model.state_order(noise.empirical_sigma > 0, noise.scale_idx is not None,
                                          noise.misalignment_idx is not None),
            scale_idx=noise.scale_idx, misalignment_idx=noise.misalignment_idx)

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        h = self.history
        h.phi[e], h.P_prior[e], h.dx[e], h.P_post[e] = ekf.phi, ekf.P_prior, ekf.correction, ekf.P
        h.r[e], h.v[e], h.q[e], h.bg[e], h.ba[e] = ekf.r, ekf.v, ekf.q, ekf.bg, ekf.ba
        h.cb[e], h.cd[e], h.ea[e] = ekf.cb, ekf.cd, ekf.ea
        if self.calibrated:
            h.kg[e] = ekf.kg


class _RunMeasurements:
    """The measurements a run uses (per the options and what the log holds) and their sensor specs."""

    def __init__(self, log, options: EkfOptions, t_imu: np.ndarray, clock_jumps=None):
        from fgnav.frames import EarthOrientation

        self.options = options
        self.gnss = None
        if log.gnss is not None and len(log.gnss.t) and (options.use_pseudorange or options.use_pseudorange_rate):
            earth = EarthOrientation(log.epoch_gps_s, float(t_imu[0]) - 60.0, float(t_imu[-1]) + 60.0)
            spec = log.gnss.spec
            self.gnss = GnssMeasurements(log, earth, options.pseudorange_sigma or spec.pseudorange_sigma,
                                         options.pseudorange_rate_sigma or spec.pseudorange_rate_sigma,
                                         spec.lever_arm_b)
        self.vectors = None
        if options.use_star and options.use_star_vectors and log.star_vectors is not None and len(log.star_vectors):
            self.vectors = log.star_vectors
            self.vector_t, self.vector_bounds = log.star_vectors.frame_bounds()
            self.vector_var = log.star_vectors.sigma**2
        self.star = self.star_noise = self.star_cov = None
        if self.vectors is None and options.use_star and log.star is not None and len(log.star.t):
            self.star = log.star
            spec = log.star.spec
            self.star_noise = star_tracker_covariance_body(spec.q_bs, spec.sigma_cross, spec.sigma_roll)
            self.star_cov = log.star.cov if options.use_star_cov else None
        self.jump_at: dict[int, tuple[float, float]] = {}
        if self.gnss is not None and (options.clock_jumps or clock_jumps is not None):
            self.jump_at = self._clock_jumps(log, clock_jumps)
        self.applied_jumps: list[tuple[float, float]] = []
        self._last_gnss_t = -np.inf
        self.star_resets: list[float] = []
        self._star_gated_since: float | None = None

    def _star_lockout(self, ekf: ErrorStateEkf, record: MeasurementRecord, m: Measurement, t_s: float,
                      gates: dict[int, float]) -> MeasurementRecord:
        """The star frame's record, or, when every frame has been gated for ``star_lockout_reset_s``, the record
        of the same frame taken after widening the attitude covariance by its innovation nu nu^T."""
        if record.status != MeasStatus.GATED:
            self._star_gated_since = None
            return record
        if self._star_gated_since is None:
            self._star_gated_since = t_s
        reset_after = self.options.star_lockout_reset_s
        if not reset_after > 0 or t_s - self._star_gated_since < reset_after:
            return record
        nu = np.asarray(m.y, float) - m.H @ ekf.dx[m.cols]
        ekf.add_attitude_variance(np.outer(nu, nu))
        self.star_resets.append(t_s)
        self._star_gated_since = None
        return _apply(ekf, m, True, gates)

    def _clock_jumps(self, log, jumps) -> dict[int, tuple[float, float]]:
        """{GNSS epoch index: (jump, its sigma) (m)} of the jumps given (``t``, ``size_m``, optional
        ``sigma_m``) or detected in the log."""
        if jumps is None:
            from fgnav.gnss.clock_jumps import detect_clock_jumps

            g = log.gnss
            jumps = detect_clock_jumps(g.t, g.prn, g.pseudorange, g.pseudorange_rate)
        t_u = self.gnss.t_unique
        sizes = np.asarray(jumps.size_m, float)
        sigmas = np.asarray(getattr(jumps, "sigma_m", np.zeros(len(sizes))), float)
        out: dict[int, tuple[float, float]] = {}
        for t, size, sigma in zip(np.asarray(jumps.t, float), sizes, sigmas, strict=True):
            gi = int(np.clip(np.searchsorted(t_u, t), 0, len(t_u) - 1))
            if abs(t_u[gi] - t) < 1e-6:
                out[gi] = (float(size), float(sigma))
        return out

    @property
    def kinds(self) -> tuple[MeasKind, ...]:
        """Kinds counted in the estimate's attributes."""
        base = (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE, MeasKind.STAR)
        return base + ((MeasKind.STAR_VECTOR,) if self.vectors is not None else ())

    @property
    def star_coupling(self) -> str:
        """How the star tracker entered the filter: star_vectors, quaternion_cov, quaternion or none."""
        if self.vectors is not None:
            return "star_vectors"
        if self.star is not None:
            return "quaternion_cov" if self.star_cov is not None else "quaternion"
        return "none"

    def schedule(self, t_imu: np.ndarray, dt: float, k_offset: int = 0) -> EpochSchedule:
        none = np.zeros(0)
        return schedule_epochs(t_imu, dt, self.gnss.t_unique if self.gnss is not None else none,
                               self.star.t if self.star is not None else none,
                               self.vector_t if self.vectors is not None else none,
                               self.options.output_step_s, self.options.cov_step_s, k_offset)

    def carry_over(self, previous: _RunMeasurements) -> None:
        """Continue the online state of the previous window's measurements: the last GNSS time (the clock-jump
        gap test), the star-lockout clock, and the jumps and resets applied so far."""
        self._last_gnss_t = previous._last_gnss_t
        self._star_gated_since = previous._star_gated_since
        self.applied_jumps = previous.applied_jumps
        self.star_resets = previous.star_resets

    def records(self, ekf: ErrorStateEkf, schedule: EpochSchedule, gates: dict[int, float]):
        """Update the filter with the measurements of its current epoch in update order (GNSS, star, star
        vectors) and yield their monitor records; rows excluded by the options are still monitored (UNUSED).

        A receiver clock jump at a GNSS epoch is added to the clock bias first, with the variance of its size:
        the detector's standard error (``sigma_m``, the scatter of the satellites' differences over sqrt(n)),
        floored at one satellite's difference noise sqrt(2) sigma_rho (the scatter of a few satellites can
        understate it); the epoch's own pseudoranges then estimate the rest. With ``clock_jumps``, the first
        epoch after more than ``_JUMP_GAP_S`` without GNSS (which the log's detector does not test) is tested on
        its innovations instead (:func:`fgnav.baselines.ekf.robust_update.innovation_clock_jump`)."""
        k, opts = ekf.k, self.options
        for gi in schedule.gnss_at.get(k, ()):
            t_gi = float(self.gnss.t_unique[gi])
            jump = self.jump_at.get(gi)
            if jump is None and opts.clock_jumps and not t_gi - self._last_gnss_t <= _JUMP_GAP_S:
                jump = innovation_clock_jump(ekf, self.gnss, gi, opts.light_time_block_s)
            self._last_gnss_t = t_gi
            if jump is not None:
                size, sigma = jump
                ekf.add_clock_step(size, max(sigma * sigma, 2.0 * self.gnss.var_rho))
                self.applied_jumps.append((t_gi, size))
            if opts.block_gnss:
                yield from gnss_block_update(ekf, self.gnss, gi, opts, gates[1])
                continue
            yield _gnss_scalar_updates(ekf, self.gnss, gi, opts, gates[1])
        for si in schedule.star_at.get(k, ()):
            noise = self.star_noise if self.star_cov is None else self.star_cov[si]
            t_s, q_s = self.star.t[si], self.star.q_ib[si]
            m = star_quaternion(ekf, t_s, q_s, noise)
            if opts.iterations > 1 and np.all(np.isfinite(m.y)):
                record = iterated_star_update(ekf, m, lambda state, t_s=t_s, q_s=q_s, noise=noise:
                                              star_quaternion(state, t_s, q_s, noise), opts.iterations, gates[3])
            else:
                record = _apply(ekf, m, True, gates)
            yield self._star_lockout(ekf, record, m, float(t_s), gates)
        vec = self.vectors
        for vi in schedule.vectors_at.get(k, ()):
            rows = slice(self.vector_bounds[vi], self.vector_bounds[vi + 1])
            for m in star_directions(ekf, self.vector_t[vi], vec.catalog[rows], vec.body[rows],
                                     self.vector_var[rows], vec.hip[rows]):
                yield _apply(ekf, m, True, gates)


_GNSS_KINDS = (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE)


def _gnss_scalar_updates(ekf: ErrorStateEkf, gnss: GnssMeasurements, gi: int, options: EkfOptions,
                         gate: float) -> MeasurementBlock:
    """Receive epoch ``gi`` as scalar gated updates, each pseudorange then each pseudorange rate, in one call of
    :meth:`ErrorStateEkf.update_rows`; the monitor rows in that order (UNUSED: option off or non-finite), as one
    block."""
    rows = gnss_rows(ekf, gnss, gi, options.light_time_block_s)
    m = len(rows.prn)
    y = np.concatenate([rows.y_rho, rows.y_rate])
    usable = np.isfinite(y)
    if not options.use_pseudorange:
        usable[:m] = False
    if not options.use_pseudorange_rate:
        usable[m:] = False
    variance = _per_row((gnss.var_rho, gnss.var_rate), float, m)
    H = rows.H
    if usable.all():
        status, nis, innovation = ekf.update_rows(y, H, variance, gate)
    else:
        result = ekf.update_rows(y[usable], H[usable], variance[usable], gate)
        status = np.full(2 * m, int(MeasStatus.UNUSED))
        nis = np.full(2 * m, np.nan)
        innovation = np.full(2 * m, np.nan)
        status[usable], nis[usable], innovation[usable] = result
    status = np.asarray(status)
    prn = np.asarray(rows.prn, np.int32)
    return MeasurementBlock(float(rows.t), _per_row(_GNSS_KINDS, np.int8, m), np.concatenate((prn, prn)), status,
                            np.asarray(nis, float), np.asarray(innovation, float),
                            (status == int(MeasStatus.USED)).astype(float))


@functools.lru_cache(maxsize=64)
def _per_row(values: tuple, dtype, m: int) -> np.ndarray:
    """``values`` (one per row kind) repeated for an epoch's m pseudorange then m rate rows (read only)."""
    out = np.repeat(np.array(values, dtype), m)
    out.flags.writeable = False
    return out


def _apply(ekf: ErrorStateEkf, meas: Measurement, use: bool, gates: dict[int, float]) -> MeasurementRecord:
    """The filter's update with the gate for the measurement's dimension; unused rows (option off,
    non-finite value) are recorded with NaN NIS and weight 0."""
    if not use or not np.all(np.isfinite(meas.y)):
        return MeasurementRecord(meas.meta, MeasStatus.UNUSED, np.nan, np.nan, 0.0)
    status, nis, nu = ekf.update(meas.y, meas.H, meas.R, gates[np.size(meas.y)], meas.cols)
    residual = nu if np.ndim(nu) == 0 else math.sqrt(float(nu @ nu))
    return MeasurementRecord(meas.meta, status, nis, residual, 1.0 if status == MeasStatus.USED else 0.0)


def _imu_grid(log) -> float:
    """The IMU step (s), checked uniform."""
    if log.imu is None or len(log.imu.t) < 2:
        raise FgnavInputError(f"{log.path}: the EKF needs '/imu' samples (none found)")
    dt_all = np.diff(log.imu.t)
    dt = float(np.median(dt_all))
    if np.max(np.abs(dt_all - dt)) > 1e-6 * dt:
        k = int(np.argmax(np.abs(dt_all - dt)))
        raise FgnavInputError(f"{log.path}: '/imu/t' is not uniformly sampled (step {dt_all[k]!r} s at row {k})")
    return dt


class FilterLoop:
    """The filter over a run, window by window (one window: the whole log, :func:`run_filter`).

    A window is a run log read for [t_a, t_b) (``fgnav.runlog.read_runlog(..., window=...)``) whose IMU samples
    start at or before the filter's current sample; :meth:`run_window` runs the epochs of the run's schedule
    with IMU index in [first, stop) of that window and the measurements mapped to them. What the filter carries
    between windows (state, covariance, the online clock-jump, star-lockout and GNSS-gap state) stays in this
    object, so a run in windows follows the same epochs, measurements and arithmetic as the whole run (the
    light-time blocks of ``light_time_block_s`` restart at a window's first GNSS epoch: < 1e-5 m)."""

    def __init__(self, log, options: EkfOptions, clock_jumps=None, observers: tuple[FilterObserver, ...] = ()):
        from fgnav.gravity import EstimatorGravity

        self.dt = _imu_grid(log)
        imu = log.imu
        self.options = options = with_empirical_accel(options, log)
        self.noise = model.noise_psd(imu.spec, log.gnss.spec if log.gnss is not None else None, self.dt,
                                     options.gravity_psd, options.empirical_accel_sigma, options.empirical_accel_tau_s,
                                     options.gyro_scale_sigma, options.gyro_misalignment_sigma)
        self.gravity = EstimatorGravity(log.epoch_gps_s, degree=options.gravity_degree)
        self.gates = {dof: float(chi2.ppf(options.gate_probability, dof)) for dof in (1, 2, 3)}
        self.clock_jumps = clock_jumps
        self.observers = observers
        self.ekf: ErrorStateEkf | None = None
        self.meas: _RunMeasurements | None = None
        self.counts: dict[str, int] = {}

    def _imu(self, imu) -> tuple[np.ndarray, np.ndarray]:
        gyro, accel, opts = imu.gyro, imu.accel, self.options
        if opts.imu_despike_sigma > 0:
            gyro = despike(gyro, imu.spec.gyro_noise_sigma, opts.imu_despike_sigma)[0]
            accel = despike(accel, imu.spec.accel_noise_sigma, opts.imu_despike_sigma, imu.spec.accel_resolution)[0]
        return gyro, accel

    def run_window(self, log, first: int = 0, stop: int | None = None, k_offset: int = 0, imu_from: int = 0,
                   bar: FilterObserver | None = None) -> tuple[FilterHistory, MonitorArrays]:
        """Run the epochs with IMU index in [first, stop) of the window's samples (``stop`` None: through the last
        sample). The window's samples are ``log.imu``'s from ``imu_from`` on (the samples before it only serve
        the despiking of the first ones); ``k_offset`` is the run's index of sample ``imu_from``. After the first
        window, the samples must start at the filter's current sample."""
        imu = log.imu
        gyro, accel = self._imu(imu)
        t_imu, gyro, accel = imu.t[imu_from:], gyro[imu_from:], accel[imu_from:]
        stop = len(t_imu) if stop is None else stop
        if self.ekf is None:
            self.ekf = ErrorStateEkf(log.initial, t_imu, gyro, accel, self.dt, self.gravity, self.noise)
        else:
            self.ekf.rebase(t_imu, gyro, accel, 0)
        meas = _RunMeasurements(log, self.options, t_imu, self.clock_jumps)
        if self.meas is not None:
            meas.carry_over(self.meas)
        self.meas = meas
        schedule = meas.schedule(t_imu, self.dt, k_offset)
        epochs = schedule.k[(schedule.k >= first) & (schedule.k < stop)]
        history, monitor = HistoryRecorder(t_imu, epochs, self.noise), MonitorArrays(meas.kinds)
        watchers = (history, monitor, *((bar,) if bar is not None else ()), *self.observers)
        ekf, gates = self.ekf, self.gates
        ekf.plan_spans(epochs)
        for e, k in enumerate(epochs):
            ekf.predict(int(k))
            for record in meas.records(ekf, schedule, gates):
                if type(record) is MeasurementBlock:
                    for w in watchers:
                        w.on_measurements(record)
                else:
                    for w in watchers:
                        w.on_measurement(record)
            ekf.feedback()
            for w in watchers:
                w.on_epoch(e, ekf)
        hist = history.history
        for key, value in monitor.counts.items():
            self.counts[key] = self.counts.get(key, 0) + value
        hist.counts, hist.monitor, hist.star_coupling = monitor.counts, monitor.arrays(), meas.star_coupling
        return hist, monitor

    def finish(self, hist: FilterHistory) -> FilterHistory:
        """``hist`` with the run's counts and its applied clock jumps and star resets (after the last window)."""
        meas = self.meas
        hist.counts = dict(self.counts)
        jumps = np.array(meas.applied_jumps, float).reshape(-1, 2)
        hist.clock_jump_t, hist.clock_jump_m = jumps[:, 0], jumps[:, 1]
        hist.star_reset_t = np.asarray(meas.star_resets, float)
        return hist


def run_filter(log, options: EkfOptions, progress: bool = False,
               observers: tuple[FilterObserver, ...] = (), clock_jumps=None) -> FilterHistory:
    """Run the EKF over a read run log (:class:`fgnav.runlog.RunLog`); returns the epoch history.

    ``observers`` see every measurement and epoch (e.g. :class:`fgnav.baselines.ekf.observers.LiveView`); the
    caller closes them. ``clock_jumps``: receiver clock jumps to apply (``t``, ``size_m``, as
    :class:`fgnav.gnss.clock_jumps.ClockJumps`) instead of those detected with ``options.clock_jumps``."""
    loop = FilterLoop(log, options, clock_jumps, observers)
    t = log.imu.t
    bar = ProgressBar(t[0], t[-1], len(t)) if progress else None
    try:
        hist, _ = loop.run_window(log, bar=bar)
    finally:
        if bar is not None:
            bar.close()
    return loop.finish(hist)
