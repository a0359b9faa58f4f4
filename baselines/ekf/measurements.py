"""Measurement models of the reference EKF: each builds the innovation input (y, H, R, meta) of one update.

y is the measurement minus its prediction from the nominal state at the epoch (the error state is zero
there), H its Jacobian on the error state restricted to the columns ``cols`` it depends on (the others are
zero), R its noise covariance (a scalar r standing for r I). The filter's one update
(:meth:`fgnav.baselines.ekf.engine.ErrorStateEkf.update`) takes them all alike.

- pseudorange and pseudorange rate (Lu et al. 2011 eq. 1; the simulator's own light-time model
  :mod:`fgnav.gnss.geometry`, satellites from the log's broadcast ephemeris), one scalar per satellite;
- star-tracker quaternion q_ib: y = Log(q_pred^-1 q_meas) on the body-frame attitude error, H = I (3 dof);
- star direction (:mod:`fgnav.attitude_determination`): y = E^T (b_meas - R(q)^T u), H = E^T [b_pred x] on
  dtheta, R = sigma^2 I_2, one update per star.

A measurement at t_meas = t_imu[k] + off (0 <= off < one IMU interval) is predicted from the epoch state
extrapolated over off: r + v off + g off^2 / 2, v + g off, q Exp(w off), clock bias + drift off.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from fgnav import attitude as att
from fgnav.attitude_determination import star_vector_residual
from fgnav.baselines.ekf import model
from fgnav.baselines.ekf.model import ALL_STATES, CD_IDX, R_IDX, TH_IDX, V_IDX
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasKind
from fgnav.gnss.geometry import predict_pseudorange

if TYPE_CHECKING:
    from fgnav.baselines.ekf.engine import ErrorStateEkf, NominalState


class MeasMeta(NamedTuple):
    """Identity of a measurement for the monitors: time (s), kind, PRN or star catalog number (0: none)."""

    t: float
    kind: MeasKind
    prn: int


class Measurement(NamedTuple):
    """One update's input: y (scalar or (m,)), H ((c,) row for a scalar, else (m, c)) on the error-state
    columns ``cols``, R (variance, (m, m) covariance, or a scalar r for r I_m), and its identity."""

    y: float | np.ndarray
    H: np.ndarray
    R: float | np.ndarray
    meta: MeasMeta
    cols: slice = ALL_STATES


class GnssMeasurements:
    """Pseudoranges and rates of the run log grouped by receive time, with the satellite states at transmit
    time (light time) solved for blocks of receive epochs."""

    def __init__(self, log, earth, sigma_rho: float, sigma_rate: float, lever_arm_b: np.ndarray):
        from fgnav.gnss.ephemeris import BroadcastEphemeris
        from fgnav.gnss.geometry import satellite_starts

        g = log.gnss
        if log.ephemeris is None:
            raise FgnavInputError(f"{log.path}: '/gnss/ephemeris' is missing (needed for satellite positions)")
        self.epoch = log.epoch_gps_s
        self.t = g.t
        self.prn = g.prn
        self.rho = g.pseudorange
        self.rate = g.pseudorange_rate
        self.lever = lever_arm_b
        self.var_rho = sigma_rho**2
        self.var_rate = sigma_rate**2
        t_unique, start = np.unique(g.t, return_index=True)
        self.t_unique = t_unique
        self.bounds = np.append(start, len(g.t))
        self.starts = satellite_starts(BroadcastEphemeris.from_datasets(log.ephemeris), earth, self.epoch, g.t, g.prn)
        self._block = (-1, -1, 0, None)

    def transmit_states(self, gi: int, r_ant: np.ndarray, v_ant: np.ndarray, g_now: np.ndarray, block_s: float):
        """Satellite states at transmit time (shared light-time model) for the rows of receive epoch ``gi``.

        The satellites at t_rx - 75 ms (ephemeris and Earth orientation) are evaluated once for the whole log
        (:func:`fgnav.gnss.geometry.satellite_starts`); only the light time depends on the receiver.

        The light-time solution is computed for all epochs within ``block_s`` seconds at once, with the
        antenna position extrapolated from the current one (r + v dt + g dt^2 / 2, about 1.5 m off after
        10 s, more after a large update). A receiver position error d shifts the light time by |d|/c and
        the satellite by |v_sat| |d| / c = 1.3e-5 |d|: 0.1 mm for 10 m, far below the 15 m noise; the range
        itself is then computed from the actual antenna position by ``predict_pseudorange``.
        """
        from fgnav.gnss.geometry import light_time_from_starts

        first, last, a0, sats = self._block
        if not first <= gi < last:
            last = max(gi + 1, int(np.searchsorted(self.t_unique, self.t_unique[gi] + block_s, side="left")))
            a0, b0 = self.bounds[gi], self.bounds[last]
            ahead = (self.t[a0:b0] - self.t_unique[gi])[:, None]
            r_pred = r_ant + v_ant * ahead + 0.5 * g_now * ahead * ahead
            sats = light_time_from_starts(self.starts.subset(slice(a0, b0)), r_pred)
            self._block = (gi, last, a0, sats)
        rows = slice(self.bounds[gi] - a0, self.bounds[gi + 1] - a0)
        return sats.subset(rows)


class GnssRows(NamedTuple):
    """The rows of one receive epoch: time, PRNs (m,), pseudorange and rate residuals y (m,) (measured minus
    predicted) and their Jacobians H (m, n) on the whole error state; ``H`` (2m, n) holds both, the pseudorange
    rows first (``H_rho`` and ``H_rate`` are its two halves)."""

    t: float
    prn: np.ndarray
    y_rho: np.ndarray
    H_rho: np.ndarray
    y_rate: np.ndarray
    H_rate: np.ndarray
    H: np.ndarray


def gnss_rows(ekf: ErrorStateEkf | NominalState, gnss: GnssMeasurements, gi: int, block_s: float) -> GnssRows:
    """Pseudorange and rate residuals and Jacobians of receive epoch ``gi`` predicted from a nominal state at the
    filter's epoch (``ekf``: r, v, q, cb, cd, w_now, t; the filter itself or :meth:`ErrorStateEkf.nominal`).
    The satellites' transmit states come from the block of :meth:`GnssMeasurements.transmit_states` (the
    light time stays that of the block when the state is moved)."""
    a, b = gnss.bounds[gi], gnss.bounds[gi + 1]
    t_m = gnss.t_unique[gi]
    off = float(t_m - ekf.t)
    rot = att.quat_to_rotmat_one(ekf.q)
    g_now = ekf.gravity.accel(ekf.r)
    r_m, v_m = ekf.r, ekf.v
    if off != 0.0:
        r_m, v_m = r_m + v_m * off + 0.5 * g_now * off * off, v_m + g_now * off
    w_now = ekf.w_now
    r_ant, v_ant = model.antenna_state(r_m, v_m, rot, w_now, gnss.lever)
    sats = gnss.transmit_states(gi, r_ant, v_ant, g_now, block_s)
    rho, rho_rate, los = predict_pseudorange(r_ant, v_ant, ekf.cb + ekf.cd * off, ekf.cd, sats)
    d = sats.sat_pos_eci - r_ant
    rng = np.sqrt(np.einsum("ij,ij->i", d, d))
    H = model.pseudorange_jacobian_rows(los, rng, sats.sat_vel_eci, v_ant, rot, w_now, gnss.lever, ekf.n_state)
    m = b - a
    H_rho, H_rate = H[:m], H[m:]
    if off != 0.0:
        H_rho[:, V_IDX] += H_rho[:, R_IDX] * off
        H_rho[:, CD_IDX] += off
    return GnssRows(t_m, gnss.prn[a:b], gnss.rho[a:b] - rho, H_rho, gnss.rate[a:b] - rho_rate, H_rate, H)


def _attitude_at(ekf: ErrorStateEkf | NominalState, t_meas: float) -> np.ndarray:
    """Nominal q_ib carried from the epoch to t_meas with the current body rate: q Exp(w off)."""
    off = float(t_meas - ekf.t)
    return att.quat_times_exp_one(ekf.q, ekf.w_now * off) if off != 0.0 else ekf.q


_EYE3 = np.eye(3)


def star_quaternion(ekf: ErrorStateEkf | NominalState, t_meas: float, q_meas: np.ndarray,
                    noise_body: np.ndarray) -> Measurement:
    """Star-tracker attitude q_ib at t_meas with its body-frame noise covariance (3,3), rad^2:
    y = Log(q_pred^-1 q_meas), H = I on dtheta (R_true = R_est Exp(dtheta))."""
    z = att.quat_to_rotvec_one(att.quat_multiply_one(att.quat_conjugate(_attitude_at(ekf, t_meas)), q_meas))
    return Measurement(z, _EYE3, noise_body, MeasMeta(t_meas, MeasKind.STAR, 0), TH_IDX)


def star_directions(ekf: ErrorStateEkf, t_meas: float, catalog: np.ndarray, body: np.ndarray, var: np.ndarray,
                    hip: np.ndarray) -> list[Measurement]:
    """One 2-dof measurement per star of a frame at t_meas: catalog (K,3) J2000 and measured body (K,3) unit
    vectors, var (K,) sigma^2 per tangent axis (rad^2), hip (K,) catalog numbers."""
    z, h = star_vector_residual(_attitude_at(ekf, t_meas), catalog, body)
    return [Measurement(z[j], h[j], var[j], MeasMeta(t_meas, MeasKind.STAR_VECTOR, int(hip[j])), TH_IDX)
            for j in range(len(z))]
