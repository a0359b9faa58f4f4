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

from fgnav.errors import FgnavInputError
from fgnav.estimate import REJECT_WEIGHT, Estimate, MeasStatus
from fgnav.gnssobs.dynamics import force_model, interval_noise, propagate
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gnssobs.output import orbit_estimate
from fgnav.gnssobs.prepared import PreparedCode, centre_of_mass_from_antenna, prepare_code
from fgnav.gnssobs.spp import SppOptions
from fgnav.runlog import RunLog, read_runlog
from fgnav.smoother.options import SmootherOptions

#: Unit of the empirical-acceleration variables (m/s^2).
ACCEL_UNIT = 1.0e-8


def _s(j: int) -> int:
    return gtsam.symbol("s", j)


def _b(j: int) -> int:
    return gtsam.symbol("b", j)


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

    def _dynamics_factors(self, graph: gtsam.GaussianFactorGraph) -> None:
        t, X, A = self.t, self.X, self.A
        dt = np.diff(t)
        x1, phi, gam = propagate(self.model, t[:-1], dt, X[:-1], A[:-1] * ACCEL_UNIT)
        decay, Q = interval_noise(self.orbit, X[:-1], dt)
        scale = np.r_[np.ones(6), np.full(3, 1.0 / ACCEL_UNIT)]
        Q = Q * scale[None, :, None] * scale[None, None, :]
        whiten = np.linalg.inv(np.linalg.cholesky(Q))
        # d e / d S_j = -[[Phi, Gam u], [0, m I]], d e / d S_j+1 = I (Gam in the scaled acceleration unit u).
        jac = np.zeros((len(dt), 9, 9))
        jac[:, :6, :6] = -phi
        jac[:, :6, 6:] = -gam * ACCEL_UNIT
        jac[:, np.arange(6, 9), np.arange(6, 9)] = -decay
        e = np.hstack([X[1:] - x1, A[1:] - decay * A[:-1]])
        a_j = whiten @ jac
        b_j = -np.einsum("kij,kj->ki", whiten, e)
        unit = gtsam.noiseModel.Unit.Create(9)
        for j in range(len(dt)):
            graph.add(gtsam.JacobianFactor(_s(j), a_j[j], _s(j + 1), whiten[j], b_j[j], unit))

    def _code_factors(self, graph: gtsam.GaussianFactorGraph, reweight: bool) -> None:
        p, rows = self.p, self.rows
        X = self.X[self.row_epoch]
        r_ant = X[:, :3] + p.antenna_offset_eci(X[:, :3], X[:, 3:])
        d = p.sat_pos[rows] - r_ant
        rng = np.linalg.norm(d, axis=1)
        u = d / rng[:, None]
        res = p.y[rows] - rng - self.B[self.row_epoch]
        self.residual = res
        sigma = p.sigma[rows] * self.sigma_scale
        z = np.abs(res) / sigma
        if reweight:
            screened = p.screened[rows]
            gated = screened | (z > self.orbit.code_gate_sigma)
            huber = np.where(z <= self.orbit.code_huber_k, 1.0, self.orbit.code_huber_k / np.maximum(z, 1e-12))
            self.weight = np.where(gated, 0.0, huber)
            self.status = np.where(gated, int(MeasStatus.GATED),
                                   np.where(self.weight < REJECT_WEIGHT, int(MeasStatus.DOWNWEIGHTED),
                                            int(MeasStatus.USED)))
        finite = np.isfinite(res) & np.isfinite(sigma)
        self.weight = np.where(finite, self.weight, 0.0)
        self.status = np.where(finite, self.status, int(MeasStatus.UNUSED))
        use = self.weight > 0
        sw = np.sqrt(self.weight) / sigma
        order = np.flatnonzero(use)
        order = order[np.argsort(self.row_epoch[order], kind="stable")]
        bounds = np.flatnonzero(np.r_[True, np.diff(self.row_epoch[order]) != 0, True])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            idx = order[a:b]
            j = int(self.row_epoch[idx[0]])
            w = sw[idx][:, None]
            a_s = np.zeros((len(idx), 9))
            a_s[:, :3] = -u[idx]
            graph.add(gtsam.JacobianFactor(_s(j), w * a_s, _b(j), w, w[:, 0] * res[idx],
                                           gtsam.noiseModel.Unit.Create(len(idx))))

    def _prior_factors(self, graph: gtsam.GaussianFactorGraph) -> None:
        orbit = self.orbit
        s0 = np.r_[np.full(3, orbit.initial_sigma_r), np.full(3, orbit.initial_sigma_v),
                   np.asarray(orbit.empirical_sigma) / ACCEL_UNIT]
        e0 = np.r_[self.x0_prior - self.X[0], -self.A[0]]
        graph.add(gtsam.JacobianFactor(_s(0), np.diag(1.0 / s0), e0 / s0, gtsam.noiseModel.Unit.Create(9)))
        if orbit.clock_model == "white":
            sb = orbit.clock_sigma_m
            for j in range(len(self.t)):
                graph.add(gtsam.JacobianFactor(_b(j), np.array([[1.0 / sb]]), np.array([0.0]),
                                               gtsam.noiseModel.Unit.Create(1)))
        else:
            sb = np.sqrt(orbit.clock_psd * np.diff(self.t))
            graph.add(gtsam.JacobianFactor(_b(0), np.array([[1.0 / orbit.clock_sigma_m]]), np.array([0.0]),
                                           gtsam.noiseModel.Unit.Create(1)))
            for j in range(len(self.t) - 1):
                e = self.B[j + 1] - self.B[j]
                graph.add(gtsam.JacobianFactor(_b(j), np.array([[-1.0 / sb[j]]]), _b(j + 1),
                                               np.array([[1.0 / sb[j]]]), np.array([-e / sb[j]]),
                                               gtsam.noiseModel.Unit.Create(1)))

    def linearise(self, reweight: bool) -> gtsam.GaussianFactorGraph:
        graph = gtsam.GaussianFactorGraph()
        self._prior_factors(graph)
        self._dynamics_factors(graph)
        self._code_factors(graph, reweight)
        return graph

    def apply(self, delta: gtsam.VectorValues) -> float:
        """Add the solved increments; returns the largest position step (m)."""
        n = len(self.t)
        dS = np.array([delta.at(_s(j)) for j in range(n)])
        dX, dA = dS[:, :6], dS[:, 6:]
        dB = np.array([delta.at(_b(j))[0] for j in range(n)])
        self.X += dX
        self.A += dA
        self.B += dB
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
        return np.array([tree.marginalCovariance(_s(j))[:6, :6] for j in range(len(self.t))])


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
    drift = np.gradient(g.B, g.t)
    est = orbit_estimate("batch", log.epoch_gps_s, prepared, g.t, g.X[:, :3], g.X[:, 3:], g.cov, g.B, drift, rows,
                         attrs)
    est.wall_time_s = time.perf_counter() - start
    return {"batch": est}
