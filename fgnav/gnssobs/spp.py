"""Single-point positioning: epoch-wise weighted least squares with fault detection and exclusion.

At each epoch the antenna position r (J2000) and the receiver clock b (m) solve

    min sum_i (y_i - |s_i - r| - b - d_i + c dt_i)^2 / sigma_i^2

(y the ionosphere-free code, s the satellite's phase centre at transmit time, d the Shapiro delay, c dt the
satellite clock with relativity; sigma from :func:`fgnav.gnssobs.weights.code_sigma`) by Gauss-Newton from
the Earth's centre, all epochs at once (one 4x4 normal matrix per epoch).

Fault detection and exclusion (the classical residual test, e.g. RTKLIB's ``raim_fde`` shape): an epoch
whose weighted residual sum of squares exceeds the chi-square quantile of 1 - ``fde_probability`` with
n - 4 degrees of freedom loses the satellite of largest standardised residual r_i / (sigma_i sqrt(1 - h_ii))
(h the hat-matrix diagonal), while at least ``min_satellites_fde`` remain, up to ``max_exclusions`` times.

Arc screening: a bias that persists over a pass (GRACE-B's PRN 32 carries +15 m for 35 min) hides from a
per-epoch test when it is the only fault of well-observed epochs, and drags every solution it is part of.
Each satellite's track is cut into arcs at gaps longer than ``arc_gap_s``; an arc whose median
standardised residual (residuals of every row against the solutions, used or not) exceeds ``arc_bias_sigma``
in magnitude is excluded whole, and the exclusions of the epoch test are then made again without it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgnav.constants import RADIUS_WGS84
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasStatus
from fgnav.gnss.code_model import elevation
from fgnav.gnss.geometry import TransmitStates
from fgnav.gnssobs.code import CodeRows
from fgnav.gnssobs.satellites import SatelliteModel
from fgnav.gnssobs.weights import code_sigma

_MAX_ITERATIONS = 12
_CONVERGED_M = 1e-4
_FIRST_WEIGHTED_ITERATION = 3
_SATELLITE_REFRESH_M = 1.0


@dataclass(frozen=True)
class SppOptions:
    """Options of the single-point solution (navigation configuration section ``[spp]``)."""

    #: Code noise model sigma(e)^2 = sigma_floor^2 + (sigma_horizon / sin e)^2 (m), :mod:`fgnav.gnssobs.weights`.
    sigma_floor: float = 0.20
    sigma_horizon: float = 0.14
    #: False-alarm probability of the per-epoch chi-square test.
    fde_probability: float = 1e-3
    #: Satellites an epoch must keep for an exclusion (5 leave one redundant measurement after it).
    min_satellites_fde: int = 6
    #: Most satellites excluded per epoch.
    max_exclusions: int = 3
    #: A satellite's track splits into arcs at gaps longer than this (s).
    arc_gap_s: float = 60.0
    #: An arc whose median standardised residual exceeds this is excluded whole.
    arc_bias_sigma: float = 4.0
    #: Arcs shorter than this many rows are not judged as arcs.
    arc_min_rows: int = 6

    def __post_init__(self) -> None:
        for name in ("sigma_floor", "sigma_horizon", "fde_probability", "arc_gap_s", "arc_bias_sigma"):
            if not getattr(self, name) > 0:
                raise FgnavInputError(f"[spp] {name} = {getattr(self, name)!r} must be > 0")
        if self.min_satellites_fde < 5:
            raise FgnavInputError(f"[spp] min_satellites_fde = {self.min_satellites_fde} must be >= 5")


@dataclass
class SppSolution:
    """Per epoch (E): antenna position ``r_ant`` (E,3) J2000, clock (E) m, ``cov`` (E,4,4) of [r, b], ``n_used``,
    ``valid`` (at least 4 satellites and a solution). Per row of the code rows (M): ``status``
    (:class:`MeasStatus`), ``residual`` (m, against the epoch's solution, also for excluded rows),
    ``sigma``, ``elevation`` (rad), ``sats`` (the transmit states at the final antenna positions) and
    ``arc`` (arc number of each row); ``arcs_excluded``: (prn, t_first, t_last, rows, median residual m)."""

    epochs: np.ndarray
    r_ant: np.ndarray
    clock: np.ndarray
    cov: np.ndarray
    n_used: np.ndarray
    valid: np.ndarray
    status: np.ndarray
    residual: np.ndarray
    sigma: np.ndarray
    elevation: np.ndarray
    sats: TransmitStates
    arc: np.ndarray
    arcs_excluded: list


def _epoch_sums(epoch: np.ndarray, n_epochs: int, w: np.ndarray, H: np.ndarray, res: np.ndarray):
    """Per-epoch normal matrices sum w H^T H (E,4,4) and right-hand sides sum w H^T res (E,4)."""
    N = np.empty((n_epochs, 4, 4))
    g = np.empty((n_epochs, 4))
    for i in range(4):
        g[:, i] = np.bincount(epoch, w * H[:, i] * res, n_epochs)
        for j in range(i, 4):
            N[:, i, j] = N[:, j, i] = np.bincount(epoch, w * H[:, i] * H[:, j], n_epochs)
    return N, g


class _Solver:
    """Gauss-Newton over all epochs; the row mask ``active`` says which rows take part."""

    def __init__(self, rows: CodeRows, sats: SatelliteModel, options: SppOptions) -> None:
        self.rows, self.model, self.opt = rows, sats, options
        self.n_epochs = len(rows.epochs)
        self.x = np.zeros((self.n_epochs, 4))
        self.x[:, :3] = self._start_positions()
        self.sats = None

    def _start_positions(self) -> np.ndarray:
        """A start for Gauss-Newton at each epoch: the Earth's surface below the mean direction of the
        satellites in view (the Earth's centre itself would do but for the Shapiro term, singular there)."""
        rows = self.rows
        with np.errstate(divide="ignore", invalid="ignore"):  # the Shapiro term is singular at the centre
            sats = self.model.transmit(rows.t, rows.prn, np.zeros((len(rows), 3)))
        u = sats.sat_pos_eci / np.linalg.norm(sats.sat_pos_eci, axis=1, keepdims=True)
        u = np.where(np.isfinite(u), u, 0.0)
        mean = np.column_stack([np.bincount(rows.epoch, u[:, i], self.n_epochs) for i in range(3)])
        norm = np.linalg.norm(mean, axis=1, keepdims=True)
        return np.where(norm > 0, RADIUS_WGS84 * mean / np.where(norm > 0, norm, 1.0), 0.0)

    def iterate(self, active: np.ndarray, weighted_from: int = 0) -> None:
        """Gauss-Newton to convergence for the rows ``active``; leaves residuals, weights and states."""
        rows = self.rows
        for it in range(_MAX_ITERATIONS):
            self.linearise(weighted=it >= weighted_from)
            w = np.where(active & self.usable, 1.0 / self.sigma**2, 0.0)
            N, g = _epoch_sums(rows.epoch, self.n_epochs, w, self.H, self.res)
            self.n_used = np.bincount(rows.epoch, w > 0, self.n_epochs)
            self.ok = self.n_used >= 4
            N[~self.ok] = np.eye(4)
            g[~self.ok] = 0.0
            dx = np.linalg.solve(N, g[..., None])[..., 0]
            self.x += dx
            self.N = N
            if it >= weighted_from and np.max(np.abs(dx[self.ok]), initial=0.0) < _CONVERGED_M:
                break
        self.linearise(weighted=True)
        self.weights = np.where(active & self.usable, 1.0 / self.sigma**2, 0.0)

    def _satellites_at(self, r: np.ndarray) -> None:
        """Transmit states for antenna positions ``r`` (M,3), recomputed only for rows whose position moved by
        more than ``_SATELLITE_REFRESH_M`` since they were last computed (the light time moves a GPS satellite
        by 13 um per metre of receiver position)."""
        if self.sats is None:
            self.sats, self._r_sats = self.model.transmit(self.rows.t, self.rows.prn, r), r.copy()
            return
        stale = np.flatnonzero(np.linalg.norm(r - self._r_sats, axis=1) > _SATELLITE_REFRESH_M)
        if stale.size:
            fresh = self.model.transmit(self.rows.t[stale], self.rows.prn[stale], r[stale])
            for name in fresh.__dataclass_fields__:
                getattr(self.sats, name)[stale] = getattr(fresh, name)
            self._r_sats[stale] = r[stale]

    def linearise(self, weighted: bool) -> None:
        rows = self.rows
        r = self.x[rows.epoch, :3]
        self._satellites_at(r)
        d = self.sats.sat_pos_eci - r
        rng = np.linalg.norm(d, axis=1)
        u = d / rng[:, None]
        predicted = rng + self.sats.path_delay_m - self.sats.sat_clock_m + self.x[rows.epoch, 3]
        self.res = rows.code - predicted
        self.H = np.column_stack([-u, np.ones(len(u))])
        self.usable = self.sats.valid & np.isfinite(self.res)
        self.res = np.where(self.usable, self.res, 0.0)
        if weighted:
            with np.errstate(invalid="ignore"):  # epochs without a solution have no position yet
                self.elevation = elevation(r, u)
            self.sigma = code_sigma(self.elevation, self.opt.sigma_floor, self.opt.sigma_horizon)
        else:
            self.elevation = np.full(len(u), np.nan)
            self.sigma = np.ones(len(u))

    def standardised(self) -> np.ndarray:
        """r_i / (sigma_i sqrt(1 - h_ii)) for the rows in use (0 elsewhere)."""
        n_inv = np.linalg.inv(self.N)[self.rows.epoch]
        h = self.weights * np.einsum("mi,mij,mj->m", self.H, n_inv, self.H)
        return np.where(self.weights > 0, self.res / (self.sigma * np.sqrt(np.clip(1.0 - h, 1e-6, None))), 0.0)

    def chi_square_fails(self) -> np.ndarray:
        """Epochs whose weighted residual sum of squares fails the test and that may lose a satellite."""
        ssr = np.bincount(self.rows.epoch, self.weights * self.res**2, self.n_epochs)
        dof = self.n_used - 4
        limit = chi2.ppf(1.0 - self.opt.fde_probability, np.maximum(dof, 1))
        return (dof >= 1) & (ssr > limit) & (self.n_used >= self.opt.min_satellites_fde)


def _fde(solver: _Solver, active: np.ndarray) -> np.ndarray:
    """Exclude, per failing epoch, the satellite of largest standardised residual, up to max_exclusions times;
    returns the rows excluded."""
    excluded = np.zeros(len(active), bool)
    for _ in range(solver.opt.max_exclusions):
        fails = solver.chi_square_fails()
        if not fails.any():
            break
        z = np.abs(solver.standardised())
        z[~fails[solver.rows.epoch]] = -1.0
        order = np.lexsort((-z, solver.rows.epoch))
        first = order[np.r_[True, np.diff(solver.rows.epoch[order]) != 0]]
        worst = first[z[first] > 0]
        excluded[worst] = True
        active &= ~excluded
        solver.iterate(active, weighted_from=0)
    return excluded


def track_arcs(t: np.ndarray, prn: np.ndarray, gap_s: float) -> np.ndarray:
    """Arc number of each row: a satellite's rows in time order, split where consecutive rows are more than
    ``gap_s`` apart (the numbering runs over satellites; rows keep their order)."""
    order = np.lexsort((t, prn))
    new = np.r_[True, (np.diff(prn[order]) != 0) | (np.diff(t[order]) > gap_s)]
    arc = np.empty(len(t), np.int64)
    arc[order] = np.cumsum(new) - 1
    return arc


def solve_spp(rows: CodeRows, sats: SatelliteModel, options: SppOptions | None = None) -> SppSolution:
    """Single-point solutions of every epoch of ``rows`` with fault exclusion and arc screening."""
    opt = options or SppOptions()
    if len(rows) == 0:
        raise FgnavInputError("single-point positioning: no ionosphere-free code rows")
    solver = _Solver(rows, sats, opt)
    active = np.ones(len(rows), bool)
    solver.iterate(active, weighted_from=_FIRST_WEIGHTED_ITERATION)
    fde_excluded = _fde(solver, active)

    arc = track_arcs(rows.t, rows.prn, opt.arc_gap_s)
    z_all = np.where(solver.usable, solver.res / solver.sigma, np.nan)
    arcs_excluded, arc_rows = [], np.zeros(len(rows), bool)
    order = np.argsort(arc, kind="stable")
    bounds = np.flatnonzero(np.r_[True, np.diff(arc[order]) != 0, True])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        idx = order[a:b]
        z = z_all[idx][np.isfinite(z_all[idx])]
        if z.size >= opt.arc_min_rows and abs(np.median(z)) > opt.arc_bias_sigma:
            arc_rows[idx] = True
            arcs_excluded.append((int(rows.prn[idx[0]]), float(rows.t[idx].min()), float(rows.t[idx].max()),
                                  int(idx.size), float(np.median(solver.res[idx]))))
    if arc_rows.any():
        active = ~arc_rows
        solver.iterate(active, weighted_from=0)
        fde_excluded = _fde(solver, active)

    status = np.full(len(rows), int(MeasStatus.USED), np.int8)
    status[fde_excluded | arc_rows] = MeasStatus.GATED
    status[~solver.usable] = MeasStatus.UNUSED
    valid = solver.ok.copy()
    cov = np.full((solver.n_epochs, 4, 4), np.nan)
    cov[valid] = np.linalg.inv(solver.N[valid])
    r_ant = np.where(valid[:, None], solver.x[:, :3], np.nan)
    clock = np.where(valid, solver.x[:, 3], np.nan)
    return SppSolution(epochs=rows.epochs, r_ant=r_ant, clock=clock, cov=cov, n_used=solver.n_used, valid=valid,
                       status=status, residual=np.where(solver.usable, solver.res, np.nan), sigma=solver.sigma,
                       elevation=solver.elevation, sats=solver.sats, arc=arc, arcs_excluded=arcs_excluded)
