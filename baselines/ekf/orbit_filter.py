"""The free-fall orbit filter: the EKF of a run log without an IMU (a GPS receiver on a satellite).

State (10): x = [r (3), v (3)] J2000, a (3) empirical acceleration in the RTN axes of each interval's start
state, b the receiver clock (m). Between observation epochs the orbit is propagated on the force model with
its variational equations (:mod:`fgnav.gnssobs.dynamics`):

    x_k+1 = f(x_k, a_k),   a_k+1 = m a_k + w_a,   F = [[Phi, Gam, 0], [0, m I, 0], [0, 0, c]],

P- = F P+ F^T + Q with Q the exact Gauss-Markov noise of [r, v, a] (plus the clock's: white, c = 0 and a
fresh a-priori sigma each epoch; or a random walk, c = 1 and PSD * dt). At each epoch the ionosphere-free
code rows the single-point screening kept (:mod:`fgnav.gnssobs.prepared`) update the state one by one, in
decreasing elevation, each through the project's one gated Joseph update
(:func:`fgnav.baselines.ekf.engine.gated_joseph_update`) with h = |s - r - R_ib(r, v) l_b| + b,
H = [-u^T, 0, 0, 1] linearised at the epoch's prior (extended Kalman filter; the GEONS-type real-time
orbit filter of e.g. Montenbruck & Ramos-Bosch 2008 without phase). The RTS pass (:mod:`fgnav.baselines.ekf.rts`)
smooths the stored history.

Carrier phase (when the log has it, :mod:`fgnav.gnssobs.phase`): one ambiguity state per receiver channel
slot, K slots (the most arcs ever tracked at once), GEONS-style. When an arc starts, it takes a slot whose arc
has ended: at that prediction the slot's row of F is zero and its process noise the a-priori ambiguity
variance (``[phase] ambiguity_sigma_m``) about the arc's a-priori value, so the filter and the RTS pass see a
fresh, independent state; between, the slot's ambiguity is constant (F = 1, no noise). After an epoch's code
rows, its phase rows update the state one by one through the same gated Joseph update with
h = |s - r - v dt - R_ib l_b| + b + N_slot.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.stats import chi2

from fgnav.baselines.ekf.engine import gated_joseph_update
from fgnav.baselines.ekf.filter import EkfOptions
from fgnav.baselines.ekf.model import ALL_STATES
from fgnav.baselines.ekf.rts import rts_corrections
from fgnav.estimate import Estimate, MeasStatus
from fgnav.gnssobs.arcs import ArcOptions
from fgnav.gnssobs.dynamics import force_model, interval_noise, path_model
from fgnav.gnssobs.options import OrbitOptions, PhaseOptions
from fgnav.gnssobs.output import ambiguity_attrs, orbit_estimate, unused_rows
from fgnav.gnssobs.phase import PreparedPhase, antenna_at_phase, prepare_phase
from fgnav.gnssobs.prepared import PreparedCode, initial_orbit, prepare_code, rows_by_epoch
from fgnav.gnssobs.spp import SppOptions
from fgnav.orbitdet.propagate import propagate_intervals
from fgnav.runlog import RunLog, read_runlog

N_STATE = 10
R_, V_, A_, B_ = slice(0, 3), slice(3, 6), slice(6, 9), 9


class AmbiguitySlots:
    """Which phase arc holds which ambiguity state slot (columns N_STATE.. of the filter state)."""

    def __init__(self, phase: PreparedPhase) -> None:
        self.arc_end = phase.arc_t[:, 1]
        self.count = _most_concurrent_arcs(phase.arc_t)
        self.slot_arc = np.full(self.count, -1, np.int64)
        self.slot_of: dict[int, int] = {}

    def assign(self, arcs: np.ndarray, t: float) -> list[tuple[int, int]]:
        """Slots for the ``arcs`` seen at time ``t``; returns the (slot, arc) pairs newly started."""
        started = []
        for a in arcs:
            a = int(a)
            if a in self.slot_of:
                continue
            held = self.slot_arc
            free = np.flatnonzero((held < 0) | (self.arc_end[np.maximum(held, 0)] < t))
            slot = int(free[0])
            if held[slot] >= 0:
                del self.slot_of[int(held[slot])]
            self.slot_arc[slot] = a
            self.slot_of[a] = slot
            started.append((slot, a))
        return started


def _most_concurrent_arcs(arc_t: np.ndarray) -> int:
    """The largest number of arcs whose [start, end] spans overlap at one time."""
    if len(arc_t) == 0:
        return 0
    events = np.r_[arc_t[:, 0], arc_t[:, 1]]
    kind = np.r_[np.ones(len(arc_t)), -np.ones(len(arc_t))]
    order = np.lexsort((-kind, events))  # starts before ends at the same time
    return int(np.max(np.cumsum(kind[order])))


def initial_state(prepared: PreparedCode, orbit: OrbitOptions) -> tuple[int, np.ndarray, np.ndarray]:
    """(first epoch index, state (10), P0 (10,10)) from the single-point solutions of the first epochs
    (:func:`fgnav.gnssobs.prepared.initial_orbit`)."""
    first, r, v = initial_orbit(prepared)
    x = np.zeros(N_STATE)
    x[R_], x[V_], x[B_] = r, v, prepared.spp.clock[first]
    sig = np.r_[np.full(3, orbit.initial_sigma_r), np.full(3, orbit.initial_sigma_v), orbit.empirical_sigma,
                orbit.clock_sigma_m]
    return first, x, np.diag(sig**2)


class OrbitFilter:
    """The filter over the epochs of prepared code rows; :meth:`run` stores its history for RTS."""

    def __init__(self, prepared: PreparedCode, orbit: OrbitOptions, gate: float, epoch_gps_s: int,
                 phase: PreparedPhase | None = None) -> None:
        self.p, self.orbit, self.gate, self.ph = prepared, orbit, gate, phase
        self.slots = AmbiguitySlots(phase) if phase is not None else None
        self.n = N_STATE + (self.slots.count if phase is not None else 0)
        self.variance_scale = orbit.code_variance_inflation(prepared.interval_s)
        spp = prepared.spp
        ok = spp.valid
        #: The filter runs from its start fix to the last single-point fix (the path model needs both ends).
        self.last = int(np.flatnonzero(ok)[-1])
        t = prepared.epochs[:self.last + 1]
        ok = ok[:self.last + 1]
        r_path = np.column_stack([np.interp(t, t[ok], spp.r_ant[:self.last + 1][ok, i]) for i in range(3)])
        full = force_model(orbit, epoch_gps_s, float(t[0]), float(t[-1]))
        self.model = path_model(full, epoch_gps_s, t, r_path)
        self.eye = np.eye(self.n)
        if phase is not None:
            self.ph_variance_scale = phase.options.variance_inflation(prepared.interval_s)
            self.phase_rows_of = rows_by_epoch(phase.epoch, len(prepared.epochs))

    def predict(self, t0: float, dt: float, x: np.ndarray, P: np.ndarray, started=()):
        """Prior state and covariance after ``dt`` and the transition F; ``started`` (slot, arc) pairs restart
        their slots at the arcs' a-priori ambiguities."""
        x1, phi, gam = propagate_intervals(self.model, np.array([t0]), np.array([dt]), x[None, :6], x[None, A_])
        decay, Q = interval_noise(self.orbit, x[None, :6], np.array([dt]))
        F = np.eye(self.n)
        F[:6, :6], F[:6, A_] = phi[0], gam[0]
        F[A_, A_] = np.diag(decay[0])
        F[B_, B_] = 0.0
        Qf = np.zeros((self.n, self.n))
        Qf[:9, :9] = Q[0]
        if self.orbit.clock_model == "white":
            Qf[B_, B_] = self.orbit.clock_sigma_m**2
        else:
            F[B_, B_] = 1.0
            Qf[B_, B_] = self.orbit.clock_psd * dt
        xp = x.copy()
        xp[:6], xp[A_] = x1[0], decay[0] * x[A_]
        for slot, arc in started:
            k = N_STATE + slot
            F[k, k] = 0.0
            Qf[k, k] = self.ph.options.ambiguity_sigma_m ** 2
            xp[k] = self.ph.n_init[arc]
        Pp = F @ P @ F.T + Qf
        return xp, 0.5 * (Pp + Pp.T), F

    def update(self, rows: np.ndarray, x: np.ndarray, P: np.ndarray, out: dict):
        """Sequential gated updates with the code rows of one epoch (highest elevation first)."""
        p = self.p
        dx = np.zeros(self.n)
        r_ant = x[R_] + p.antenna_offset_eci(x[None, R_], x[None, V_])[0]
        for i in rows[np.argsort(-p.elevation[rows])]:
            d = p.sat_pos[i] - r_ant
            rng = np.linalg.norm(d)
            H = np.zeros(self.n)
            H[R_], H[B_] = -d / rng, 1.0
            variance = self.variance_scale * p.sigma[i] ** 2
            res, P = gated_joseph_update(P, dx, p.y[i] - rng - x[B_], H, variance, self.gate, ALL_STATES, self.eye)
            out["status"][i] = res.status
            out["nis"][i] = res.nis
            out["residual"][i] = res.innovation
        return x + dx, 0.5 * (P + P.T), dx

    def update_phase(self, rows: np.ndarray, x: np.ndarray, P: np.ndarray, dx: np.ndarray, out: dict):
        """Sequential gated updates with the phase rows of one epoch, after its code (``dx`` accumulates on from
        the code updates; the predictions are taken at the epoch's prior ``x``)."""
        ph, p = self.ph, self.p
        r_ant = antenna_at_phase(p, ph.dt_state[rows], np.tile(x[R_], (len(rows), 1)), np.tile(x[V_], (len(rows), 1)))
        d = ph.sat_pos[rows] - r_ant
        rng = np.linalg.norm(d, axis=1)
        u = d / rng[:, None]
        for i, row in enumerate(rows):
            slot = self.slots.slot_of.get(int(ph.arc[row]))
            if slot is None or not np.isfinite(rng[i]):
                continue
            H = np.zeros(self.n)
            H[R_], H[V_], H[B_], H[N_STATE + slot] = -u[i], -u[i] * ph.dt_state[row], 1.0, 1.0
            variance = self.ph_variance_scale * ph.sigma[row] ** 2
            y = ph.y[row] - rng[i] - x[B_] - x[N_STATE + slot]
            res, P = gated_joseph_update(P, dx, y, H, variance, self.gate, ALL_STATES, self.eye)
            out["status"][row], out["nis"][row], out["residual"][row] = res.status, res.nis, res.innovation
        return 0.5 * (P + P.T)

    def run(self) -> dict[str, np.ndarray]:
        p, ph = self.p, self.ph
        first, x0, P0 = initial_state(p, self.orbit)
        x, P = np.zeros(self.n), np.zeros((self.n, self.n))
        x[:N_STATE], P[:N_STATE, :N_STATE] = x0, P0
        if ph is not None:  # every slot starts with the a-priori variance (an unused slot keeps it)
            P[N_STATE:, N_STATE:] = np.eye(self.n - N_STATE) * ph.options.ambiguity_sigma_m ** 2
        n_epochs = self.last + 1 - first
        hist = {name: np.zeros((n_epochs,) + shape) for name, shape in (
            ("x", (self.n,)), ("P_prior", (self.n, self.n)), ("P_post", (self.n, self.n)),
            ("phi", (self.n, self.n)), ("dx", (self.n,)))}
        rows_out = unused_rows(len(p), ("nis", "residual"))
        rows_out["status"][p.screened] = MeasStatus.GATED
        phase_out = unused_rows(len(ph), ("nis", "residual")) if ph is not None else None
        code_rows_of = rows_by_epoch(p.epoch, len(p.epochs))
        hist["slot_arc"] = np.full((n_epochs, self.n - N_STATE), -1, np.int64)
        F = self.eye
        for j, e in enumerate(range(first, self.last + 1)):
            started = []
            if ph is not None:
                started = self.slots.assign(np.unique(ph.arc[self.phase_rows_of[e]]), float(p.epochs[e]))
            if j > 0:
                x, P, F = self.predict(float(p.epochs[e - 1]), float(p.epochs[e] - p.epochs[e - 1]), x, P, started)
            else:
                for slot, arc in started:
                    x[N_STATE + slot] = ph.n_init[arc]
            hist["P_prior"][j], hist["phi"][j] = P, F
            rows = code_rows_of[e]
            rows = rows[~p.screened[rows]]
            x_prior = x
            x, P, dx = self.update(rows, x, P, rows_out)
            if ph is not None:
                P = self.update_phase(self.phase_rows_of[e], x_prior, P, dx, phase_out)
                x = x_prior + dx
                hist["slot_arc"][j] = self.slots.slot_arc
            hist["x"][j], hist["P_post"][j], hist["dx"][j] = x, P, dx
        hist["t"] = p.epochs[first:self.last + 1]
        hist["rows"] = rows_out
        hist["phase_rows"] = phase_out
        return hist


def _arc_ambiguities(hist: dict, x: np.ndarray, P: np.ndarray, n_arcs: int) -> tuple[np.ndarray, np.ndarray]:
    """Each arc's ambiguity and sigma at the last epoch it held its slot (NaN for an arc never held)."""
    value, sigma = np.full(n_arcs, np.nan), np.full(n_arcs, np.nan)
    slot_arc = hist["slot_arc"]
    for slot in range(slot_arc.shape[1]):
        arcs = slot_arc[:, slot]
        held = np.flatnonzero(arcs >= 0)
        if held.size == 0:
            continue
        last = held[np.r_[arcs[held][1:] != arcs[held][:-1], True]]
        k = N_STATE + slot
        value[arcs[last]], sigma[arcs[last]] = x[last, k], np.sqrt(P[last, k, k])
    return value, sigma


def _with_weights(rows: dict | None) -> dict | None:
    if rows is None:
        return None
    return dict(rows, weight=(rows["status"] == MeasStatus.USED).astype(float))


def _estimate(method: str, log: RunLog, p: PreparedCode, t, x, P, hist, attrs, ph) -> Estimate:
    attrs = dict(attrs)
    if ph is not None:
        attrs.update(ambiguity_attrs(ph, *_arc_ambiguities(hist, x, P, ph.n_arcs)))
        attrs["ambiguity_slots"] = int(x.shape[1] - N_STATE)
    drift = np.gradient(x[:, B_], t) if len(t) > 1 else np.zeros(len(t))
    return orbit_estimate(method, log.epoch_gps_s, p, t, x[:, R_], x[:, V_], P[:, :6, :6], x[:, B_], drift,
                          _with_weights(hist["rows"]), attrs, ph, _with_weights(hist["phase_rows"]))


def run_orbit_ekf(log_or_path: RunLog | str | os.PathLike, options: EkfOptions | None = None,
                  orbit: OrbitOptions | None = None, spp: SppOptions | None = None,
                  phase: PhaseOptions | None = None, arcs: ArcOptions | None = None, *,
                  rts: bool = False) -> dict[str, Estimate]:
    """The free-fall filter on a log with ``/obs`` and no ``/imu``: {"ekf"} or {"ekf", "ekf-rts"}; with the
    carrier phase when ``[phase] use`` says so (by default whenever the log has it).

    Uses ``options.gate_probability`` for the innovation gate (1 dof) of code and phase rows."""
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    ekf_opt = options or EkfOptions()
    orbit = orbit or OrbitOptions()
    prepared = prepare_code(log, spp, orbit)
    ph = prepare_phase(log, prepared, phase, arcs)
    gate = float(chi2.ppf(ekf_opt.gate_probability, 1))
    hist = OrbitFilter(prepared, orbit, gate, log.epoch_gps_s, ph).run()
    t = hist["t"]
    attrs = {"dynamics": f"EGM2008 {orbit.geopotential_degree}x{orbit.geopotential_degree}"
                         f"{' + Sun, Moon' if orbit.sun_moon else ''}", "state_order": "r v a_rtn b",
             "arcs_excluded": len(prepared.spp.arcs_excluded), "carrier_phase": ph is not None}
    out = {"ekf": _estimate("ekf", log, prepared, t, hist["x"], hist["P_post"], hist, attrs, ph)}
    if rts:
        s, Ps = rts_corrections(hist["P_prior"], hist["P_post"], hist["phi"], hist["dx"])
        out["ekf-rts"] = _estimate("ekf-rts", log, prepared, t, hist["x"] + s, Ps, hist, attrs, ph)
    return out
