"""The free-fall batch smoother: reduced-dynamic orbit determination as a factor graph over the code epochs.

Variables at every observation epoch j (keyframes at the measurement epochs, so no measurement is moved):
S_j = [X_j, A_j] with X_j = [r, v] (J2000) and A_j the empirical acceleration (RTN axes, in units of
``ACCEL_UNIT`` so that every variable is of order one), B_j the receiver clock (m). Factors:

- dynamics (9 rows) between S_j and S_j+1: [X_j+1 - f(X_j, A_j); A_j+1 - m A_j] ~ N(0, Q_j), f the force
  model's propagation with its transition Phi and sensitivity Gam (:mod:`fgnav.gnssobs.dynamics`);
- code (one row per measurement): y_i - |s_i - r_j - R_ib l_b| - B_j ~ N(0, sigma_i^2 / w_i), with the
  Huber weight w_i (threshold ``[orbit] code_huber_k``) of the previous outer iteration (iteratively
  re-weighted least squares); rows beyond ``[orbit] code_gate_sigma`` standardised residuals, or screened
  by the single-point solution, left out;
- clock: a weak prior per epoch (white clock) or random-walk between-factors; priors on X_0 and A_0.

Each outer iteration linearises every factor at the current trajectory into a native GTSAM
``JacobianFactor`` (the nonlinear parts, the orbit propagation and the ranges, are evaluated in numpy for all
epochs at once) and solves the Gaussian factor graph by multifrontal QR elimination in C++: Gauss-Newton with
exact Jacobians, at most ``[smoother] outer_iterations`` passes after the first, converged when the largest
position step is below ``[smoother] outer_tol_m``. The marginal covariances come from the last
linearisation (the QR-eliminated Bayes tree's marginals).
"""

from __future__ import annotations

import os
import time

import gtsam
import numpy as np

from fgnav.attitude import orbit_frame_attitude
from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, MeasStatus
from fgnav.gnssobs.arcs import ArcOptions
from fgnav.gnssobs.dynamics import force_model
from fgnav.gnssobs.options import OrbitOptions, PhaseOptions
from fgnav.gnssobs.output import ambiguity_attrs, orbit_estimate, unused_rows
from fgnav.gnssobs.phase import PreparedPhase, prepare_phase
from fgnav.gnssobs.prepared import PreparedCode, centre_of_mass_from_antenna, prepare_code
from fgnav.gnssobs.spp import SppOptions
from fgnav.runlog import RunLog, read_runlog
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.orbit_factors import (
    OFFSET_KEY,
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


class OrbitGraph:
    """The linearised graph over the epochs of prepared code rows (module docstring)."""

    def __init__(self, prepared: PreparedCode, orbit: OrbitOptions, smoother: SmootherOptions,
                 epoch_gps_s: int, phase: PreparedPhase | None = None) -> None:
        self.p, self.orbit, self.opt, self.ph = prepared, orbit, smoother, phase
        if phase is not None and orbit.estimate_antenna_offset:
            raise FgnavInputError("[orbit] estimate_antenna_offset = true is not available with the carrier phase "
                                  "(set [phase] use = 'off' to estimate it from the code)")
        spp = prepared.spp
        valid = np.flatnonzero(spp.valid)
        if valid.size < 3:
            raise FgnavInputError("free-fall smoother: fewer than 3 epochs with a single-point solution")
        # The span between the first and the last single-point fix (the initial trajectory needs both ends).
        self.first, self.last = int(valid[0]), int(valid[-1])
        self.t = prepared.epochs[self.first:self.last + 1]
        n = len(self.t)
        self.model = force_model(orbit, epoch_gps_s, float(self.t[0]), float(self.t[-1]))
        # Initial trajectory: the single-point centre-of-mass states, bridged by interpolation over gaps.
        r_ant = spp.r_ant[self.first:self.last + 1]
        ok = np.all(np.isfinite(r_ant), axis=1)
        r_ant = np.column_stack([np.interp(self.t, self.t[ok], r_ant[ok, i]) for i in range(3)])
        r, v = centre_of_mass_from_antenna(prepared, self.t, r_ant)
        self.X = np.hstack([r, v])
        self.A = np.zeros((n, 3))
        clock = spp.clock[self.first:self.last + 1]
        self.B = np.interp(self.t, self.t[ok], clock[ok])
        self.x0_prior = self.X[0].copy()
        self.rows = np.flatnonzero((prepared.epoch >= self.first) & (prepared.epoch <= self.last))
        self.row_epoch = prepared.epoch[self.rows] - self.first
        self.weight = np.where(prepared.screened[self.rows], 0.0, 1.0)
        self.status = np.where(prepared.screened[self.rows], int(MeasStatus.GATED), int(MeasStatus.USED))
        self.residual = np.full(len(self.rows), np.nan)
        self.sigma_scale = np.sqrt(orbit.code_variance_inflation(prepared.interval_s))
        self.offset_prior = np.asarray(prepared.antenna_offset_b, dtype=float).copy()
        if phase is not None:
            self._init_phase(phase)

    def _init_phase(self, ph: PreparedPhase) -> None:
        """Phase rows on the graph's epochs, their ambiguities at the a-priori values, weights 1."""
        self.ph_rows = np.flatnonzero((ph.epoch >= self.first) & (ph.epoch <= self.last))
        self.ph_epoch = ph.epoch[self.ph_rows] - self.first
        self.N = ph.n_init.copy()
        self.ph_weight = np.ones(len(self.ph_rows))
        self.ph_status = np.full(len(self.ph_rows), int(MeasStatus.USED))
        self.ph_residual = np.full(len(self.ph_rows), np.nan)
        self.ph_sigma_scale = np.sqrt(ph.options.variance_inflation(self.p.interval_s))
        self.arcs_used = np.unique(ph.arc[self.ph_rows])

    def _phase_factors(self, graph: gtsam.GaussianFactorGraph, reweight: bool) -> None:
        ph, rows = self.ph, self.ph_rows
        S = np.hstack([self.X, self.A])[self.ph_epoch]
        res, u = phase_residuals(self.p, ph, rows, S, self.B[self.ph_epoch], self.N[ph.arc[rows]])
        self.ph_residual = res
        sigma = ph.sigma[rows] * self.ph_sigma_scale
        if reweight:
            self.ph_weight, self.ph_status = phase_weights(ph.options, res / sigma)
        finite = np.isfinite(res) & np.isfinite(sigma)
        self.ph_weight = np.where(finite, self.ph_weight, 0.0)
        self.ph_status = np.where(finite, self.ph_status, int(MeasStatus.UNUSED))
        use = np.flatnonzero(self.ph_weight > 0)
        phase_factors(graph, self.ph_epoch[use], ph.arc[rows[use]], u[use], ph.dt_state[rows[use]],
                      np.sqrt(self.ph_weight[use]) / sigma[use], res[use])
        sigma_n = ph.options.ambiguity_sigma_m
        for a in self.arcs_used:
            graph.add(ambiguity_prior(int(a), sigma_n, float(ph.n_init[a]), float(self.N[a])))

    def _dynamics_factors(self, graph: gtsam.GaussianFactorGraph) -> None:
        S = np.hstack([self.X, self.A])
        a_prev, a_next, b, _ = dynamics_rows(self.model, self.orbit, self.t[:-1], np.diff(self.t), S[:-1], S[1:])
        for j in range(len(b)):
            graph.add(dynamics_factor(j, a_prev[j], a_next[j], b[j]))

    def _code_factors(self, graph: gtsam.GaussianFactorGraph, reweight: bool) -> None:
        p, rows = self.p, self.rows
        S = np.hstack([self.X, self.A])[self.row_epoch]
        res, u = code_residuals(p, rows, S, self.B[self.row_epoch])
        self.residual = res
        sigma = p.sigma[rows] * self.sigma_scale
        if reweight:
            self.weight, self.status = code_weights(self.orbit, res / sigma, p.screened[rows])
        finite = np.isfinite(res) & np.isfinite(sigma)
        self.weight = np.where(finite, self.weight, 0.0)
        self.status = np.where(finite, self.status, int(MeasStatus.UNUSED))
        sw = np.sqrt(self.weight) / sigma
        offset_rows = None
        if self.orbit.estimate_antenna_offset:
            offset_rows = -np.einsum("mi,mij->mj", u, orbit_frame_attitude(p.attitude_model, S[:, :3], S[:, 3:6]))
        order = np.flatnonzero(self.weight > 0)
        order = order[np.argsort(self.row_epoch[order], kind="stable")]
        bounds = np.flatnonzero(np.r_[True, np.diff(self.row_epoch[order]) != 0, True])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            idx = order[a:b]
            graph.add(code_factor(int(self.row_epoch[idx[0]]), u[idx], sw[idx], res[idx],
                                  None if offset_rows is None else offset_rows[idx]))

    def _prior_factors(self, graph: gtsam.GaussianFactorGraph) -> None:
        orbit = self.orbit
        if orbit.estimate_antenna_offset:
            sigma = orbit.antenna_offset_sigma_m
            graph.add(gtsam.JacobianFactor(OFFSET_KEY, np.eye(3) / sigma,
                                           (self.offset_prior - self.p.antenna_offset_b) / sigma,
                                           gtsam.noiseModel.Unit.Create(3)))
        graph.add(state_prior(orbit, np.r_[self.x0_prior, np.zeros(3)], np.r_[self.X[0], self.A[0]]))
        if orbit.clock_model == "white":
            for j in range(len(self.t)):
                graph.add(clock_prior(j, orbit.clock_sigma_m, 0.0))
        else:
            graph.add(clock_prior(0, orbit.clock_sigma_m, 0.0))
            sb = np.sqrt(orbit.clock_psd * np.diff(self.t))
            for j in range(len(self.t) - 1):
                graph.add(clock_walk(j, sb[j], self.B[j], self.B[j + 1]))

    def linearise(self, reweight: bool) -> gtsam.GaussianFactorGraph:
        graph = gtsam.GaussianFactorGraph()
        self._prior_factors(graph)
        self._dynamics_factors(graph)
        self._code_factors(graph, reweight)
        if self.ph is not None:
            self._phase_factors(graph, reweight)
        return graph

    def apply(self, delta: gtsam.VectorValues) -> float:
        """Add the solved increments; returns the largest position step (m)."""
        n = len(self.t)
        dS = np.array([delta.at(state_key(j)) for j in range(n)])
        dX, dA = dS[:, :6], dS[:, 6:]
        dB = np.array([delta.at(clock_key(j))[0] for j in range(n)])
        self.X += dX
        self.A += dA
        self.B += dB
        if self.orbit.estimate_antenna_offset:
            self.p.antenna_offset_b = self.p.antenna_offset_b + delta.at(OFFSET_KEY)
        if self.ph is not None:
            for a in self.arcs_used:
                self.N[a] += delta.at(ambiguity_key(int(a)))[0]
        return float(np.max(np.abs(dX[:, :3])))

    def refresh_satellites(self) -> None:
        """Satellite states again at the smoothed antenna positions (the single-point ones moved them by
        the light-time effect of metres of position error: micrometres)."""
        p = self.p
        r_ant = p.spp.r_ant[p.epoch].copy()
        X = self.X[self.row_epoch]
        r_ant[self.rows] = X[:, :3] + p.antenna_offset_eci(X[:, :3], X[:, 3:])
        bad = ~np.all(np.isfinite(r_ant), axis=1)
        r_ant[bad] = self.X[0, :3]
        p.refresh(r_ant)
        if self.ph is not None:
            X = np.full((len(self.ph), 6), np.nan)
            X[self.ph_rows] = self.X[self.ph_epoch]
            X[~np.all(np.isfinite(X), axis=1)] = self.X[0]
            self.ph.refresh(p, X[:, :3], X[:, 3:])

    def covariances(self, tree: gtsam.GaussianBayesTree) -> np.ndarray:
        """Marginal covariances of [r, v] at every epoch from the QR-eliminated Bayes tree (the whitened
        dynamics rows outweigh the code rows by ~1e6: Cholesky of the normal equations would square that)."""
        return marginal_covariances(tree, [state_key(j) for j in range(len(self.t))])[:, :6, :6]


def solve_orbit(prepared: PreparedCode, orbit: OrbitOptions, smoother: SmootherOptions, epoch_gps_s: int,
                phase: PreparedPhase | None = None):
    """Gauss-Newton over the whole log; returns the graph object (states, covariances, row outcomes)."""
    g = OrbitGraph(prepared, orbit, smoother, epoch_gps_s, phase)
    g.iterations = 0
    for it in range(smoother.outer_iterations + 1):
        graph = g.linearise(reweight=it > 0)
        step = g.apply(graph.optimize(gtsam.EliminateQR))
        g.iterations = it + 1
        if it == 0:
            g.refresh_satellites()
        elif step < smoother.outer_tol_m:
            break
    graph = g.linearise(reweight=True)
    tree = graph.eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD, gtsam.EliminateQR)
    g.apply(tree.optimize())
    g.cov = g.covariances(tree)
    if orbit.estimate_antenna_offset:
        g.offset_cov = marginal_covariances(tree, [OFFSET_KEY])[0]
    if phase is not None:
        g.N_sigma = np.full(phase.n_arcs, np.nan)
        g.N_sigma[g.arcs_used] = np.sqrt(marginal_covariances(tree, [ambiguity_key(int(a)) for a in g.arcs_used])
                                         [:, 0, 0])
    return g


def _row_outcomes(n: int, rows: np.ndarray, status: np.ndarray, residual: np.ndarray,
                  weight: np.ndarray) -> dict[str, np.ndarray]:
    """Per-row monitor arrays of n rows, those of ``rows`` filled (the others UNUSED)."""
    out = unused_rows(n, ("residual", "weight"))
    out["status"][rows], out["residual"][rows], out["weight"][rows] = status, residual, weight
    return out


def run_orbit_batch(log_or_path: RunLog | str | os.PathLike, orbit: OrbitOptions | None = None,
                    smoother: SmootherOptions | None = None, spp: SppOptions | None = None,
                    phase: PhaseOptions | None = None, arcs: ArcOptions | None = None) -> dict[str, Estimate]:
    """The free-fall batch smoother on a log with ``/obs`` and no ``/imu``: {"batch": Estimate}; with the
    carrier phase when ``[phase] use`` says so (by default whenever the log has it)."""
    start = time.perf_counter()
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    orbit = orbit or OrbitOptions()
    smoother = smoother or SmootherOptions()
    prepared = prepare_code(log, spp, orbit)
    ph = prepare_phase(log, prepared, phase, arcs)
    g = solve_orbit(prepared, orbit, smoother, log.epoch_gps_s, ph)
    rows = _row_outcomes(len(prepared), g.rows, g.status, g.residual, g.weight)
    attrs = {"dynamics": f"EGM2008 {orbit.geopotential_degree}x{orbit.geopotential_degree}"
                         f"{' + Sun, Moon' if orbit.sun_moon else ''}", "outer_iterations": g.iterations,
             "arcs_excluded": len(prepared.spp.arcs_excluded), "carrier_phase": ph is not None}
    if orbit.estimate_antenna_offset:
        attrs["antenna_offset_b"] = prepared.antenna_offset_b.tolist()
        attrs["antenna_offset_sigma_b"] = np.sqrt(np.diag(g.offset_cov)).tolist()
        attrs["antenna_offset_prior_b"] = g.offset_prior.tolist()
    phase_rows = None
    if ph is not None:
        phase_rows = _row_outcomes(len(ph), g.ph_rows, g.ph_status, g.ph_residual, g.ph_weight)
        attrs.update(ambiguity_attrs(ph, g.N, g.N_sigma))
    drift = np.gradient(g.B, g.t)
    est = orbit_estimate("batch", log.epoch_gps_s, prepared, g.t, g.X[:, :3], g.X[:, 3:], g.cov, g.B, drift, rows,
                         attrs, ph, phase_rows)
    est.wall_time_s = time.perf_counter() - start
    return {"batch": est}
