"""Dual-frequency observation records of a spaceborne receiver (the simulator's ``/obs``, RINEX 2 codes).

Per tracked satellite and epoch (tracking as :func:`fgnav.gnss.receiver.track_satellites`), with rho the
geometric pseudorange of :mod:`fgnav.gnss.geometry` (light time in J2000, antenna = body origin + lever arm
rotated by the attitude, receiver clock b, satellite clock of the source at transmit time, its
relativistic term included):

    P1 = rho + d_shapiro + I1                               + n_P1
    P2 = rho + d_shapiro + gamma I1 + (gamma - 1) c T_GD    + n_P2
    C1 = P1 - B_P1C1                                         + n_C1     (independent noise)
    D_i = -rho_dot / lambda_i + n_D   (Hz; RINEX sign: positive when the satellite approaches)
    lambda_i L_i = rho - c T_GD + d_shapiro - I_i + lambda_i (N_i,arc + s_i + w) + n_Li   (cycles; I_2 = gamma I1)
    S_i = base_i + gain_i sin(max(e, 0)) + n_S   (C/N0, dB-Hz)

gamma = (f1/f2)^2; I1 the topside ionosphere delay on L1 (:mod:`fgnav.gnss.ionosphere`); d_shapiro from
:func:`fgnav.gnss.corrections.shapiro_delay`. The satellite clock of a broadcast source holds -T_GD (the
L1 P(Y) clock, IS-GPS-200 20.3.3.3.3.2), so P2 carries (gamma - 1) c T_GD more and the iono-free
combination refers to the T_GD-free clock dt_sv; P1 - P2 = (1 - gamma)(I1 + c T_GD), whose satellite part
(1 - gamma) c T_GD is the P1-P2 code bias written to the products (zero for an SP3 source). B_P1C1 is the
satellite's P1-C1 bias (CODE convention: C1 + B_P1C1 is P1-like), drawn per PRN.

Code noise is white and elevation dependent, sigma(e) = sigma_zenith / sin(max(e, e_floor)), e the
elevation above the antenna's local geocentric horizontal plane (e_floor = 5 deg by default); Doppler and
C/N0 noise are white with constant sigmas. The Doppler carries no ionospheric rate.

Carrier phase. The phase has the code's geometry, clocks and Shapiro delay, the ionosphere with the opposite
sign (phase advance) and no T_GD (its clock is the T_GD-free dt_sv of the iono-free code: a constant per
satellite would be absorbed by the ambiguity anyway). Noise is white, sigma(e) = sigma_zenith / sin(max(e,
e_floor)) per frequency (2 mm at zenith by default). An arc is a satellite's run of consecutive tracked
epochs (:func:`tracking_arcs`; one missing epoch starts a new arc, and the first epoch of every arc but a
satellite's first has LLI bit 0 on L1 and L2). Each arc gets a float ambiguity per frequency, N_i = an
integer uniform in +-ambiguity_range_cycles plus a uniform fraction (receiver and satellite phase biases
make the iono-free ambiguity non-integer anyway). Cycle slips (:func:`draw_cycle_slips`) happen at a rate
per satellite-second on any epoch but an arc's first and add integers s_i (dN1, dN2) to the phase from that
epoch to the arc's end; a fraction of them is flagged with LLI bit 0, the rest are silent. Their sizes mix
(:data:`SLIP_KINDS`): dN1 = dN2 = +-1 or +-2 (invisible to the Melbourne-Wubbena widelane), dN2 = dN1 +- 1
with |dN1| <= 2, +-(9, 7) (3.2 mm in the geometry-free combination: visible to the widelane only) and large
independent ones (3-1000 cycles each). Wind-up w (cycles, the same on both frequencies):
:func:`fgnav.gnss.windup.windup_fraction` with k from the satellite at transmit time to the antenna, the
transmitter axes of the nominal yaw-steering attitude (J2000, Sun at transmit time), the receiver axes
R_ib(q_ib) ZENITH_ANTENNA_AXES_B, unwrapped along each arc; ``phase_windup = False`` leaves it out.

Time tags. ``"gps"``: epochs every interval in GPS time, t_tag = t. ``"receiver"``: the receiver samples
when its own clock reads a multiple of the interval, t_tag = t + b(t)/c, so t = t_tag - b(t)/c (solved by
fixed-point iteration); the receiver steers its clock back by whole milliseconds whenever |b/c| exceeds the
threshold (0.5 ms by default) at an epoch, the step taking effect half an interval before that epoch, and
the pseudoranges carry the steered clock b (the ``/truth`` clock).

Random streams: the generator passed in is split by ``rng.spawn`` into fixed slots (P1-C1 biases, then one
per signal of :data:`SIMULATED_SIGNALS`, then the arc ambiguities and the cycle slips), so adding a signal
never changes another's draws.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import numpy as np

from fgnav.attitude import quat_to_rotmat
from fgnav.ephemerides import sun_direction_j2000, sun_position_j2000
from fgnav.gnss.corrections import F_L1, F_L2, LAMBDA_L1, LAMBDA_L2, shapiro_delay
from fgnav.gnss.geometry import SPEED_OF_LIGHT, predict_pseudorange
from fgnav.gnss.ionosphere import l1_group_delay_m, thin_shell_mapping, topside_vertical_tec
from fgnav.gnss.receiver import GnssSpec, interpolate_truth, track_satellites
from fgnav.gnss.satellite_attitude import gps_nominal_attitude
from fgnav.gnss.windup import ZENITH_ANTENNA_AXES_B, unwrap_along_arcs, windup_fraction

#: Signals in their random-stream order (append only).
SIMULATED_SIGNALS = ("C1", "P1", "P2", "D1", "D2", "S1", "S2", "L1", "L2")
#: Random streams after the signals' (append only).
_PHASE_STREAMS = ("ambiguity", "slip")
#: Cycle-slip kinds and their probabilities: (name, probability).
SLIP_KINDS = (("equal_small", 0.35), ("unequal_small", 0.35), ("nine_seven", 0.10), ("large", 0.20))
#: PRNs that get a P1-C1 bias draw (fixed, so a bias does not depend on which satellites exist).
MAX_PRN = 63
GAMMA_L1_L2 = (F_L1 / F_L2) ** 2
_STEP_S = 1e-3


@dataclass(frozen=True)
class ObservationSpec:
    """The simulated receiver's observation settings, SI units (m, rad, Hz, dB-Hz, s, cycles; the cycle-slip
    rate per satellite-second)."""

    signals: tuple[str, ...] = ("C1", "P1", "P2")
    interval_s: float = 10.0
    time_tags: str = "gps"
    c1_sigma_zenith: float = 0.3
    p1_sigma_zenith: float = 0.3
    p2_sigma_zenith: float = 0.3
    sigma_elevation_floor: float = np.radians(5.0)
    doppler_sigma: float = 0.1
    snr_l1_base: float = 35.0
    snr_l1_gain: float = 15.0
    snr_l2_base: float = 30.0
    snr_l2_gain: float = 15.0
    snr_sigma: float = 0.5
    p1c1_bias_sigma: float = 0.5
    iono_vtec_day: float = 5.0
    iono_vtec_night: float = 1.0
    iono_shell_height: float = 400e3
    clock_steering_threshold: float = 0.5e-3
    l1_sigma_zenith: float = 0.002
    l2_sigma_zenith: float = 0.002
    phase_windup: bool = True
    ambiguity_range_cycles: float = 1e6
    cycle_slip_rate: float = 0.0
    cycle_slip_lli_fraction: float = 0.5

    @classmethod
    def from_section(cls, values: dict) -> ObservationSpec:
        """From the scenario's [gnss.observations] values (SI, by field name; ``enabled`` ignored)."""
        names = set(cls.__dataclass_fields__)
        return cls(**{k: (tuple(v) if k == "signals" else v) for k, v in values.items() if k in names})


def code_sigma(sigma_zenith: float, elevation: np.ndarray, floor: float) -> np.ndarray:
    """Code noise sigma (m): sigma_zenith / sin(max(e, floor))."""
    return sigma_zenith / np.sin(np.maximum(elevation, floor))


def signal_strength_indicator(snr_dbhz: np.ndarray) -> np.ndarray:
    """RINEX signal-strength flag 1-9 from C/N0 (dB-Hz): floor(C/N0 / 6) clipped to 1..9 (RINEX 3 table)."""
    return np.clip(np.floor(snr_dbhz / 6.0), 1, 9).astype(np.int8)


@dataclass
class ReceiverClock:
    """The receiver clock the observations carry: the free clock (linear between truth samples) minus the
    whole-millisecond steering steps. ``step_t`` (S,) GPS times of the steps, ``step_offset_s`` (S,) the
    cumulative offset removed from then on (s, whole ms)."""

    t_truth: np.ndarray
    free_bias_m: np.ndarray
    drift_mps: np.ndarray
    step_t: np.ndarray
    step_offset_s: np.ndarray

    def offset_s(self, t: np.ndarray) -> np.ndarray:
        """Cumulative steering offset (s) in force at times t."""
        t = np.asarray(t, dtype=float)
        if self.step_t.size == 0:
            return np.zeros(t.shape)
        k = np.searchsorted(self.step_t, t, side="right") - 1
        return np.where(k >= 0, self.step_offset_s[np.maximum(k, 0)], 0.0)

    def bias_m(self, t: np.ndarray) -> np.ndarray:
        """Steered clock bias (m) at times t."""
        return np.interp(t, self.t_truth, self.free_bias_m) - SPEED_OF_LIGHT * self.offset_s(t)

    def drift(self, t: np.ndarray) -> np.ndarray:
        """Clock drift (m/s) at times t (steps do not change it)."""
        return np.interp(t, self.t_truth, self.drift_mps)


def steered_clock(t_truth: np.ndarray, bias_m: np.ndarray, drift_mps: np.ndarray, t_tags: np.ndarray,
                  interval_s: float, threshold_s: float) -> ReceiverClock:
    """Millisecond steering of a free clock checked at the receiver's epochs ``t_tags`` (module docstring)."""
    free_s = np.interp(t_tags, t_truth, bias_m) / SPEED_OF_LIGHT
    step_t, step_offset = [], []
    offset, start = 0.0, 0
    while start < free_s.size:
        over = np.flatnonzero(np.abs(free_s[start:] - offset) > threshold_s)
        if over.size == 0:
            break
        i = start + int(over[0])
        offset += _STEP_S * np.round((free_s[i] - offset) / _STEP_S)
        step_t.append(t_tags[i] - 0.5 * interval_s - free_s[i])
        step_offset.append(offset)
        start = i + 1
    return ReceiverClock(t_truth, bias_m, drift_mps, np.asarray(step_t, float), np.asarray(step_offset, float))


def receive_times(t_tags: np.ndarray, clock: ReceiverClock) -> np.ndarray:
    """GPS receive times t of receiver-time tags: t = t_tag - b(t)/c by fixed-point iteration."""
    t = t_tags.copy()
    for _ in range(4):
        t = t_tags - clock.bias_m(t) / SPEED_OF_LIGHT
    return t


@dataclass
class TrackingArcs:
    """Continuous tracking arcs of observation rows: ``arc`` (M) the arc of each row (arcs numbered by PRN,
    then time), ``first`` (M) True on an arc's first row, ``restart`` (M) True on the first row of every arc
    but its satellite's first (LLI bit 0 there)."""

    arc: np.ndarray
    first: np.ndarray
    restart: np.ndarray

    @property
    def count(self) -> int:
        return int(self.arc.max()) + 1 if self.arc.size else 0


def tracking_arcs(epoch_number: np.ndarray, prn: np.ndarray) -> TrackingArcs:
    """Arcs of rows given each row's whole epoch number (t_tag / interval) and PRN: a satellite's run of
    consecutive epoch numbers; one missing epoch starts a new arc."""
    epoch_number = np.asarray(epoch_number, dtype=np.int64)
    prn = np.asarray(prn, dtype=np.int64)
    order = np.lexsort((epoch_number, prn))
    e, k = epoch_number[order], prn[order]
    new_sat = np.r_[True, k[1:] != k[:-1]]
    new_arc = new_sat | np.r_[True, np.diff(e) != 1]
    arc, first, restart = (np.empty(e.size, np.int64), np.empty(e.size, bool), np.empty(e.size, bool))
    arc[order] = np.cumsum(new_arc) - 1
    first[order] = new_arc
    restart[order] = new_arc & ~new_sat
    return TrackingArcs(arc, first, restart)


def cycle_slip_sizes(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(dN1, dN2) integer cycles of n slips drawn from the mixture :data:`SLIP_KINDS` (module docstring)."""
    kind = rng.choice(len(SLIP_KINDS), size=n, p=[w for _, w in SLIP_KINDS])
    sign = rng.choice(np.array([-1, 1]), size=(n, 2))
    small = rng.integers(1, 3, size=n)
    step = rng.choice(np.array([-1, 1]), size=n)
    large = rng.integers(3, 1001, size=(n, 2))
    dn1 = np.select([kind == 0, kind == 1, kind == 2], [small, small, 9], large[:, 0]) * sign[:, 0]
    dn2 = np.select([kind == 0, kind == 1, kind == 2], [small * sign[:, 0], (small + step) * sign[:, 0],
                                                          7 * sign[:, 0]], large[:, 1] * sign[:, 1])
    return dn1.astype(np.int64), dn2.astype(np.int64)


@dataclass
class CycleSlips:
    """Slips drawn on observation rows: ``row`` (S) where each happens, ``dn1``/``dn2`` (S) cycles,
    ``flagged`` (S) LLI set; ``cum_n1``/``cum_n2`` (M) the sum of an arc's slips up to each row."""

    row: np.ndarray
    dn1: np.ndarray
    dn2: np.ndarray
    flagged: np.ndarray
    cum_n1: np.ndarray
    cum_n2: np.ndarray


def _cumulative_along_arcs(step: np.ndarray, arc: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Running sum of ``step`` over each arc's rows in time order (row included)."""
    order = np.lexsort((t, arc))
    c = np.cumsum(step[order])
    start = np.r_[True, arc[order][1:] != arc[order][:-1]]
    base = (c - step[order])[np.flatnonzero(start)][np.cumsum(start) - 1]
    out = np.empty(step.size, dtype=step.dtype)
    out[order] = c - base
    return out


def draw_cycle_slips(arcs: TrackingArcs, t: np.ndarray, rate_per_s: float, interval_s: float,
                     lli_fraction: float, rng: np.random.Generator) -> CycleSlips:
    """Cycle slips: each row but an arc's first slips with probability rate * interval (a Poisson rate per
    satellite-second sampled at the epochs), sizes from :func:`cycle_slip_sizes`, a fraction flagged."""
    m = t.size
    hit = (rng.random(m) < rate_per_s * interval_s) & ~arcs.first
    row = np.flatnonzero(hit)
    dn1, dn2 = cycle_slip_sizes(row.size, rng)
    flagged = rng.random(row.size) < lli_fraction
    step1, step2 = np.zeros(m, np.int64), np.zeros(m, np.int64)
    step1[row], step2[row] = dn1, dn2
    return CycleSlips(row, dn1, dn2, flagged, _cumulative_along_arcs(step1, arcs.arc, t),
                      _cumulative_along_arcs(step2, arcs.arc, t))


def carrier_windup(epoch_gps_s: int, r_sat_eci: np.ndarray, t_tx: np.ndarray, r_ant_eci: np.ndarray,
                   q_ib: np.ndarray, arc: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Continuous wind-up (cycles) per row: line of sight satellite (at transmit time ``t_tx``) -> antenna,
    GPS nominal yaw-steering axes with the Sun at transmit time, receiver axes R_ib(q_ib) ZENITH_ANTENNA_AXES_B
    (all J2000), unwrapped along each arc (:mod:`fgnav.gnss.windup`)."""
    k = r_ant_eci - r_sat_eci
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    tx = gps_nominal_attitude(r_sat_eci, sun_position_j2000(epoch_gps_s, t_tx))
    rx = quat_to_rotmat(q_ib) @ ZENITH_ANTENNA_AXES_B
    return unwrap_along_arcs(windup_fraction(k, tx, rx), arc, t)


def _arc_ambiguities(n_arcs: int, range_cycles: float, rng: np.random.Generator) -> np.ndarray:
    """(n_arcs, 2) float ambiguities (cycles) on L1 and L2: uniform integers in +-range plus a uniform fraction."""
    whole = rng.integers(-int(range_cycles), int(range_cycles) + 1, size=(n_arcs, 2))
    return whole + rng.random((n_arcs, 2))


def _group_delay_m(source, epoch_gps_s: int, prn: np.ndarray, t_rx: np.ndarray) -> np.ndarray:
    """c T_GD (m) of each row's broadcast record (0 for a source without T_GD, e.g. SP3)."""
    if "tgd" not in inspect.signature(source.sat_state_ecef).parameters:
        return np.zeros(prn.size)
    t0 = t_rx - 0.075
    kwargs = {"index": source.record_index(prn, epoch_gps_s, t0)} if hasattr(source, "record_index") else {}
    with_tgd = source.sat_state_ecef(prn, epoch_gps_s, t0, tgd=True, **kwargs)[2]
    without = source.sat_state_ecef(prn, epoch_gps_s, t0, tgd=False, **kwargs)[2]
    return SPEED_OF_LIGHT * (without - with_tgd)


def simulate_observations(epoch_gps_s: int, t_truth: np.ndarray, r_eci: np.ndarray, v_eci: np.ndarray,
                          q_ib: np.ndarray, w_ib_b: np.ndarray | None, clock_bias_m: np.ndarray,
                          clock_drift_mps: np.ndarray, gnss: GnssSpec, spec: ObservationSpec, source, earth,
                          rng: np.random.Generator,
                          outages: list[tuple[float, float]] | tuple = ()) -> dict[str, object]:
    """Simulate the observation records (module docstring for the models).

    Inputs: truth at ``t_truth`` (N,) s since epoch_gps_s (body origin ``r_eci``, ``v_eci`` (N,3), ``q_ib``
    (N,4), optional ``w_ib_b``), the free receiver clock ``clock_bias_m`` / ``clock_drift_mps`` (N,) at
    t_truth, the receiver's tracking settings ``gnss``, ``spec``, a satellite ``source``, an
    EarthOrientation ``earth``; ``outages`` GPS-time windows [start, end) without records.

    Returns a dict: ``t``, ``t_tag``, ``prn`` (M) rows sorted by time then PRN; ``values`` and ``ssi``
    (code -> (M,)) for the requested signals; ``elevation`` (M) rad; ``clock`` the :class:`ReceiverClock`;
    ``clock_bias_truth`` (N) steered clock at t_truth (m); ``p1c1_m`` (MAX_PRN,) the P1-C1 bias of PRN
    k at index k - 1 (m); ``group_delay_m`` (M) c T_GD of each row; with carrier phase ``lli`` (code -> (M,)
    int8 for L1/L2) and ``phase_truth``: ``phase_arcs`` (prn, t_start, t_end, n1_cycles, n2_cycles per arc),
    ``phase_slips`` (t, prn, arc, dn1, dn2, lli_flagged per slip), ``phase_arc`` (M) and
    ``phase_windup_cycles`` (M) per row (None without phase).
    """
    bias_rng, *signal_rngs = rng.spawn(1 + len(SIMULATED_SIGNALS) + len(_PHASE_STREAMS))
    noise = dict(zip(SIMULATED_SIGNALS + _PHASE_STREAMS, signal_rngs, strict=True))
    p1c1 = spec.p1c1_bias_sigma * bias_rng.standard_normal(MAX_PRN)

    t_end = float(t_truth[-1])
    t_tags = np.arange(0.0, t_end + 1e-9, spec.interval_s)
    if spec.time_tags == "receiver":
        clock = steered_clock(t_truth, clock_bias_m, clock_drift_mps, t_tags, spec.interval_s,
                              spec.clock_steering_threshold)
        t_ep = receive_times(t_tags, clock)
    else:
        clock = ReceiverClock(t_truth, clock_bias_m, clock_drift_mps, np.zeros(0), np.zeros(0))
        t_ep = t_tags.copy()
    keep = (t_ep >= t_truth[0]) & (t_ep <= t_end)
    for start, end in outages:
        keep &= ~((t_ep >= start) & (t_ep < end))
    t_ep, t_tags = t_ep[keep], t_tags[keep]

    r_b, v_b, q_b, w_b = interpolate_truth(t_truth, r_eci, v_eci, q_ib, w_ib_b, t_ep)
    tracked = track_satellites(epoch_gps_s, t_ep, r_b, v_b, q_b, w_b, gnss, source, earth)
    ep, prn, sats = tracked.epoch_index, tracked.prn, tracked.sats
    t = t_ep[ep]
    r_ant, v_ant = tracked.r_ant_eci[ep], tracked.v_ant_eci[ep]
    rho, rho_rate, los = predict_pseudorange(r_ant, v_ant, clock.bias_m(t), clock.drift(t), sats)
    r_norm = np.linalg.norm(r_ant, axis=1)
    elevation = np.arcsin(np.clip(np.einsum("ni,ni->n", los, r_ant) / r_norm, -1.0, 1.0))

    sun = sun_direction_j2000(epoch_gps_s, t_ep)[ep]
    vtec = topside_vertical_tec(np.einsum("ni,ni->n", sun, r_ant) / r_norm, spec.iono_vtec_day,
                                spec.iono_vtec_night)
    iono_l1 = l1_group_delay_m(thin_shell_mapping(r_norm, elevation, spec.iono_shell_height) * vtec)
    tgd_m = _group_delay_m(source, epoch_gps_s, prn, t)
    p1 = rho + shapiro_delay(sats.sat_pos_eci, r_ant) + iono_l1
    p2 = p1 + (GAMMA_L1_L2 - 1.0) * (iono_l1 + tgd_m)
    sin_e = np.sin(np.maximum(elevation, 0.0))
    snr1 = spec.snr_l1_base + spec.snr_l1_gain * sin_e
    snr2 = spec.snr_l2_base + spec.snr_l2_gain * sin_e
    m = t.size
    floor = spec.sigma_elevation_floor
    phase = _phase_truth(epoch_gps_s, spec, t, t_tags[ep], prn, sats, r_ant, q_b[ep], noise) if any(
        code in spec.signals for code in ("L1", "L2")) else None
    phase_base = p1 - iono_l1 - tgd_m  # rho - c T_GD + d_shapiro (m)
    cycles = (0.0, 0.0) if phase is None else (phase["n1"] + phase["windup"], phase["n2"] + phase["windup"])
    truth_values = {
        "C1": (p1 - p1c1[prn - 1], code_sigma(spec.c1_sigma_zenith, elevation, floor)),
        "P1": (p1, code_sigma(spec.p1_sigma_zenith, elevation, floor)),
        "P2": (p2, code_sigma(spec.p2_sigma_zenith, elevation, floor)),
        "D1": (-rho_rate / LAMBDA_L1, spec.doppler_sigma),
        "D2": (-rho_rate / LAMBDA_L2, spec.doppler_sigma),
        "S1": (snr1, spec.snr_sigma),
        "S2": (snr2, spec.snr_sigma),
        "L1": ((phase_base - iono_l1) / LAMBDA_L1 + cycles[0],
               code_sigma(spec.l1_sigma_zenith, elevation, floor) / LAMBDA_L1),
        "L2": ((phase_base - GAMMA_L1_L2 * iono_l1) / LAMBDA_L2 + cycles[1],
               code_sigma(spec.l2_sigma_zenith, elevation, floor) / LAMBDA_L2),
    }
    values = {}
    for code in SIMULATED_SIGNALS:
        mean, sigma = truth_values[code]
        draw = noise[code].standard_normal(m)
        if code in spec.signals:
            values[code] = mean + sigma * draw
    strength = {"1": signal_strength_indicator(values.get("S1", snr1)),
                "2": signal_strength_indicator(values.get("S2", snr2))}
    ssi = {code: strength[code[1]] for code in values if code[0] in "CPDL"}
    lli = {code: phase["lli"].copy() for code in values if code[0] == "L"} if phase is not None else {}
    return {
        "t": t, "t_tag": t_tags[ep], "prn": prn, "values": values, "ssi": ssi, "lli": lli,
        "elevation": elevation, "clock": clock, "clock_bias_truth": clock.bias_m(t_truth), "p1c1_m": p1c1,
        "group_delay_m": tgd_m, "phase_truth": None if phase is None else phase["truth"],
    }


def _phase_truth(epoch_gps_s: int, spec: ObservationSpec, t: np.ndarray, t_tag: np.ndarray, prn: np.ndarray,
                 sats, r_ant: np.ndarray, q_ib: np.ndarray, noise: dict) -> dict:
    """Arcs, ambiguities, slips, wind-up and LLI flags of the carrier phase rows (module docstring), with the
    ``/truth`` tables an estimator must recover."""
    arcs = tracking_arcs(np.rint(t_tag / spec.interval_s), prn)
    ambiguity = _arc_ambiguities(arcs.count, spec.ambiguity_range_cycles, noise["ambiguity"])
    slips = draw_cycle_slips(arcs, t, spec.cycle_slip_rate, spec.interval_s, spec.cycle_slip_lli_fraction,
                             noise["slip"])
    windup = (carrier_windup(epoch_gps_s, sats.sat_pos_eci, sats.t_tx, r_ant, q_ib, arcs.arc, t)
              if spec.phase_windup else np.zeros(t.size))
    lli = arcs.restart.astype(np.int8)
    lli[slips.row[slips.flagged]] |= 1
    starts = np.flatnonzero(arcs.first)[np.argsort(arcs.arc[arcs.first])]
    t_end = np.full(arcs.count, -np.inf)
    np.maximum.at(t_end, arcs.arc, t)
    truth = {
        "phase_arcs": {"prn": prn[starts], "t_start": t[starts], "t_end": t_end,
                       "n1_cycles": ambiguity[:, 0], "n2_cycles": ambiguity[:, 1]},
        "phase_slips": {"t": t[slips.row], "prn": prn[slips.row], "arc": arcs.arc[slips.row],
                        "dn1": slips.dn1, "dn2": slips.dn2, "lli_flagged": slips.flagged.astype(np.int8)},
        "phase_arc": arcs.arc,
        "phase_windup_cycles": windup,
    }
    return {"n1": ambiguity[arcs.arc, 0] + slips.cum_n1, "n2": ambiguity[arcs.arc, 1] + slips.cum_n2,
            "windup": windup, "lli": lli, "truth": truth}
