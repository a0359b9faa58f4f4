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
from fgnav.gnssobs.dynamics import force_model
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gnssobs.output import orbit_estimate
from fgnav.gnssobs.prepared import PreparedCode, centre_of_mass_from_antenna, prepare_code
from fgnav.gnssobs.spp import SppOptions
from fgnav.runlog import RunLog, read_runlog
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.orbit_factors import (
    OFFSET_KEY,
    clock_key,
    clock_prior,
    clock_walk,
    code_factor,
    code_residuals,
    dynamics_factor,
    dynamics_rows,
    marginal_covariances,
    robust_weights,
    state_key,
    state_prior,
)


class OrbitGraph:
    """The linearised graph over the epochs of prepared code rows (module docstring)."""

    def __init__(self, prepared: PreparedCode, orbit: OrbitOptions, smoother: SmootherOptions,
                 epoch_gps_s: int) -> None:
        self.p, self.orbit, self.opt = prepared, orbit, smoother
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
            self.weight, self.status = robust_weights(self.orbit, res / sigma, p.screened[rows])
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

    def covariances(self, tree: gtsam.GaussianBayesTree) -> np.ndarray:
        """Marginal covariances of [r, v] at every epoch from the QR-eliminated Bayes tree (the whitened
        dynamics rows outweigh the code rows by ~1e6: Cholesky of the normal equations would square that)."""
        return marginal_covariances(tree, [state_key(j) for j in range(len(self.t))])[:, :6, :6]


def solve_orbit(prepared: PreparedCode, orbit: OrbitOptions, smoother: SmootherOptions, epoch_gps_s: int):
    """Gauss-Newton over the whole log; returns the graph object (states, covariances, row outcomes)."""
    g = OrbitGraph(prepared, orbit, smoother, epoch_gps_s)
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
    return g


def run_orbit_batch(log_or_path: RunLog | str | os.PathLike, orbit: OrbitOptions | None = None,
                    smoother: SmootherOptions | None = None, spp: SppOptions | None = None) -> dict[str, Estimate]:
    """The free-fall batch smoother on a log with ``/obs`` and no ``/imu``: {"batch": Estimate}."""
    start = time.perf_counter()
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    orbit = orbit or OrbitOptions()
    smoother = smoother or SmootherOptions()
    prepared = prepare_code(log, spp, orbit)
    g = solve_orbit(prepared, orbit, smoother, log.epoch_gps_s)
    rows = {name: np.full(len(prepared), np.nan) for name in ("residual", "weight")}
    status = np.full(len(prepared), int(MeasStatus.UNUSED), np.int8)
    status[g.rows], rows["residual"][g.rows], rows["weight"][g.rows] = g.status, g.residual, g.weight
    rows["status"] = status
    attrs = {"dynamics": f"EGM2008 {orbit.geopotential_degree}x{orbit.geopotential_degree}"
                         f"{' + Sun, Moon' if orbit.sun_moon else ''}", "outer_iterations": g.iterations,
             "arcs_excluded": len(prepared.spp.arcs_excluded)}
    if orbit.estimate_antenna_offset:
        attrs["antenna_offset_b"] = prepared.antenna_offset_b.tolist()
        attrs["antenna_offset_sigma_b"] = np.sqrt(np.diag(g.offset_cov)).tolist()
        attrs["antenna_offset_prior_b"] = g.offset_prior.tolist()
    drift = np.gradient(g.B, g.t)
    est = orbit_estimate("batch", log.epoch_gps_s, prepared, g.t, g.X[:, :3], g.X[:, 3:], g.cov, g.B, drift, rows,
                         attrs)
    est.wall_time_s = time.perf_counter() - start
    return {"batch": est}
