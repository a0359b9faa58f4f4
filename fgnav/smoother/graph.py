"""Run log -> smoother problem: keyframes, associated measurements, initial guess and factor construction.

A :class:`Problem` binds a run log to :class:`SmootherOptions`: the IMU on its keyframe segments, the
measurements at their keyframes (``fgnav.smoother.association``), the GNSS and gravity models, and the
builders of every factor from a :class:`fgnav.smoother.state.State` (everything that depends on the
estimate, gravity along the path, satellite light time, pseudorange-rate line of sight, is rebuilt from a
State). Without GNSS the graph carries no receiver clock (its variables, priors and transitions).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import gtsam
import numpy as np

from fgnav.attitude import quat_to_rotmat
from fgnav.errors import FgnavInputError
from fgnav.imu_spikes import despike
from fgnav.smoother.association import (
    KeyframeGrid,
    associate_gnss,
    associate_star,
    associate_star_vectors,
    gyro_transport,
)
from fgnav.smoother.factors import (
    C_LIGHT,
    B,
    C,
    D,
    G,
    V,
    X,
    gravity_tie_factors,
    process_factor,
    zero_linpoint,
)
from fgnav.smoother.measurement_factors import (
    pseudorange_factors,
    pseudorange_rate_factor_blocks,
    robust_noise,
    star_attitude_factors,
    star_direction_factors,
)
from fgnav.smoother.options import SmootherOptions, with_gravity_error
from fgnav.smoother.preintegration import (
    ImuNoise,
    KeyframePath,
    gravity_inputs,
    hermite_midpoints,
    preintegrate,
    preintegrate_interval,
    segment_imu,
)
from fgnav.smoother.state import State

__all__ = ["SmootherOptions", "State", "Problem", "GnssModel", "remove_clock_jumps"]

JUMP_SIGMA_FACTOR = 3.0  # clock-jump size uncertainty inflation in the jump interval's clock transition


def remove_clock_jumps(rows, threshold_m: float):
    """GNSS rows with the detected receiver clock jumps (``fgnav.gnss.clock_jumps``) taken out of the
    pseudoranges, rho - sum of the jumps up to t, and the jumps; the rows themselves when none is found."""
    from fgnav.gnss.clock_jumps import detect_clock_jumps

    ok = np.isfinite(rows.pseudorange)
    jumps = detect_clock_jumps(rows.t[ok], rows.prn[ok], rows.pseudorange[ok], rows.pseudorange_rate[ok],
                               threshold_m=threshold_m)
    if not len(jumps):
        return rows, jumps
    rho = rows.pseudorange - jumps.cumulative_at(rows.t)
    rho.flags.writeable = False
    return dataclasses.replace(rows, pseudorange=rho), jumps


class GnssModel:
    """The shared inertial pseudorange model (fgnav.gnss.geometry) bound to one run's ephemeris."""

    def __init__(self, runlog, earth) -> None:
        from fgnav.gnss import geometry
        from fgnav.gnss.ephemeris import BroadcastEphemeris

        if runlog.ephemeris is None:
            raise FgnavInputError(f"{runlog.path}: /gnss/ephemeris is missing; the smoother needs it")
        self._geometry = geometry
        self.source = BroadcastEphemeris.from_datasets(runlog.ephemeris)
        self.earth = earth
        self.epoch_gps_s = runlog.epoch_gps_s

    def states(self, t_rx: np.ndarray, prn: np.ndarray, r_rx_eci: np.ndarray):
        """TransmitStates at receive times t_rx for receiver positions r_rx_eci (M,3)."""
        return self._geometry.transmit_states_eci(self.source, self.earth, self.epoch_gps_s, t_rx, prn, r_rx_eci)

    def starts(self, t_rx: np.ndarray, prn: np.ndarray):
        """The receiver-independent part of :meth:`states` (``fgnav.gnss.geometry.satellite_starts``)."""
        return self._geometry.satellite_starts(self.source, self.earth, self.epoch_gps_s, t_rx, prn)

    def states_from_starts(self, starts, r_rx_eci: np.ndarray):
        """TransmitStates of the rows of ``starts`` for receiver positions r_rx_eci (M,3): :meth:`states`."""
        return self._geometry.light_time_from_starts(starts, r_rx_eci)

    def predict(self, r_rx, v_rx, clock_bias_m, clock_drift_mps, sats):
        """Predicted pseudorange (m) and rate (m/s)."""
        rho, rate, _ = self._geometry.predict_pseudorange(r_rx, v_rx, clock_bias_m, clock_drift_mps, sats)
        return np.asarray(rho), np.asarray(rate)

    def rate_and_velocity_jacobian(self, r_rx, v_rx, clock_bias_m, clock_drift_mps, sats):
        """Predicted pseudorange rate (m/s) and its exact d rate / d v_rx (M,3)."""
        _, rate, los = self._geometry.predict_pseudorange(r_rx, v_rx, clock_bias_m, clock_drift_mps, sats)
        return np.asarray(rate), self._geometry.pseudorange_rate_velocity_jacobian(los, sats)


def group_medians(group: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of ``group`` (ascending) and the median of ``x`` over each, in one sort: within a
    group of n sorted values the median is the mean of those at n // 2 and (n - 1) // 2."""
    order = np.lexsort((x, group))
    g, xs = group[order], x[order]
    uniq, start, count = np.unique(g, return_index=True, return_counts=True)
    return uniq, 0.5 * (xs[start + count // 2] + xs[start + (count - 1) // 2])


def _used_rows(used: np.ndarray, select: np.ndarray | None, rows: np.ndarray | None) -> np.ndarray:
    """Ascending indices of the used rows among all (``select`` None and ``rows`` None), the mask ``select``, or
    the indices ``rows``."""
    if rows is not None:
        rows = np.sort(np.asarray(rows, dtype=int))
        return rows[used[rows]]
    return np.flatnonzero(used if select is None else (used & select))


@dataclass
class Problem:
    """A run log bound to smoother options: keyframes, IMU segments, associated measurements, models."""

    runlog: object
    options: SmootherOptions
    gravity: object = None
    #: the pseudorange model (:class:`GnssModel` by default): ``states``, ``predict`` and
    #: ``rate_and_velocity_jacobian`` (and optionally ``starts`` with ``states_from_starts``, see
    #: :meth:`row_transmit_states`)
    gnss_model: object = None
    earth: object = None
    #: the IMU read from the file window by window (:mod:`fgnav.smoother.imu_stream`; ``runlog.imu`` then holds
    #: the specification only); None: ``runlog.imu`` holds every sample
    imu_stream: object = None
    t_key: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        log = self.runlog
        stream = self.imu_stream
        if log.imu is None or (stream is None and len(log.imu.t) < 2):
            raise FgnavInputError(f"{log.path}: /imu is missing or empty; the smoother needs an IMU")
        self.options = opt = with_gravity_error(self.options, log)
        imu = log.imu
        if stream is None:
            self.t_imu = np.asarray(imu.t, dtype=float)
            self.gyro = np.asarray(imu.gyro, dtype=float)
            self.accel = np.asarray(imu.accel, dtype=float)
            if opt.imu_despike_sigma > 0:
                self.gyro = despike(self.gyro, imu.spec.gyro_noise_sigma, opt.imu_despike_sigma)[0]
                self.accel = despike(self.accel, imu.spec.accel_noise_sigma, opt.imu_despike_sigma,
                                     imu.spec.accel_resolution)[0]
            span = self.t_imu
        else:
            self.t_imu = None
            span = np.array([stream.t_first, stream.t_last])
        self.grid = KeyframeGrid.over(span, opt.keyframe_interval_s, str(log.path))
        self.t_key = self.grid.t
        self.seg = segment_imu(self.t_imu, self.t_key) if stream is None else None
        spec = imu.spec
        self.noise = ImuNoise.from_sample_sigmas(
            float(spec.gyro_noise_sigma), float(spec.accel_noise_sigma), float(spec.rate_hz),
            float(spec.accel_resolution), opt.accel_extra_psd,
        )
        self.gyro_bias_sigma = float(spec.gyro_bias_sigma)
        self.gyro_bias_tau = float(spec.gyro_bias_tau_s)
        self.accel_bias_sigma = float(spec.accel_bias_sigma)
        self.accel_bias_tau = float(spec.accel_bias_tau_s)
        if self.gravity is None:
            from fgnav.gravity import EstimatorGravity

            self.gravity = EstimatorGravity(log.epoch_gps_s, degree=opt.gravity_degree)
        self.gnss = associate_gnss(log.gnss, self.grid)
        self.clock_jumps = None
        if self.gnss is not None and opt.clock_jumps:
            self.gnss, self.clock_jumps = remove_clock_jumps(self.gnss, opt.clock_jump_threshold_m)
        self._jump_intervals = self._clock_jump_intervals()
        #: GNSS rows whose pseudorange rate is left out (a satellite whose pseudorange the robust solve rejected
        #: at that epoch: a failing satellite clock's ramp is in its rate too), set by the batch GNC pass
        self.rate_excluded = None if self.gnss is None else np.zeros(len(self.gnss), dtype=bool)
        #: GNSS rows whose pseudorange an online gate left out of the graph (the incremental smoothers'
        #: ``reject_sigma``); reported GATED by the monitor
        self.pseudorange_gated = None if self.gnss is None else np.zeros(len(self.gnss), dtype=bool)
        if self.gnss is not None:
            if self.gnss_model is None:
                if self.earth is None:
                    from fgnav.frames import EarthOrientation

                    self.earth = EarthOrientation(log.epoch_gps_s, float(self.t_key[0]) - 1.0,
                                                  float(self.t_key[-1]) + 1.0)
                self.gnss_model = GnssModel(log, self.earth)
            self.rot_itrf_j2000_key = np.asarray(self.gnss_model.earth.r_itrf_to_j2000(self.t_key))
        max_off = opt.star_max_offset_s
        max_off = 0.5 * opt.keyframe_interval_s + 1e-9 if max_off is None else max_off
        bias0 = np.asarray(log.initial.gyro_bias, dtype=float)
        self._scan = None
        if stream is None:
            transport = functools.partial(gyro_transport, self.gyro, self.seg, self.t_key, bias0)
        else:
            times = [self.t_key] + [x.t for x in (log.star, log.star_vectors) if x is not None]
            self._scan = stream.scan(self.t_key, np.unique(np.concatenate(times)), log.initial, self.gravity)
            transport = functools.partial(self._scan.transport, self.t_key, bias0)
            self.ensure_imu(0, 1)
        self.star_vectors = associate_star_vectors(
            log.star_vectors, self.grid, max_off, transport, opt.star_gate_probability,
        ) if opt.use_star_vectors else None
        self.star = None if self.star_vectors is not None else associate_star(
            log.star, self.grid, max_off, transport, opt.use_star_cov,
            opt.star_gate_probability if opt.star_screen else None,
            float(np.max(np.asarray(log.initial.sigma_gyro_bias, dtype=float))))
        self._zero = None
        self._sat_starts = None  # fgnav.gnss.geometry.SatelliteStarts of every GNSS row, at the first need
        self._process: dict[float, tuple] = {}  # interval length -> (keys, blocks) of the 0 -> 1 factor

    def ensure_imu(self, k_lo: int, k_hi: int) -> None:
        """Hold the IMU samples of keyframe intervals [k_lo, k_hi) in ``gyro``, ``accel`` and ``seg`` (a no-op
        when every sample is held; with ``imu_stream``, loads the window from the file when needed)."""
        stream = self.imu_stream
        if stream is not None:
            stream.ensure(k_lo, k_hi)
            self.gyro, self.accel, self.seg = stream.gyro, stream.accel, stream.seg

    def _clock_jump_intervals(self) -> dict[int, float]:
        """Interval k (keyframes k -> k+1) holding each detected clock jump -> the jump's 1-sigma (m)."""
        cj = self.clock_jumps
        if cj is None or not len(cj):
            return {}
        k = np.clip(np.searchsorted(self.t_key, cj.t - 1e-9), 1, len(self.t_key) - 1) - 1
        out: dict[int, float] = {}
        for ki, sig in zip(k, cj.sigma_m, strict=True):
            out[int(ki)] = float(np.hypot(out.get(int(ki), 0.0), sig))
        return out

    def clock_jump_offset_m(self, t: np.ndarray) -> np.ndarray:
        """Sum of the detected receiver clock jumps up to each time t (m): what the output clock gets back."""
        t = np.asarray(t, dtype=float)
        return np.zeros(t.shape) if self.clock_jumps is None else self.clock_jumps.cumulative_at(t)

    @property
    def has_clock(self) -> bool:
        """The receiver clock is in the graph (only with GNSS rows: unobservable and unused otherwise)."""
        return self.gnss is not None

    @functools.cached_property
    def gnss_used(self) -> np.ndarray:
        """Indices of the GNSS rows in the graph (empty without GNSS; read only: the association fixes the used
        flags when the problem is built, and the incremental smoothers ask for them at every epoch)."""
        used = np.zeros(0, dtype=int) if self.gnss is None else np.flatnonzero(self.gnss.used)
        used.flags.writeable = False
        return used

    # ---- initial guess --------------------------------------------------------------------------
    def initial_state(self) -> State:
        """Strapdown propagation from /initial through the whole run (``fgnav.ins.propagate``, the shared
        mechanization, vectorised) sampled at the keyframes; receiver clock from /initial, replaced at GNSS
        epochs by a single-epoch least-squares clock. The outer iterations then rebuild everything on the
        solved estimate, so this only has to be close enough for LM to converge."""
        from fgnav import ins

        ini = self.runlog.initial
        n_key = len(self.t_key)
        if self._scan is not None:  # the same strapdown, run window by window over the file
            r, v, q = self._scan.r, self._scan.v, self._scan.q
        else:
            dt = float(np.median(np.diff(self.t_imu)))
            traj = ins.propagate(ins.InsState(np.ravel(ini.r_eci), np.ravel(ini.v_eci), np.ravel(ini.q_ib)),
                                 self.gyro, self.accel, dt, self.gravity, gyro_bias=np.ravel(ini.gyro_bias),
                                 accel_bias=np.ravel(ini.accel_bias), block=ins.GUESS_BLOCK)
            t_samples = self.t_imu[0] + dt * np.arange(len(traj))
            r = np.stack([np.interp(self.t_key, t_samples, traj.r_eci[:, i]) for i in range(3)], axis=1)
            v = np.stack([np.interp(self.t_key, t_samples, traj.v_eci[:, i]) for i in range(3)], axis=1)
            near = np.clip(np.searchsorted(t_samples, self.t_key - 0.5 * dt), 0, len(traj) - 1)
            q = traj.q_ib[near]
        path = KeyframePath(
            t=self.t_key.copy(), r=r, v=v, rot=quat_to_rotmat(q),
            gyro_bias=np.tile(np.ravel(ini.gyro_bias), (n_key, 1)),
            accel_bias=np.tile(np.ravel(ini.accel_bias), (n_key, 1)),
        )
        state = State(path, None, None)
        if self.has_clock:
            clock_m = float(ini.clock_bias) + float(ini.clock_drift) * (self.t_key - self.t_key[0])
            state.clock_bias_s = clock_m / C_LIGHT
            state.clock_drift = np.full(n_key, float(ini.clock_drift) / C_LIGHT)
        if self.options.gravity_variables:
            state.gravity = self.gravity_model(state)[0]
        used = self.gnss_used
        if len(used):
            keys = self.gnss.k[used]
            rho_pred, _ = self.gnss_model.predict(path.r[keys], path.v[keys], np.zeros(len(used)),
                                                  np.zeros(len(used)), self.sat_states(state))
            uniq, med = group_medians(keys, self.gnss.pseudorange[used] - rho_pred)
            state.clock_bias_s = np.interp(np.arange(n_key), uniq, med) / C_LIGHT
        return state

    # ---- estimate-dependent pieces ---------------------------------------------------------------
    def antenna_positions(self, state: State, k: np.ndarray) -> np.ndarray:
        """GNSS antenna positions r + R_ib l (J2000, m) at keyframes k."""
        return state.path.r[k] + np.einsum("nij,j->ni", state.path.rot[k], self.gnss.lever_arm_b)

    def sat_states(self, state: State, rows: np.ndarray | None = None):
        """Transmit states of the GNSS rows ``rows`` (default: every used row) for ``state``'s antenna."""
        rows = self.gnss_used if rows is None else rows
        return self.row_transmit_states(rows, self.antenna_positions(state, self.gnss.k[rows]))

    def row_transmit_states(self, rows: np.ndarray, r_ant: np.ndarray):
        """Transmit states of the GNSS rows ``rows`` (indices into ``gnss``) for antenna positions r_ant (M,3).
        The satellites at t_rx - 75 ms (ephemeris, Earth orientation) are evaluated once for every row of the
        run, at the first call; each call then solves only the light time (bit for bit the same). A model
        with ``states`` alone (another light-time model) is called on the rows each time."""
        model = self.gnss_model
        if not hasattr(model, "starts"):
            return model.states(self.gnss.t[rows], self.gnss.prn[rows], r_ant)
        if self._sat_starts is None:
            self._sat_starts = model.starts(self.gnss.t, self.gnss.prn)
        return model.states_from_starts(self._sat_starts.subset(rows), r_ant)

    def imu_factor(self, k: int, pim: gtsam.PreintegratedImuMeasurements):
        """The IMU factor of interval k (with the interval's gravity variable if enabled)."""
        if self.options.gravity_variables:
            return gtsam.ImuFactorWithGravityVector(X(k), V(k), X(k + 1), V(k + 1), B(k), G(k), pim)
        return gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), pim)

    def interval_imu_factor(self, state: State, k: int):
        """The IMU factor of interval k alone, with gravity along keyframes k and k+1 of ``state``."""
        self.ensure_imu(int(k), int(k) + 1)
        pim = preintegrate_interval(self.gyro, self.accel, self.seg, state.path, k, self.gravity, self.noise,
                                    state.bias[k], self.options.gravity_mode)
        return self.imu_factor(int(k), pim)

    def imu_factors(self, state: State, intervals=None) -> list:
        """IMU factor per keyframe interval with gravity along ``state`` (see preintegration)."""
        if intervals is None:
            intervals = range(len(self.t_key) - 1)
        if self.imu_stream is not None or len(intervals) < 0.2 * (len(self.t_key) - 1):
            return [self.interval_imu_factor(state, k) for k in intervals]
        g_nav, dg_body = gravity_inputs(state.path, self.seg, self.gravity, self.options.gravity_mode)
        pims = preintegrate(self.gyro, self.accel, self.seg, g_nav, dg_body, self.noise, state.bias, intervals)
        return [self.imu_factor(k, pim) for k, pim in zip(intervals, pims, strict=True)]

    def gravity_model(self, state: State, intervals=None) -> tuple[np.ndarray, np.ndarray]:
        """Model gravity (n,3) and gradient (n,3,3) at the Hermite midpoints of the intervals of ``state``."""
        ks = np.arange(len(self.t_key) - 1) if intervals is None else np.asarray(intervals)
        r_mid = hermite_midpoints(state.path, ks)
        if len(r_mid) <= 4:
            # the incremental smoothers ask for one or two intervals per keyframe: the gravity model's
            # single-point path is ~15x faster than its vectorised one there
            parts = [self.gravity.accel_and_gradient(r) for r in r_mid]
            return (np.array([p[0] for p in parts], dtype=float).reshape(-1, 3),
                    np.array([p[1] for p in parts], dtype=float).reshape(-1, 3, 3))
        g, grad = self.gravity.accel_and_gradient(r_mid)
        return np.asarray(g).reshape(-1, 3), np.asarray(grad).reshape(-1, 3, 3)

    def gravity_factors(self, state: State, linpoint: gtsam.Values, intervals=None,
                        model: tuple[np.ndarray, np.ndarray] | None = None) -> list:
        """Gravity tie factors (``factors.gravity_tie_factors``) of the intervals, linearised at ``state``
        (``linpoint`` the same state as Values; ``model`` the model gravity/gradient of all intervals)."""
        n_int = len(self.t_key) - 1
        ks = np.arange(n_int) if intervals is None else np.asarray(intervals, dtype=int)
        if model is None:
            need = np.unique(np.concatenate([np.maximum(ks - 1, 0), ks]))
            g_need, grad_need = self.gravity_model(state, need)
            g_model = np.zeros((n_int, 3))
            grad = np.zeros((n_int, 3, 3))
            g_model[need], grad[need] = g_need, grad_need
        else:
            g_model, grad = model
        opt = self.options
        phi = float(np.exp(-opt.keyframe_interval_s / opt.gravity_error_tau_s))
        return gravity_tie_factors(ks, state.gravity, g_model, grad, state.path.rot, opt.gravity_error_sigma, phi,
                                   linpoint)

    def gnss_factors(self, state: State, sats=None, rows: np.ndarray | None = None,
                     linpoint: gtsam.Values | None = None) -> tuple[list, np.ndarray]:
        """Pseudorange (and rate) factors of the used measurements; returns (factors, keyframe of each).

        ``rows`` (indices into the used measurements) restricts to a subset (incremental smoothers);
        ``sats`` are then the transmit states of those rows only."""
        idx = self.gnss_used
        if rows is not None:
            idx = idx[rows]
        if len(idx) == 0:
            return [], np.zeros(0, dtype=int)
        g = self.gnss
        k_all = g.k[idx]
        if sats is None:
            sats = self.sat_states(state, idx)
        opt = self.options
        noise = robust_noise(gtsam.noiseModel.Isotropic.Sigma(1, g.pseudorange_sigma), opt.robust, opt.robust_k)
        out = pseudorange_factors(k_all, g.pseudorange[idx], sats, self.rot_itrf_j2000_key, g.lever_arm_b, noise)
        keys = list(k_all)
        if opt.use_pseudorange_rate:
            rates = np.where(self.rate_excluded[idx], np.nan, g.pseudorange_rate[idx])
            finite = np.flatnonzero(np.isfinite(rates))
            if len(finite):
                # the rate is linear in v for a fixed line of sight: the model's slope is exact
                rate, h_v = self.gnss_model.rate_and_velocity_jacobian(
                    state.path.r[k_all], state.path.v[k_all], state.clock_bias_s[k_all] * C_LIGHT,
                    state.clock_drift[k_all] * C_LIGHT, sats)
                resid = rates - rate
                if linpoint is None:
                    linpoint = gtsam.Values()
                    for k in np.unique(k_all[finite]):
                        linpoint.insert(V(int(k)), vector=state.path.v[k])
                        linpoint.insert(D(int(k)), c=float(state.clock_drift[k]))
                factors, rate_keys = pseudorange_rate_factor_blocks(k_all[finite], resid[finite], h_v[finite],
                                                                    g.pseudorange_rate_sigma, linpoint)
                out += factors
                keys += rate_keys
        return out, np.asarray(keys, dtype=int)

    def star_factors(self, select: np.ndarray | None = None, rows: np.ndarray | None = None) -> tuple[list, np.ndarray]:
        """Star-tracker rotation priors (transported to their keyframes) of the used rows (and ``select``, a mask of
        every row, or ``rows``, the indices of some: the incremental smoothers' keyframe)."""
        s = self.star
        if s is None:
            return [], np.zeros(0, dtype=int)
        idx = _used_rows(s.used, select, rows)
        opt = self.options
        return star_attitude_factors(s, idx, opt.star_robust, opt.star_robust_k), s.k[idx]

    def star_vector_factors(self, select: np.ndarray | None = None,
                            rows: np.ndarray | None = None) -> tuple[list, np.ndarray]:
        """One ``AttitudeFactorPose3`` per used star direction (and ``select`` or ``rows``, as
        :meth:`star_factors`) on the pose of its keyframe."""
        s = self.star_vectors
        if s is None:
            return [], np.zeros(0, dtype=int)
        idx = _used_rows(s.used, select, rows)
        opt = self.options
        return star_direction_factors(s, idx, opt.star_robust, opt.star_robust_k), s.k[idx]

    def zero_values(self) -> gtsam.Values:
        """Zero biases, clock biases and drifts for every keyframe (the process factors' linearisation point;
        :func:`fgnav.smoother.state.read_keyframes` reads a whole estimate against it), made once."""
        if self._zero is None:
            self._zero = zero_linpoint(len(self.t_key))
        return self._zero

    def process_factors(self, k: int) -> list:
        """Bias Markov and clock transitions from keyframe k to k+1 (one linear, exact factor).

        The factor depends on the interval length only: it is built once per length for keyframes 0 -> 1
        and its blocks reused for k -> k+1 (9 us, against 40 us for building it; GTSAM's
        LinearContainerFactor.rekey would change the keys of the shared inner factor)."""
        zero = self.zero_values()
        dt = float(self.t_key[k + 1] - self.t_key[k])
        if k in self._jump_intervals:
            return [self._jump_process_factor(k, dt, self._jump_intervals[k])]
        if dt not in self._process:
            jac = self._process_factor_01(dt).toJacobian()
            a_full = jac.jacobian()[0]
            keys = list(jac.keys())
            ends = np.cumsum([6 if gtsam.Symbol(key).chr() == ord("b") else 1 for key in keys])  # bias 6, clock 1
            self._process[dt] = (keys, np.split(a_full, ends[:-1], axis=1), a_full.shape[0])
        keys, blocks, rows = self._process[dt]
        # a key's index is its low bits: key + k is the same letter at keyframe index + k
        cond = gtsam.GaussianConditional([(key + k, blk) for key, blk in zip(keys, blocks, strict=True)], 1,
                                         np.zeros(rows), gtsam.noiseModel.Unit.Create(rows))
        return [gtsam.LinearContainerFactor(gtsam.JacobianFactor(cond), zero)]

    def _jump_process_factor(self, k: int, dt: float, sigma_jump_m: float) -> gtsam.LinearContainerFactor:
        """The process factor of an interval holding a clock jump: the pseudoranges after it are corrected by the
        detected size, so the clock bias transition keeps its mean and gains the size's uncertainty,
        sigma_J = max(JUMP_SIGMA_FACTOR sigma_size, sigma_rho), as variance (q_bias + sigma_J^2 / dt over dt adds
        exactly sigma_J^2: the bias integrates its white noise without feedback, eq. 2)."""
        s_j = max(JUMP_SIGMA_FACTOR * sigma_jump_m, self.gnss.pseudorange_sigma)
        return self._process_factor_01(dt, clock_extra_var_m2=s_j**2, k=k)

    def _process_factor_01(self, dt: float, clock_extra_var_m2: float = 0.0, k: int = 0) -> gtsam.LinearContainerFactor:
        # accelerometer-bias Markov with the gravity-model error's variance added to its per-step noise:
        # sigma_eff^2 (1 - phi^2) = sigma_a^2 (1 - phi^2) + sigma_g^2 (1 - exp(-2 dt / tau_g))
        phi2 = np.exp(-2.0 * dt / self.accel_bias_tau) if np.isfinite(self.accel_bias_tau) else 1.0
        q_a = self.accel_bias_sigma**2 * (1.0 - phi2)
        opt = self.options
        if opt.gravity_error_sigma > 0 and not opt.gravity_variables:
            q_a += opt.gravity_error_sigma**2 * -np.expm1(-2.0 * dt / opt.gravity_error_tau_s)
        sigma_a_eff = np.sqrt(q_a / (1.0 - phi2)) if phi2 < 1.0 else np.sqrt(q_a)
        clock = None if self.gnss is None else (self.gnss.clock.beta, self.gnss.clock.q_bias + clock_extra_var_m2 / dt,
                                                self.gnss.clock.q_drift)
        return process_factor(k, k + 1, dt,
                              (self.gyro_bias_sigma, self.gyro_bias_tau, sigma_a_eff, self.accel_bias_tau), clock,
                              self.zero_values())

    def initial_sigmas(self) -> dict[str, np.ndarray]:
        """The sigmas (3,) of the priors at keyframe 0, "att", "r", "v", "gyro_bias" and "accel_bias": /initial's,
        floored (an outage at the start must still solve)."""
        ini = self.runlog.initial

        def sig(x, floor):
            # /initial holds positive (3,) sigmas (checked at read); the floor only keeps the priors well posed
            return np.maximum(np.asarray(x, dtype=float), floor)

        return {"att": sig(ini.sigma_att, 1e-6), "r": sig(ini.sigma_r, 1e-3), "v": sig(ini.sigma_v, 1e-6),
                "gyro_bias": sig(ini.sigma_gyro_bias, 1e-3 * max(self.gyro_bias_sigma, 1e-12)),
                "accel_bias": sig(ini.sigma_accel_bias, 1e-3 * max(self.accel_bias_sigma, 1e-12))}

    def prior_factors(self) -> list:
        """Priors at keyframe 0 from /initial (:meth:`initial_sigmas`)."""
        ini = self.runlog.initial
        sig = self.initial_sigmas()
        rot0 = quat_to_rotmat(np.asarray(ini.q_ib, dtype=float).reshape(-1, 4))[0]
        cov_pose = np.zeros((6, 6))
        cov_pose[:3, :3] = np.diag(sig["att"] ** 2)
        cov_pose[3:, 3:] = rot0.T @ np.diag(sig["r"] ** 2) @ rot0  # Pose3 translation tangent is in body axes
        pose0 = gtsam.Pose3(gtsam.Rot3(rot0), np.ravel(ini.r_eci))
        bias0 = gtsam.imuBias.ConstantBias(np.ravel(ini.accel_bias), np.ravel(ini.gyro_bias))
        nm = gtsam.noiseModel
        out = [
            gtsam.PriorFactorPose3(X(0), pose0, nm.Gaussian.Covariance(cov_pose)),
            gtsam.PriorFactorVector(V(0), np.ravel(ini.v_eci), nm.Diagonal.Sigmas(sig["v"])),
            gtsam.PriorFactorConstantBias(B(0), bias0, nm.Diagonal.Sigmas(np.concatenate([sig["accel_bias"],
                                                                                          sig["gyro_bias"]]))),
        ]
        if self.has_clock:
            s_cb = max(float(ini.sigma_clock_bias), 1e-3) / C_LIGHT
            s_cd = max(float(ini.sigma_clock_drift), 1e-6) / C_LIGHT
            out += [gtsam.PriorFactorDouble(C(0), float(ini.clock_bias) / C_LIGHT, nm.Isotropic.Sigma(1, s_cb)),
                    gtsam.PriorFactorDouble(D(0), float(ini.clock_drift) / C_LIGHT, nm.Isotropic.Sigma(1, s_cd))]
        return out


