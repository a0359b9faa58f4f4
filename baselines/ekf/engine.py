"""The closed-loop error-state EKF of Lu, Yang, Zhou (2011) as one object: predict, update, feedback.

Nominal state x = (r, v, q_ib, b_g, b_a, clock bias, clock drift[, empirical acceleration][, gyro calibration
K, applied as w = (I + K)^-1 (w_meas - b_g)]) propagated by the strapdown mechanization (:mod:`fgnav.ins`) at
the IMU rate; error state dx (:mod:`fgnav.baselines.ekf.model`) with covariance P. One epoch is ``predict(k)``
(mechanization and covariance over the IMU samples up to k), any number of ``update`` calls (each measurement
against the error state accumulated so far, P of the moment) and ``feedback()`` (dx injected into the nominal
state and reset to zero).

Over an epoch span (<= ``cov_step_s``, 1 s) F is nearly constant (|F dt| <= 2.4e-6 for the gravity gradient,
1e-3 for the body rate), so F at the mid-span state with the third-order Van Loan expansion
(:func:`model.discretize`) is exact to ~1e-9; propagating P at the 100 Hz IMU rate would buy nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack

from fgnav import attitude as att
from fgnav import ins
from fgnav.baselines.ekf import model
from fgnav.baselines.ekf.model import ALL_STATES, BA_IDX, BG_IDX, CB_IDX, CD_IDX, EA_IDX, R_IDX, TH_IDX, V_IDX
from fgnav.estimate import MeasStatus
from fgnav.strapdown_spans import SpanCache, propagate_span


class UpdateResult(NamedTuple):
    """What :meth:`ErrorStateEkf.update` did: status (USED or GATED), the NIS nu^T S^-1 nu and the
    innovation nu = y - H dx (scalar or (m,))."""

    status: MeasStatus
    nis: float
    innovation: float | np.ndarray


class RowResults(NamedTuple):
    """What :func:`sequential_scalar_updates` did, per row: status (USED or GATED, as ints), the NIS
    nu_j^2 / S_j and the innovation nu_j, each against the state left by the rows before it."""

    status: np.ndarray
    nis: np.ndarray
    innovation: np.ndarray


class IteratedResult(NamedTuple):
    """What :func:`iterated_update` did: the new accumulated error state dx (n,), P+, and per row the
    innovation at the last linearisation, its standardised square nu_i^2 / S_ii (S without the robust
    weights) and the weight w_i applied (R_i / w_i)."""

    dx: np.ndarray
    P: np.ndarray
    innovation: np.ndarray
    nis: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class NominalState:
    """The filter's nominal state at its epoch, possibly moved by an error state (:meth:`ErrorStateEkf.nominal`):
    what the measurement models predict from (``t``, ``r``, ``v``, ``q``, ``bg``, ``cb``, ``cd``, the raw body
    rate ``gyro_now``, ``gravity``, ``n_state``)."""

    t: float
    r: np.ndarray
    v: np.ndarray
    q: np.ndarray
    bg: np.ndarray
    cb: float
    cd: float
    gyro_now: np.ndarray
    gravity: object
    n_state: int
    gyro_inverse: np.ndarray | None = None

    @property
    def w_now(self) -> np.ndarray:
        """Bias-corrected body rate (rad/s), with the gyro calibration ``gyro_inverse`` = (I + K)^-1 if any."""
        w = self.gyro_now - self.bg
        return w if self.gyro_inverse is None else self.gyro_inverse @ w


def initial_covariance(ini, noise: model.NoiseModel) -> np.ndarray:
    """Diagonal P0 from the run log's initial sigmas (``/initial``), empirical accelerations at their
    stationary sigma, gyro calibration states at their prior sigmas."""
    return np.diag(np.concatenate([np.asarray(ini.sigma_r, float) ** 2, np.asarray(ini.sigma_v, float) ** 2,
                                   np.asarray(ini.sigma_att, float) ** 2, np.asarray(ini.sigma_gyro_bias, float) ** 2,
                                   np.asarray(ini.sigma_accel_bias, float) ** 2,
                                   [float(ini.sigma_clock_bias) ** 2, float(ini.sigma_clock_drift) ** 2],
                                   np.full(noise.n_core - model.N_STATE, noise.empirical_sigma**2),
                                   noise.calibration_prior_var]))


class ErrorStateEkf:
    """Closed-loop error-state EKF on an IMU sample grid (t_imu (N,), uniform step dt; gyro, accel (N,3)).

    Public state after each call: ``t`` (s) and ``k`` (IMU index) of the epoch, nominal ``r``, ``v`` (J2000),
    ``q`` (q_ib), ``bg``, ``ba``, ``cb``, ``cd``, ``ea``, the gyro calibration ``kg`` (K of eq. 9, 3x3, zero
    unless estimated); ``P`` and the accumulated ``dx``; from the last
    ``predict`` ``phi`` and ``P_prior``; from the last ``feedback`` ``correction`` (the injected dx) and
    ``asymmetry`` (max|P - P^T| / max|P| before symmetrising).
    """

    def __init__(self, initial, t_imu: np.ndarray, gyro: np.ndarray, accel: np.ndarray, dt: float, gravity,
                 noise: model.NoiseModel):
        self.t_imu, self.gyro, self.accel, self.dt = t_imu, gyro, accel, dt
        self.gravity = gravity
        self.noise = noise
        self.n_state = noise.n_state
        self.empirical = noise.empirical_sigma > 0
        self.calibrated = noise.n_calibration > 0
        self._qc = model.noise_covariance_rate(np.eye(3), noise)
        diagonal = np.diag(self._qc).copy()
        self._qc_diagonal = diagonal if np.array_equal(np.diag(diagonal), self._qc) else None
        self._eye = np.eye(self.n_state)
        self.k = 0
        self.t = t_imu[0]
        self.r = np.asarray(initial.r_eci, float).copy()
        self.v = np.asarray(initial.v_eci, float).copy()
        self.q = np.asarray(initial.q_ib, float) / np.linalg.norm(initial.q_ib)
        self.bg = np.asarray(initial.gyro_bias, float).copy()
        self.ba = np.asarray(initial.accel_bias, float).copy()
        self.cb = float(initial.clock_bias)
        self.cd = float(initial.clock_drift)
        self.ea = np.zeros(3)
        self.kg = np.zeros((3, 3))
        self._kg_inverse = np.eye(3)
        self.P = initial_covariance(initial, noise)
        self.P_prior = self.P
        self.phi = self._eye
        self.dx = np.zeros(self.n_state)
        self.correction = self.dx
        self.asymmetry = 0.0
        self._corrected = False
        self._spans: SpanCache | None = None

    def plan_spans(self, epochs: np.ndarray) -> None:
        """The epochs (IMU sample indices, sorted) the coming ``predict`` calls will reach: the spans between
        consecutive ones take the terms of their samples made ahead, many spans at once
        (:class:`fgnav.strapdown_spans.SpanCache`, first order in the bias estimates' moves, which it bounds);
        any other span, and every span once the gyro calibration K is no longer zero (the terms take
        w = w_meas - b_g), is mechanized sample by sample."""
        self._spans = SpanCache(self.gyro, self.accel, self.dt, np.union1d([self.k], epochs))

    def rebase(self, t_imu: np.ndarray, gyro: np.ndarray, accel: np.ndarray, k: int) -> None:
        """Continue on another window of the IMU samples (a long log read in windows): the filter's current
        sample is ``k`` of the new arrays (the same time and sample as before)."""
        if abs(t_imu[k] - self.t) > 1e-6 * self.dt or not np.array_equal(gyro[k], self.gyro[self.k]):
            raise ValueError(f"IMU window starts its sample {k} at t = {t_imu[k]!r} s, the filter is at {self.t!r} s")
        self.t_imu, self.gyro, self.accel, self.k = t_imu, gyro, accel, k
        self._spans = None

    @property
    def w_now(self) -> np.ndarray:
        """Bias-corrected (and, with the calibration states, calibration-corrected) body rate at the epoch (rad/s)."""
        w = self.gyro[self.k] - self.bg
        return self._kg_inverse @ w if self.calibrated else w

    @property
    def gyro_inverse(self) -> np.ndarray | None:
        """(I + K)^-1 of the nominal gyro calibration, None when it is not estimated."""
        return self._kg_inverse if self.calibrated else None

    def predict(self, k: int) -> None:
        """Mechanize from the current IMU sample to sample k and propagate P over the span (eqs. 11-15):
        P <- Phi P Phi^T + Qd with F at the mid-span attitude, position, mean rate and specific force."""
        k0 = self.k
        if k <= k0:
            self.phi = self._eye
            self.P_prior = self.P
            return
        noise = self.noise
        start = ins.InsState(self.r, self.v, self.q)
        extra = self.ea if self.empirical else None
        spans = self._spans
        planned = None if spans is None or (self.calibrated and self.kg.any()) else spans.span(k0, k, self.bg, self.ba)
        if planned is not None:
            terms, row, d_g, d_a = planned
            block = propagate_span(terms, row, start, d_g, d_a, k - k0 + 1, self.dt, self.gravity, extra)
            accel_mean, gyro_mean = terms.accel_mean[row] - d_a, terms.gyro_mean[row] - d_g
        else:
            gyro = self.gyro[k0:k + 1] - self.bg
            if self.calibrated:  # w = (I + K)^-1 (w_meas - b_g), applied to the samples before the mechanization
                gyro = gyro @ self._kg_inverse.T
            accel = self.accel[k0:k + 1] - self.ba
            block = ins.propagate_short(start, gyro, accel, self.dt, self.gravity, extra)
            n = len(gyro)
            accel_mean, gyro_mean = np.add.reduce(accel) / n, np.add.reduce(gyro) / n
        span = (k - k0) * self.dt
        F = model.error_dynamics(att.quat_to_rotmat_one(block.q_mid), accel_mean, gyro_mean,
                                 self.gravity.gradient(block.r_mid), noise)
        self.phi, Qd = model.discretize(F, self._qc, span, self._qc_diagonal)
        self.P = self.phi @ self.P @ self.phi.T + Qd
        self.P_prior = self.P
        self.r, self.v, self.q = block.end.r_eci, block.end.v_eci, block.end.q_ib.copy()
        self.bg = self.bg * math.exp(-span / noise.gyro_bias_tau_s)
        self.ba = self.ba * math.exp(-span / noise.accel_bias_tau_s)
        if self.empirical:
            self.ea = self.ea * math.exp(-span / noise.empirical_tau_s)
        if noise.clock_beta > 0:
            decay = math.exp(-noise.clock_beta * span)
            self.cb += self.cd * (1.0 - decay) / noise.clock_beta
            self.cd *= decay
        else:
            self.cb += self.cd * span
        self.k = k
        self.t = self.t_imu[k]

    def update(self, y, H: np.ndarray, R, gate: float, cols: slice = ALL_STATES) -> UpdateResult:
        """One measurement update of this filter through :func:`gated_joseph_update` (its docstring says how)."""
        result, P = gated_joseph_update(self.P, self.dx, y, H, R, gate, cols, self._eye)
        if result.status == MeasStatus.USED:
            self.P = P
            self._corrected = True
        return result

    def update_rows(self, y: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float) -> RowResults:
        """The scalar updates of the rows y (m,), H (m, n), variances R (m,), in order, through
        :func:`sequential_scalar_updates` (the same as :meth:`update` row after row)."""
        result, P = sequential_scalar_updates(self.P, self.dx, y, H, R, gate, self._eye)
        if P is not self.P:
            self.P = P
            self._corrected = True
        return result

    def nominal(self, eta: np.ndarray | None = None) -> NominalState:
        """The nominal state moved by the error state ``eta`` (r + dr, v + dv, q Exp(dtheta), biases, clock);
        ``None``: the nominal state itself."""
        if eta is None:
            return NominalState(self.t, self.r, self.v, self.q, self.bg, self.cb, self.cd, self.gyro[self.k],
                                self.gravity, self.n_state, self.gyro_inverse)
        q = att.quat_multiply(self.q, att.quat_from_rotvec(eta[TH_IDX]))
        inverse = np.linalg.inv(np.eye(3) + self.kg + self._calibration(eta)) if self.calibrated else None
        return NominalState(self.t, self.r + eta[R_IDX], self.v + eta[V_IDX], q / np.linalg.norm(q),
                            self.bg + eta[BG_IDX], self.cb + eta[CB_IDX], self.cd + eta[CD_IDX], self.gyro[self.k],
                            self.gravity, self.n_state, inverse)

    def _calibration(self, dx: np.ndarray) -> np.ndarray:
        """dK (3,3) held by the calibration states of an error state."""
        noise = self.noise
        return model.gyro_calibration_matrix(None if noise.scale_idx is None else dx[noise.scale_idx],
                                             None if noise.misalignment_idx is None else dx[noise.misalignment_idx])

    def set_update(self, dx: np.ndarray, P: np.ndarray) -> None:
        """Take a block update computed outside (:func:`iterated_update`): the new accumulated dx and P+."""
        self.dx = dx
        self.P = P
        self._corrected = True

    def add_clock_step(self, size_m: float, variance_m2: float) -> None:
        """A known receiver clock jump at this epoch: clock bias += size_m, its variance += variance_m2 (the
        uncertainty of the size), counted as process noise of the epoch (also in ``P_prior``, for the RTS
        pass). Called before the epoch's updates."""
        self.cb += float(size_m)
        P = self.P.copy()
        P[CB_IDX, CB_IDX] += variance_m2
        self.P = P
        self.P_prior = P

    def add_attitude_variance(self, cov: np.ndarray) -> None:
        """Widen the attitude error covariance by ``cov`` (3, 3): a reset that lets the star tracker back in
        after the filter has refused it too long, counted as process noise of the epoch (also in ``P_prior``,
        for the RTS pass)."""
        P = self.P.copy()
        P[TH_IDX, TH_IDX] += cov
        self.P = P
        prior = self.P_prior.copy()
        prior[TH_IDX, TH_IDX] += cov
        self.P_prior = prior

    def feedback(self) -> None:
        """Symmetrise P, inject the accumulated error state into the nominal state (r += dr, v += dv,
        q <- q (x) Exp(dtheta), biases, clock, empirical accelerations, K += dK) and reset it to zero."""
        P = self.P
        self.asymmetry = abs(P - P.T).max() / abs(P).max()
        self.P = 0.5 * (P + P.T)
        dx = self.dx
        if self._corrected:
            self.r = self.r + dx[R_IDX]
            self.v = self.v + dx[V_IDX]
            self.q = att.quat_times_exp_one(self.q, dx[TH_IDX])
            self.bg = self.bg + dx[BG_IDX]
            self.ba = self.ba + dx[BA_IDX]
            self.cb += dx[CB_IDX]
            self.cd += dx[CD_IDX]
            if self.empirical:
                self.ea = self.ea + dx[EA_IDX]
            if self.calibrated:
                self.kg = self.kg + self._calibration(dx)
                self._kg_inverse = np.linalg.inv(np.eye(3) + self.kg)
        self.correction = dx
        self.dx = np.zeros(self.n_state)
        self._corrected = False


def _identity_minus(eye: np.ndarray, KH: np.ndarray, cols: slice) -> np.ndarray:
    """I - K H for K H given on the columns ``cols`` (the other columns of K H are zero)."""
    if cols == ALL_STATES:
        return eye - KH
    A = eye.copy()
    A[:, cols] -= KH
    return A


def _inverse_3x3(S: np.ndarray) -> np.ndarray:
    """S^-1 of a 3 x 3 matrix by its adjugate in scalar arithmetic (a star update's innovation covariance: the
    array inverse of so small a matrix costs four times as much); singular S raises as ``np.linalg.inv``."""
    (a, b, c), (d, e, f), (g, h, i) = S.tolist()
    co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co_a + b * co_b + c * co_c
    if det == 0.0 or not math.isfinite(det):
        return np.linalg.inv(S)
    r = 1.0 / det
    return np.array(((co_a * r, (c * h - b * i) * r, (b * f - c * e) * r),
                     (co_b * r, (a * i - c * g) * r, (c * d - a * f) * r),
                     (co_c * r, (b * g - a * h) * r, (a * e - b * d) * r)))


def gated_joseph_update(P: np.ndarray, dx: np.ndarray, y, H: np.ndarray, R, gate: float, cols: slice,
                        eye: np.ndarray) -> tuple[UpdateResult, np.ndarray]:
    """One measurement update, Joseph form, with a chi-square gate on the NIS (every measurement type of
    every filter of fgnav: the INS filter and the free-fall orbit filter).

    Innovation nu = y - H dx against the error state ``dx`` accumulated in this epoch, S = H P H^T + R,
    NIS = nu^T S^-1 nu; if NIS > ``gate`` (or is not finite) the measurement is GATED and nothing changes;
    else K = P H^T S^-1, dx += K nu (in place), P+ = (I - K H) P (I - K H)^T + K R K^T (Joseph: symmetric and
    positive whatever the rounding). H (m, c) acts on the error-state columns ``cols`` (the others are
    zero); a scalar y takes a row H (c,) and a variance R, divided instead of inverted; a scalar R with a
    vector y stands for R I_m. Returns the result and P+ (``P`` itself when gated).
    """
    if np.ndim(y) == 0:
        ph = P[:, cols] @ H
        s = float(H @ ph[cols]) + R
        nu = float(y - H @ dx[cols])
        nis = nu * nu / s
        if not nis <= gate:
            return UpdateResult(MeasStatus.GATED, nis, nu), P
        gain = ph / s
        dx += gain * nu
        A = _identity_minus(eye, np.outer(gain, H), cols)
        return UpdateResult(MeasStatus.USED, nis, nu), A @ P @ A.T + R * np.outer(gain, gain)
    isotropic = np.ndim(R) == 0
    pht = P[:, cols] @ H.T
    S = H @ pht[cols] + (R * np.eye(len(y)) if isotropic else R)
    S_inv = _inverse_3x3(S) if S.shape == (3, 3) else np.linalg.inv(S)
    nu = y - H @ dx[cols]
    nis = float(nu @ S_inv @ nu)
    if not nis <= gate:
        return UpdateResult(MeasStatus.GATED, nis, nu), P
    gain = pht @ S_inv
    dx += gain @ nu
    A = _identity_minus(eye, gain @ H, cols)
    noise = R * (gain @ gain.T) if isotropic else gain @ R @ gain.T
    return UpdateResult(MeasStatus.USED, nis, nu), A @ P @ A.T + noise


def _innovations(P: np.ndarray, dx: np.ndarray, y: np.ndarray, H: np.ndarray,
                 R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Innovations nu = y - H dx (m,), P H^T (n, m) and S = H P H^T + diag(R) (m, m) of uncorrelated rows."""
    pht = P @ H.T
    S = H @ pht
    S.flat[::len(S) + 1] += R
    return y - H @ dx, pht, S


def _leading_failures(nis: np.ndarray, gate: float) -> int:
    """How many rows at the front fail the gate (NIS > gate or not finite)."""
    passes = nis <= gate
    first = int(passes.argmax())
    return first if passes[first] else len(nis)


def _block_joseph(P: np.ndarray, dx: np.ndarray, C_inv: np.ndarray, pht: np.ndarray, nu: np.ndarray, H: np.ndarray,
                  R: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Block update of uncorrelated rows with S^-1 = C^-T C^-1 (``C_inv`` = C^-1): K = P H^T S^-1,
    dx += K nu (in place), and P+ = (I - K H) P (I - K H)^T + K diag(R) K^T (Joseph)."""
    gain = (pht @ C_inv.T) @ C_inv
    dx += gain @ nu
    A = eye - gain @ H
    return A @ P @ A.T + (gain * R) @ gain.T


def _inverse_cholesky(S: np.ndarray) -> np.ndarray:
    """C^-1 (lower triangular) of the Cholesky factor S = C C^T of a positive-definite S (LAPACK potrf, trtri)."""
    C, info = lapack.dpotrf(S, lower=1, clean=1)
    if info == 0:
        C, info = lapack.dtrtri(C, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"innovation covariance not positive definite (LAPACK info {info})")
    return C


def sequential_scalar_updates(P: np.ndarray, dx: np.ndarray, y: np.ndarray, H: np.ndarray, R: np.ndarray,
                              gate: float, eye: np.ndarray) -> tuple[RowResults, np.ndarray]:
    """The gated scalar Joseph updates (:func:`gated_joseph_update`) of the uncorrelated rows y_j, h_j, R_j
    (y (m,), H (m, n) on the whole error state, variances R (m,)) one after the other, computed per block.

    Row j, taken after the rows before it, sees the innovation and variance conditioned on them: with the
    Cholesky factorisation S = H P H^T + diag(R) = C C^T over those rows and w = C^-1 (y - H dx),
    nu_j|<j = w_j / (C^-1)_jj, S_j|<j = C_jj^2 = (C^-1)_jj^-2 and NIS_j = w_j^2. So the rows up to the first
    one with NIS_j > ``gate`` (or not finite) enter one block Joseph update, K = P H^T S^-1, dx += K nu (in
    place), P+ = (I - K H) P (I - K H)^T + K diag(R) K^T, which for a linear model at a fixed linearisation
    point is the posterior of the scalar updates one after the other (Bierman 1977, ch. 2), here equal to
    rounding. That row is GATED, and the rows after it start again from the updated state; rows failing on
    that state before any row passes are gated on their own NIS nu_j^2 / S_jj without a factorisation.
    Returns the rows' results and P+ (``P`` itself when every row is gated).
    """
    m = len(y)
    status = np.full(m, int(MeasStatus.USED))
    nis = np.empty(m)
    innovation = np.empty(m)
    rows = np.arange(m)
    every = True  # rows is every row, in order (the first pass): the arrays themselves serve
    while len(rows):
        nu, pht, S = _innovations(P, dx, y, H, R) if every else _innovations(P, dx, y[rows], H[rows], R[rows])
        marginal = nu * nu / S.diagonal()
        lead = _leading_failures(marginal, gate)
        if lead:
            gated = rows[:lead]
            status[gated], nis[gated], innovation[gated] = int(MeasStatus.GATED), marginal[:lead], nu[:lead]
            if lead == len(rows):
                break
            rows, nu, pht, S = rows[lead:], nu[lead:], pht[:, lead:], S[lead:, lead:]
            every = False
        C_inv = _inverse_cholesky(S)
        w = C_inv @ nu
        z2 = w * w
        fails = ~(z2 <= gate)
        n_ok = int(fails.argmax())
        n_ok = n_ok if fails[n_ok] else len(rows)
        if every and n_ok == m:  # every row passes: the usual epoch, without the row bookkeeping
            nis[:], innovation[:] = z2, w / C_inv.diagonal()
            P = _block_joseph(P, dx, C_inv, pht, nu, H, R, eye)
            break
        seen = slice(0, min(n_ok + 1, len(rows)))
        nis[rows[seen]], innovation[rows[seen]] = z2[seen], w[seen] / C_inv.diagonal()[seen]
        if n_ok:
            used = slice(0, n_ok)
            P = _block_joseph(P, dx, C_inv[used, used], pht[:, used], nu[used], H[rows[used]], R[rows[used]], eye)
        if n_ok == len(rows):
            break
        status[rows[n_ok]] = int(MeasStatus.GATED)
        rows = rows[n_ok + 1:]
        every = False
    return RowResults(status, nis, innovation), P


def iterated_update(P: np.ndarray, dx0: np.ndarray, linearise: Callable[[np.ndarray | None], tuple],
                    R: np.ndarray, iterations: int = 1, huber_k: float | None = None) -> IteratedResult:
    """Iterated (Bell & Cathey 1993) and Huber-weighted block update of m rows with noise R ((m,) variances or
    an (m, m) covariance).

    ``linearise(eta)`` returns the residual r = z - h(x (+) eta) and Jacobian H (m, n) at the nominal state moved
    by the error state eta (``None``: the nominal state). From the prior (P, accumulated dx0), iteration i
    linearises at eta_i (eta_0: the nominal state) and updates from the prior again:

        nu_i = r_i - H_i (dx0 - eta_i),   w_j = min(1, k / |nu_j / sqrt(S_jj)|),   S_jj = (H P H^T + R)_jj,
        R_w = W^-1/2 R W^-1/2,   K = P H^T (H P H^T + R_w)^-1,   eta_i+1 = dx0 + K nu_i;

    P+ = (I - K H) P (I - K H)^T + K R_w K^T with the last linearisation (Joseph). One iteration without
    ``huber_k`` is the EKF update; on a linear h every iteration gives it again (nu_i = y - H dx0). The Huber
    weights are recomputed at each iteration (iteratively reweighted with the relinearisation).
    """
    R_mat = np.diag(R) if np.ndim(R) == 1 else np.asarray(R, float)
    eta = None
    for _ in range(max(1, int(iterations))):
        r, H = linearise(eta)
        nu = r - H @ (dx0 if eta is None else dx0 - eta)
        pht = P @ H.T
        hph = H @ pht
        s = np.diag(hph) + np.diag(R_mat)
        z = np.abs(nu) / np.sqrt(s)
        weight = np.ones(len(nu)) if huber_k is None else np.where(z > huber_k, huber_k / np.maximum(z, 1e-300), 1.0)
        R_w = R_mat / np.sqrt(np.outer(weight, weight))
        gain = np.linalg.solve(hph + R_w, pht.T).T
        eta = dx0 + gain @ nu
    A = np.eye(len(dx0)) - gain @ H
    P_post = A @ P @ A.T + gain @ R_w @ gain.T
    return IteratedResult(eta, P_post, nu, nu * nu / s, weight)
