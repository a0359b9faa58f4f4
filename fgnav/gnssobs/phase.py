"""The carrier-phase rows every free-fall estimator uses: ionosphere-free phase per arc, reduced like the code.

Each row holds the ionosphere-free carrier phase (m) of one satellite at one epoch, reduced to a geometric
range plus the receiver clock and the arc's ambiguity:

    y = Phi_IF + c dt_sat - d_shapiro - lambda_w w = |s - r_ant| + b + N_arc + noise,

Phi_IF = a lambda_1 L1 + b lambda_2 L2 (a, b of :func:`fgnav.gnss.corrections.iono_free_coefficients`: the first-order
ionosphere, an advance on the phase where it is a delay on the code, cancels as it does for the code),
s the satellite's phase centre at transmit time, w the wind-up (cycles, :mod:`fgnav.gnss.windup`, unwrapped
along the arc) and lambda_w = c / (f1 + f2) its ionosphere-free length. N_arc (m) is constant over a
continuous arc (:mod:`fgnav.gnssobs.arcs`) and holds the float ambiguities and the receiver and satellite phase
biases; the receiver clock b is the code's (the code-phase receiver bias goes into N_arc).

Phase rows belong to the code epochs of :class:`fgnav.gnssobs.prepared.PreparedCode` (same record); a
receiver that tags its code ``code_time_offset_s`` off its phase puts the phase at ``dt_state`` = t_phase -
t_epoch from the epoch's state: the antenna position is taken as r + v dt_state (the acceleration term is
below a nanometre at microseconds). The a-priori ambiguity of each arc is its first rows' phase minus the
single-point range and clock (``n_init``, metres of error), tied by the estimators with
``[phase] ambiguity_sigma_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgnav.attitude import orbit_frame_attitude
from fgnav.errors import FgnavInputError
from fgnav.gnss.code_model import elevation
from fgnav.gnss.corrections import LAMBDA_L1, LAMBDA_L2, iono_free_coefficients
from fgnav.gnss.satellite_attitude import gps_nominal_attitude
from fgnav.gnss.windup import IONO_FREE_WINDUP_M_PER_CYCLE, ZENITH_ANTENNA_AXES_B, unwrap_along_arcs, windup_fraction
from fgnav.gnssobs.arcs import L1_CODES, L2_CODES, ArcOptions, ArcSegmentation, segment_arcs
from fgnav.gnssobs.code import first_column
from fgnav.gnssobs.options import PhaseOptions
from fgnav.gnssobs.prepared import PreparedCode, central_velocity
from fgnav.gnssobs.weights import code_sigma
from fgnav.runlog import ObsLog, RunLog

#: A phase row is matched to the code epoch within this time (s).
_EPOCH_MATCH_S = 1e-3


def has_dual_frequency_phase(obs: ObsLog | None) -> bool:
    """True when the records hold carrier phase on both GPS bands."""
    return obs is not None and any(c in obs.values for c in L1_CODES) and any(c in obs.values for c in L2_CODES)


def phase_in_use(log: RunLog, options: PhaseOptions) -> bool:
    """Whether the estimators use the phase of ``log`` (``[phase] use``; ``on`` without phase is refused)."""
    present = has_dual_frequency_phase(log.obs)
    if options.use == "on" and not present:
        raise FgnavInputError(f"{log.path or 'run log'}: [phase] use = 'on' but /obs has no dual-frequency "
                              f"carrier phase (one of {', '.join(L1_CODES)} and one of {', '.join(L2_CODES)})")
    return options.use != "off" and present


@dataclass
class PreparedPhase:
    """Phase rows (K) on the code epochs, grouped in arcs (A); see the module docstring."""

    t: np.ndarray
    prn: np.ndarray
    epoch: np.ndarray
    dt_state: np.ndarray
    arc: np.ndarray
    arc_prn: np.ndarray
    arc_t: np.ndarray
    phase: np.ndarray
    y: np.ndarray
    sat_pos: np.ndarray
    windup_m: np.ndarray
    sigma: np.ndarray
    elevation: np.ndarray
    n_init: np.ndarray
    obs_row: np.ndarray
    segmentation: ArcSegmentation
    options: PhaseOptions

    def __len__(self) -> int:
        return len(self.t)

    @property
    def n_arcs(self) -> int:
        return len(self.arc_prn)

    def antenna_positions(self, code: PreparedCode, r_rows: np.ndarray, v_rows: np.ndarray) -> np.ndarray:
        """Antenna positions (K,3) at the phase instants from the epochs' centre-of-mass states (K,3 each)."""
        return antenna_at_phase(code, self.dt_state, r_rows, v_rows)

    def refresh(self, code: PreparedCode, r_rows: np.ndarray, v_rows: np.ndarray) -> None:
        """Satellite states, wind-up, ``y``, elevations and sigmas at the epochs' states (K,3 each)."""
        r_ant = self.antenna_positions(code, r_rows, v_rows)
        sats = code.satellites.transmit(self.t, self.prn, r_ant)
        self.sat_pos = sats.sat_pos_eci
        los = self.sat_pos - r_ant
        dist = np.linalg.norm(los, axis=1)
        ok = np.isfinite(dist)
        u = np.full(los.shape, np.nan)
        u[ok] = los[ok] / dist[ok, None]
        self.elevation = np.full(len(self.t), np.nan)
        self.elevation[ok] = elevation(r_ant[ok], u[ok])
        self.windup_m = np.zeros(len(self.t))
        if self.options.windup:
            self.windup_m = IONO_FREE_WINDUP_M_PER_CYCLE * self._windup_cycles(code, sats, -u, r_rows, v_rows, ok)
        self.y = self.phase + sats.sat_clock_m - sats.path_delay_m - self.windup_m
        self.sigma = code_sigma(self.elevation, self.options.phase_sigma_floor, self.options.phase_sigma_horizon)

    def _windup_cycles(self, code: PreparedCode, sats, k: np.ndarray, r_rows, v_rows, ok) -> np.ndarray:
        """Continuous wind-up per arc: nominal yaw-steering transmitter, zenith antenna on the nominal attitude."""
        frac = np.full(len(self.t), np.nan)
        rows = np.flatnonzero(ok)
        sun = code.satellites.sun.many(sats.t_tx[rows])[0]
        tx = gps_nominal_attitude(self.sat_pos[rows], sun)
        rx = orbit_frame_attitude(code.attitude_model, r_rows[rows], v_rows[rows]) @ ZENITH_ANTENNA_AXES_B
        frac[rows] = windup_fraction(k[rows], tx, rx)
        out = unwrap_along_arcs(frac, self.arc, self.t)
        return np.where(np.isfinite(out), out, 0.0)


def antenna_at_phase(code: PreparedCode, dt_state: np.ndarray, r_rows: np.ndarray, v_rows: np.ndarray) -> np.ndarray:
    """r + v dt_state + R_ib(r, v) l_b (K,3): the antenna at phase instants dt_state (K,) after the epochs of the
    centre-of-mass states r_rows, v_rows (K,3)."""
    return r_rows + v_rows * dt_state[:, None] + code.antenna_offset_eci(r_rows, v_rows)


def iono_free_phase_m(obs: ObsLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L1 cycles, L2 cycles, ionosphere-free phase in m) per row of ``obs`` (NaN where a band is missing)."""
    n = len(obs)
    l1 = first_column(obs, L1_CODES)
    l2 = first_column(obs, L2_CODES)
    l1 = np.full(n, np.nan) if l1 is None else l1
    l2 = np.full(n, np.nan) if l2 is None else l2
    a, b = iono_free_coefficients()
    return l1, l2, a * LAMBDA_L1 * l1 + b * LAMBDA_L2 * l2


def _interpolated_spp(code: PreparedCode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Single-point antenna positions and clocks at every code epoch, bridged linearly across epochs without a
    fix, and central-difference velocities (for the first linearisation and the a-priori ambiguities)."""
    spp = code.spp
    ok = spp.valid & np.all(np.isfinite(spp.r_ant), axis=1)
    t = code.epochs
    r = np.column_stack([np.interp(t, t[ok], spp.r_ant[ok, i]) for i in range(3)])
    clock = np.interp(t, t[ok], spp.clock[ok])
    return r, central_velocity(t, r), clock


def prepare_phase(log: RunLog, code: PreparedCode, options: PhaseOptions | None = None,
                  arc_options: ArcOptions | None = None) -> PreparedPhase | None:
    """The phase rows of ``log`` on the epochs of ``code`` (None when the phase is not in use)."""
    options = options or PhaseOptions()
    if not phase_in_use(log, options):
        return None
    obs = log.obs
    segmentation = segment_arcs(obs, arc_options)
    _, _, phase = iono_free_phase_m(obs)
    spp_ok = np.flatnonzero(code.spp.valid)
    t0, t1 = code.epochs[spp_ok[0]], code.epochs[spp_ok[-1]]
    index = np.clip(np.searchsorted(code.epochs, obs.t), 1, len(code.epochs) - 1)
    nearer_left = np.abs(obs.t - code.epochs[index - 1]) <= np.abs(obs.t - code.epochs[index])
    index = np.where(nearer_left, index - 1, index)
    dt = obs.t - code.epochs[index]
    keep = ((segmentation.arc >= 0) & np.isfinite(phase) & (np.abs(dt) <= _EPOCH_MATCH_S)
            & (code.epochs[index] >= t0) & (code.epochs[index] <= t1))
    rows = np.flatnonzero(keep)
    used_arcs, arc = np.unique(segmentation.arc[rows], return_inverse=True)
    first = np.full(len(used_arcs), np.inf)
    last = np.full(len(used_arcs), -np.inf)
    np.minimum.at(first, arc, obs.t[rows])
    np.maximum.at(last, arc, obs.t[rows])
    arc_t = np.column_stack([first, last])
    prepared = PreparedPhase(
        t=obs.t[rows], prn=obs.prn[rows].astype(np.int64), epoch=index[rows], dt_state=dt[rows], arc=arc,
        arc_prn=segmentation.arc_prn[used_arcs].astype(np.int64), arc_t=arc_t, phase=phase[rows],
        y=np.empty(len(rows)), sat_pos=np.empty((len(rows), 3)), windup_m=np.zeros(len(rows)),
        sigma=np.empty(len(rows)), elevation=np.empty(len(rows)), n_init=np.zeros(len(used_arcs)), obs_row=rows,
        segmentation=segmentation, options=options)
    r_ant, v, clock = _interpolated_spp(code)
    e = prepared.epoch
    r_com = r_ant[e] - code.antenna_offset_eci(r_ant[e], v[e])
    prepared.refresh(code, r_com, v[e])
    rng = np.linalg.norm(prepared.sat_pos - prepared.antenna_positions(code, r_com, v[e]), axis=1)
    prepared.n_init = _first_rows_mean(prepared.y - rng - clock[e], arc, prepared.t, len(used_arcs))
    return prepared


#: The a-priori ambiguity averages the phase-minus-single-point value over this many first rows of an arc.
_N_INIT_ROWS = 6


def _first_rows_mean(values: np.ndarray, arc: np.ndarray, t: np.ndarray, n_arcs: int) -> np.ndarray:
    """Per arc, the mean of ``values`` over its first :data:`_N_INIT_ROWS` finite rows in time (causal: what a
    real-time filter knows a minute into the arc)."""
    ok = np.flatnonzero(np.isfinite(values))
    order = ok[np.lexsort((t[ok], arc[ok]))]
    a = arc[order]
    start = np.r_[0, np.flatnonzero(np.diff(a)) + 1]
    rank = np.arange(len(order)) - np.repeat(start, np.diff(np.r_[start, len(order)]))
    take = order[rank < _N_INIT_ROWS]
    total = np.bincount(arc[take], values[take], n_arcs)
    count = np.bincount(arc[take], minlength=n_arcs)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)
