"""The free-fall incremental smoothers: iSAM2 and the fixed-lag smoother over the code epochs, online.

At each observation epoch k the new state is predicted from the current estimate of S_k-1 along the force
model (the filter's path model, :func:`fgnav.gnssobs.dynamics.path_model`), and three native factors are added,
each a ``JacobianFactor`` of :mod:`fgnav.smoother.orbit_factors` linearised at the current estimate and the
prediction and wrapped in a ``gtsam.LinearContainerFactor`` (a linear factor that iSAM2 and the fixed-lag
smoother treat as nonlinear: no Python in their solve): the dynamics from S_k-1, the epoch's code rows
(gated at ``code_gate_sigma`` standardised residuals of the prediction, Huber-weighted beyond
``code_huber_k``) and the clock's prior. One update per epoch (QR factorisation: the whitened dynamics
outweigh the code by ~1e6); the estimate of S_k after its update is the online estimate (``isam2-online``,
what a flight computer would have had), with its marginal covariance. ``isam2`` holds the final smoothed
trajectory, the ``fixedlag`` output each state as it leaves the window (``lag_s`` of data after it).

On an orbit the linearisation at the prediction is already within centimetres of the smoothed state, so the
fixed linearisation of the container factors costs nothing measurable against the batch's Gauss-Newton
(checked in tests: the final iSAM2 trajectory equals the batch's far inside its sigma).
"""

from __future__ import annotations

import os
import time

import gtsam
import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, MeasStatus
from fgnav.gnssobs.arcs import ArcOptions
from fgnav.gnssobs.dynamics import force_model, path_model
from fgnav.gnssobs.options import OrbitOptions, PhaseOptions
from fgnav.gnssobs.output import ambiguity_attrs, orbit_estimate, unused_rows
from fgnav.gnssobs.phase import PreparedPhase, prepare_phase
from fgnav.gnssobs.prepared import PreparedCode, initial_orbit, prepare_code, rows_by_epoch
from fgnav.gnssobs.spp import SppOptions
from fgnav.runlog import RunLog, read_runlog
from fgnav.smoother.options import FixedLagOptions, Isam2Options
from fgnav.smoother.orbit_factors import (
    ambiguity_key,
    ambiguity_prior,
    clock_key,
    clock_prior,
    clock_walk,
    code_factor,
    code_residuals,
    code_weights,
    dynamics_factor,
    dynamics_rows,
    marginal_covariances,
    phase_factors,
    phase_residuals,
    phase_weights,
    state_key,
    state_prior,
)


def _container(factor: gtsam.JacobianFactor, at: dict[int, np.ndarray]) -> gtsam.LinearContainerFactor:
    values = gtsam.Values()
    for key, value in at.items():
        values.insert(key, np.asarray(value, dtype=float))
    return gtsam.LinearContainerFactor(factor, values)


def _isam2_params() -> gtsam.ISAM2Params:
    """QR factorisation, no relinearisation: the container factors are linear, so relinearising a variable would
    only re-eliminate the tree from it to the root (every old state whose estimate moved, at a cost growing with
    the run) to rebuild the same factors."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.enableRelinearization = False
    return params


class _Backend:
    """What the pass needs of an incremental solver (``self.solver``: ISAM2 or the fixed-lag smoother)."""

    solver = None

    def estimate(self) -> gtsam.Values:
        return self.solver.calculateEstimate()

    def vector(self, key: int) -> np.ndarray:
        return self.solver.calculateEstimateVector(key)

    def covariance(self, key: int) -> np.ndarray:
        return self.solver.marginalCovariance(key)


class _Isam2Backend(_Backend):
    """iSAM2 with QR factorisation; the whole trajectory is kept."""

    def __init__(self) -> None:
        self.solver = gtsam.ISAM2(_isam2_params())

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, t: float, keys: list[int]) -> None:
        self.solver.update(graph, values)

    def final_covariances(self, values: gtsam.Values, keys: list[int]) -> np.ndarray:
        """Marginal covariances of ``keys`` from the whole graph re-eliminated once by QR at the final estimate
        (one elimination instead of a Bayes-tree walk per key)."""
        tree = self.solver.getFactorsUnsafe().linearize(values).eliminateMultifrontal(
            gtsam.Ordering.OrderingType.COLAMD, gtsam.EliminateQR)
        return marginal_covariances(tree, keys)


class _FixedLagBackend(_Backend):
    """gtsam.IncrementalFixedLagSmoother over ``lag_s`` seconds (QR)."""

    def __init__(self, lag_s: float) -> None:
        self.solver = gtsam.IncrementalFixedLagSmoother(lag_s, _isam2_params())

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, t: float, keys: list[int]) -> None:
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in keys:
            stamps.insert((key, t))
        self.solver.update(graph, values, stamps)


class OrbitIncremental:
    """One pass over the epochs of prepared code rows (module docstring); ``run`` returns the outputs."""

    def __init__(self, prepared: PreparedCode, orbit: OrbitOptions, epoch_gps_s: int, backend,
                 lag_s: float | None = None, phase: PreparedPhase | None = None) -> None:
        self.p, self.orbit, self.backend, self.lag_s, self.ph = prepared, orbit, backend, lag_s, phase
        spp = prepared.spp
        ok = spp.valid
        self.first, r0, v0 = initial_orbit(prepared)
        self.last = int(np.flatnonzero(ok)[-1])
        t = prepared.epochs[:self.last + 1]
        r_path = np.column_stack([np.interp(t, t[ok[:self.last + 1]], spp.r_ant[:self.last + 1][ok[:self.last + 1], i])
                                  for i in range(3)])
        full = force_model(orbit, epoch_gps_s, float(t[0]), float(t[-1]))
        self.model = path_model(full, epoch_gps_s, t, r_path)
        self.s0 = np.r_[r0, v0, np.zeros(3)]
        self.sigma_scale = np.sqrt(orbit.code_variance_inflation(prepared.interval_s))
        self.rows_of = rows_by_epoch(prepared.epoch, len(prepared.epochs))
        if phase is not None:
            self.phase_rows_of = rows_by_epoch(phase.epoch, len(prepared.epochs))
            self.ph_sigma_scale = np.sqrt(phase.options.variance_inflation(prepared.interval_s))
            self.started: set[int] = set()

    def _code(self, j: int, e: int, s_pred: np.ndarray, b_pred: float, out: dict, position_var: float):
        """The epoch's code factor at the prediction. Rows are judged by their residual about the epoch's
        median (the clock is not known before the update) against the code sigma and the prediction's
        position variance ``position_var`` (m^2, the trace of its covariance), then Huber-weighted."""
        p = self.p
        rows = self.rows_of[e]
        if rows.size == 0:
            return None
        res, u = code_residuals(p, rows, np.tile(s_pred, (rows.size, 1)), np.full(rows.size, b_pred))
        sigma = p.sigma[rows] * self.sigma_scale
        usable = np.isfinite(res) & ~p.screened[rows]
        centre = float(np.median(res[usable])) if usable.any() else 0.0
        weight, status = code_weights(self.orbit, (res - centre) / np.sqrt(sigma**2 + position_var),
                                        p.screened[rows])
        out["status"][rows], out["residual"][rows], out["weight"][rows] = status, res, weight
        use = weight > 0
        if not use.any():
            return None
        return code_factor(j, u[use], np.sqrt(weight[use]) / sigma[use], res[use])

    def _phase(self, j: int, e: int, s_pred: np.ndarray, b_pred: float, graph, values, out: dict,
                position_var: float) -> list[int]:
        """The epoch's phase factors at the prediction (one per row, on S_j, B_j and the arc's ambiguity; a new
        arc's ambiguity enters at its a-priori value with its prior). Rows of arcs already started are judged by
        their residual about the epoch's median (the clock is not known before the update) against the phase
        sigma and the prediction's position variance, then Huber-weighted; a new arc's rows are taken as they
        are. Returns the ambiguity keys the factors touch."""
        ph = self.ph
        rows = self.phase_rows_of[e]
        if rows.size == 0:
            return []
        arcs = ph.arc[rows]
        new = np.array([int(a) not in self.started for a in arcs])
        n_now = np.array([ph.n_init[a] if is_new else self.backend.vector(ambiguity_key(int(a)))[0]
                          for a, is_new in zip(arcs, new, strict=True)])
        S = np.tile(s_pred, (rows.size, 1))
        res, u = phase_residuals(self.p, ph, rows, S, np.full(rows.size, b_pred), n_now)
        sigma = ph.sigma[rows] * self.ph_sigma_scale
        old = ~new & np.isfinite(res)
        centre = float(np.median(res[old])) if old.any() else 0.0
        weight, status = phase_weights(ph.options, (res - centre) / np.sqrt(sigma**2 + position_var))
        weight = np.where(new & np.isfinite(res), 1.0, weight)
        status = np.where(new & np.isfinite(res), int(MeasStatus.USED), status)
        out["status"][rows], out["residual"][rows], out["weight"][rows] = status, res, weight
        for a in np.unique(arcs[new]):
            a = int(a)
            self.started.add(a)
            key = ambiguity_key(a)
            values.insert(key, np.array([ph.n_init[a]]))
            graph.add(_container(ambiguity_prior(a, ph.options.ambiguity_sigma_m, float(ph.n_init[a]),
                                                 float(ph.n_init[a])), {key: [ph.n_init[a]]}))
        use = np.flatnonzero(weight > 0)
        linear = gtsam.GaussianFactorGraph()
        phase_factors(linear, np.full(use.size, j), arcs[use], u[use], ph.dt_state[rows[use]],
                      np.sqrt(weight[use]) / sigma[use], res[use])
        for i, k in enumerate(use):
            graph.add(_container(linear.at(i), {state_key(j): s_pred, clock_key(j): [b_pred],
                                                ambiguity_key(int(arcs[k])): [n_now[k]]}))
        return [ambiguity_key(int(a)) for a in np.unique(arcs[use])]

    def _predicted_position_var(self, j: int, online_cov: np.ndarray, epochs: np.ndarray, e: int) -> float:
        """Trace of the predicted position covariance: the previous estimate's [r, v] block carried over the
        interval by straight-line motion (for gating only)."""
        if j == 0:
            return 3.0 * self.orbit.initial_sigma_r**2
        dt = float(epochs[e] - epochs[e - 1])
        c = online_cov[j - 1]
        return float(np.trace(c[:3, :3] + dt * (c[:3, 3:] + c[3:, :3]) + dt * dt * c[3:, 3:]))

    def _clock_guess(self, e: int, fallback: float) -> float:
        clock = self.p.spp.clock[e]
        return float(clock) if np.isfinite(clock) else fallback

    def run(self) -> dict:
        p, orbit = self.p, self.orbit
        epochs = p.epochs
        n = self.last + 1 - self.first
        out = _row_arrays(len(p))
        phase_out = _row_arrays(len(self.ph)) if self.ph is not None else None
        online = np.full((n, 9), np.nan)
        online_clock = np.full(n, np.nan)
        online_cov = np.full((n, 6, 6), np.nan)
        lagged = np.full((n, 9), np.nan)
        lagged_cov = np.full((n, 6, 6), np.nan)
        latency = np.zeros(n)
        s_prev, b_prev = self.s0, self._clock_guess(self.first, 0.0)
        self._leaving = 0
        for j, e in enumerate(range(self.first, self.last + 1)):
            start = time.perf_counter()
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            b_pred = self._clock_guess(e, b_prev)
            if j == 0:
                s_pred = self.s0
                graph.add(_container(state_prior(orbit, self.s0, s_pred), {state_key(0): s_pred}))
            else:
                t0, dt = float(epochs[e - 1]), float(epochs[e] - epochs[e - 1])
                a_prev, a_next, b, f = dynamics_rows(self.model, orbit, np.array([t0]), np.array([dt]), s_prev[None])
                s_pred = f[0]
                graph.add(_container(dynamics_factor(j - 1, a_prev[0], a_next[0], b[0]),
                                     {state_key(j - 1): s_prev, state_key(j): s_pred}))
            if orbit.clock_model == "white" or j == 0:
                graph.add(_container(clock_prior(j, orbit.clock_sigma_m, b_pred), {clock_key(j): [b_pred]}))
            else:
                sigma = float(np.sqrt(orbit.clock_psd * (epochs[e] - epochs[e - 1])))
                graph.add(_container(clock_walk(j - 1, sigma, b_prev, b_pred),
                                     {clock_key(j - 1): [b_prev], clock_key(j): [b_pred]}))
            position_var = self._predicted_position_var(j, online_cov, epochs, e)
            code = self._code(j, e, s_pred, b_pred, out, position_var)
            if code is not None:
                graph.add(_container(code, {state_key(j): s_pred, clock_key(j): [b_pred]}))
            touched = []
            if self.ph is not None:
                touched = self._phase(j, e, s_pred, b_pred, graph, values, phase_out, position_var)
            values.insert(state_key(j), s_pred)
            values.insert(clock_key(j), np.array([b_pred]))
            self.backend.update(graph, values, float(epochs[e]), [state_key(j), clock_key(j)] + touched)
            s_prev, b_prev = self.backend.vector(state_key(j)), float(self.backend.vector(clock_key(j))[0])
            online[j], online_clock[j] = s_prev, b_prev
            online_cov[j] = self.backend.covariance(state_key(j))[:6, :6]
            if self.lag_s is not None:
                self._record_leaving(epochs, j, e, lagged, lagged_cov)
            latency[j] = time.perf_counter() - start
        final = self.backend.estimate() if self.lag_s is None else None
        return {"t": epochs[self.first:self.last + 1], "online": online, "online_clock": online_clock,
                "online_cov": online_cov, "final": final, "lagged": lagged, "lagged_cov": lagged_cov,
                "rows": out, "phase_rows": phase_out, "latency": latency}

    def _record_leaving(self, epochs, j: int, e: int, lagged, lagged_cov) -> None:
        """Store the states about to leave the window (older than lag_s at the next epoch)."""
        t_next = float(epochs[e + 1]) if e < self.last else np.inf
        while self._leaving <= j:
            i = self._leaving
            if float(epochs[self.first + i]) >= t_next - self.lag_s:
                break
            lagged[i] = self.backend.vector(state_key(i))
            lagged_cov[i] = self.backend.covariance(state_key(i))[:6, :6]
            self._leaving += 1


def _row_arrays(n: int) -> dict[str, np.ndarray]:
    """Monitor arrays of n rows; a row no update reaches keeps weight 0."""
    return dict(unused_rows(n, ("residual",)), weight=np.zeros(n))


def _trajectory(values: gtsam.Values, backend, n: int):
    S = np.array([values.atVector(state_key(j)) for j in range(n)])
    B = np.array([values.atVector(clock_key(j))[0] for j in range(n)])
    cov = backend.final_covariances(values, [state_key(j) for j in range(n)])[:, :6, :6]
    return S, B, cov


def _estimate(method, log, p, t, S, cov, B, res, attrs, ph=None) -> Estimate:
    drift = np.gradient(B, t) if len(t) > 1 else np.zeros(len(t))
    return orbit_estimate(method, log.epoch_gps_s, p, t, S[:, :3], S[:, 3:6], cov, B, drift, res["rows"], attrs,
                          ph, res["phase_rows"])


def _prepare(log_or_path, orbit, spp, phase, arcs):
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    orbit = orbit or OrbitOptions()
    prepared = prepare_code(log, spp, orbit)
    return log, orbit, prepared, prepare_phase(log, prepared, phase, arcs)


def _final_ambiguities(values: gtsam.Values, backend, ph: PreparedPhase, started: set[int]) -> dict:
    """Ambiguity attributes from the final estimate (arcs never started: NaN)."""
    arcs = sorted(started)
    value, sigma = np.full(ph.n_arcs, np.nan), np.full(ph.n_arcs, np.nan)
    if arcs:
        keys = [ambiguity_key(a) for a in arcs]
        value[arcs] = [values.atVector(k)[0] for k in keys]
        sigma[arcs] = np.sqrt(backend.final_covariances(values, keys)[:, 0, 0])
    return ambiguity_attrs(ph, value, sigma)


def run_orbit_isam2(log_or_path: RunLog | str | os.PathLike, orbit: OrbitOptions | None = None,
                    isam2: Isam2Options | None = None, spp: SppOptions | None = None,
                    phase: PhaseOptions | None = None, arcs: ArcOptions | None = None) -> dict[str, Estimate]:
    """The free-fall iSAM2 smoother: {"isam2": final smoothed, "isam2-online": estimate at each epoch}; with
    the carrier phase when ``[phase] use`` says so."""
    start = time.perf_counter()
    log, orbit, prepared, ph = _prepare(log_or_path, orbit, spp, phase, arcs)
    backend = _Isam2Backend()
    run = OrbitIncremental(prepared, orbit, log.epoch_gps_s, backend, phase=ph)
    res = run.run()
    t = res["t"]
    S, B, cov = _trajectory(res["final"], backend, len(t))
    lat = res["latency"]
    attrs = {"update_median_ms": float(np.median(lat) * 1e3), "update_p99_ms": float(np.percentile(lat, 99) * 1e3),
             "carrier_phase": ph is not None}
    final_attrs = dict(attrs)
    if ph is not None:
        final_attrs.update(_final_ambiguities(res["final"], backend, ph, run.started))
    wall = time.perf_counter() - start
    out = {"isam2": _estimate("isam2", log, prepared, t, S, cov, B, res, final_attrs, ph),
           "isam2-online": _estimate("isam2-online", log, prepared, t, res["online"], res["online_cov"],
                                     res["online_clock"], res, attrs, ph)}
    for est in out.values():
        est.wall_time_s = wall
    return out


def run_orbit_fixedlag(log_or_path: RunLog | str | os.PathLike, orbit: OrbitOptions | None = None,
                       fixedlag: FixedLagOptions | None = None, spp: SppOptions | None = None,
                       phase: PhaseOptions | None = None, arcs: ArcOptions | None = None) -> dict[str, Estimate]:
    """The free-fall fixed-lag smoother: {"fixedlag": each state as it leaves the ``lag_s`` window}; with the
    carrier phase when ``[phase] use`` says so (an arc's ambiguity stays in the window while the arc lasts)."""
    start = time.perf_counter()
    log, orbit, prepared, ph = _prepare(log_or_path, orbit, spp, phase, arcs)
    lag = (fixedlag or FixedLagOptions()).lag_s
    if not lag > 0:
        raise FgnavInputError(f"[fixedlag] lag_s = {lag!r} must be > 0")
    backend = _FixedLagBackend(lag)
    res = OrbitIncremental(prepared, orbit, log.epoch_gps_s, backend, lag_s=lag, phase=ph).run()
    lat = res["latency"]
    attrs = {"lag_s": lag, "update_median_ms": float(np.median(lat) * 1e3),
             "update_p99_ms": float(np.percentile(lat, 99) * 1e3), "carrier_phase": ph is not None}
    est = _estimate("fixedlag", log, prepared, res["t"], res["lagged"], res["lagged_cov"], res["online_clock"],
                    res, attrs, ph)
    est.wall_time_s = time.perf_counter() - start
    return {"fixedlag": est}
