"""Batch smoother: Levenberg-Marquardt over the whole run, with outer gravity/light-time refreshes.

Outer iteration i: build every factor on the current estimate (gravity along the path for the IMU
factors and the gravity tie factors, satellite transmit states for the receiver positions,
pseudorange-rate line of sight; only what moved is rebuilt, see ``Problem.full_graph``), solve
with LM (multifrontal QR: the Hessian of a tactical-grade IMU chain in these units spans ~1e19 and
Cholesky declares it indeterminate), take the solution as the new estimate; stop when the largest
position change is below ``outer_tol_m`` or after ``outer_iterations``. Marginal covariances come from
a QR elimination of the final linearisation (one ISAM2 update with QR factorisation), not from
``gtsam.Marginals`` (Cholesky only in Python).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from fgnav.estimate import Estimate
from fgnav.smoother import factors as F
from fgnav.smoother.graph import Problem, SmootherOptions, State, rotmat_to_quat

__all__ = ["run_batch", "solve_batch", "qr_marginals", "make_estimate", "load_problem", "star_attrs"]


def load_problem(runlog_path, keyframe_interval_s: float = 1.0, **opts) -> Problem:
    """Read a run log and bind it to smoother options."""
    from fgnav.runlog import read_runlog

    log = read_runlog(runlog_path, load_truth=False)
    return Problem(log, SmootherOptions.from_kwargs(keyframe_interval_s=keyframe_interval_s, **opts))


def lm_params(max_iterations: int = 30) -> gtsam.LevenbergMarquardtParams:
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-6)
    return params


def solve_batch(
    problem: Problem, progress: bool = False, state: State | None = None
) -> tuple[State, gtsam.NonlinearFactorGraph, gtsam.Values, dict]:
    """Outer-iterated LM solve; returns (state, final graph, final values, info)."""
    opt = problem.options
    info = {"outer_steps": [], "time_build_s": 0.0, "time_solve_s": 0.0}
    state = problem.initial_state() if state is None else state
    graph = values = cache = None
    for it in range(max(opt.outer_iterations, 1)):
        t0 = time.perf_counter()
        if values is None:
            values = problem.values(state)
        graph, cache = problem.full_graph(state, values=values, cache=cache)
        t1 = time.perf_counter()
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params(opt.lm_max_iterations)).optimize()
        t2 = time.perf_counter()
        new = state.copy()
        problem.read_values(result, new, range(len(problem.t_key)))
        step = float(np.max(np.linalg.norm(new.path.r - state.path.r, axis=1)))
        state, values = new, result
        info["time_build_s"] += t1 - t0
        info["time_solve_s"] += t2 - t1
        info["outer_steps"].append(step)
        if progress:
            print(f"batch outer {it}: max position change {step:.3f} m, error {graph.error(result):.1f}, "
                  f"build {t1 - t0:.1f} s ({cache.rebuilt_imu} IMU factors, {cache.rebuilt_gnss_epochs} GNSS "
                  f"epochs), solve {t2 - t1:.1f} s")
        if step < opt.outer_tol_m:
            break
    return state, graph, values, info


def qr_marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ks) -> tuple[np.ndarray, np.ndarray]:
    """Marginal covariances of pose (K,6,6) [rot body, trans body] and velocity (K,3,3) by QR.

    One ISAM2 update with QR factorisation and no relinearisation eliminates the linearised graph at
    ``values``; each marginal is then read from the Bayes tree."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.relinearizeSkip = 1_000_000
    params.enableRelinearization = False
    isam = gtsam.ISAM2(params)
    isam.update(graph, values)
    return marginals_from(isam, ks)


def marginals_from(isam, ks) -> tuple[np.ndarray, np.ndarray]:
    """Pose and velocity marginals for keyframes ks from an ISAM2 (or fixed-lag smoother) instance."""
    cov_pose = np.array([isam.marginalCovariance(F.X(k)) for k in ks])
    cov_vel = np.array([isam.marginalCovariance(F.V(k)) for k in ks])
    return cov_pose, cov_vel


def sigmas_j2000(state: State, ks, cov_pose: np.ndarray, cov_vel: np.ndarray):
    """1-sigma position (J2000), velocity (J2000) and attitude (body) from the pose/velocity marginals."""
    rot = state.path.rot[ks]
    cov_r = np.einsum("nij,njk,nlk->nil", rot, cov_pose[:, 3:, 3:], rot)
    sig_r = np.sqrt(np.clip(np.einsum("nii->ni", cov_r), 0, None))
    sig_att = np.sqrt(np.clip(np.einsum("nii->ni", cov_pose[:, :3, :3]), 0, None))
    sig_v = np.sqrt(np.clip(np.einsum("nii->ni", cov_vel), 0, None))
    return sig_r, sig_v, sig_att


def covariance_health(cov_pose: np.ndarray) -> dict[str, np.ndarray]:
    """Per-epoch minimum eigenvalue, asymmetry and condition number of the pose marginal."""
    sym = 0.5 * (cov_pose + np.swapaxes(cov_pose, 1, 2))
    eig = np.linalg.eigvalsh(sym)
    asym = np.max(np.abs(cov_pose - sym), axis=(1, 2)) / np.maximum(np.max(np.abs(sym), axis=(1, 2)), 1e-300)
    return {"cov_min_eig": eig[:, 0], "cov_asymmetry": asym,
            "cov_condition": eig[:, -1] / np.where(eig[:, 0] > 0, eig[:, 0], np.nan)}


def measurement_monitor(problem: Problem, state: State) -> dict[str, np.ndarray]:
    """Post-fit residuals and NIS of every measurement at ``state`` (and per-epoch counts)."""
    n_key = len(problem.t_key)
    t_list, prn_list, kind, status, nis, resid = [], [], [], [], [], []
    n_used = np.zeros(n_key, dtype=int)
    n_rej = np.zeros(n_key, dtype=int)
    star_used = np.zeros(n_key, dtype=int)
    ok = problem.gnss_ok
    k_robust = problem.options.robust_k
    if len(ok):
        st = np.full(len(ok), 3)
        res_rho = np.full(len(ok), np.nan)
        res_rate = np.full(len(ok), np.nan)
        if ok.any():
            k = problem.gnss_k[ok]
            sats = problem.sat_states(state)
            r_ant = state.path.r[k] + np.einsum("nij,j->ni", state.path.rot[k], problem.lever_arm)
            rho, rate = problem.gnss_model.predict(r_ant, state.path.v[k], state.clock_bias_s[k] * F.C_LIGHT,
                                                   state.clock_drift[k] * F.C_LIGHT, sats)
            res_rho[ok] = problem.gnss_rho[ok] - rho
            res_rate[ok] = problem.gnss_rate[ok] - rate
            big = np.abs(res_rho[ok]) > k_robust * problem.rho_sigma
            st[ok] = np.where(big & (problem.options.robust is not None), 2, 0)
            np.add.at(n_used, k, 1)
            np.add.at(n_rej, k[big], 1)
        for kind_id, res, sig, use in ((0, res_rho, problem.rho_sigma, True),
                                       (1, res_rate, problem.rate_sigma, problem.options.use_pseudorange_rate)):
            t_list.append(problem.gnss_t)
            prn_list.append(problem.gnss_prn)
            kind.append(np.full(len(ok), kind_id))
            status.append(st if use else np.full(len(ok), 3))
            nis.append((res / sig) ** 2)
            resid.append(res)
    if len(problem.star_t):
        k = problem.star_k
        rel = np.einsum("nji,njk->nik", problem.star_rot, state.path.rot[k])
        from fgnav.smoother.preintegration import rotmat_to_rotvec

        e = rotmat_to_rotvec(rel)
        info = np.linalg.inv(problem.star_cov_body)
        t_list.append(problem.star_t)
        prn_list.append(np.zeros(len(k), dtype=int))
        kind.append(np.full(len(k), 2))
        status.append(np.where(problem.star_ok, 0, 3))
        if info.ndim == 3:  # per-frame covariance
            nis.append(np.einsum("ni,nij,nj->n", e, info, e))
        else:
            nis.append(np.einsum("ni,ij,nj->n", e, info, e))
        resid.append(np.linalg.norm(e, axis=1))
        np.add.at(star_used, k[problem.star_ok], 1)
    if len(problem.vec_t):
        from fgnav.attitude_determination import star_vector_residual

        k = problem.vec_k
        z, _ = star_vector_residual(rotmat_to_quat(state.path.rot[k]), problem.vec_catalog, problem.vec_body)
        t_list.append(problem.vec_t)
        prn_list.append(problem.vec_hip)
        kind.append(np.full(len(k), 3))
        status.append(np.where(problem.vec_ok, 0, np.where(problem.vec_gated, 1, 3)))
        nis.append(np.sum(z**2, axis=1) / problem.vec_sigma**2)
        resid.append(np.linalg.norm(z, axis=1))
        used_k = np.unique(k[problem.vec_ok])
        star_used[used_k] = np.maximum(star_used[used_k], 1)
    out = {"t": problem.t_key.copy(), "n_gnss_used": n_used, "n_gnss_rejected": n_rej, "star_used": star_used}
    if t_list:
        out.update(meas_t=np.concatenate(t_list), meas_prn=np.concatenate(prn_list).astype(int),
                   meas_kind=np.concatenate(kind).astype(int), meas_status=np.concatenate(status).astype(int),
                   meas_nis=np.concatenate(nis), meas_residual=np.concatenate(resid))
    return out


def star_attrs(problem: Problem) -> dict:
    """Which star model ran and, for star directions, the counts of used and screened-out stars."""
    if len(problem.vec_t):
        return {"star_coupling": "star_vectors", "n_star_vector_used": int(problem.vec_ok.sum()),
                "n_star_vector_rejected": int(problem.vec_gated.sum())}
    if len(problem.star_t):
        return {"star_coupling": "quaternion_cov" if isinstance(problem.star_noise, list) else "quaternion"}
    return {"star_coupling": "none"}


def make_estimate(problem: Problem, state: State, method: str, sig=None, wall_time_s: float = float("nan"),
                  attrs: dict | None = None, monitor: dict | None = None, ks=None) -> Estimate:
    """Estimate file contents for keyframes ``ks`` (default all)."""
    ks = np.arange(len(problem.t_key)) if ks is None else np.asarray(ks)
    n = len(ks)
    if sig is None:
        sig = (np.full((n, 3), np.nan),) * 3
    p = state.path
    return Estimate(
        method=method,
        epoch_gps_s=int(problem.runlog.epoch_gps_s),
        t=problem.t_key[ks],
        r_eci=p.r[ks],
        v_eci=p.v[ks],
        q_ib=rotmat_to_quat(p.rot[ks]),
        gyro_bias=p.gyro_bias[ks],
        accel_bias=p.accel_bias[ks],
        clock_bias=state.clock_bias_s[ks] * F.C_LIGHT,
        clock_drift=state.clock_drift[ks] * F.C_LIGHT,
        sigma_r=sig[0],
        sigma_v=sig[1],
        sigma_att=sig[2],
        run_log=str(problem.runlog.path or ""),
        wall_time_s=wall_time_s,
        attrs=dict(attrs or {}),
        monitor=monitor,
    )


def run_batch(runlog_path, keyframe_interval_s: float = 1.0, progress: bool = False, **opts) -> Estimate:
    """Batch factor-graph smoother over a whole run log (method ``batch``).

    Options: see :class:`fgnav.smoother.graph.SmootherOptions`. Returns the smoothed keyframe trajectory
    with 1-sigma from QR marginals, per-measurement residual/NIS monitors and timing attributes."""
    t_start = time.perf_counter()
    problem = runlog_path if isinstance(runlog_path, Problem) else load_problem(
        runlog_path, keyframe_interval_s, **opts)
    t_load = time.perf_counter()
    state, graph, values, info = solve_batch(problem, progress)
    t_solved = time.perf_counter()
    ks = np.arange(len(problem.t_key))
    monitor = measurement_monitor(problem, state)
    sig = None
    if problem.options.covariance:
        cov_pose, cov_vel = qr_marginals(graph, values, ks)
        sig = sigmas_j2000(state, ks, cov_pose, cov_vel)
        monitor.update(covariance_health(cov_pose))
    t_end = time.perf_counter()
    attrs = {
        "keyframe_interval_s": problem.options.keyframe_interval_s,
        "outer_iterations": len(info["outer_steps"]),
        "outer_max_position_change_m": np.asarray(info["outer_steps"]),
        "time_load_s": t_load - t_start,
        "time_build_s": info["time_build_s"],
        "time_solve_s": info["time_solve_s"],
        "time_marginals_s": t_end - t_solved,
        "gravity_mode": problem.options.gravity_mode,
        "use_pseudorange_rate": int(problem.options.use_pseudorange_rate),
        "final_error": float(graph.error(values)),
    }
    attrs.update(star_attrs(problem))
    return make_estimate(problem, state, "batch", sig, t_end - t_start, attrs, monitor)
