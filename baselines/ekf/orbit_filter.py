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
from fgnav.gnssobs.dynamics import force_model, interval_noise, path_model
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gnssobs.output import orbit_estimate
from fgnav.gnssobs.prepared import PreparedCode, initial_orbit, prepare_code
from fgnav.gnssobs.spp import SppOptions
from fgnav.orbitdet.propagate import propagate_intervals
from fgnav.runlog import RunLog, read_runlog

N_STATE = 10
R_, V_, A_, B_ = slice(0, 3), slice(3, 6), slice(6, 9), 9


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

    def __init__(self, prepared: PreparedCode, orbit: OrbitOptions, gate: float, epoch_gps_s: int) -> None:
        self.p, self.orbit, self.gate = prepared, orbit, gate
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
        self.eye = np.eye(N_STATE)

    def predict(self, t0: float, dt: float, x: np.ndarray, P: np.ndarray):
        """Prior state and covariance after ``dt`` and the transition F."""
        x1, phi, gam = propagate_intervals(self.model, np.array([t0]), np.array([dt]), x[None, :6], x[None, A_])
        decay, Q = interval_noise(self.orbit, x[None, :6], np.array([dt]))
        F = np.zeros((N_STATE, N_STATE))
        F[:6, :6], F[:6, A_] = phi[0], gam[0]
        F[A_, A_] = np.diag(decay[0])
        Qf = np.zeros((N_STATE, N_STATE))
        Qf[:9, :9] = Q[0]
        if self.orbit.clock_model == "white":
            Qf[B_, B_] = self.orbit.clock_sigma_m**2
        else:
            F[B_, B_] = 1.0
            Qf[B_, B_] = self.orbit.clock_psd * dt
        xp = x.copy()
        xp[:6], xp[A_] = x1[0], decay[0] * x[A_]
        Pp = F @ P @ F.T + Qf
        return xp, 0.5 * (Pp + Pp.T), F

    def update(self, rows: np.ndarray, x: np.ndarray, P: np.ndarray, out: dict):
        """Sequential gated updates with the code rows of one epoch (highest elevation first)."""
        p = self.p
        dx = np.zeros(N_STATE)
        r_ant = x[R_] + p.antenna_offset_eci(x[None, R_], x[None, V_])[0]
        for i in rows[np.argsort(-p.elevation[rows])]:
            d = p.sat_pos[i] - r_ant
            rng = np.linalg.norm(d)
            H = np.zeros(N_STATE)
            H[R_], H[B_] = -d / rng, 1.0
            variance = self.variance_scale * p.sigma[i] ** 2
            res, P = gated_joseph_update(P, dx, p.y[i] - rng - x[B_], H, variance, self.gate, ALL_STATES, self.eye)
            out["status"][i] = res.status
            out["nis"][i] = res.nis
            out["residual"][i] = res.innovation
        return x + dx, 0.5 * (P + P.T), dx

    def run(self) -> dict[str, np.ndarray]:
        p = self.p
        first, x, P = initial_state(p, self.orbit)
        n_epochs = self.last + 1 - first
        hist = {name: np.zeros((n_epochs,) + shape) for name, shape in (
            ("x", (N_STATE,)), ("P_prior", (N_STATE, N_STATE)), ("P_post", (N_STATE, N_STATE)),
            ("phi", (N_STATE, N_STATE)), ("dx", (N_STATE,)))}
        rows_out = {"status": np.full(len(p), int(MeasStatus.UNUSED), np.int8), "nis": np.full(len(p), np.nan),
                    "residual": np.full(len(p), np.nan)}
        rows_out["status"][p.screened] = MeasStatus.GATED
        order = np.argsort(p.epoch, kind="stable")
        bounds = np.searchsorted(p.epoch[order], np.arange(len(p.epochs) + 1))
        F = self.eye
        for j, e in enumerate(range(first, self.last + 1)):
            if j > 0:
                x, P, F = self.predict(float(p.epochs[e - 1]), float(p.epochs[e] - p.epochs[e - 1]), x, P)
            hist["P_prior"][j], hist["phi"][j] = P, F
            rows = order[bounds[e]:bounds[e + 1]]
            rows = rows[~p.screened[rows]]
            x, P, dx = self.update(rows, x, P, rows_out)
            hist["x"][j], hist["P_post"][j], hist["dx"][j] = x, P, dx
        hist["t"] = p.epochs[first:self.last + 1]
        hist["rows"] = rows_out
        return hist


def _estimate(method: str, log: RunLog, p: PreparedCode, t, x, P, rows, attrs) -> Estimate:
    rows = dict(rows)
    weight = (rows["status"] == MeasStatus.USED).astype(float)
    rows["weight"] = weight
    drift = np.gradient(x[:, B_], t) if len(t) > 1 else np.zeros(len(t))
    return orbit_estimate(method, log.epoch_gps_s, p, t, x[:, R_], x[:, V_], P[:, :6, :6], x[:, B_], drift, rows,
                          attrs)


def run_orbit_ekf(log_or_path: RunLog | str | os.PathLike, options: EkfOptions | None = None,
                  orbit: OrbitOptions | None = None, spp: SppOptions | None = None, *,
                  rts: bool = False) -> dict[str, Estimate]:
    """The free-fall filter on a log with ``/obs`` and no ``/imu``: {"ekf"} or {"ekf", "ekf-rts"}.

    Uses ``options.gate_probability`` for the innovation gate (1 dof)."""
    log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
    ekf_opt = options or EkfOptions()
    orbit = orbit or OrbitOptions()
    prepared = prepare_code(log, spp, orbit)
    gate = float(chi2.ppf(ekf_opt.gate_probability, 1))
    hist = OrbitFilter(prepared, orbit, gate, log.epoch_gps_s).run()
    t = hist["t"]
    attrs = {"dynamics": f"EGM2008 {orbit.geopotential_degree}x{orbit.geopotential_degree}"
                         f"{' + Sun, Moon' if orbit.sun_moon else ''}", "state_order": "r v a_rtn b",
             "arcs_excluded": len(prepared.spp.arcs_excluded)}
    out = {"ekf": _estimate("ekf", log, prepared, t, hist["x"], hist["P_post"], hist["rows"], attrs)}
    if rts:
        s, Ps = rts_corrections(hist["P_prior"], hist["P_post"], hist["phi"], hist["dx"])
        out["ekf-rts"] = _estimate("ekf-rts", log, prepared, t, hist["x"] + s, Ps, hist["rows"], attrs)
    return out
