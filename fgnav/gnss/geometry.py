"""The GPS pseudorange and pseudorange-rate model in J2000: one model for the simulator and the estimators.

Pseudorange (the paper's eq. 1, inertial form, receive time t_rx in GPS time):

    rho = |r_sat(t_rx - tau) - r_rx(t_rx)| + b_rx(t_rx) - c dt_sat(t_rx - tau)

with tau the light time, the solution of the fixed point c tau = |r_sat_J2000(t_rx - tau) - r_rx_J2000(t_rx)|.
The satellite position is computed in ITRF at the transmit time (broadcast or precise ephemeris) and
rotated to J2000 with the Earth orientation *at the transmit time*; in the inertial frame there is no
Sagnac term (the Earth's rotation during the light time is in the rotation matrices). b_rx (m) is the
receiver clock bias as a range, c dt_sat (m) the satellite clock offset (relativistic term and T_GD
included by the broadcast source).

Pseudorange rate, the exact time derivative of the above along the receive time:

    rho_dot = u . (v_sat - v_rx) / (1 + u . v_sat / c) + d_rx - c dt_sat_dot (1 - rho_geo_dot / c)

with u the unit line of sight from receiver to satellite, v_sat the satellite's J2000 velocity at
transmit time, d_rx (m/s) the receiver clock drift; the factor 1/(1 + u.v_sat/c) comes from the light
time shrinking or growing with the range. Ionosphere is not modelled; the Shapiro delay (< 2 cm) enters
through ``TransmitStates.path_delay_m`` when the precise code model (:mod:`fgnav.gnss.code_model`) fills it.

Jacobians for estimators (receiver states): d rho / d r_rx = -u (to 1e-5 relative), d rho / d b_rx = 1;
d rho_dot / d v_rx = -u, d rho_dot / d d_rx = 1, d rho_dot / d r_rx = -(I - u u^T)(v_sat - v_rx) / range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import GM_WGS84, OMEGA_EARTH_WGS84, SPEED_OF_LIGHT

_TAU_INITIAL_S = 0.075
_TAU_TOLERANCE_S = 1e-12
_MAX_ITERATIONS = 6


class _RowArrays:
    """A dataclass of per-row arrays: :meth:`subset` takes the same rows of every field."""

    def subset(self, rows):
        """The selected rows (slice, boolean mask or index array) of every field."""
        return type(self)(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))


@dataclass
class TransmitStates(_RowArrays):
    """Satellite states at the transmit times of a set of measurements (M rows).

    sat_pos_eci, sat_vel_eci: (M,3) J2000 position (m) and inertial velocity (m/s) at transmit time;
    sat_pos_ecef_tx: (M,3) ITRF position at transmit time (m); sat_clock_m: c dt_sat (m);
    sat_clock_rate_mps: c d(dt_sat)/dt (m/s); tau_s: light time (s) of the returned states;
    t_tx: transmit times (s since epoch); path_delay_m: signal path delays (m) added to the range by
    :func:`predict_pseudorange` (the Shapiro delay of the precise code model; zeros by default).
    Rows without a valid ephemeris are NaN.
    """

    sat_pos_eci: np.ndarray
    sat_vel_eci: np.ndarray
    sat_pos_ecef_tx: np.ndarray
    sat_clock_m: np.ndarray
    sat_clock_rate_mps: np.ndarray
    tau_s: np.ndarray
    t_tx: np.ndarray
    path_delay_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.path_delay_m is None:
            self.path_delay_m = np.zeros(np.shape(self.tau_s))

    @property
    def valid(self) -> np.ndarray:
        """Rows with a usable satellite state."""
        return np.isfinite(self.sat_clock_m) & np.isfinite(self.sat_pos_eci[:, 0])


def _rotate(rot: np.ndarray, vec: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", rot, vec)


def transmit_states_eci(
    source,
    earth,
    epoch_gps_s: int,
    t_rx: ArrayLike,
    prn: ArrayLike,
    r_rx_eci: ArrayLike,
    *,
    method: str = "taylor",
) -> TransmitStates:
    """Solve the light time and return the satellite states at transmit time in J2000.

    ``source``: a satellite source with ``sat_state_ecef(prn, epoch_gps_s, t)`` (BroadcastEphemeris,
    PreciseEphemeris); ``earth``: a ``fgnav.frames.EarthOrientation`` covering the transmit times;
    ``t_rx`` (M,) receive times (s since epoch_gps_s, GPS time); ``prn`` (M,); ``r_rx_eci`` (M,3) or (3,)
    receiver antenna positions in J2000 at t_rx (m).

    Solves c tau = |R(t_rx - tau) r_sat_itrf(t_rx - tau) - r_rx| by Newton iteration (derivative
    1 + u.v_sat/c) to 1e-13 s. ``method="taylor"`` (default, one ephemeris and one Earth-orientation
    evaluation per row): the satellite is evaluated in ITRF at t0 = t_rx - 75 ms, rotated to J2000 at
    t0 with its inertial velocity, and carried along its inertial path to t_rx - tau by the second-order
    expansion r(t0 - s) = r0 - v0 s + a0 s^2 / 2 (a0 two-body); with |s| < 0.03 s the neglected jerk and
    J2 terms are below 1e-7 m. ``method="iterate"`` re-evaluates the ephemeris and the rotation at each
    transmit-time estimate (two or three passes), the literal form; both agree to better than 1e-6 m.
    The broadcast record is chosen once per row (at t_rx - 75 ms) so every caller with the same rows
    uses the same record.
    """
    t_rx = np.atleast_1d(np.asarray(t_rx, dtype=np.float64))
    prn = np.broadcast_to(np.asarray(prn, dtype=np.int64), t_rx.shape)
    r_rx = np.broadcast_to(np.asarray(r_rx_eci, dtype=np.float64), t_rx.shape + (3,))
    if method == "taylor":
        return light_time_from_starts(satellite_starts(source, earth, epoch_gps_s, t_rx, prn), r_rx)
    if method != "iterate":
        raise ValueError(f"transmit_states_eci: method must be 'taylor' or 'iterate', got {method!r}")
    tau = np.full(t_rx.shape, _TAU_INITIAL_S)
    kwargs = {}
    if hasattr(source, "record_index"):
        kwargs["index"] = source.record_index(prn, epoch_gps_s, t_rx - tau)

    for iteration in range(_MAX_ITERATIONS):
        t_tx = t_rx - tau
        pos, vel, clock_s, clock_rate = source.sat_state_ecef(prn, epoch_gps_s, t_tx, **kwargs)
        if iteration == 0:
            # First pass: only the Newton slope needs a velocity; the Earth's rotation about the ITRF
            # pole gives it to 1e-6 relative.
            rot = earth.r_itrf_to_j2000(t_tx)
            r_sat = _rotate(rot, pos)
            spin = OMEGA_EARTH_WGS84 * np.stack([-pos[:, 1], pos[:, 0], np.zeros(len(pos))], 1)
            v_sat = _rotate(rot, vel + spin)
        else:
            r_sat, v_sat = earth.itrf_to_j2000(t_tx, pos, vel)
        d = r_sat - r_rx
        rng = np.linalg.norm(d, axis=1)
        step = (rng / SPEED_OF_LIGHT - tau) / (1.0 + np.einsum("ni,ni->n", d, v_sat) / (rng * SPEED_OF_LIGHT))
        finite = np.isfinite(step)
        if iteration > 0 and (not finite.any() or np.max(np.abs(step[finite])) < _TAU_TOLERANCE_S):
            break
        tau = np.where(finite, tau + step, tau)

    return TransmitStates(
        sat_pos_eci=r_sat,
        sat_vel_eci=v_sat,
        sat_pos_ecef_tx=pos,
        sat_clock_m=SPEED_OF_LIGHT * clock_s,
        sat_clock_rate_mps=SPEED_OF_LIGHT * clock_rate,
        tau_s=t_rx - t_tx,
        t_tx=t_tx,
    )



@dataclass
class SatelliteStarts(_RowArrays):
    """The receiver-independent part of the light-time solution of :func:`transmit_states_eci` (method
    ``"taylor"``): each row's satellite at t0 = t_rx - 75 ms, in ITRF (``pos0``, ``vel0``, clock ``clock0`` s,
    ``rate0`` s/s) and in J2000 (``r0``, ``v0``, two-body ``a0``), and its ITRF acceleration ``a_ecef``
    (two-body, Coriolis, centrifugal). Computed once for all rows, it serves any receiver position:
    :func:`light_time_from_starts`."""

    t_rx: np.ndarray
    pos0: np.ndarray
    vel0: np.ndarray
    clock0: np.ndarray
    rate0: np.ndarray
    r0: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    a_ecef: np.ndarray


def satellite_starts(source, earth, epoch_gps_s: int, t_rx: ArrayLike, prn: ArrayLike) -> SatelliteStarts:
    """The satellites of rows (t_rx, prn) at t0 = t_rx - 75 ms: one ephemeris and one Earth-orientation
    evaluation per row (``source``, ``earth`` as for :func:`transmit_states_eci`, the broadcast record chosen
    at t0)."""
    t_rx = np.atleast_1d(np.asarray(t_rx, dtype=np.float64))
    prn = np.broadcast_to(np.asarray(prn, dtype=np.int64), t_rx.shape)
    t0 = t_rx - _TAU_INITIAL_S
    kwargs = {"index": source.record_index(prn, epoch_gps_s, t0)} if hasattr(source, "record_index") else {}
    pos0, vel0, clock0, rate0 = source.sat_state_ecef(prn, epoch_gps_s, t0, **kwargs)
    r0, v0 = earth.itrf_to_j2000(t0, pos0, vel0)
    a0 = -GM_WGS84 * r0 / np.linalg.norm(r0, axis=1, keepdims=True) ** 3
    # ECEF acceleration: two-body - Coriolis - centrifugal about the ITRF pole (only its s^2 term is used).
    w = OMEGA_EARTH_WGS84
    a_ecef = -GM_WGS84 * pos0 / np.linalg.norm(pos0, axis=1, keepdims=True) ** 3
    a_ecef[:, 0] += 2.0 * w * vel0[:, 1] + w * w * pos0[:, 0]
    a_ecef[:, 1] += -2.0 * w * vel0[:, 0] + w * w * pos0[:, 1]
    return SatelliteStarts(t_rx, pos0, vel0, clock0, rate0, r0, v0, a0, a_ecef)


def light_time_from_starts(starts: SatelliteStarts, r_rx_eci: ArrayLike) -> TransmitStates:
    """Transmit states of the rows of ``starts`` seen from J2000 receiver positions ``r_rx_eci`` (M,3) or (3,):
    the satellite carried along its inertial path from t0 back by s, r(t0 - s) = r0 - v0 s + a0 s^2 / 2, and s
    solved by Newton iteration from |r(t0 - s) - r_rx| = c (75 ms + s) to 1e-13 s (the method ``"taylor"`` of
    :func:`transmit_states_eci`)."""
    r0, v0, a0 = starts.r0, starts.v0, starts.a0
    r_rx = np.broadcast_to(np.asarray(r_rx_eci, dtype=np.float64), r0.shape)
    s = np.linalg.norm(r0 - r_rx, axis=1) / SPEED_OF_LIGHT - _TAU_INITIAL_S
    for _ in range(_MAX_ITERATIONS + 2):
        r_s = r0 + s[:, None] * (-v0 + 0.5 * s[:, None] * a0)
        d = r_s - r_rx
        rng = np.linalg.norm(d, axis=1)
        slope = np.einsum("ni,ni->n", d, a0 * s[:, None] - v0) / rng - SPEED_OF_LIGHT
        step = -(rng - SPEED_OF_LIGHT * (_TAU_INITIAL_S + s)) / slope
        s = np.where(np.isfinite(step), s + step, s)
        if not np.any(np.abs(step) >= 1e-13):
            break
    r_sat = r0 + s[:, None] * (-v0 + 0.5 * s[:, None] * a0)
    v_sat = v0 - s[:, None] * a0
    pos_tx = starts.pos0 + s[:, None] * (-starts.vel0 + 0.5 * s[:, None] * starts.a_ecef)
    tau = _TAU_INITIAL_S + s
    return TransmitStates(
        sat_pos_eci=r_sat,
        sat_vel_eci=v_sat,
        sat_pos_ecef_tx=pos_tx,
        sat_clock_m=SPEED_OF_LIGHT * (starts.clock0 - starts.rate0 * s),
        sat_clock_rate_mps=SPEED_OF_LIGHT * starts.rate0,
        tau_s=tau,
        t_tx=starts.t_rx - tau,
    )


def predict_pseudorange(
    r_rx_eci: ArrayLike,
    v_rx_eci: ArrayLike,
    clock_bias_m: ArrayLike,
    clock_drift_mps: ArrayLike,
    sats: TransmitStates,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pseudorange (m), pseudorange rate (m/s) and unit line of sight (M,3), receiver -> satellite, J2000.

    ``r_rx_eci``, ``v_rx_eci``: receiver antenna position (m) and inertial velocity (m/s) at t_rx, (M,3) or
    (3,); ``clock_bias_m`` b_rx (m), ``clock_drift_mps`` d_rx (m/s), scalar or (M,); ``sats`` from
    :func:`transmit_states_eci`. Equations in the module docstring (eq. 1 of the paper, inertial form).
    """
    r_rx = np.asarray(r_rx_eci, dtype=np.float64)
    v_rx = np.asarray(v_rx_eci, dtype=np.float64)
    d = sats.sat_pos_eci - r_rx
    rng = np.linalg.norm(d, axis=-1)
    los = d / rng[:, None]
    v_sat = sats.sat_vel_eci
    u_vs = np.einsum("ni,ni->n", los, v_sat)
    u_vrx = np.einsum("ni,ni->n", los, v_rx) if v_rx.ndim == 2 else np.einsum("ni,i->n", los, v_rx)
    geo_rate = (u_vs - u_vrx) / (1.0 + u_vs / SPEED_OF_LIGHT)
    rho = rng + sats.path_delay_m + clock_bias_m - sats.sat_clock_m
    rho_rate = geo_rate + clock_drift_mps - sats.sat_clock_rate_mps * (1.0 - geo_rate / SPEED_OF_LIGHT)
    return rho, rho_rate, los


def pseudorange_rate_velocity_jacobian(los: np.ndarray, sats: TransmitStates) -> np.ndarray:
    """d rho_dot / d v_rx (M,3) of :func:`predict_pseudorange`'s rate, exact for its model: the rate is linear in
    the receiver velocity for a fixed line of sight u, with slope -u (1 + c dt_sat_dot / c) / (1 + u . v_sat / c)
    (the light-time factor of the geometric rate, and the satellite clock term's rho_geo_dot / c)."""
    u_vs = np.einsum("ni,ni->n", los, sats.sat_vel_eci)
    gain = (1.0 + sats.sat_clock_rate_mps / SPEED_OF_LIGHT) / (1.0 + u_vs / SPEED_OF_LIGHT)
    return -los * gain[:, None]
