"""Each navigation subsystem judged alone against truth (the paper's per-subsystem performance evaluation).

- GPS receiver alone: an epoch-wise least-squares point solution from the run log's pseudoranges (position and
  receiver clock from >= 4 satellites, Gauss-Newton from the Earth's centre), then velocity and clock drift
  from the pseudorange rates; its error against the true antenna position, GDOP / PDOP and the number of
  satellites per epoch.
- CNS alone: the star tracker's attitude against the true attitude, in body and sensor axes.
- SINS alone: free inertial navigation from the run log's ``/initial`` estimate with its IMU data (no aiding),
  the drift of position, velocity and attitude against truth.

Reads the run log only (the evaluation never calls an estimator). SI units; J2000 axes unless stated.

Pseudorange model: ``fgnav.gnss.geometry`` (the one the simulator and both estimators use), satellites from the
log's broadcast ephemeris (``/gnss/ephemeris``). Linearisation (Misra and Enge, *Global Positioning System*,
2nd ed., 2006, sec. 6.1): ``d rho / d r_rx = -u`` with ``u`` the receiver-to-satellite unit vector,
``d rho / d b = 1``; ``G = (H^T H)^-1`` with ``H = [-u, 1]``, GDOP = sqrt(tr G), PDOP = sqrt(tr G[:3,:3]).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from fgnav.attitude import (
    attitude_error_body,
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_to_rotmat,
    quat_to_rotvec,
)
from fgnav.errors import FgnavInputError
from fgnav.evaluate.metrics import error_stats, match_times
from fgnav.gnss.epoch_lsq import epoch_least_squares
from fgnav.runlog import RunLog

GPS_MIN_SATELLITES = 4


# ----------------------------------------------------------------------------------------------- truth access
def _truth_index_or_interp(log: RunLog, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True r, v (N,3) and q_ib (N,4) at times ``t``: exact samples when on the truth grid, otherwise cubic
    Hermite position / linear velocity between the neighbouring samples and slerp for the attitude."""
    tr = log.truth
    t = np.asarray(t, dtype=float)
    i_q, i_t = match_times(t, tr.t)
    r = np.empty((t.size, 3))
    v = np.empty((t.size, 3))
    q = np.empty((t.size, 4))
    r[i_q], v[i_q], q[i_q] = tr.r_eci[i_t], tr.v_eci[i_t], tr.q_ib[i_t]
    rest = np.setdiff1d(np.arange(t.size), i_q)
    if rest.size:
        tt = t[rest]
        if np.any(tt < tr.t[0]) or np.any(tt > tr.t[-1]):
            raise FgnavInputError(f"{log.path}: times {tt.min():.3f}..{tt.max():.3f} s lie outside '/truth/t'")
        k = np.clip(np.searchsorted(tr.t, tt) - 1, 0, tr.t.size - 2)
        h = tr.t[k + 1] - tr.t[k]
        s = ((tt - tr.t[k]) / h)[:, None]
        h = h[:, None]
        p0, p1, v0, v1 = tr.r_eci[k], tr.r_eci[k + 1], tr.v_eci[k], tr.v_eci[k + 1]
        r[rest] = ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * h * v0
                   + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * h * v1)
        v[rest] = (1 - s) * v0 + s * v1
        q0 = tr.q_ib[k]
        dq = quat_multiply(quat_conjugate(q0), tr.q_ib[k + 1])
        q[rest] = quat_multiply(q0, quat_from_rotvec(s * quat_to_rotvec(dq)))
    return r, v, q


def _require_truth(log: RunLog, what: str) -> None:
    if log.truth is None:
        raise FgnavInputError(f"{log.path}: no '/truth' group, so the {what} cannot be evaluated")


# ----------------------------------------------------------------------------------------------- GPS alone
@dataclass
class GpsPointSolution:
    """Epoch-wise least-squares GPS solution: one row per receive epoch ``t`` (s); NaN where < 4 satellites."""

    t: np.ndarray
    n_sats: np.ndarray
    r_eci: np.ndarray
    clock_bias_m: np.ndarray
    v_eci: np.ndarray
    clock_drift_mps: np.ndarray
    gdop: np.ndarray
    pdop: np.ndarray
    residual_rms_m: np.ndarray
    pos_err: np.ndarray | None = None
    vel_err: np.ndarray | None = None

    def summary(self) -> dict:
        """JSON-ready statistics: error RMS/max/p95 ``[x, y, z, 3d]``, DOP and satellite-count statistics."""
        ok = np.isfinite(self.r_eci[:, 0])
        out: dict = {"n_epochs": int(self.t.size), "n_solved": int(ok.sum())}
        if ok.any():
            out["n_sats_mean"] = float(self.n_sats[ok].mean())
            out["n_sats_min"] = int(self.n_sats[ok].min())
            out["n_sats_max"] = int(self.n_sats[ok].max())
            out["gdop_median"] = float(np.median(self.gdop[ok]))
            out["pdop_median"] = float(np.median(self.pdop[ok]))
            out["pdop_max"] = float(np.max(self.pdop[ok]))
            out["residual_rms_m"] = float(np.sqrt(np.mean(self.residual_rms_m[ok] ** 2)))
        if self.pos_err is not None and ok.any():
            for key, e, unit in (("pos", self.pos_err, "m"), ("vel", self.vel_err, "mps")):
                s = error_stats(e[ok])
                for stat in ("rms", "max", "p95"):
                    out[f"{key}_{stat}_{unit}"] = s[stat]
        return out


def _epoch_sum(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return np.add.reduceat(x, starts, axis=0)


def gps_point_solution(log: RunLog, max_iter: int = 10, tol_m: float = 1e-3) -> GpsPointSolution:
    """Least-squares position + clock bias per GNSS epoch, then velocity + clock drift (see module docstring).

    The solution is the antenna's (pseudoranges are measured there); with truth in the log it is compared with
    the true antenna position ``r + R(q_ib) lever_arm_b`` and velocity (rotation-rate term of the lever arm
    included). Vectorised over all epochs: every Gauss-Newton pass is one call of the shared pseudorange model.
    """
    g = log.gnss
    if g is None or g.t.size == 0:
        raise FgnavInputError(f"{log.path}: no '/gnss' measurements for a GPS point solution")
    if not log.ephemeris:
        raise FgnavInputError(f"{log.path}: no '/gnss/ephemeris' records for a GPS point solution")
    from fgnav.frames import EarthOrientation
    from fgnav.gnss.ephemeris import BroadcastEphemeris
    from fgnav.gnss.geometry import light_time_from_starts, predict_pseudorange, satellite_starts

    eph = BroadcastEphemeris.from_datasets(log.ephemeris)
    t_epochs, starts, counts = np.unique(g.t, return_index=True, return_counts=True)
    epoch_of_row = np.repeat(np.arange(t_epochs.size), counts)
    n_e = t_epochs.size
    solvable = counts >= GPS_MIN_SATELLITES
    rows = solvable[epoch_of_row]
    earth = EarthOrientation(log.epoch_gps_s, float(g.t[0]) - 1.0, float(g.t[-1]) + 1.0)

    x = np.zeros((n_e, 4))  # r (3), clock bias b (m); starts at the Earth's centre
    zero3 = np.zeros((g.t.size, 3))
    los = np.zeros((g.t.size, 3))
    resid = np.zeros(g.t.size)
    sats = None
    sats_t0 = satellite_starts(eph, earth, log.epoch_gps_s, g.t, g.prn)  # the receiver-independent part, once
    for iteration in range(max_iter):
        r_rows = x[epoch_of_row, :3]
        sats = light_time_from_starts(sats_t0, r_rows)
        if iteration == 0:
            # rows without a usable broadcast record are dropped; an epoch needs 4 usable rows
            rows = rows & sats.valid
            counts_ok = np.add.reduceat(rows.astype(np.int64), starts)
            solvable = counts_ok >= GPS_MIN_SATELLITES
            rows = rows & solvable[epoch_of_row]
        rho, _, los = predict_pseudorange(r_rows, zero3, x[epoch_of_row, 3], np.zeros(g.t.size), sats)
        los = np.where(rows[:, None], los, 0.0)
        resid = np.where(rows, g.pseudorange - rho, 0.0)
        h = np.concatenate([-los, rows[:, None].astype(float)], axis=1)
        step = epoch_least_squares(h, resid, starts, solvable)[0]
        x[solvable] += step[solvable]
        if np.nanmax(np.linalg.norm(step[solvable, :3], axis=1), initial=0.0) < tol_m:
            break
    h = np.concatenate([-los, rows[:, None].astype(float)], axis=1)
    _, dop = epoch_least_squares(h, np.zeros(len(h)), starts, solvable)
    good = np.isfinite(dop[:, 0, 0])
    gdop = np.sqrt(np.trace(dop, axis1=1, axis2=2))
    pdop = np.sqrt(np.trace(dop[:, :3, :3], axis1=1, axis2=2))
    n_used = np.add.reduceat(rows.astype(np.int64), starts)
    res_rms = np.sqrt(_epoch_sum(resid**2, starts) / np.maximum(n_used, 1))

    # velocity and clock drift from the pseudorange rates at the converged positions (model linear in both)
    y = np.zeros((n_e, 4))
    r_rows = x[epoch_of_row, :3]
    for _ in range(2):
        _, rate, los = predict_pseudorange(r_rows, y[epoch_of_row, :3], x[epoch_of_row, 3], y[epoch_of_row, 3],
                                           sats)
        los = np.where(rows[:, None], los, 0.0)
        h = np.concatenate([-los, rows[:, None].astype(float)], axis=1)
        y[solvable] += epoch_least_squares(h, np.where(rows, g.pseudorange_rate - rate, 0.0), starts,
                                           solvable)[0][solvable]

    x[~good] = np.nan
    y[~good] = np.nan
    sol = GpsPointSolution(t=t_epochs, n_sats=n_used, r_eci=x[:, :3], clock_bias_m=x[:, 3], v_eci=y[:, :3],
                           clock_drift_mps=y[:, 3], gdop=np.where(good, gdop, np.nan),
                           pdop=np.where(good, pdop, np.nan), residual_rms_m=np.where(good, res_rms, np.nan))
    if log.truth is not None:
        r_t, v_t, q_t = _truth_index_or_interp(log, t_epochs)
        lever = g.spec.lever_arm_b
        rot = quat_to_rotmat(q_t)
        w_b = _truth_rate_at(log, t_epochs)
        r_ant = r_t + rot @ lever
        v_ant = v_t + np.einsum("nij,nj->ni", rot, np.cross(w_b, lever))
        sol.pos_err = sol.r_eci - r_ant
        sol.vel_err = sol.v_eci - v_ant
    return sol


def _truth_rate_at(log: RunLog, t: np.ndarray) -> np.ndarray:
    tr = log.truth
    k = np.clip(np.searchsorted(tr.t, t), 0, tr.t.size - 1)
    return tr.w_ib_b[k]


# ----------------------------------------------------------------------------------------------- CNS alone
@dataclass
class StarTrackerErrors:
    """Star-tracker attitude errors: ``dtheta`` with ``R_true = R_meas Exp(dtheta)``, body and sensor axes (rad)."""

    t: np.ndarray
    datt_body: np.ndarray
    datt_sensor: np.ndarray
    sigma_cross: float | None = None
    sigma_roll: float | None = None

    def summary(self) -> dict:
        """RMS/max/p95 ``[x, y, z, total]`` in body and sensor axes, and the log's stated sigmas."""
        out: dict = {"n_samples": int(self.t.size), "sigma_cross_rad": self.sigma_cross,
                     "sigma_roll_rad": self.sigma_roll}
        for name, e in (("body", self.datt_body), ("sensor", self.datt_sensor)):
            s = error_stats(e)
            for stat in ("rms", "max", "p95"):
                out[f"att_{name}_{stat}_rad"] = s[stat]
        return out


def star_tracker_errors(log: RunLog) -> StarTrackerErrors:
    """Errors of the run log's star-tracker quaternions against truth (slerp where off the truth grid).

    Sensor axes: ``dtheta_s = R_bs^T dtheta_b`` with ``q_bs`` (sensor -> body) from the ``/star`` specification,
    so x, y are cross-boresight and z is about the boresight.
    """
    _require_truth(log, "star tracker")
    st = log.star
    if st is None or st.t.size == 0:
        raise FgnavInputError(f"{log.path}: no '/star' measurements")
    _, _, q_t = _truth_index_or_interp(log, st.t)
    d_b = np.asarray(attitude_error_body(q_t, st.q_ib), dtype=float)
    r_bs = quat_to_rotmat(st.spec.q_bs[None])[0]
    d_s = d_b @ r_bs  # rows: R_bs^T d_b
    return StarTrackerErrors(st.t, d_b, d_s, st.spec.sigma_cross, st.spec.sigma_roll)


# ----------------------------------------------------------------------------------------------- SINS alone
@dataclass
class FreeInertialErrors:
    """Free-inertial (unaided strapdown) errors against truth at the sampled epochs ``t`` (s)."""

    t: np.ndarray
    dr_eci: np.ndarray
    dv_eci: np.ndarray
    datt: np.ndarray

    def summary(self, checkpoints_s: tuple[float, ...] = (60.0, 600.0)) -> dict:
        """3-D position / velocity / attitude error at checkpoints and at the end, and the maxima."""
        out: dict = {"duration_s": float(self.t[-1] - self.t[0]) if self.t.size else 0.0}
        e_r = np.linalg.norm(self.dr_eci, axis=1)
        e_v = np.linalg.norm(self.dv_eci, axis=1)
        e_a = np.linalg.norm(self.datt, axis=1)
        points = [c for c in checkpoints_s if self.t.size and c <= self.t[-1]] + ["end"]
        out["at"] = {}
        for c in points:
            k = self.t.size - 1 if c == "end" else int(np.searchsorted(self.t, c))
            out["at"][str(c) if c == "end" else f"{c:g}s"] = {
                "t_s": float(self.t[k]), "pos_3d_m": float(e_r[k]), "vel_3d_mps": float(e_v[k]),
                "att_total_rad": float(e_a[k])}
        out["pos_max_3d_m"] = float(e_r.max())
        out["vel_max_3d_mps"] = float(e_v.max())
        out["att_max_total_rad"] = float(e_a.max())
        return out


def free_inertial(log: RunLog, sample_s: float = 1.0, duration_s: float | None = None) -> FreeInertialErrors:
    """Strapdown ``fgnav.ins.propagate`` from ``/initial`` (at the first IMU sample, t = 0) with the logged IMU
    samples, initial bias estimates subtracted, J2 gravity (the estimators' model); errors every ``sample_s``.
    Blocks of ``fgnav.ins.GUESS_BLOCK`` samples: 9e-5 m from 2 s blocks over the 6000 s paper run, which
    drifts by kilometres."""
    from fgnav.ins import GUESS_BLOCK, InsState, propagate

    _require_truth(log, "free-inertial solution")
    imu = log.imu
    if imu is None or imu.t.size < 2:
        raise FgnavInputError(f"{log.path}: no '/imu' samples for the free-inertial solution")
    dt = float(np.median(np.diff(imu.t)))
    n = imu.t.size
    if duration_s is not None:
        n = min(n, int(round(duration_s / dt)) + 1)
    ini = log.initial
    traj = propagate(InsState(ini.r_eci, ini.v_eci, ini.q_ib), imu.gyro[:n], imu.accel[:n], dt,
                     gyro_bias=ini.gyro_bias, accel_bias=ini.accel_bias, epoch_gps_s=log.epoch_gps_s,
                     block=GUESS_BLOCK)
    step = max(1, int(round(sample_s / dt)))
    k = np.arange(0, n, step)
    t = imu.t[k]
    r_t, v_t, q_t = _truth_index_or_interp(log, t)
    datt = np.asarray(attitude_error_body(q_t, traj.q_ib[k]), dtype=float)
    return FreeInertialErrors(t=t, dr_eci=traj.r_eci[k] - r_t, dv_eci=traj.v_eci[k] - v_t, datt=datt)


@dataclass
class Subsystems:
    """The three subsystem evaluations of one run (any may be None when its data are absent)."""

    gps: GpsPointSolution | None
    cns: StarTrackerErrors | None
    sins: FreeInertialErrors | None
    notes: dict

    def summary(self) -> dict:
        """JSON-ready ``{"gps": ..., "cns": ..., "sins": ..., "notes": ...}``."""
        return {"gps": None if self.gps is None else self.gps.summary(),
                "cns": None if self.cns is None else self.cns.summary(),
                "sins": None if self.sins is None else self.sins.summary(),
                "notes": self.notes}


def evaluate_subsystems(log: RunLog) -> Subsystems:
    """GPS-alone, CNS-alone and SINS-alone evaluations; a subsystem whose data are missing (or whose evaluation
    fails) is skipped with a note giving the reason, shown in the report, instead of failing the whole job."""
    notes: dict = {}
    results = {}
    for name, fn in (("gps", gps_point_solution), ("cns", star_tracker_errors), ("sins", free_inertial)):
        try:
            results[name] = fn(log)
        except FgnavInputError as exc:
            results[name] = None
            notes[name] = str(exc)
        except Exception as exc:  # noqa: BLE001 - one failing subsystem must not hide the others
            results[name] = None
            notes[name] = f"evaluation failed: {type(exc).__name__}: {exc}"
            warnings.warn(f"{name} subsystem evaluation failed: {exc!r}", stacklevel=2)
    return Subsystems(results["gps"], results["cns"], results["sins"], notes)
