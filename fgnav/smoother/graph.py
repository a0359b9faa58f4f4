"""Run log -> factor graph: keyframes, measurement association, initial guess, factor construction.

Keyframes every ``keyframe_interval_s`` from the first IMU sample to the last, through outages. GNSS
measurements are used at the keyframe they coincide with (|t - t_k| < 1 ms; the default scenarios have
GPS at integer seconds and keyframes at integer seconds); others are recorded as not used (status 3).
Star-tracker attitudes at any time are transported to the nearest keyframe with the gyro-integrated
rotation over at most half an interval (R_ib(t_k) = R_meas(t) Exp(int_t^t_k (w - b_g) dt), coning
neglected: < 1e-10 rad at the orbit's body rates, against 1e-4 rad star noise), with the per-frame
body-frame covariance ``/star/cov`` when the log has one (star-image tracker), else the attrs sigmas.

With ``use_star_vectors`` and a ``/star_vectors`` group, each identified star instead gives one 2-dof
direction factor (``gtsam.AttitudeFactorPose3`` via :func:`fgnav.sensors.star_vectors.gtsam_star_factor`:
catalog direction u in J2000, measured body direction b, isotropic sigma) on the pose of its keyframe.
Star frames at keyframe times (the default: 1 Hz frames and keyframes at integer seconds) are used as
they are; others within half an interval are transported with the same gyro integral, b(t_k) =
Exp(dtheta)^T b(t). Each frame is screened first (:func:`screen_star_frame`): the star with the largest
normalised residual against the frame's own Wahba solution is removed while that residual fails the
2-dof chi-square gate, so a misidentified star is dropped alone (a smoother has no innovation gate of
its own: one such star pulls a frame by arcminutes).

The state of a solve is a :class:`State`: the keyframe path (``preintegration.KeyframePath``) plus the
receiver clock bias (s) and drift (s/s); everything that depends on the estimate (gravity along the
path, satellite light time, pseudorange-rate line of sight) is rebuilt from a State.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.stats import chi2

from fgnav.attitude_determination import screen_star_frame
from fgnav.errors import FgnavInputError
from fgnav.smoother import factors as F
from fgnav.smoother import preintegration as P
from fgnav.smoother.options import SmootherOptions

__all__ = ["SmootherOptions", "State", "Problem"]


@dataclass
class State:
    """Estimated trajectory at the keyframes: path (J2000) and receiver clock (bias s, drift s/s)."""

    path: P.KeyframePath
    clock_bias_s: np.ndarray
    clock_drift: np.ndarray
    gravity: np.ndarray | None = None  # (K-1,3) gravity variables of the intervals (J2000, m/s^2)

    def copy(self) -> State:
        p = self.path
        return State(
            P.KeyframePath(p.t.copy(), p.r.copy(), p.v.copy(), p.rot.copy(), p.gyro_bias.copy(),
                           p.accel_bias.copy()),
            self.clock_bias_s.copy(),
            self.clock_drift.copy(),
            None if self.gravity is None else self.gravity.copy(),
        )

    @property
    def bias(self) -> np.ndarray:
        """(K,6) GTSAM bias vectors [accel, gyro]."""
        return np.hstack([self.path.accel_bias, self.path.gyro_bias])


def _quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def rotmat_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices (N,3,3) -> unit quaternions [w, x, y, z] (N,4), w >= 0."""
    out = np.array([gtsam.Rot3(r).toQuaternion().coeffs() for r in np.asarray(rot).reshape(-1, 3, 3)])
    q = out[:, [3, 0, 1, 2]]  # Eigen coeffs are x, y, z, w
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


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

    def predict(self, r_rx, v_rx, clock_bias_m, clock_drift_mps, sats):
        """Predicted pseudorange (m) and rate (m/s)."""
        rho, rate, _ = self._geometry.predict_pseudorange(r_rx, v_rx, clock_bias_m, clock_drift_mps, sats)
        return np.asarray(rho), np.asarray(rate)


@dataclass
class Problem:
    """Everything the smoothers need from a run log, and the factor builders."""

    runlog: object
    options: SmootherOptions
    gravity: object = None
    gnss_model: object = None
    earth: object = None
    t_key: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        log, opt = self.runlog, self.options
        if log.imu is None or len(log.imu.t) < 2:
            raise FgnavInputError(f"{log.path}: /imu is missing or empty; the smoother needs an IMU")
        if not opt.keyframe_interval_s > 0:
            raise FgnavInputError(f"keyframe_interval_s must be > 0, got {opt.keyframe_interval_s}")
        imu = log.imu
        self.t_imu = np.asarray(imu.t, dtype=float)
        self.gyro = np.asarray(imu.gyro, dtype=float)
        self.accel = np.asarray(imu.accel, dtype=float)
        t0 = self.t_imu[0]
        n_key = int(np.floor((self.t_imu[-1] - t0) / opt.keyframe_interval_s + 1e-9)) + 1
        if n_key < 2:
            raise FgnavInputError(f"{log.path}: /imu spans less than one keyframe interval")
        self.t_key = t0 + opt.keyframe_interval_s * np.arange(n_key)
        self.seg = P.segment_imu(self.t_imu, self.t_key)
        a = imu.attrs
        rate_hz = float(a.get("rate_hz", 1.0 / np.median(np.diff(self.t_imu))))
        self.noise = P.ImuNoise.from_sample_sigmas(
            float(a["gyro_noise_sigma"]), float(a["accel_noise_sigma"]), rate_hz,
            float(a.get("accel_resolution", 0.0)), opt.accel_extra_psd,
        )
        self.gyro_bias_sigma = float(a["gyro_bias_sigma"])
        self.gyro_bias_tau = float(a["gyro_bias_tau_s"])
        self.accel_bias_sigma = float(a["accel_bias_sigma"])
        self.accel_bias_tau = float(a["accel_bias_tau_s"])
        if self.gravity is None:
            from fgnav.gravity import EstimatorGravity

            self.gravity = EstimatorGravity(log.epoch_gps_s, degree=opt.gravity_degree)
        self._associate_gnss()
        self._associate_star_vectors()
        self._associate_star()
        self._zero = None
        self._process: dict[float, tuple] = {}  # interval length -> (keys, blocks) of the 0 -> 1 factor

    # ---- measurement association ------------------------------------------------------------------
    def _nearest_key(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.rint((t - self.t_key[0]) / self.options.keyframe_interval_s).astype(int)
        k = np.clip(k, 0, len(self.t_key) - 1)
        return k, t - self.t_key[k]

    def _associate_gnss(self) -> None:
        log = self.runlog
        g = log.gnss
        if g is None or len(g.t) == 0:
            self.gnss_t = np.zeros(0)
            self.gnss_prn = np.zeros(0, dtype=int)
            self.gnss_rho = self.gnss_rate = np.zeros(0)
            self.gnss_k = np.zeros(0, dtype=int)
            self.gnss_ok = np.zeros(0, dtype=bool)
            self.lever_arm = np.zeros(3)
            self.rho_sigma, self.rate_sigma = 15.0, 0.2
            self.clock_beta, self.clock_q_bias, self.clock_q_drift = 0.0, 1.0, 1e-2
            return
        a = g.attrs
        self.gnss_t = np.asarray(g.t, dtype=float)
        self.gnss_prn = np.asarray(g.prn, dtype=int)
        self.gnss_rho = np.asarray(g.pseudorange, dtype=float)
        self.gnss_rate = np.asarray(g.pseudorange_rate, dtype=float)
        self.gnss_k, offset = self._nearest_key(self.gnss_t)
        self.gnss_ok = (np.abs(offset) < 1e-3) & np.isfinite(self.gnss_rho)
        self.lever_arm = np.asarray(a.get("lever_arm_b", np.zeros(3)), dtype=float).reshape(3)
        self.rho_sigma = float(a["pseudorange_sigma"])
        self.rate_sigma = float(a["pseudorange_rate_sigma"])
        self.clock_beta = float(a.get("clock_beta", 0.0))
        self.clock_q_bias = float(a["clock_q_bias"])
        self.clock_q_drift = float(a["clock_q_drift"])
        if self.gnss_model is None and len(self.gnss_t):
            if self.earth is None:
                from fgnav.frames import EarthOrientation

                self.earth = EarthOrientation(log.epoch_gps_s, float(self.t_key[0]) - 1.0, float(self.t_key[-1]) + 1.0)
            self.gnss_model = GnssModel(log, self.earth)
        if len(self.gnss_t):
            self.rot_itrf_j2000_key = np.asarray(self.gnss_model.earth.r_itrf_to_j2000(self.t_key))

    def _star_max_offset(self) -> float:
        max_off = self.options.star_max_offset_s
        return 0.5 * self.options.keyframe_interval_s + 1e-9 if max_off is None else max_off

    def _gyro_transport(self, t: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Rotation vectors (N,3) int_t^t_k (w - b_g) dt from measurement times t to keyframes k (body frame;
        cumulative sum of the gyro over the IMU segments, the bias from /initial)."""
        cum = np.concatenate([np.zeros((1, 3)), np.cumsum(self.gyro[self.seg.sample] * self.seg.dt[:, None], axis=0)])
        t_nodes = np.concatenate([self.seg.t_start, [self.seg.t_start[-1] + self.seg.dt[-1]]])
        integ = np.stack([np.interp(t, t_nodes, cum[:, i]) for i in range(3)], axis=1)
        integ_k = np.stack([np.interp(self.t_key[k], t_nodes, cum[:, i]) for i in range(3)], axis=1)
        b_g = np.asarray(self.runlog.initial.gyro_bias, dtype=float).reshape(3)
        return integ_k - integ - b_g * (self.t_key[k] - t)[:, None]

    def _associate_star(self) -> None:
        s = self.runlog.star
        if s is None or len(s.t) == 0 or len(self.vec_t):
            self.star_t = np.zeros(0)
            self.star_k = np.zeros(0, dtype=int)
            self.star_rot = np.zeros((0, 3, 3))
            self.star_noise = None
            self.star_ok = np.zeros(0, dtype=bool)
            return
        a = s.attrs
        self.star_t = np.asarray(s.t, dtype=float)
        self.star_k, offset = self._nearest_key(self.star_t)
        self.star_ok = np.abs(offset) <= self._star_max_offset()
        dtheta = self._gyro_transport(self.star_t, self.star_k)
        self.star_rot = np.einsum("nij,njk->nik", _quat_to_rotmat(s.q_ib), P.rotvec_to_rotmat(dtheta))
        cov = getattr(s, "cov", None)
        if self.options.use_star_cov and cov is not None:
            # per-frame covariance of the star-image tracker (body frame, rad^2)
            cov = 0.5 * (np.asarray(cov, dtype=float) + np.swapaxes(cov, 1, 2))
            bad = ~np.all(np.isfinite(cov), axis=(1, 2))
            bad[~bad] = np.linalg.eigvalsh(cov[~bad])[:, 0] <= 0
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                raise FgnavInputError(f"{self.runlog.path}: '/star/cov' row {j} is not a positive-definite "
                                      f"covariance: {cov[j].tolist()}")
            self.star_cov_body = cov
            self.star_noise = [gtsam.noiseModel.Gaussian.Covariance(c, False) for c in cov]
            return
        q_bs = np.asarray(a.get("q_bs", [1.0, 0.0, 0.0, 0.0]), dtype=float)
        cov_b = F.star_tracker_covariance_body(_quat_to_rotmat(q_bs)[0], float(a["sigma_cross"]),
                                               float(a["sigma_roll"]))
        self.star_cov_body = cov_b
        # smart=False: GTSAM's default takes off-diagonals below 1e-9 (absolute) for zero, i.e. every
        # correlation of a star-tracker covariance (1e-12..1e-8 rad^2)
        self.star_noise = gtsam.noiseModel.Gaussian.Covariance(cov_b, False)

    def _associate_star_vectors(self) -> None:
        """Star directions of /star_vectors: keyframe, transported body vector, frame screening."""
        vec = getattr(self.runlog, "star_vectors", None) if self.options.use_star_vectors else None
        n = 0 if vec is None or "t" not in vec else len(vec["t"])
        if n == 0:
            self.vec_t = np.zeros(0)
            self.vec_k = np.zeros(0, dtype=int)
            self.vec_ok = self.vec_gated = np.zeros(0, dtype=bool)
            return
        for name in ("body", "catalog", "sigma"):
            if name not in vec:
                raise FgnavInputError(f"{self.runlog.path}: '/star_vectors/{name}' is missing")
        t = np.asarray(vec["t"], dtype=float).reshape(-1)
        body = np.asarray(vec["body"], dtype=float)
        catalog = np.asarray(vec["catalog"], dtype=float)
        sigma = np.asarray(vec["sigma"], dtype=float).reshape(-1)
        for name, arr, shape in (("body", body, (n, 3)), ("catalog", catalog, (n, 3)), ("sigma", sigma, (n,))):
            if arr.shape != shape:
                raise FgnavInputError(f"{self.runlog.path}: '/star_vectors/{name}' has shape {arr.shape}, "
                                      f"expected {shape}")
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            j = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))[0])
            raise FgnavInputError(f"{self.runlog.path}: '/star_vectors/sigma' row {j} is {sigma[j]!r}; needs > 0 rad")
        body = body / np.linalg.norm(body, axis=1, keepdims=True)
        catalog = catalog / np.linalg.norm(catalog, axis=1, keepdims=True)
        self.vec_t = t
        self.vec_k, offset = self._nearest_key(t)
        near = np.abs(offset) <= self._star_max_offset()
        self.vec_catalog = catalog
        self.vec_sigma = sigma
        self.vec_hip = np.asarray(vec.get("hip", np.zeros(n)), dtype=np.int64).reshape(-1)
        # transport to the keyframe: R_ib(t_k) = R_ib(t) Exp(dtheta), so b(t_k) = Exp(dtheta)^T b(t)
        moved = np.flatnonzero(near & (offset != 0.0))
        if len(moved):
            dtheta = self._gyro_transport(t[moved], self.vec_k[moved])
            body = body.copy()
            body[moved] = np.einsum("nji,nj->ni", P.rotvec_to_rotmat(dtheta), body[moved])
        self.vec_body = body
        gate = float(chi2.ppf(self.options.star_gate_probability, 2))
        frame = np.asarray(vec["frame"], dtype=np.int64).reshape(-1) if "frame" in vec else \
            np.unique(t, return_inverse=True)[1]
        self.vec_gated = np.zeros(n, dtype=bool)
        order = np.argsort(frame, kind="stable")
        starts = np.flatnonzero(np.r_[True, frame[order][1:] != frame[order][:-1]])
        for a, b in zip(starts, np.r_[starts[1:], n], strict=True):
            rows = order[a:b]
            self.vec_gated[rows] = ~screen_star_frame(body[rows], catalog[rows], sigma[rows], gate)
        self.vec_ok = near & ~self.vec_gated

    # ---- initial guess --------------------------------------------------------------------------
    def initial_state(self) -> State:
        """Strapdown propagation from /initial through the whole run (``fgnav.ins.propagate``, the shared
        mechanization, vectorised) sampled at the keyframes; receiver clock from /initial, replaced at GNSS
        epochs by a single-epoch least-squares clock. The outer iterations then rebuild everything on the
        solved estimate, so this only has to be close enough for LM to converge."""
        from fgnav import ins

        ini = self.runlog.initial
        n_key = len(self.t_key)
        dt = float(np.median(np.diff(self.t_imu)))
        traj = ins.propagate(ins.InsState(np.ravel(ini.r_eci), np.ravel(ini.v_eci), np.ravel(ini.q_ib)), self.gyro,
                             self.accel, dt, self.gravity, gyro_bias=np.ravel(ini.gyro_bias),
                             accel_bias=np.ravel(ini.accel_bias))
        t_samples = self.t_imu[0] + dt * np.arange(len(traj))
        r = np.stack([np.interp(self.t_key, t_samples, traj.r_eci[:, i]) for i in range(3)], axis=1)
        v = np.stack([np.interp(self.t_key, t_samples, traj.v_eci[:, i]) for i in range(3)], axis=1)
        near = np.clip(np.searchsorted(t_samples, self.t_key - 0.5 * dt), 0, len(traj) - 1)
        path = P.KeyframePath(
            t=self.t_key.copy(), r=r, v=v, rot=_quat_to_rotmat(traj.q_ib[near]),
            gyro_bias=np.tile(np.ravel(ini.gyro_bias), (n_key, 1)),
            accel_bias=np.tile(np.ravel(ini.accel_bias), (n_key, 1)),
        )
        clock_m = float(ini.clock_bias) + float(ini.clock_drift) * (self.t_key - self.t_key[0])
        drift = np.full(n_key, float(ini.clock_drift) / F.C_LIGHT)
        state = State(path, clock_m / F.C_LIGHT, drift)
        if self.options.gravity_variables:
            state.gravity = self.gravity_model(state)[0]
        ok = self.gnss_ok
        if ok.any():
            sats = self.sat_states(state)
            rho_pred, _ = self.gnss_model.predict(
                path.r[self.gnss_k[ok]], path.v[self.gnss_k[ok]], np.zeros(ok.sum()), np.zeros(ok.sum()), sats
            )
            resid = self.gnss_rho[ok] - rho_pred
            keys = self.gnss_k[ok]
            uniq = np.unique(keys)
            med = np.array([np.median(resid[keys == k]) for k in uniq])
            state.clock_bias_s = np.interp(np.arange(n_key), uniq, med) / F.C_LIGHT
        return state

    # ---- estimate-dependent pieces ---------------------------------------------------------------
    def sat_states(self, state: State):
        """Transmit states of the used GNSS measurements for the current receiver positions."""
        ok = self.gnss_ok
        k = self.gnss_k[ok]
        r_ant = state.path.r[k] + np.einsum("nij,j->ni", state.path.rot[k], self.lever_arm)
        return self.gnss_model.states(self.gnss_t[ok], self.gnss_prn[ok], r_ant)

    def imu_factor(self, k: int, pim: gtsam.PreintegratedImuMeasurements):
        """The IMU factor of interval k (with the interval's gravity variable if enabled)."""
        if self.options.gravity_variables:
            return gtsam.ImuFactorWithGravityVector(F.X(k), F.V(k), F.X(k + 1), F.V(k + 1), F.B(k), F.G(k), pim)
        return gtsam.ImuFactor(F.X(k), F.V(k), F.X(k + 1), F.V(k + 1), F.B(k), pim)

    def imu_factors(self, state: State, intervals=None) -> list:
        """IMU factor per keyframe interval with gravity along ``state`` (see preintegration)."""
        if intervals is None:
            intervals = range(len(self.t_key) - 1)
        elif len(intervals) < 0.2 * (len(self.t_key) - 1):
            return [self.imu_factor(k, P.preintegrate_interval(self.gyro, self.accel, self.seg, state.path, k,
                                                               self.gravity, self.noise, state.bias[k],
                                                               self.options.gravity_mode))
                    for k in intervals]
        g_nav, dg_body = P.gravity_inputs(state.path, self.seg, self.gravity, self.options.gravity_mode)
        pims = P.preintegrate(self.gyro, self.accel, self.seg, g_nav, dg_body, self.noise, state.bias, intervals)
        return [self.imu_factor(k, pim) for k, pim in zip(intervals, pims, strict=True)]

    def gravity_model(self, state: State, intervals=None) -> tuple[np.ndarray, np.ndarray]:
        """Model gravity (n,3) and gradient (n,3,3) at the Hermite midpoints of the intervals of ``state``."""
        ks = np.arange(len(self.t_key) - 1) if intervals is None else np.asarray(intervals)
        t_mid = 0.5 * (state.path.t[ks] + state.path.t[ks + 1])
        r_mid = P.hermite_positions(state.path, ks, t_mid)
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
        """Gravity tie factors (``factors.gravity_tie_factor``) of the intervals, linearised at ``state``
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
        out = []
        for k in ks:
            lo = max(k - 1, 0)
            g_now = state.gravity[[lo, k]]
            rot = state.path.rot[[lo, k, k + 1]]
            out.append(F.gravity_tie_factor(int(k), g_now, g_model[[lo, k]], grad[[lo, k]], rot,
                                            opt.gravity_error_sigma, phi, linpoint))
        return out

    def _robust(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        kind = self.options.robust
        if kind is None:
            return base
        k = self.options.robust_k
        if kind == "huber":
            m = gtsam.noiseModel.mEstimator.Huber.Create(k)
        elif kind == "cauchy":
            m = gtsam.noiseModel.mEstimator.Cauchy.Create(k)
        else:
            raise FgnavInputError(f"smoother option robust={kind!r}: use None, 'huber' or 'cauchy'")
        return gtsam.noiseModel.Robust.Create(m, base)

    def gnss_factors(self, state: State, sats=None, rows: np.ndarray | None = None,
                     linpoint: gtsam.Values | None = None) -> tuple[list, np.ndarray]:
        """Pseudorange (and rate) factors of the used measurements; returns (factors, keyframe of each).

        ``rows`` (indices into the used measurements) restricts to a subset (incremental smoothers);
        ``sats`` are then the transmit states of those rows only."""
        ok_idx = np.flatnonzero(self.gnss_ok)
        if rows is not None:
            ok_idx = ok_idx[rows]
        if len(ok_idx) == 0:
            return [], np.zeros(0, dtype=int)
        k_all = self.gnss_k[ok_idx]
        if sats is None:
            r_ant = state.path.r[k_all] + np.einsum("nij,j->ni", state.path.rot[k_all], self.lever_arm)
            sats = self.gnss_model.states(self.gnss_t[ok_idx], self.gnss_prn[ok_idx], r_ant)
        rho_noise = self._robust(gtsam.noiseModel.Isotropic.Sigma(1, self.rho_sigma))
        out, keys = [], []
        pos_ecef = np.asarray(sats.sat_pos_ecef_tx)
        clk = np.asarray(sats.sat_clock_m)
        for j in range(len(ok_idx)):
            k = int(k_all[j])
            out.append(F.pseudorange_factor(k, self.gnss_rho[ok_idx[j]], pos_ecef[j], clk[j],
                                            self.rot_itrf_j2000_key[k], self.lever_arm, rho_noise))
            keys.append(k)
        if self.options.use_pseudorange_rate:
            rates = self.gnss_rate[ok_idx]
            finite = np.isfinite(rates)
            if finite.any():
                resid, h_v = self._rate_linearisation(state, sats, k_all, rates)
                if linpoint is None:
                    linpoint = gtsam.Values()
                    for k in np.unique(k_all[finite]):
                        linpoint.insert(F.V(int(k)), state.path.v[k])
                        linpoint.insert(F.D(int(k)), float(state.clock_drift[k]))
                idx = np.flatnonzero(finite)
                kf = k_all[idx]
                starts = np.flatnonzero(np.r_[True, kf[1:] != kf[:-1]])
                for a, b in zip(starts, np.r_[starts[1:], len(idx)], strict=True):
                    sl = idx[a:b]
                    out.append(F.pseudorange_rate_factors(int(kf[a]), resid[sl], h_v[sl], self.rate_sigma, linpoint))
                    keys.append(int(kf[a]))
        return out, np.asarray(keys, dtype=int)

    def _rate_linearisation(self, state: State, sats, k_all: np.ndarray, rates: np.ndarray):
        r = state.path.r[k_all]
        v = state.path.v[k_all]
        clk_m = state.clock_bias_s[k_all] * F.C_LIGHT
        drift_mps = state.clock_drift[k_all] * F.C_LIGHT
        _, rate0 = self.gnss_model.predict(r, v, clk_m, drift_mps, sats)
        h_v = np.zeros((len(k_all), 3))
        for i in range(3):
            dv = np.zeros(3)
            dv[i] = 1.0
            _, rate_i = self.gnss_model.predict(r, v + dv, clk_m, drift_mps, sats)
            h_v[:, i] = rate_i - rate0
        return rates - rate0, h_v

    def star_factors(self, select: np.ndarray | None = None) -> tuple[list, np.ndarray]:
        """Star-tracker rotation priors (transported to their keyframes)."""
        idx = np.flatnonzero(self.star_ok if select is None else (self.star_ok & select))
        noise = self.star_noise
        if isinstance(noise, list):
            return [F.star_tracker_factor(int(self.star_k[i]), self.star_rot[i], noise[i]) for i in idx], \
                self.star_k[idx]
        return [F.star_tracker_factor(int(self.star_k[i]), self.star_rot[i], noise) for i in idx], \
            self.star_k[idx]

    def star_vector_factors(self, select: np.ndarray | None = None) -> tuple[list, np.ndarray]:
        """One ``AttitudeFactorPose3`` per used star direction (on the pose of its keyframe)."""
        from fgnav.smoother.factors import gtsam_star_factor

        idx = np.flatnonzero(self.vec_ok if select is None else (self.vec_ok & select))
        return [gtsam_star_factor(F.X(int(self.vec_k[i])), self.vec_catalog[i], self.vec_body[i],
                                  float(self.vec_sigma[i])) for i in idx], self.vec_k[idx]

    def process_factors(self, k: int) -> list:
        """Bias Markov and clock transitions from keyframe k to k+1 (one linear, exact factor).

        The factor depends on the interval length only: it is built once per length for keyframes 0 -> 1
        and its blocks reused for k -> k+1 (9 us, against 40 us for building it; GTSAM's
        LinearContainerFactor.rekey would change the keys of the shared inner factor)."""
        if self._zero is None:
            self._zero = F.zero_linpoint(len(self.t_key))
        dt = float(self.t_key[k + 1] - self.t_key[k])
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
        return [gtsam.LinearContainerFactor(gtsam.JacobianFactor(cond), self._zero)]

    def _process_factor_01(self, dt: float) -> gtsam.LinearContainerFactor:
        # accelerometer-bias Markov with the gravity-model error's variance added to its per-step noise:
        # sigma_eff^2 (1 - phi^2) = sigma_a^2 (1 - phi^2) + sigma_g^2 (1 - exp(-2 dt / tau_g))
        phi2 = np.exp(-2.0 * dt / self.accel_bias_tau) if np.isfinite(self.accel_bias_tau) else 1.0
        q_a = self.accel_bias_sigma**2 * (1.0 - phi2)
        opt = self.options
        if opt.gravity_error_sigma > 0 and not opt.gravity_variables:
            q_a += opt.gravity_error_sigma**2 * -np.expm1(-2.0 * dt / opt.gravity_error_tau_s)
        sigma_a_eff = np.sqrt(q_a / (1.0 - phi2)) if phi2 < 1.0 else np.sqrt(q_a)
        return F.process_factor(0, 1, dt, (self.gyro_bias_sigma, self.gyro_bias_tau, sigma_a_eff, self.accel_bias_tau),
                                (self.clock_beta, self.clock_q_bias, self.clock_q_drift), self._zero)

    def prior_factors(self) -> list:
        """Priors at keyframe 0 from /initial (sigmas floored: an outage at the start must still solve)."""
        ini = self.runlog.initial

        def sig(x, n, floor):
            s = np.broadcast_to(np.asarray(x, dtype=float).ravel(), (n,)) if np.size(x) in (1, n) else None
            if s is None:
                raise FgnavInputError(f"{self.runlog.path}: /initial sigma of size {np.size(x)}, expected 1 or {n}")
            return np.maximum(np.nan_to_num(s, nan=floor), floor)

        rot0 = _quat_to_rotmat(ini.q_ib)[0]
        s_att = sig(ini.sigma_att, 3, 1e-6)
        s_r = sig(ini.sigma_r, 3, 1e-3)
        cov_pose = np.zeros((6, 6))
        cov_pose[:3, :3] = np.diag(s_att**2)
        cov_pose[3:, 3:] = rot0.T @ np.diag(s_r**2) @ rot0  # Pose3 translation tangent is in body axes
        pose0 = gtsam.Pose3(gtsam.Rot3(rot0), np.ravel(ini.r_eci))
        s_bg = sig(ini.sigma_gyro_bias, 3, 1e-3 * max(self.gyro_bias_sigma, 1e-12))
        s_ba = sig(ini.sigma_accel_bias, 3, 1e-3 * max(self.accel_bias_sigma, 1e-12))
        s_bg = np.where(s_bg > 0, s_bg, self.gyro_bias_sigma)
        s_ba = np.where(s_ba > 0, s_ba, self.accel_bias_sigma)
        bias0 = gtsam.imuBias.ConstantBias(np.ravel(ini.accel_bias), np.ravel(ini.gyro_bias))
        s_cb = max(float(ini.sigma_clock_bias), 1e-3) / F.C_LIGHT
        s_cd = max(float(ini.sigma_clock_drift), 1e-6) / F.C_LIGHT
        nm = gtsam.noiseModel
        return [
            gtsam.PriorFactorPose3(F.X(0), pose0, nm.Gaussian.Covariance(cov_pose)),
            gtsam.PriorFactorVector(F.V(0), np.ravel(ini.v_eci), nm.Diagonal.Sigmas(sig(ini.sigma_v, 3, 1e-6))),
            gtsam.PriorFactorConstantBias(F.B(0), bias0, nm.Diagonal.Sigmas(np.concatenate([s_ba, s_bg]))),
            gtsam.PriorFactorDouble(F.C(0), float(ini.clock_bias) / F.C_LIGHT, nm.Isotropic.Sigma(1, s_cb)),
            gtsam.PriorFactorDouble(F.D(0), float(ini.clock_drift) / F.C_LIGHT, nm.Isotropic.Sigma(1, s_cd)),
        ]

    # ---- values <-> state -----------------------------------------------------------------------
    @staticmethod
    def insert_values(values: gtsam.Values, state: State, ks) -> None:
        """Insert the state of keyframes ``ks`` into ``values``."""
        p = state.path
        for k in ks:
            values.insert(F.X(k), gtsam.Pose3(gtsam.Rot3(p.rot[k]), p.r[k]))
            values.insert(F.V(k), p.v[k])
            values.insert(F.B(k), gtsam.imuBias.ConstantBias(p.accel_bias[k], p.gyro_bias[k]))
            values.insert(F.C(k), float(state.clock_bias_s[k]))
            values.insert(F.D(k), float(state.clock_drift[k]))

    def values(self, state: State) -> gtsam.Values:
        values = gtsam.Values()
        self.insert_values(values, state, range(len(self.t_key)))
        if state.gravity is not None:
            for k in range(len(self.t_key) - 1):
                values.insertPoint3(F.G(k), state.gravity[k])
        return values

    @staticmethod
    def read_values(values: gtsam.Values, state: State, ks) -> None:
        """Copy keyframes ``ks`` from ``values`` into ``state`` (in place)."""
        p = state.path
        for k in ks:
            pose = values.atPose3(F.X(k))
            p.rot[k] = pose.rotation().matrix()
            p.r[k] = pose.translation()
            p.v[k] = values.atVector(F.V(k))
            b = values.atConstantBias(F.B(k))
            p.accel_bias[k] = b.accelerometer()
            p.gyro_bias[k] = b.gyroscope()
            state.clock_bias_s[k] = values.atDouble(F.C(k))
            state.clock_drift[k] = values.atDouble(F.D(k))
            if state.gravity is not None and k < len(state.gravity) and values.exists(F.G(k)):
                state.gravity[k] = values.atPoint3(F.G(k))

    def full_graph(self, state: State, sats=None, values: gtsam.Values | None = None,
                   cache: GraphCache | None = None) -> tuple[gtsam.NonlinearFactorGraph, GraphCache]:
        """Every factor of the run for the batch solve, with estimate-dependent parts built on ``state``
        (``values``: the same state as gtsam Values, the linearisation point of the rate factors).

        With a ``cache`` from the previous outer iteration only the factors whose keyframes moved are
        rebuilt: IMU factors when an end point moved more than ``refresh_m`` (gravity error < 2.4e-6
        m/s^2 per metre), GNSS factors when the receiver moved more than 20 m (light time 7e-8 s, i.e.
        < 0.3 mm of satellite motion; line of sight 1e-6 rad, < 4 mm/s of rate)."""
        n_key = len(self.t_key)
        if cache is None:
            cache = GraphCache(
                imu=[None] * (n_key - 1), imu_r=np.full((n_key, 3), np.inf),
                gnss=[[] for _ in range(n_key)], gnss_r=np.full((n_key, 3), np.inf),
                fixed=list(self.prior_factors())
                + [f for k in range(n_key - 1) for f in self.process_factors(k)]
                + self.star_factors()[0] + self.star_vector_factors()[0],
            )
        moved = np.linalg.norm(state.path.r - cache.imu_r, axis=1)
        redo = np.flatnonzero(np.maximum(moved[:-1], moved[1:]) > self.options.refresh_m)
        if len(redo):
            for k, f in zip(redo, self.imu_factors(state, redo), strict=True):
                cache.imu[k] = f
            cache.imu_r[redo] = state.path.r[redo]
            cache.imu_r[redo + 1] = state.path.r[redo + 1]
        moved_g = np.linalg.norm(state.path.r - cache.gnss_r, axis=1) > 20.0
        ok_k = self.gnss_k[self.gnss_ok]
        rows = np.flatnonzero(moved_g[ok_k])
        if len(rows):
            factors, keys = self.gnss_factors(state, None, rows, linpoint=values)
            for k in np.unique(ok_k[rows]):
                cache.gnss[k] = []
            for f, k in zip(factors, keys, strict=True):
                cache.gnss[k].append(f)
            cache.gnss_r[moved_g] = state.path.r[moved_g]
        cache.rebuilt_imu, cache.rebuilt_gnss_epochs = len(redo), int(len(np.unique(ok_k[rows])))
        graph = gtsam.NonlinearFactorGraph()
        for f in cache.fixed:
            graph.add(f)
        for f in cache.imu:
            graph.add(f)
        for fs in cache.gnss:
            for f in fs:
                graph.add(f)
        if self.options.gravity_variables:
            for f in self.gravity_factors(state, values):
                graph.add(f)
        return graph, cache


@dataclass
class GraphCache:
    """Factors of the previous outer iteration and the positions they were built at."""

    imu: list
    imu_r: np.ndarray
    gnss: list
    gnss_r: np.ndarray
    fixed: list
    rebuilt_imu: int = 0
    rebuilt_gnss_epochs: int = 0


def threshold_map() -> gtsam.ISAM2ThresholdMap:
    """ISAM2 relinearisation thresholds for every key letter (tangent-space units).

    Only rotation is strongly nonlinear here: pseudoranges are linear in position to (dr)^2 / (2 * 2e7 m)
    (5 m of change leaves 6e-7 m of linearisation error), the IMU factors are linear in the nav-frame
    velocity and position and (through the first-order bias correction about the preintegration's bias)
    in the biases, and the clock, rate and process factors are linear. So: rotation 1e-5 rad (2 arcsec, a
    tenth of the star-tracker noise), translation 5 m, velocity 0.1 m/s, bias 1e-4 m/s^2 / 1e-6 rad/s,
    clock 1e-8 s (3 m, a fifth of the pseudorange sigma, so that robust weights follow the residuals) and
    drift 1e-9 (0.3 m/s), gravity variables 1e-4 m/s^2. ISAM2 refuses a letter without an entry once
    relinearisation is enabled (robust losses)."""
    tm = gtsam.ISAM2ThresholdMap()
    tm.insert(("x", np.array([1e-5, 1e-5, 1e-5, 5.0, 5.0, 5.0])))
    tm.insert(("v", np.full(3, 0.1)))
    tm.insert(("b", np.array([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])))
    tm.insert(("c", np.array([1e-8])))
    tm.insert(("d", np.array([1e-9])))
    tm.insert(("g", np.full(3, 1e-4)))  # gravity variables enter the IMU factor and the tie linearly
    return tm
