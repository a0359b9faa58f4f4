"""Error-state model of the reference EKF: state layout, F, G, Q (eqs. 11-15) and the measurement Jacobians.

Error state (17), true = estimate + error, except the attitude (right, body-frame perturbation as in DESIGN:
R_true = R_est Exp(dtheta)):

    x = [dr (3, m, J2000), dv (3, m/s, J2000), dtheta (3, rad, body), db_g (3, rad/s), db_a (3, m/s^2),
         d clock bias (m), d clock drift (m/s)]

It is the paper's eq. 12 with the 4-element dq replaced by dtheta. Continuous dynamics (eq. 11, 13):

    dr'     = dv
    dv'     = E dr + D dtheta - R db_a - R n_a + w_grav,  E = dg/dr (gravity gradient), D = -R [f x]
    dtheta' = -[w x] dtheta - db_g - n_g
    db_g'   = -db_g / tau_g + w_bg,   db_a' = -db_a / tau_a + w_ba          (first-order Markov)
    dcb'    = dcd + w_u,   dcd' = -beta dcd + w_ru                              (eq. 2)

with R = R(q_ib), f and w the bias-corrected specific force and body rate. The body-frame attitude error
replaces the paper's Omega(w) and Q(q) blocks by -[w x] and -I. Noise W = [n_g, n_a, w_bg, w_ba, w_u, w_ru]
(eq. 15) with power spectral densities: white sensor noise sigma^2 dt (sigma per sample at the IMU interval
dt), Markov drives 2 sigma_b^2 / tau, clock q_bias (m^2/s), q_drift (m^2/s^3); plus ``w_grav``, a white
acceleration standing for the estimator's J2 field against the real one (see :func:`noise_psd`).

Optionally (``empirical_sigma > 0``) three empirical accelerations ea (J2000, m/s^2) are appended, first-order
Gauss-Markov with stationary sigma and correlation time tau, entering dv' = ... + ea: the usual model of
unmodelled forces in spaceborne GPS navigation filters, here the gravity field beyond J2 (a correlated
acceleration that a white process represents only over one time scale).

Optionally the gyro calibration of eq. 9, w_meas = (I + K) w + b + n with K = S + M (S diagonal scale factors,
M zero-diagonal misalignments), is estimated as random constants appended after those: three scale factors
ds (``gyro_scale_sigma > 0``) and the six misalignments dm_ij, i != j, in row order xy, xz, yx, yz, zx, zy
(``gyro_misalignment_sigma > 0``). The mechanization applies the nominal K to the bias-corrected samples,
w = (I + K)^-1 (w_meas - b_g); to first order the calibration error enters the attitude like the bias:

    dtheta' = -[w x] dtheta - db_g - dK w - n_g,   dK w = diag(w) ds + sum_{i != j} e_i w_j dm_ij
    ds' = 0,   dm' = 0

All six misalignments are carried: each one is seen by the attitude once the body turns about the axis of its
column j (w_j != 0), so a hold (orbit rate about the pitch axis alone) observes the two of the pitch column and
slews about other axes the rest; the prior bounds those not yet seen. The measurements see the calibration
through the attitude alone: its share of the antenna's lever-arm velocity, R (dK w x l), is |dK| |w| |l| (5 um/s
for 300 ppm at 1 deg/s and 1 m) against a 0.2 m/s pseudorange rate, and its row of H is left at zero.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from fgnav.attitude import cross_one, skew_one
from fgnav.constants import SPEED_OF_LIGHT
from fgnav.runlog import GnssSpec, ImuSpec

N_STATE = 17
"""Size of the paper's error state (eq. 12 with dtheta); empirical accelerations, when used, follow (3 more)."""
R_IDX = slice(0, 3)
V_IDX = slice(3, 6)
TH_IDX = slice(6, 9)
BG_IDX = slice(9, 12)
BA_IDX = slice(12, 15)
CB_IDX = 15
CD_IDX = 16
EA_IDX = slice(17, 20)
ALL_STATES = slice(None)
"""Every column of the error state (a measurement Jacobian that may depend on any state)."""
STATE_ORDER = ("dr_x,dr_y,dr_z,dv_x,dv_y,dv_z,dtheta_x,dtheta_y,dtheta_z,bg_x,bg_y,bg_z,ba_x,ba_y,ba_z,"
               "clock_bias,clock_drift")
"""Covariance state order (SI: m, m/s, rad body-frame right perturbation, rad/s, m/s^2, m, m/s)."""
STATE_ORDER_EMPIRICAL = STATE_ORDER + ",ea_x,ea_y,ea_z"
"""State order with the empirical accelerations (J2000, m/s^2) appended."""
MISALIGNMENT_PAIRS = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))
"""(row i, column j) of the six gyro misalignment states, in state order (K_ij: body rate j sensed on axis i)."""
_AXES = "xyz"


def state_order(empirical: bool, scale: bool = False, misalignment: bool = False) -> str:
    """Covariance state order of a filter layout: :data:`STATE_ORDER`, then ea (J2000, m/s^2), gyro scale
    factors sg (dimensionless) and misalignments mg_ij (rad) when present."""
    order = STATE_ORDER_EMPIRICAL if empirical else STATE_ORDER
    if scale:
        order += "".join(f",sg_{a}" for a in _AXES)
    if misalignment:
        order += "".join(f",mg_{_AXES[i]}{_AXES[j]}" for i, j in MISALIGNMENT_PAIRS)
    return order


def gyro_calibration_matrix(scale: np.ndarray | None, misalignment: np.ndarray | None) -> np.ndarray:
    """K = S + M (3,3) of eq. 9 from the scale factors (3,) and misalignments (6,) in :data:`MISALIGNMENT_PAIRS`
    order (None: zero)."""
    K = np.zeros((3, 3))
    if scale is not None:
        K[np.diag_indices(3)] = scale
    if misalignment is not None:
        rows, cols = np.array(MISALIGNMENT_PAIRS).T
        K[rows, cols] = misalignment
    return K


def calibration_columns(w_b: np.ndarray, scale: bool, misalignment: bool) -> np.ndarray:
    """d(dK w)/d(calibration states) (3, 3 scale + 6 misalignment columns as present): diag(w) for the scale
    factors, w_j e_i for misalignment (i, j)."""
    blocks = []
    if scale:
        blocks.append(np.diag(w_b))
    if misalignment:
        rows, cols = np.array(MISALIGNMENT_PAIRS).T
        m = np.zeros((3, 6))
        m[rows, np.arange(6)] = np.asarray(w_b, float)[cols]
        blocks.append(m)
    return np.hstack(blocks) if blocks else np.zeros((3, 0))



@dataclass(frozen=True)
class NoiseModel:
    """Power spectral densities of the process noise (SI) and the Markov/clock time constants.

    gyro_psd (rad^2/s), accel_psd (m^2/s^3), gyro_bias_psd (rad^2/s^3), accel_bias_psd (m^2/s^5),
    clock_q_bias (m^2/s), clock_q_drift (m^2/s^3), gravity_psd (m^2/s^3, isotropic, on dv);
    gyro_bias_tau_s, accel_bias_tau_s (s), clock_beta (1/s).
    """

    gyro_psd: float
    accel_psd: float
    gyro_bias_psd: float
    accel_bias_psd: float
    gyro_bias_tau_s: float
    accel_bias_tau_s: float
    clock_q_bias: float
    clock_q_drift: float
    clock_beta: float
    gravity_psd: float
    empirical_sigma: float = 0.0
    empirical_tau_s: float = 300.0
    gyro_scale_sigma: float = 0.0
    gyro_misalignment_sigma: float = 0.0

    @property
    def n_core(self) -> int:
        """17, or 20 with empirical accelerations (empirical_sigma > 0): the states before the gyro calibration."""
        return N_STATE + 3 if self.empirical_sigma > 0 else N_STATE

    @property
    def n_calibration(self) -> int:
        """Gyro calibration states: 3 scale factors (gyro_scale_sigma > 0) + 6 misalignments (> 0)."""
        return 3 * (self.gyro_scale_sigma > 0) + 6 * (self.gyro_misalignment_sigma > 0)

    @property
    def n_state(self) -> int:
        """17 or 20 (empirical accelerations), plus the gyro calibration states."""
        return self.n_core + self.n_calibration

    @property
    def calibration_idx(self) -> slice:
        """Columns of the gyro calibration states (scale factors first, then misalignments; empty if none)."""
        return slice(self.n_core, self.n_state)

    @property
    def scale_idx(self) -> slice | None:
        """Columns of the gyro scale factors, or None."""
        return slice(self.n_core, self.n_core + 3) if self.gyro_scale_sigma > 0 else None

    @property
    def misalignment_idx(self) -> slice | None:
        """Columns of the gyro misalignments, or None."""
        return slice(self.n_state - 6, self.n_state) if self.gyro_misalignment_sigma > 0 else None

    @property
    def calibration_prior_var(self) -> np.ndarray:
        """Prior variances of the gyro calibration states (n_calibration,)."""
        return np.concatenate([np.full(3 if self.gyro_scale_sigma > 0 else 0, self.gyro_scale_sigma**2),
                               np.full(6 if self.gyro_misalignment_sigma > 0 else 0,
                                       self.gyro_misalignment_sigma**2)])


def noise_psd(imu: ImuSpec, gnss: GnssSpec | None, dt: float, gravity_psd: float, empirical_sigma: float = 0.0,
              empirical_tau_s: float = 300.0, gyro_scale_sigma: float = 0.0,
              gyro_misalignment_sigma: float = 0.0) -> NoiseModel:
    """Process noise from the run log's sensor specs: per-sample sigmas -> PSD = sigma^2 dt (eq. 15).

    A first-order Markov bias b' = -b/tau + w with stationary sigma_b has drive PSD 2 sigma_b^2 / tau; the
    optional empirical acceleration (J2000, stationary sigma, correlation time tau) likewise. The receiver
    clock (eq. 2) is driven by the GNSS spec's q_bias, q_drift and beta; a log without GNSS has no receiver,
    and its clock states stay at their initial values and sigmas (no drive). The gyro calibration states, when
    their prior sigmas are > 0, are random constants (no drive).
    """
    gyro_tau = imu.gyro_bias_tau_s
    accel_tau = imu.accel_bias_tau_s
    return NoiseModel(
        gyro_psd=imu.gyro_noise_sigma ** 2 * dt,
        accel_psd=imu.accel_noise_sigma ** 2 * dt,
        gyro_bias_psd=2.0 * imu.gyro_bias_sigma ** 2 / gyro_tau,
        accel_bias_psd=2.0 * imu.accel_bias_sigma ** 2 / accel_tau,
        gyro_bias_tau_s=gyro_tau,
        accel_bias_tau_s=accel_tau,
        clock_q_bias=gnss.clock_q_bias if gnss is not None else 0.0,
        clock_q_drift=gnss.clock_q_drift if gnss is not None else 0.0,
        clock_beta=gnss.clock_beta if gnss is not None else 0.0,
        gravity_psd=float(gravity_psd),
        empirical_sigma=float(empirical_sigma),
        empirical_tau_s=float(empirical_tau_s),
        gyro_scale_sigma=float(gyro_scale_sigma),
        gyro_misalignment_sigma=float(gyro_misalignment_sigma),
    )


@functools.lru_cache(maxsize=8)
def _constant_dynamics(noise: NoiseModel) -> np.ndarray:
    """The entries of F (:func:`error_dynamics`) that do not depend on the state: dr' = dv, dtheta' = -db_g,
    the Markov biases, the clock and the empirical accelerations (read only; copy before filling)."""
    n = noise.n_state
    F = np.zeros((n, n))
    F[R_IDX, V_IDX] = np.eye(3)
    F[TH_IDX, BG_IDX] = -np.eye(3)
    F[BG_IDX, BG_IDX] = -np.eye(3) / noise.gyro_bias_tau_s
    F[BA_IDX, BA_IDX] = -np.eye(3) / noise.accel_bias_tau_s
    F[CB_IDX, CD_IDX] = 1.0
    F[CD_IDX, CD_IDX] = -noise.clock_beta
    if noise.empirical_sigma > 0:
        F[V_IDX, EA_IDX] = np.eye(3)
        F[EA_IDX, EA_IDX] = -np.eye(3) / noise.empirical_tau_s
    F.flags.writeable = False
    return F


def error_dynamics(rot_ib: np.ndarray, f_b: np.ndarray, w_b: np.ndarray, grav_gradient: np.ndarray,
                   noise: NoiseModel) -> np.ndarray:
    """F (17,17) of eq. 13 for the body-frame attitude error, at attitude R(q_ib), specific force f_b,
    body rate w_b (bias- and calibration-corrected) and gravity gradient E = dg/dr (J2000, 1/s^2); (20,20) with
    the empirical accelerations (dv' += ea, ea' = -ea / tau); the gyro calibration states, when present, enter
    dtheta' through -d(dK w)/d(states) (:func:`calibration_columns`) and are constant."""
    F = _constant_dynamics(noise).copy()
    F[V_IDX, R_IDX] = grav_gradient
    F[V_IDX, TH_IDX] = -rot_ib @ skew_one(np.asarray(f_b, float))
    F[V_IDX, BA_IDX] = -rot_ib
    F[TH_IDX, TH_IDX] = -skew_one(np.asarray(w_b, float))
    if noise.n_calibration:
        F[TH_IDX, noise.calibration_idx] = -calibration_columns(w_b, noise.gyro_scale_sigma > 0,
                                                                noise.gyro_misalignment_sigma > 0)
    return F


def noise_covariance_rate(rot_ib: np.ndarray, noise: NoiseModel) -> np.ndarray:
    """G Q G^T (17,17) of eqs. 14-15 (continuous, per second), plus the gravity-mismatch PSD on dv.

    The accelerometer white noise enters dv through R(q) (isotropic PSD, so R q R^T = q I); the gyro noise
    enters dtheta directly in the body frame.
    """
    Qc = np.zeros((noise.n_state, noise.n_state))
    Qc[V_IDX, V_IDX] = np.eye(3) * (noise.accel_psd + noise.gravity_psd)
    Qc[TH_IDX, TH_IDX] = np.eye(3) * noise.gyro_psd
    Qc[BG_IDX, BG_IDX] = np.eye(3) * noise.gyro_bias_psd
    Qc[BA_IDX, BA_IDX] = np.eye(3) * noise.accel_bias_psd
    Qc[CB_IDX, CB_IDX] = noise.clock_q_bias
    Qc[CD_IDX, CD_IDX] = noise.clock_q_drift
    if noise.empirical_sigma > 0:
        Qc[EA_IDX, EA_IDX] = np.eye(3) * 2.0 * noise.empirical_sigma**2 / noise.empirical_tau_s
    return Qc


@functools.lru_cache(maxsize=16)
def _clock_block(q_bias: float, q_drift: float, beta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact Phi and Qd (2x2) of the clock model eq. 2 (bias' = drift + w_u, drift' = -beta drift + w_ru); the
    same few spans recur, so the results are kept (read only)."""
    phi, qd = _clock_block_exact(q_bias, q_drift, beta, dt)
    phi.flags.writeable = qd.flags.writeable = False
    return phi, qd


def _clock_block_exact(q_bias: float, q_drift: float, beta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    x = beta * dt
    if x < 1e-4:  # beta -> 0 limits, relative error < 1e-4 (the closed form cancels below this)
        phi = np.array([[1.0, dt], [0.0, 1.0]])
        qd = np.array([[q_bias * dt + q_drift * dt**3 / 3.0, q_drift * dt**2 / 2.0],
                       [q_drift * dt**2 / 2.0, q_drift * dt]])
        return phi, qd
    e1 = -np.expm1(-x)  # 1 - exp(-beta dt)
    e2 = -np.expm1(-2 * x)
    phi = np.array([[1.0, e1 / beta], [0.0, 1.0 - e1]])
    q11 = q_bias * dt + q_drift * (dt - 2 * e1 / beta + e2 / (2 * beta)) / beta**2
    q12 = q_drift * (e1 - e2 / 2) / beta**2
    q22 = q_drift * e2 / (2 * beta)
    return phi, np.array([[q11, q12], [q12, q22]])


@functools.lru_cache(maxsize=4)
def _identity(n: int) -> np.ndarray:
    """I (n, n), read only."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def discretize(F: np.ndarray, Qc: np.ndarray, dt: float, qc_diagonal: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Transition Phi and discrete process noise Qd over dt for constant F and Qc (``qc_diagonal``: Qc's
    diagonal when Qc is diagonal, so that F Qc is a scaling of F's columns).

    Phi = I + F dt + F^2 dt^2/2 + F^3 dt^3/6; Qd from the Van Loan integral int_0^dt Phi(s) Qc Phi(s)^T ds
    expanded to third order: Qc dt + (F Qc + Qc F^T) dt^2/2 + (F^2 Qc + 2 F Qc F^T + Qc F^T^2) dt^3/6.
    The expansion is exact for the double integrator (dr, dv); the neglected terms are of order |F dt|^3
    <= 1e-8 for dt <= 1 s (|E| ~ 2.4e-6 /s^2, |w| ~ 1e-3 rad/s, 1/tau ~ 2e-4 /s). The clock block, which
    is decoupled from the rest and whose beta may be large, is replaced by its exact solution.
    """
    Fdt = F * dt
    F2 = Fdt @ Fdt
    phi = _identity(len(F)) + Fdt + F2 / 2.0 + (F2 @ Fdt) / 6.0
    FQ = F * qc_diagonal if qc_diagonal is not None else F @ Qc
    # Qd = Qc dt + X + X^T with X = F Qc dt^2/2 + (F^2 Qc + F Qc F^T) dt^3/6 (F Qc F^T is symmetric, so its
    # 2 dt^3/6 splits between X and X^T): symmetric by construction
    half = FQ * (dt * dt / 2.0) + (F @ FQ + FQ @ F.T) * (dt**3 / 6.0)
    Qd = Qc * dt + half + half.T
    c = slice(CB_IDX, CD_IDX + 1)
    phi[c, c], Qd[c, c] = _clock_block(float(Qc[CB_IDX, CB_IDX]), float(Qc[CD_IDX, CD_IDX]),
                                       float(-F[CD_IDX, CD_IDX]), float(dt))
    return phi, Qd


# -- measurement Jacobians ----------------------------------------------------------------------------

_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def antenna_state(r_eci: np.ndarray, v_eci: np.ndarray, rot_ib: np.ndarray, w_b: np.ndarray,
                  lever_arm_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Antenna phase-centre position and velocity in J2000: r + R l, v + R (w x l)."""
    return r_eci + rot_ib @ lever_arm_b, v_eci + rot_ib @ cross_one(w_b, lever_arm_b)


def _antenna_columns(rot_ib: np.ndarray, w_b: np.ndarray, lever_arm_b: np.ndarray) -> np.ndarray:
    """B (6, 12): the columns [dr | dv | dtheta | db_g] of the antenna's position and (negated) velocity,
    d r_ant = dr - R [l x] dtheta and -d v_ant = -dv + R [(w x l) x] dtheta - R [l x] db_g, so that
    [d rho / d r_ant, 0] B and [d rate / d r_ant, -d rate / d v_ant] B are the rows' columns (3 x 3 products in
    scalar arithmetic: a dozen small array calls cost more)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot_ib.tolist()
    lx, ly, lz = lever_arm_b.tolist()
    wx, wy, wz = w_b.tolist()
    cx, cy, cz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx  # w x l

    def times_skew(x: float, y: float, z: float) -> list[list[float]]:
        """R [v x] for v = (x, y, z)."""
        return [[r01 * z - r02 * y, r02 * x - r00 * z, r00 * y - r01 * x],
                [r11 * z - r12 * y, r12 * x - r10 * z, r10 * y - r11 * x],
                [r21 * z - r22 * y, r22 * x - r20 * z, r20 * y - r21 * x]]

    rl = times_skew(lx, ly, lz)
    rc = times_skew(cx, cy, cz)
    out = []
    for i in range(3):
        e = [0.0, 0.0, 0.0]
        e[i] = 1.0
        out.append(e + [0.0, 0.0, 0.0] + [-x for x in rl[i]] + [0.0, 0.0, 0.0])
    for i in range(3):
        e = [0.0, 0.0, 0.0]
        e[i] = -1.0
        out.append([0.0, 0.0, 0.0] + e + rc[i] + [-x for x in rl[i]])
    return np.array(out)


def pseudorange_jacobians(los_unit: np.ndarray, range_m: np.ndarray, sat_vel_eci: np.ndarray,
                          v_ant_eci: np.ndarray, rot_ib: np.ndarray, w_b: np.ndarray,
                          lever_arm_b: np.ndarray, n_state: int = N_STATE) -> tuple[np.ndarray, np.ndarray]:
    """Rows H (M,17) of the pseudorange and of its rate (:func:`pseudorange_jacobian_rows`' two halves)."""
    H = pseudorange_jacobian_rows(los_unit, range_m, sat_vel_eci, v_ant_eci, rot_ib, w_b, lever_arm_b, n_state)
    m = len(H) // 2
    return H[:m], H[m:]


def pseudorange_jacobian_rows(los_unit: np.ndarray, range_m: np.ndarray, sat_vel_eci: np.ndarray,
                              v_ant_eci: np.ndarray, rot_ib: np.ndarray, w_b: np.ndarray,
                              lever_arm_b: np.ndarray, n_state: int = N_STATE) -> np.ndarray:
    """Rows H (2M,17) with respect to the error state: the M pseudoranges (eq. 1), then their M rates.

    rho = |r_sat(t - tau) - r_ant| + cb - c dt_sat, tau = geometric range / c; with u the unit line of sight
    receiver -> satellite, d rho = -u . d r_ant / (1 + u . v_sat / c) (light-time coupling) and
    d r_ant = dr - R [l x] dtheta. rho_rate = k u . (v_sat - v_ant) + cd - c dt_sat' (the shared
    model, :mod:`fgnav.gnss.geometry`, with k = 1 / (1 + u . v_sat / c)):
    d rho_rate / d r_ant = -k (v_rel - u (u . v_rel))^T / |r_sat - r_ant|, d/dv = -k u,
    v_ant = v + R Exp(dtheta) ((w - db_g) x l).
    """
    u = np.asarray(los_unit, float)
    m = len(u)
    k = (1.0 / (1.0 + np.einsum("ij,ij->i", u, sat_vel_eci) / SPEED_OF_LIGHT))[:, None]
    v_rel = sat_vel_eci - v_ant_eci
    d_rate_dr = (u * np.einsum("ij,ij->i", u, v_rel)[:, None] - v_rel) / np.asarray(range_m, float)[:, None]
    ku = k * u
    rows = np.empty((2 * m, 6))  # [d rho / d r_ant, 0] and [d rate / d r_ant, -d rate / d v_ant]
    rows[:m, :3] = -ku
    rows[:m, 3:] = 0.0
    rows[m:, :3] = k * d_rate_dr
    rows[m:, 3:] = ku
    H = np.zeros((2 * m, n_state))
    H[:, :12] = rows @ _antenna_columns(rot_ib, w_b, lever_arm_b)
    H[:m, CB_IDX] = 1.0
    H[m:, CD_IDX] = 1.0
    return H
