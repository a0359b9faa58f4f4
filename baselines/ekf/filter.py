"""The reference GPS/SINS/CNS error-state EKF in J2000 (Lu, Yang, Zhou 2011, eqs. 1-16), closed loop.

Nominal state: strapdown mechanization (:mod:`fgnav.ins`) at the IMU rate with the estimator gravity
(:class:`fgnav.gravity.EstimatorGravity`, J2 by default), bias estimates, receiver clock bias/drift.
Error state and its model: :mod:`baselines.ekf.model` (the paper's 17 states with a body-frame attitude
error, plus by default three empirical accelerations in J2000 for the gravity field beyond J2).

Epochs: the covariance is propagated from one filter epoch to the next, an epoch being every IMU sample
that carries a measurement (GNSS at 1 Hz, star tracker) or an output time (integer seconds), with at most
``cov_step_s`` between epochs. Over these <= 1 s steps F is nearly constant (|F dt| <= 2.4e-6 for the
gravity gradient, 1e-3 for the body rate), so F evaluated at the mid-interval state with the third-order
Van Loan expansion (:func:`model.discretize`) is exact to ~1e-9; propagating the 17x17 covariance at the
100 Hz IMU rate would buy nothing and cost 100 times more.

Updates at an epoch, sequential and scalar for GNSS (each pseudorange, then each pseudorange rate, R
diagonal), then the star tracker as one 3-vector (its noise is correlated in body axes); each with a
chi-square innovation gate on the normalised innovation squared (NIS) against the covariance of the moment,
Joseph form, and the accumulated error state fed back into the nominal state at the end of the epoch.
Measurement models: :mod:`fgnav.gnss.geometry` (the simulator's own light-time pseudorange model),
satellites from the log's broadcast ephemeris; star tracker q_ib with sensor-frame noise, or with the
per-frame body-frame covariance ``/star/cov`` when the log has one (star-image tracker).

With ``use_star_vectors`` and a ``/star_vectors`` group in the log, the quaternion update is replaced by one
2-dof update per identified star (sequential, Joseph form, chi-square gate with 2 degrees of freedom): the
tangent-plane direction residual z = E^T (b_meas - R(q)^T u) with H = E^T [b_pred x] on dtheta and noise
sigma^2 I_2 (:mod:`fgnav.sensors.star_vectors`, the model the smoother's direction factors use too). The
stars of one frame carry the same information as the frame's Wahba solution with its covariance, but a
single misidentified star is gated on its own instead of biasing the whole quaternion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from baselines.ekf import model
from baselines.ekf.model import BA_IDX, BG_IDX, CB_IDX, CD_IDX, EA_IDX, R_IDX, TH_IDX, V_IDX
from fgnav import attitude as att
from fgnav import ins
from fgnav.attitude_determination import star_vector_residual
from fgnav.errors import FgnavInputError
from fgnav.gnss.geometry import predict_pseudorange

DEFAULT_EMPIRICAL_SIGMA = 7.0e-5
"""Stationary sigma (m/s^2 per J2000 axis) of the empirical accelerations: the gravity field beyond J2.

Measured along the paper's 561 km, 98 deg orbit over 6000 s: EGM2008 20x20 minus the estimators' J2 field
has an RMS of (7.0, 8.5, 6.3)e-5 m/s^2 per J2000 axis (1.3e-4 in 3-D, max 1.7e-4); the degree-2 sectorial
and degree-3/4 zonal terms alone give several 1e-5 (checked in tests/test_ekf_model.py).
"""
DEFAULT_EMPIRICAL_TAU_S = 300.0
"""Correlation time (s) of the empirical accelerations: the measured 1/e autocorrelation times of that
difference are 230, 570 and 210 s per axis."""
DEFAULT_GRAVITY_PSD = 1.0e-8
"""White acceleration PSD (m^2/s^3) on dv beside the empirical accelerations: the faster part of the field
mismatch that a single 300 s Markov process misses, of the order of the accelerometer white noise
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
    covariance ``/star/cov`` when present instead of the ``/star`` attrs sigmas.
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
    empirical_accel_sigma: float = DEFAULT_EMPIRICAL_SIGMA
    empirical_accel_tau_s: float = DEFAULT_EMPIRICAL_TAU_S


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
    monitor: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    star_coupling: str = "none"


def _as3(value, name: str) -> np.ndarray:
    arr = np.asarray(value, float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.size != 3:
        raise FgnavInputError(f"run log '/initial/{name}': expected 3 values, got {value!r}")
    return arr


def _epoch_index(t_imu: np.ndarray, t_meas: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """IMU sample index at or just before each measurement time, and the offset t_meas - t_imu[k] (s)."""
    tol = 1e-6 * dt
    k = np.searchsorted(t_imu, t_meas + tol, side="right") - 1
    return k, t_meas - t_imu[np.clip(k, 0, len(t_imu) - 1)]


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


class _Gnss:
    """GNSS measurements grouped by receive time, with the shared geometry model."""

    def __init__(self, log, earth, sigma_rho: float, sigma_rate: float):
        from fgnav.gnss.ephemeris import BroadcastEphemeris

        g = log.gnss
        if log.ephemeris is None:
            raise FgnavInputError(f"{log.path}: '/gnss/ephemeris' is missing (needed for satellite positions)")
        self.source = BroadcastEphemeris.from_datasets(log.ephemeris)
        self.earth = earth
        self.epoch = log.epoch_gps_s
        self.t = g.t
        self.prn = g.prn
        self.rho = g.pseudorange
        self.rate = g.pseudorange_rate
        self.lever = np.asarray(g.attrs.get("lever_arm_b", np.zeros(3)), float).reshape(3)
        self.var_rho = sigma_rho**2
        self.var_rate = sigma_rate**2
        t_unique, start = np.unique(g.t, return_index=True)
        self.t_unique = t_unique
        self.bounds = np.append(start, len(g.t))
        self._block = (-1, -1, 0, None)

    def transmit_states(self, gi: int, r_ant: np.ndarray, v_ant: np.ndarray, g_now: np.ndarray, block_s: float):
        """Satellite states at transmit time (shared light-time model) for the rows of receive epoch ``gi``.

        The light-time solution is computed for all epochs within ``block_s`` seconds at once, with the
        antenna position extrapolated from the current one (r + v dt + g dt^2 / 2, about 1.5 m off after
        10 s, more after a large update). A receiver position error d shifts the light time by |d|/c and
        the satellite by |v_sat| |d| / c = 1.3e-5 |d|: 0.1 mm for 10 m, far below the 15 m noise; the range
        itself is then computed from the actual antenna position by ``predict_pseudorange``.
        """
        from fgnav.gnss.geometry import transmit_states_eci

        first, last, a0, sats = self._block
        if not first <= gi < last:
            last = max(gi + 1, int(np.searchsorted(self.t_unique, self.t_unique[gi] + block_s, side="left")))
            a0, b0 = self.bounds[gi], self.bounds[last]
            ahead = (self.t[a0:b0] - self.t_unique[gi])[:, None]
            r_pred = r_ant + v_ant * ahead + 0.5 * g_now * ahead * ahead
            sats = transmit_states_eci(self.source, self.earth, self.epoch, self.t[a0:b0], self.prn[a0:b0], r_pred)
            self._block = (gi, last, a0, sats)
        rows = slice(self.bounds[gi] - a0, self.bounds[gi + 1] - a0)
        return sats.subset(rows)


class _StarVectors:
    """Star directions of ``/star_vectors`` grouped by frame time (rows sorted by time, as written).

    body (K,3) measured body-frame unit vectors, catalog (K,3) J2000 unit vectors, var (K,) sigma^2 rad^2
    per tangent axis, hip (K,) catalog numbers (0 when absent).
    """

    def __init__(self, log):
        vec = log.star_vectors
        for name in ("t", "body", "catalog", "sigma"):
            if name not in vec:
                raise FgnavInputError(f"{log.path}: '/star_vectors/{name}' is missing")
        t = np.asarray(vec["t"], float).reshape(-1)
        n = len(t)
        body = np.asarray(vec["body"], float)
        catalog = np.asarray(vec["catalog"], float)
        sigma = np.asarray(vec["sigma"], float).reshape(-1)
        for name, arr, shape in (("body", body, (n, 3)), ("catalog", catalog, (n, 3)), ("sigma", sigma, (n,))):
            if arr.shape != shape:
                raise FgnavInputError(f"{log.path}: '/star_vectors/{name}' has shape {arr.shape}, expected {shape}")
        if n and not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
            j = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))[0])
            raise FgnavInputError(f"{log.path}: '/star_vectors/sigma' row {j} is {sigma[j]!r}; needs > 0 rad")
        if np.any(np.diff(t) < 0):
            raise FgnavInputError(f"{log.path}: '/star_vectors/t' is not sorted in time")
        self.t = t
        self.body = body / np.linalg.norm(body, axis=1, keepdims=True) if n else body
        self.catalog = catalog / np.linalg.norm(catalog, axis=1, keepdims=True) if n else catalog
        self.var = sigma**2
        self.hip = np.asarray(vec.get("hip", np.zeros(n)), np.int64).reshape(-1)
        t_unique, start = np.unique(t, return_index=True)
        self.t_unique = t_unique
        self.bounds = np.append(start, n)


def _checked_star_cov(path, cov: np.ndarray) -> np.ndarray:
    """``/star/cov`` (S,3,3) symmetrised, each frame checked positive definite."""
    c = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    bad = ~np.all(np.isfinite(c), axis=(1, 2))
    if not bad.any():
        bad = np.linalg.eigvalsh(c)[:, 0] <= 0
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise FgnavInputError(f"{path}: '/star/cov' row {j} is not a positive-definite covariance: {cov[j].tolist()}")
    return c


def _log_live(live, t, r, v, q, P, n_used, n_rej, star_used, nis) -> None:
    """Stream one epoch to a live viewer (``fgnav.evaluate.view.LiveLogger`` interface)."""
    sig = np.sqrt(np.diag(P))
    live.log_state(float(t), r, v, q, sigma_r=sig[R_IDX], sigma_v=sig[V_IDX], sigma_att=sig[TH_IDX])
    d = 1.0 / sig
    ev = np.linalg.eigvalsh(P * d[:, None] * d[None, :])
    live.log_monitor(float(t), n_gnss_used=int(n_used), n_gnss_rejected=int(n_rej), star_used=int(star_used),
                     nis=nis, cov_min_eig=float(np.linalg.eigvalsh(P)[0]), cov_condition=float(ev[-1] / ev[0]))


def run_filter(log, options: EkfOptions, progress: bool = False, live=None) -> FilterHistory:
    """Run the EKF over a read run log (:class:`fgnav.runlog.RunLog`); returns the epoch history.

    ``live``: optional live logger (``log_state``, ``log_monitor``, ``close``) fed at every epoch."""
    from fgnav.gravity import EstimatorGravity

    if log.imu is None or len(log.imu.t) < 2:
        raise FgnavInputError(f"{log.path}: the EKF needs '/imu' samples (none found)")
    t_imu = log.imu.t
    dt_all = np.diff(t_imu)
    dt = float(np.median(dt_all))
    if np.max(np.abs(dt_all - dt)) > 1e-6 * dt:
        k = int(np.argmax(np.abs(dt_all - dt)))
        raise FgnavInputError(f"{log.path}: '/imu/t' is not uniformly sampled (step {dt_all[k]!r} s at row {k})")
    gyro = log.imu.gyro
    accel = log.imu.accel
    n_imu = len(t_imu)
    gravity = EstimatorGravity(log.epoch_gps_s, degree=options.gravity_degree)
    noise = model.noise_psd(log.imu.attrs, log.gnss.attrs if log.gnss is not None else {}, dt,
                            options.gravity_psd, options.empirical_accel_sigma, options.empirical_accel_tau_s)
    n_state = noise.n_state
    empirical = n_state > model.N_STATE
    qc_template = model.noise_covariance_rate(np.eye(3), noise)
    decay_g = noise.gyro_bias_tau_s
    decay_a = noise.accel_bias_tau_s

    # --- measurements and epochs ----------------------------------------------------------------------
    gnss = None
    if log.gnss is not None and len(log.gnss.t) and (options.use_pseudorange or options.use_pseudorange_rate):
        from fgnav.frames import EarthOrientation

        earth = EarthOrientation(log.epoch_gps_s, float(t_imu[0]) - 60.0, float(t_imu[-1]) + 60.0)
        ga = log.gnss.attrs
        gnss = _Gnss(log, earth,
                     options.pseudorange_sigma or float(ga["pseudorange_sigma"]),
                     options.pseudorange_rate_sigma or float(ga["pseudorange_rate_sigma"]))
    vectors = None
    if options.use_star and options.use_star_vectors and log.star_vectors is not None:
        vectors = _StarVectors(log)
    if vectors is not None and not len(vectors.t):
        vectors = None
    star = None
    if vectors is None and options.use_star and log.star is not None and len(log.star.t):
        star = log.star

    epochs_k = [np.array([0])]

    def on_imu_grid(t: np.ndarray) -> np.ndarray:
        """IMU sample index of each time (-1 when off the IMU span or grid); kept ones join the epochs."""
        k, off = _epoch_index(t_imu, t, dt)
        keep = (k >= 0) & (k < n_imu) & (off < dt)
        epochs_k.append(k[keep])
        return np.where(keep, k, -1)

    gnss_k = on_imu_grid(gnss.t_unique) if gnss is not None else np.zeros(0, int)
    star_k = on_imu_grid(star.t) if star is not None else np.zeros(0, int)
    vec_k = on_imu_grid(vectors.t_unique) if vectors is not None else np.zeros(0, int)
    t_out = np.arange(np.ceil(t_imu[0] / options.output_step_s), np.floor(t_imu[-1] / options.output_step_s) + 1)
    t_out = t_out * options.output_step_s
    k_out, off_out = _epoch_index(t_imu, t_out, dt)
    epochs_k.append(k_out[(k_out >= 0) & (np.abs(off_out) < 1e-6 * dt)])
    step = max(1, int(round(options.cov_step_s / dt)))
    epochs_k.append(np.arange(0, n_imu, step))
    epochs_k.append(np.array([n_imu - 1]))
    ek = np.unique(np.concatenate(epochs_k))
    n_ep = len(ek)
    gnss_at: dict[int, list[int]] = {}
    for i, k in enumerate(gnss_k):
        if k >= 0:
            gnss_at.setdefault(int(k), []).append(i)
    star_at: dict[int, list[int]] = {}
    for i, k in enumerate(star_k):
        if k >= 0:
            star_at.setdefault(int(k), []).append(i)
    vec_at: dict[int, list[int]] = {}
    for i, k in enumerate(vec_k):
        if k >= 0:
            vec_at.setdefault(int(k), []).append(i)
    star_cov = None
    if star is not None:
        sa = star.attrs
        r_star = model.star_tracker_noise_body(np.asarray(sa.get("q_bs", [1.0, 0, 0, 0]), float),
                                               float(sa["sigma_cross"]), float(sa["sigma_roll"]),
                                               att.quat_to_rotmat)
        if options.use_star_cov and star.cov is not None:
            star_cov = _checked_star_cov(log.path, star.cov)

    gate1 = float(chi2.ppf(options.gate_probability, 1))
    gate2 = float(chi2.ppf(options.gate_probability, 2))
    gate3 = float(chi2.ppf(options.gate_probability, 3))

    # --- initial state ----------------------------------------------------------------------------------
    ini = log.initial
    r = np.asarray(ini.r_eci, float).copy()
    v = np.asarray(ini.v_eci, float).copy()
    q = np.asarray(ini.q_ib, float) / np.linalg.norm(ini.q_ib)
    bg = np.asarray(ini.gyro_bias, float).copy()
    ba = np.asarray(ini.accel_bias, float).copy()
    cb = float(ini.clock_bias)
    cd = float(ini.clock_drift)
    ea = np.zeros(3)
    P = np.diag(np.concatenate([_as3(ini.sigma_r, "sigma_r") ** 2, _as3(ini.sigma_v, "sigma_v") ** 2,
                                _as3(ini.sigma_att, "sigma_att") ** 2,
                                _as3(ini.sigma_gyro_bias, "sigma_gyro_bias") ** 2,
                                _as3(ini.sigma_accel_bias, "sigma_accel_bias") ** 2,
                                [float(ini.sigma_clock_bias) ** 2, float(ini.sigma_clock_drift) ** 2],
                                np.full(n_state - model.N_STATE, options.empirical_accel_sigma**2)]))

    # --- storage ----------------------------------------------------------------------------------------
    H = FilterHistory(
        t=t_imu[ek].copy(), k=ek, r=np.empty((n_ep, 3)), v=np.empty((n_ep, 3)), q=np.empty((n_ep, 4)),
        bg=np.empty((n_ep, 3)), ba=np.empty((n_ep, 3)), cb=np.empty(n_ep), cd=np.empty(n_ep),
        P_prior=np.empty((n_ep, n_state, n_state)), P_post=np.empty((n_ep, n_state, n_state)),
        phi=np.empty((n_ep, n_state, n_state)), dx=np.zeros((n_ep, n_state)), ea=np.zeros((n_ep, 3)))
    n_meas = ((2 * len(gnss.t) if gnss is not None else 0) + (len(star.t) if star is not None else 0)
              + (len(vectors.t) if vectors is not None else 0))
    m_t = np.full(n_meas, np.nan)
    m_prn = np.zeros(n_meas, np.int32)
    m_kind = np.zeros(n_meas, np.int8)
    m_status = np.full(n_meas, 3, np.int8)
    m_nis = np.full(n_meas, np.nan)
    m_res = np.full(n_meas, np.nan)
    n_used_ep = np.zeros(n_ep, np.int16)
    n_rej_ep = np.zeros(n_ep, np.int16)
    star_used_ep = np.zeros(n_ep, np.int8)
    asym_ep = np.zeros(n_ep)
    counts = {"pseudorange_used": 0, "pseudorange_rejected": 0, "pseudorange_rate_used": 0,
              "pseudorange_rate_rejected": 0, "star_used": 0, "star_rejected": 0}
    if vectors is not None:
        counts.update({"star_vector_used": 0, "star_vector_rejected": 0})
    mi = 0

    eye = np.eye(n_state)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=float(t_imu[-1] - t_imu[0]), unit="s", desc="ekf", leave=False)

    k_prev = 0
    for e in range(n_ep):
        k = int(ek[e])
        # --- propagation ------------------------------------------------------------------------------
        if k > k_prev:
            traj = ins.propagate(ins.InsState(r, v, q), gyro[k_prev:k + 1], accel[k_prev:k + 1], dt, gravity,
                                 gyro_bias=bg, accel_bias=ba, extra_accel_eci=ea if empirical else None,
                                 n_iter=1)
            span = (k - k_prev) * dt
            m = (k - k_prev) // 2
            rot_mid = att.quat_to_rotmat(traj.q_ib[m])
            w_mid = gyro[k_prev:k + 1].mean(axis=0) - bg
            f_mid = accel[k_prev:k + 1].mean(axis=0) - ba
            grad = gravity.gradient(traj.r_eci[m])
            F = model.error_dynamics(rot_mid, f_mid, w_mid, grad, noise)
            phi, Qd = model.discretize(F, qc_template, span)
            P = phi @ P @ phi.T + Qd
            r = traj.r_eci[-1].copy()
            v = traj.v_eci[-1].copy()
            q = traj.q_ib[-1].copy()
            bg = bg * np.exp(-span / decay_g)
            ba = ba * np.exp(-span / decay_a)
            if empirical:
                ea = ea * np.exp(-span / noise.empirical_tau_s)
            if noise.clock_beta > 0:
                decay = np.exp(-noise.clock_beta * span)
                cb += cd * (1.0 - decay) / noise.clock_beta
                cd *= decay
            else:
                cb += cd * span
            if bar is not None and (e % 50 == 0 or e == n_ep - 1):
                bar.n = float(t_imu[k] - t_imu[0])
                bar.refresh()
        else:
            phi = eye
        H.phi[e] = phi
        H.P_prior[e] = P
        k_prev = k

        # --- updates ------------------------------------------------------------------------------------
        dx = np.zeros(n_state)
        updated = False
        mi0 = mi
        w_now = gyro[k] - bg
        for gi in gnss_at.get(k, ()):
            a, b = gnss.bounds[gi], gnss.bounds[gi + 1]
            t_m = gnss.t_unique[gi]
            off = float(t_m - t_imu[k])
            rot = att.quat_to_rotmat(q)
            g_now = gravity.accel(r)
            r_m = r + v * off + 0.5 * g_now * off * off
            v_m = v + g_now * off
            r_ant, v_ant = model.antenna_state(r_m, v_m, rot, w_now, gnss.lever)
            nsat = b - a
            sats = gnss.transmit_states(gi, r_ant, v_ant, g_now, options.light_time_block_s)
            rho, rho_rate, los = predict_pseudorange(np.broadcast_to(r_ant, (nsat, 3)),
                                                     np.broadcast_to(v_ant, (nsat, 3)), cb + cd * off, cd, sats)
            rng = np.linalg.norm(sats.sat_pos_eci - r_ant, axis=1)
            H_rho, H_rate = model.pseudorange_jacobians(los, rng, sats.sat_vel_eci, v_ant, rot, w_now, gnss.lever,
                                                        n_state)
            if off != 0.0:
                H_rho[:, V_IDX] += H_rho[:, R_IDX] * off
                H_rho[:, CD_IDX] += off
            y_rho = gnss.rho[a:b] - rho
            y_rate = gnss.rate[a:b] - rho_rate
            n_ok = 0
            n_bad = 0
            for kind, use, Hm, y, var, key in (
                    (0, options.use_pseudorange, H_rho, y_rho, gnss.var_rho, "pseudorange"),
                    (1, options.use_pseudorange_rate, H_rate, y_rate, gnss.var_rate, "pseudorange_rate")):
                for j in range(nsat):
                    m_t[mi] = t_m
                    m_prn[mi] = gnss.prn[a + j]
                    m_kind[mi] = kind
                    if not use or not np.isfinite(y[j]):
                        mi += 1
                        continue
                    h = Hm[j]
                    ph = P @ h
                    s = float(h @ ph) + var
                    nu = float(y[j] - h @ dx)
                    nis = nu * nu / s
                    m_nis[mi] = nis
                    m_res[mi] = nu
                    if nis > gate1:
                        m_status[mi] = 1
                        counts[key + "_rejected"] += 1
                        n_bad += 1
                    else:
                        m_status[mi] = 0
                        counts[key + "_used"] += 1
                        if kind == 0:
                            n_ok += 1
                        gain = ph / s
                        dx += gain * nu
                        A = eye - np.outer(gain, h)
                        P = A @ P @ A.T + var * np.outer(gain, gain)
                        updated = True
                    mi += 1
            n_used_ep[e] += n_ok
            n_rej_ep[e] += n_bad
        for si in star_at.get(k, ()):
            off = float(star.t[si] - t_imu[k])
            q_m = att.quat_multiply(q, att.quat_from_rotvec(w_now * off)) if off != 0.0 else q
            z = att.quat_to_rotvec(att.quat_multiply(_quat_conj(q_m), star.q_ib[si]))
            nu = z - dx[TH_IDX]
            r_si = r_star if star_cov is None else star_cov[si]
            S = P[TH_IDX, TH_IDX] + r_si
            S_inv = np.linalg.inv(S)
            nis = float(nu @ S_inv @ nu)
            m_t[mi] = star.t[si]
            m_prn[mi] = 0
            m_kind[mi] = 2
            m_nis[mi] = nis
            m_res[mi] = float(np.linalg.norm(nu))
            if nis > gate3:
                m_status[mi] = 1
                counts["star_rejected"] += 1
            else:
                m_status[mi] = 0
                counts["star_used"] += 1
                star_used_ep[e] = 1
                gain = P[:, TH_IDX] @ S_inv
                dx += gain @ nu
                A = eye.copy()
                A[:, TH_IDX] -= gain
                P = A @ P @ A.T + gain @ r_si @ gain.T
                updated = True
            mi += 1
        for vi in vec_at.get(k, ()):
            a, b = vectors.bounds[vi], vectors.bounds[vi + 1]
            off = float(vectors.t_unique[vi] - t_imu[k])
            q_m = att.quat_multiply(q, att.quat_from_rotvec(w_now * off)) if off != 0.0 else q
            z_all, h_all = star_vector_residual(q_m, vectors.catalog[a:b], vectors.body[a:b])
            used_any = False
            for j in range(b - a):
                var = vectors.var[a + j]
                h = h_all[j]
                ph = P[:, TH_IDX] @ h.T
                S = h @ ph[TH_IDX] + var * np.eye(2)
                S_inv = np.linalg.inv(S)
                nu = z_all[j] - h @ dx[TH_IDX]
                nis = float(nu @ S_inv @ nu)
                m_t[mi] = vectors.t_unique[vi]
                m_prn[mi] = vectors.hip[a + j]
                m_kind[mi] = 3
                m_nis[mi] = nis
                m_res[mi] = float(np.linalg.norm(nu))
                if not np.isfinite(nis) or nis > gate2:
                    m_status[mi] = 1
                    counts["star_vector_rejected"] += 1
                else:
                    m_status[mi] = 0
                    counts["star_vector_used"] += 1
                    used_any = True
                    gain = ph @ S_inv
                    dx += gain @ nu
                    A = eye.copy()
                    A[:, TH_IDX] -= gain @ h
                    P = A @ P @ A.T + var * (gain @ gain.T)
                    updated = True
                mi += 1
            if used_any:
                star_used_ep[e] = 1

        # --- closed-loop feedback -------------------------------------------------------------------
        asym_ep[e] = np.max(np.abs(P - P.T)) / np.max(np.abs(P))
        P = 0.5 * (P + P.T)
        if updated:
            r = r + dx[R_IDX]
            v = v + dx[V_IDX]
            q = att.quat_multiply(q, att.quat_from_rotvec(dx[TH_IDX]))
            q = q / np.linalg.norm(q)
            bg = bg + dx[BG_IDX]
            ba = ba + dx[BA_IDX]
            cb += dx[CB_IDX]
            cd += dx[CD_IDX]
            if empirical:
                ea = ea + dx[EA_IDX]
        H.dx[e] = dx
        H.P_post[e] = P
        H.r[e] = r
        H.v[e] = v
        H.q[e] = q
        H.bg[e] = bg
        H.ba[e] = ba
        H.cb[e] = cb
        H.cd[e] = cd
        H.ea[e] = ea
        if live is not None:
            _log_live(live, t_imu[k], r, v, q, P, n_used_ep[e], n_rej_ep[e], star_used_ep[e], m_nis[mi0:mi])
    if bar is not None:
        bar.close()
    if live is not None:
        live.close()

    H.counts = counts
    if vectors is not None:
        H.star_coupling = "star_vectors"
    elif star is not None:
        H.star_coupling = "quaternion_cov" if star_cov is not None else "quaternion"
    H.monitor = {
        "n_gnss_used": n_used_ep, "n_gnss_rejected": n_rej_ep, "star_used": star_used_ep,
        "cov_asymmetry": asym_ep,
        "meas_t": m_t[:mi], "meas_prn": m_prn[:mi], "meas_kind": m_kind[:mi], "meas_status": m_status[:mi],
        "meas_nis": m_nis[:mi], "meas_residual": m_res[:mi],
    }
    return H


def covariance_health(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per covariance (N,n,n): smallest eigenvalue (SI, mixed units) and the condition number of the
    correlation matrix D^-1/2 P D^-1/2 (the raw condition number mixes units from 1e-14 rad^2/s^2 to 1e6 m^2
    and says nothing). The asymmetry max|P - P^T| / max|P| is measured in the filter before symmetrising."""
    Ps = 0.5 * (P + np.swapaxes(P, 1, 2))
    min_eig = np.linalg.eigvalsh(Ps)[:, 0]
    d = 1.0 / np.sqrt(np.clip(np.einsum("nii->ni", Ps), 1e-300, None))
    corr = Ps * d[:, :, None] * d[:, None, :]
    ev = np.linalg.eigvalsh(corr)
    cond = ev[:, -1] / np.clip(ev[:, 0], 1e-300, None)
    return min_eig, cond

