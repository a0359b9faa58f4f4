"""Spaceborne GPS receiver model: visibility, antenna lever arm, receiver clock, noisy pseudoranges and rates.

Measurements follow the shared model of :mod:`fgnav.gnss.geometry` (the paper's eq. 1 in J2000, light
time solved, satellite rotated from ITRF at transmit time) plus white noise:

    rho_meas = rho(t) + n_rho,    rho_dot_meas = rho_dot(t) + n_rate,

time-tagged with the true GPS receive time t. The receiver clock (the paper's eq. 2) is a two-state
model in range units: bias b (m) and drift d (m/s),

    b_dot = d + w_b,    d_dot = -beta d + w_d,    E[w_b w_b] = q_bias delta(t),  E[w_d w_d] = q_drift delta(t),

with the oscillator's Allan-variance coefficients (Brown & Hwang, "Introduction to Random Signals and
Applied Kalman Filtering", 4th ed., sec. 9.3): q_bias = c^2 h0 / 2 (m^2/s), q_drift = 2 pi^2 c^2 h_-2
(m^2/s^3). Defaults are a TCXO: h0 = 2e-19 s, h_-2 = 2e-20 1/s. The clock is propagated by the exact
discretisation of :func:`clock_transition`.

Visibility of a satellite at an epoch (all must hold):
- the straight line of sight from the antenna to the satellite clears the WGS 84 ellipsoid inflated by
  ``mask_height`` (atmosphere grazing height, default 50 km), tested in ITRF at the receive time;
- the line of sight is within ``antenna_half_cone`` of the antenna boresight; the boresight is the
  local geocentric zenith of the antenna (default; half-cone 90 deg = above the local horizontal plane)
  or, when ``antenna_boresight_b`` is given, that body-frame axis rotated by q_ib;
- the ephemeris source has a valid healthy record;
then at most ``max_channels`` satellites are kept per epoch, those nearest the boresight.

Random streams: the generator passed in is split with ``rng.spawn(3)`` into clock, pseudorange-noise
and rate-noise streams, so changing one model never changes another's draws.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fgnav.attitude import quat_to_rotmat
from fgnav.constants import POLAR_RADIUS_WGS84, RADIUS_WGS84
from fgnav.errors import FgnavInputError
from fgnav.gnss.geometry import SPEED_OF_LIGHT, TransmitStates, predict_pseudorange, transmit_states_eci


@dataclass
class GnssSpec:
    """Receiver parameters, SI units (rad, m, s, Hz)."""

    rate_hz: float = 1.0
    pseudorange_sigma: float = 15.0
    pseudorange_rate_sigma: float = 0.2
    antenna_half_cone: float = np.pi / 2
    mask_height: float = 50e3
    max_channels: int = 12
    lever_arm_b: np.ndarray = field(default_factory=lambda: np.zeros(3))
    clock_h0: float = 2e-19
    clock_h_minus2: float = 2e-20
    clock_beta: float = 0.0
    clock_bias0: float = 0.0
    clock_drift0: float = 0.0
    antenna_boresight_b: np.ndarray | None = None

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": self.rate_hz > 0, "pseudorange_sigma": self.pseudorange_sigma >= 0,
            "pseudorange_rate_sigma": self.pseudorange_rate_sigma >= 0,
            "antenna_half_cone": 0 < self.antenna_half_cone <= np.pi, "mask_height": self.mask_height >= 0,
            "max_channels": self.max_channels >= 1, "clock_h0": self.clock_h0 >= 0,
            "clock_h_minus2": self.clock_h_minus2 >= 0, "clock_beta": self.clock_beta >= 0,
        }  # fmt: skip
        for name, ok in checks.items():
            if not ok:
                raise FgnavInputError(f"GnssSpec: field {name}: bad value {getattr(self, name)!r}")
        self.lever_arm_b = np.asarray(self.lever_arm_b, dtype=np.float64).reshape(3)

    @property
    def clock_q_bias(self) -> float:
        """White-noise PSD on the clock bias, c^2 h0 / 2 (m^2/s)."""
        return SPEED_OF_LIGHT**2 * self.clock_h0 / 2.0

    @property
    def clock_q_drift(self) -> float:
        """White-noise PSD on the clock drift, 2 pi^2 c^2 h_-2 (m^2/s^3)."""
        return 2.0 * np.pi**2 * SPEED_OF_LIGHT**2 * self.clock_h_minus2


def clock_transition(dt: ArrayLike, q_bias: float, q_drift: float, beta: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of the two-state clock over dt (s): Phi (...,2,2) and Q (...,2,2).

    State [b (m), d (m/s)], b_dot = d + w_b, d_dot = -beta d + w_d. For beta = 0:
    Phi = [[1, dt], [0, 1]], Q = [[q_b dt + q_d dt^3/3, q_d dt^2/2], [q_d dt^2/2, q_d dt]].
    For beta > 0 the integrals of exp(-beta s) replace the powers of dt (Brown & Hwang sec. 9.3).
    """
    dt = np.asarray(dt, dtype=np.float64)
    phi = np.zeros(dt.shape + (2, 2))
    q = np.zeros(dt.shape + (2, 2))
    if beta > 0.0:
        e1 = np.exp(-beta * dt)
        g = -np.expm1(-beta * dt) / beta
        h = -np.expm1(-2.0 * beta * dt) / (2.0 * beta)
        phi[..., 0, 0] = 1.0
        phi[..., 0, 1] = g
        phi[..., 1, 1] = e1
        q[..., 0, 0] = q_bias * dt + q_drift / beta**2 * (dt - 2.0 * g + h)
        q[..., 0, 1] = q[..., 1, 0] = q_drift / beta * (g - h)
        q[..., 1, 1] = q_drift * h
    else:
        phi[..., 0, 0] = phi[..., 1, 1] = 1.0
        phi[..., 0, 1] = dt
        q[..., 0, 0] = q_bias * dt + q_drift * dt**3 / 3.0
        q[..., 0, 1] = q[..., 1, 0] = q_drift * dt**2 / 2.0
        q[..., 1, 1] = q_drift * dt
    return phi, q


def simulate_clock(t: ArrayLike, spec: GnssSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Receiver clock bias (m) and drift (m/s) at increasing times t (s), exact discretisation per step."""
    t = np.asarray(t, dtype=np.float64)
    n = t.size
    bias = np.empty(n)
    drift = np.empty(n)
    if n == 0:
        return bias, drift
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise FgnavInputError("receiver clock: times must be strictly increasing")
    phi, q = clock_transition(dt, spec.clock_q_bias, spec.clock_q_drift, spec.clock_beta)
    z = rng.standard_normal((n - 1, 2))
    l11 = np.sqrt(np.maximum(q[:, 0, 0], 0.0))
    l21 = np.divide(q[:, 0, 1], l11, out=np.zeros(n - 1), where=l11 > 0)
    l22 = np.sqrt(np.maximum(q[:, 1, 1] - l21**2, 0.0))
    n_bias = l11 * z[:, 0]
    n_drift = l21 * z[:, 0] + l22 * z[:, 1]

    drift[0] = spec.clock_drift0
    if spec.clock_beta > 0.0:
        # d_k = e^{L_k} (d_0 + sum_j e^{-L_j} n_j), L_k = -beta (t_k - t_start), in chunks so e^{-L} stays finite.
        start = 0
        d0 = spec.clock_drift0
        while start < n - 1:
            span = t[start + 1 :] - t[start]
            stop = start + 1 + int(np.searchsorted(span, 30.0 / spec.clock_beta, side="right"))
            stop = max(stop, start + 2)
            lk = -spec.clock_beta * (t[start + 1 : stop] - t[start])
            drift[start + 1 : stop] = np.exp(lk) * (d0 + np.cumsum(np.exp(-lk) * n_drift[start : stop - 1]))
            d0 = drift[stop - 1]
            start = stop - 1
    else:
        drift[1:] = spec.clock_drift0 + np.cumsum(n_drift)
    bias[0] = spec.clock_bias0
    bias[1:] = spec.clock_bias0 + np.cumsum(phi[:, 0, 1] * drift[:-1] + n_bias)
    return bias, drift


def interpolate_truth(t_truth: np.ndarray, r: np.ndarray, v: np.ndarray, q: np.ndarray, w: np.ndarray | None,
                      t: np.ndarray):
    """Receiver truth at times t: samples where t hits the truth grid, else cubic Hermite (r, v), nlerp (q)."""
    idx = np.clip(np.searchsorted(t_truth, t), 1, len(t_truth) - 1)
    exact_hi = np.abs(t_truth[idx] - t) < 1e-9
    exact_lo = np.abs(t_truth[idx - 1] - t) < 1e-9
    if np.all(exact_hi | exact_lo):
        k = np.where(exact_hi, idx, idx - 1)
        return r[k], v[k], q[k], None if w is None else w[k]
    i0, i1 = idx - 1, idx
    h = (t_truth[i1] - t_truth[i0])[:, None]
    s = ((t - t_truth[i0]) / (t_truth[i1] - t_truth[i0]))[:, None]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    r_t = h00 * r[i0] + h10 * h * v[i0] + h01 * r[i1] + h11 * h * v[i1]
    dh00, dh10, dh01, dh11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    v_t = (dh00 * r[i0] + dh01 * r[i1]) / h + dh10 * v[i0] + dh11 * v[i1]
    q1 = q[i1] * np.sign(np.sum(q[i0] * q[i1], axis=1, keepdims=True) + 1e-300)
    q_t = (1 - s) * q[i0] + s * q1
    q_t /= np.linalg.norm(q_t, axis=1, keepdims=True)
    w_t = None if w is None else (1 - s) * w[i0] + s * w[i1]
    return r_t, v_t, q_t, w_t


def line_of_sight_clears_earth(r_from_ecef: np.ndarray, r_to_ecef: np.ndarray, height: float) -> np.ndarray:
    """True where the segment r_from -> r_to (ITRF, m) stays above the WGS 84 ellipsoid inflated by height."""
    scale = np.array([1.0, 1.0, (RADIUS_WGS84 + height) / (POLAR_RADIUS_WGS84 + height)])
    p0 = r_from_ecef * scale
    d = r_to_ecef * scale - p0
    s = np.clip(-np.einsum("ni,ni->n", p0, d) / np.einsum("ni,ni->n", d, d), 0.0, 1.0)
    closest = p0 + s[:, None] * d
    return np.linalg.norm(closest, axis=1) > RADIUS_WGS84 + height


@dataclass
class TrackedRows:
    """The satellites a receiver tracks at its epochs, one row per (epoch, satellite), sorted by epoch then PRN.

    ``epoch_index`` (M) index into the epochs, ``prn`` (M), ``rows`` (M) index into the epoch x PRN grid,
    ``sats`` the transmit states of those rows; per epoch ``r_ant_eci``/``v_ant_eci`` (E,3) the antenna
    position and inertial velocity (J2000, m, m/s), ``n_visible`` (before the channel limit), ``n_tracked``.
    """

    epoch_index: np.ndarray
    prn: np.ndarray
    rows: np.ndarray
    sats: TransmitStates
    r_ant_eci: np.ndarray
    v_ant_eci: np.ndarray
    n_visible: np.ndarray
    n_tracked: np.ndarray


def track_satellites(epoch_gps_s: int, t: np.ndarray, r_eci: np.ndarray, v_eci: np.ndarray, q_ib: np.ndarray,
                     w_ib_b: np.ndarray | None, spec: GnssSpec, source, earth) -> TrackedRows:
    """Visibility and channel limit (module docstring) at receive times ``t`` (E,) for the body states
    ``r_eci``, ``v_eci``, ``q_ib``, ``w_ib_b`` (E,.) at those times; the antenna is the body origin plus the
    lever arm rotated by q_ib (its velocity adds R_ib (w x lever) when the body rate is given)."""
    t = np.asarray(t, dtype=np.float64)
    rot_body = quat_to_rotmat(q_ib)
    lever = np.asarray(spec.lever_arm_b, dtype=np.float64).reshape(3)
    r_ant = r_eci + rot_body @ lever
    v_ant = v_eci if w_ib_b is None else v_eci + np.einsum("nij,nj->ni", rot_body, np.cross(w_ib_b, lever))

    prns = np.asarray(source.prns, dtype=np.int64)
    n_ep, n_sat = t.size, prns.size
    ep_row = np.repeat(np.arange(n_ep), n_sat)
    prn_row = np.tile(prns, n_ep)
    sats = transmit_states_eci(source, earth, epoch_gps_s, t[ep_row], prn_row, r_ant[ep_row])

    ok = sats.valid
    los = sats.sat_pos_eci - r_ant[ep_row]
    los /= np.linalg.norm(los, axis=1, keepdims=True)
    if spec.antenna_boresight_b is None:
        boresight = r_ant / np.linalg.norm(r_ant, axis=1, keepdims=True)
    else:
        axis_b = np.asarray(spec.antenna_boresight_b, dtype=np.float64)
        boresight = rot_body @ (axis_b / np.linalg.norm(axis_b))
    cos_off = np.einsum("ni,ni->n", los, boresight[ep_row])
    ok &= cos_off >= np.cos(spec.antenna_half_cone) - 1e-12
    rot_to_itrf = np.swapaxes(earth.r_itrf_to_j2000(t), 1, 2)
    r_ant_ecef = np.einsum("nij,nj->ni", rot_to_itrf, r_ant)
    sat_ecef_rx = np.einsum("nij,nj->ni", rot_to_itrf[ep_row], np.where(ok[:, None], sats.sat_pos_eci, 0.0))
    cand = np.flatnonzero(ok)
    ok[cand] = line_of_sight_clears_earth(r_ant_ecef[ep_row[cand]], sat_ecef_rx[cand], spec.mask_height)
    n_visible = np.bincount(ep_row[ok], minlength=n_ep)

    # Channel limit: per epoch, the max_channels satellites nearest the boresight.
    vis = np.flatnonzero(ok)
    order = vis[np.lexsort((-cos_off[vis], ep_row[vis]))]
    group_start = np.searchsorted(ep_row[order], ep_row[order], side="left")
    rank = np.arange(order.size) - group_start
    chosen = np.sort(order[rank < spec.max_channels])
    n_tracked = np.bincount(ep_row[chosen], minlength=n_ep)
    return TrackedRows(epoch_index=ep_row[chosen], prn=prn_row[chosen], rows=chosen, sats=sats.subset(chosen),
                       r_ant_eci=r_ant, v_ant_eci=v_ant, n_visible=n_visible, n_tracked=n_tracked)


def simulate_gnss(
    epoch_gps_s: int,
    t_truth: ArrayLike,
    r_eci: ArrayLike,
    v_eci: ArrayLike,
    q_ib: ArrayLike,
    t_epochs: ArrayLike,
    spec: GnssSpec,
    source,
    earth,
    rng: np.random.Generator,
    keep_mask: ArrayLike | None = None,
    w_ib_b: ArrayLike | None = None,
) -> dict[str, np.ndarray]:
    """Simulate the receiver's pseudoranges and pseudorange rates (module docstring for the models).

    Inputs: truth at ``t_truth`` (N,) s since epoch_gps_s: ``r_eci``, ``v_eci`` (N,3) of the body origin
    (m, m/s, J2000), ``q_ib`` (N,4), optional body rate ``w_ib_b`` (N,3) rad/s (for the lever-arm
    velocity); measurement epochs ``t_epochs`` (E,) within t_truth's span (interpolated if not on the
    grid); ``keep_mask`` (E,) bool, False where the receiver outputs nothing (outages: the clock runs on);
    ``source`` satellite source (BroadcastEphemeris / PreciseEphemeris); ``earth`` an EarthOrientation.

    Returns a dict: ``t`` (M), ``prn`` (M) int64, ``pseudorange`` (M) m, ``pseudorange_rate`` (M) m/s,
    ``sat_pos_eci`` (M,3) m, ``sat_vel_eci`` (M,3) m/s, ``sat_clock`` (M) m (c dt_sat), ``sat_clock_rate``
    (M) m/s, rows sorted by
    time then PRN; truth ``clock_bias`` (N) m and ``clock_drift`` (N) m/s at t_truth; ``clock_bias_at_t``
    and ``clock_drift_at_t`` (M) at the measurement rows; ``clock_q_bias`` (m^2/s), ``clock_q_drift``
    (m^2/s^3); per kept epoch ``epoch_t``, ``n_visible_per_epoch`` (before the channel limit) and
    ``n_tracked_per_epoch``.
    """
    t_truth = np.asarray(t_truth, dtype=np.float64)
    r_eci = np.asarray(r_eci, dtype=np.float64)
    v_eci = np.asarray(v_eci, dtype=np.float64)
    q_ib = np.asarray(q_ib, dtype=np.float64)
    t_epochs = np.asarray(t_epochs, dtype=np.float64)
    w = None if w_ib_b is None else np.asarray(w_ib_b, dtype=np.float64)
    keep = np.ones(t_epochs.shape, dtype=bool) if keep_mask is None else np.asarray(keep_mask, dtype=bool)
    if keep.shape != t_epochs.shape:
        raise FgnavInputError(f"simulate_gnss: keep_mask shape {keep.shape} != t_epochs shape {t_epochs.shape}")
    if t_epochs.size and (t_epochs.min() < t_truth[0] - 1e-9 or t_epochs.max() > t_truth[-1] + 1e-9):
        raise FgnavInputError("simulate_gnss: measurement epochs outside the truth time span")
    clock_rng, range_rng, rate_rng = rng.spawn(3)

    t_clock = np.union1d(t_truth, t_epochs)
    bias_all, drift_all = simulate_clock(t_clock, spec, clock_rng)
    k_truth = np.searchsorted(t_clock, t_truth)
    k_epoch = np.searchsorted(t_clock, t_epochs)

    t_kept = t_epochs[keep]
    r_b, v_b, q_b, w_b = interpolate_truth(t_truth, r_eci, v_eci, q_ib, w, t_kept)
    tracked = track_satellites(epoch_gps_s, t_kept, r_b, v_b, q_b, w_b, spec, source, earth)
    chosen, rows_ep, sel = tracked.rows, tracked.epoch_index, tracked.sats
    r_ant, v_ant = tracked.r_ant_eci, tracked.v_ant_eci
    n_visible, n_tracked = tracked.n_visible, tracked.n_tracked
    t_row, prn_row = t_kept[rows_ep], tracked.prn
    b_rows = bias_all[k_epoch[keep]][rows_ep]
    d_rows = drift_all[k_epoch[keep]][rows_ep]
    rho, rho_rate, _ = predict_pseudorange(r_ant[rows_ep], v_ant[rows_ep], b_rows, d_rows, sel)
    m = chosen.size
    pseudorange = rho + spec.pseudorange_sigma * range_rng.standard_normal(m)
    pseudorange_rate = rho_rate + spec.pseudorange_rate_sigma * rate_rng.standard_normal(m)
    return {
        "t": t_row,
        "prn": prn_row,
        "pseudorange": pseudorange,
        "pseudorange_rate": pseudorange_rate,
        "sat_pos_eci": sel.sat_pos_eci,
        "sat_vel_eci": sel.sat_vel_eci,
        "sat_clock": sel.sat_clock_m,
        "sat_clock_rate": sel.sat_clock_rate_mps,
        "clock_bias": bias_all[k_truth],
        "clock_drift": drift_all[k_truth],
        "clock_bias_at_t": b_rows,
        "clock_drift_at_t": d_rows,
        "clock_q_bias": spec.clock_q_bias,
        "clock_q_drift": spec.clock_q_drift,
        "epoch_t": t_kept,
        "n_visible_per_epoch": n_visible,
        "n_tracked_per_epoch": n_tracked,
    }
