"""Batch smoother: Levenberg-Marquardt over the whole run, with outer gravity/light-time refreshes.

The first estimate is the strapdown run held to single-epoch GNSS fixes, its attitude and gyro bias smoothed onto
the star tracker (:mod:`fgnav.smoother.guess`). Outer iteration i: build every factor on the current estimate
(gravity along the path for the IMU factors and the gravity tie factors, satellite transmit states for the
receiver positions, pseudorange-rate line of sight; only what moved is rebuilt, see :func:`build_graph`), solve
with LM (multifrontal Cholesky of the damped system, see :func:`lm_params`) ending on a QR Gauss-Newton step
(:mod:`fgnav.smoother.lm_qr`), take the solution as the new estimate; stop when the largest position change is
below ``outer_tol_m``, when an iteration would rebuild nothing (:func:`_unchanged`: the graph just solved
stands), or after ``outer_iterations``. On the 6000 s paper outage run the held guess is 1.2 m (median) from the
solution at the GNSS keyframes where the free strapdown run is 1.4 km off, and the solve takes one outer
iteration of one LM step and the QR step (from the raw fixes, 17 m off, it took two outer iterations, from the
free run three, and with the attitude held to the star tracker by local fits three LM iterations). Marginal
covariances come from that QR step's Bayes tree (or a QR elimination of the final linearisation where LM
converged by its own test), not from ``gtsam.Marginals``: the undamped Hessian of a tactical-grade IMU chain spans
~1e19 in these units and its Cholesky factorisation breaks down at the first bias variable.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from fgnav.constants import GM_WGS84
from fgnav.estimate import Estimate
from fgnav.smoother.deep_stack import call_with_deep_stack
from fgnav.smoother.factors import V, X
from fgnav.smoother.gnc import OUTLIER_WEIGHT, gnc_solve, without_factors
from fgnav.smoother.graph import Problem
from fgnav.smoother.guess import gnss_held_guess
from fgnav.smoother.lm_qr import solve_lm_with_qr_finish
from fgnav.smoother.memory import check_batch_memory
from fgnav.smoother.monitor import measurement_monitor
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.output import covariance_blocks, covariance_health, make_estimate, star_attrs
from fgnav.smoother.state import State, read_keyframes, state_values
from fgnav.smoother.tree_covariance import eliminate_qr, marginal_covariances

__all__ = ["run_batch", "solve_batch", "qr_marginals", "keyframe_marginals", "load_problem", "build_graph",
           "GraphCache"]

GNSS_REBUILD_M = 20.0  # receiver motion that rebuilds a GNSS epoch's factors (see build_graph)
GNC_OUTER_ITERATION = 1  # outer iteration that runs GNC with robust = "gnc" (see solve_batch)
GRAVITY_TIE_TOLERANCE = 0.01  # relinearisation change of a gravity tie, in its sigma, that ends the outer loop


def load_problem(log_or_path, options: SmootherOptions | None = None, stream_window_s: float = 0.0) -> Problem:
    """A run log (already read, or a path to read) bound to smoother options (default options if None).

    ``stream_window_s`` > 0: a file longer than that keeps its IMU on the file, read window by window
    (:class:`fgnav.smoother.imu_stream.StreamedImu`, for the incremental smoothers)."""
    from fgnav.runlog import has_group, log_span, read_runlog

    options = SmootherOptions() if options is None else options
    if not isinstance(log_or_path, (str, os.PathLike)):
        return Problem(log_or_path, options)
    if stream_window_s > 0 and has_group(log_or_path, "imu"):
        t0, t1 = log_span(log_or_path)
        if t1 - t0 > stream_window_s:
            from fgnav.smoother.imu_stream import StreamedImu

            log = read_runlog(log_or_path, load_truth=False, imu_samples=False)
            stream = StreamedImu(log_or_path, log.imu.spec, stream_window_s, options.imu_despike_sigma)
            return Problem(log, options, imu_stream=stream)
    return Problem(read_runlog(log_or_path, load_truth=False), options)



def lm_params(max_iterations: int = 30) -> gtsam.LevenbergMarquardtParams:
    """LM by multifrontal Cholesky. The undamped Hessian is near singular in the bias directions (see the
    module docstring), but LM factorises it damped (lambda I added): a step whose factorisation still breaks
    down counts as a failed step and LM raises lambda. Verified against QR on the 6000 s paper outage run:
    the same solution to 3e-7 m in 30 % less solve time."""
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-6)
    return params


@dataclass
class GraphCache:
    """Factors of the previous outer iteration and the positions they were built at."""

    imu: list
    imu_r: np.ndarray
    gnss: list
    gnss_r: np.ndarray
    fixed: list
    n_star: int = 0
    gnss_rows: list | None = None
    rebuilt_imu: int = 0
    rebuilt_gnss_epochs: int = 0
    candidates: dict | None = None


def build_graph(problem: Problem, state: State, values: gtsam.Values | None = None,
                cache: GraphCache | None = None) -> tuple[gtsam.NonlinearFactorGraph, GraphCache]:
    """Every factor of the run for the batch solve, with estimate-dependent parts built on ``state``
    (``values``: the same state as gtsam Values, the linearisation point of the rate factors).

    With a ``cache`` from the previous outer iteration only the factors whose keyframes moved are
    rebuilt: IMU factors when an end point moved more than ``imu_rebuild_m`` (gravity error < 2.4e-6
    m/s^2 per metre), GNSS factors when the receiver moved more than 20 m (light time 7e-8 s, i.e.
    < 0.3 mm of satellite motion; line of sight 1e-6 rad, < 4 mm/s of rate).

    ``cache.candidates`` maps each measurement kind that may be an outlier to (graph indices, rows):
    "pseudorange" (rows: indices into the used GNSS rows), "star" and "star_vector" (rows of the star
    arrays)."""
    n_key = len(problem.t_key)
    if cache is None:
        star = problem.star_factors()[0] + problem.star_vector_factors()[0]
        cache = GraphCache(
            imu=[None] * (n_key - 1), imu_r=np.full((n_key, 3), np.inf),
            gnss=[[] for _ in range(n_key)], gnss_r=np.full((n_key, 3), np.inf),
            fixed=list(problem.prior_factors())
            + [f for k in range(n_key - 1) for f in problem.process_factors(k)] + star,
            n_star=len(star), gnss_rows=[[] for _ in range(n_key)],
        )
    redo, rows, moved_g, used_k = _to_rebuild(problem, state, cache)
    if len(redo):
        for k, f in zip(redo, problem.imu_factors(state, redo), strict=True):
            cache.imu[k] = f
        cache.imu_r[redo] = state.path.r[redo]
        cache.imu_r[redo + 1] = state.path.r[redo + 1]
    if len(rows):
        factors, keys = problem.gnss_factors(state, None, rows, linpoint=values)
        for k in np.unique(used_k[rows]):
            cache.gnss[k] = []
            cache.gnss_rows[k] = []
        # gnss_factors returns one pseudorange factor per row (in order), then the rate blocks
        row_of = np.r_[rows, np.full(len(factors) - len(rows), -1)]
        for f, k, row in zip(factors, keys, row_of, strict=True):
            cache.gnss[k].append(f)
            cache.gnss_rows[k].append(int(row))
        cache.gnss_r[moved_g] = state.path.r[moved_g]
    cache.rebuilt_imu, cache.rebuilt_gnss_epochs = len(redo), int(len(np.unique(used_k[rows])))
    graph = gtsam.NonlinearFactorGraph()
    for f in cache.fixed:
        graph.add(f)
    for f in cache.imu:
        graph.add(f)
    first_gnss = graph.size()
    for fs in cache.gnss:
        for f in fs:
            graph.add(f)
    cache.candidates = _candidates(problem, cache, first_gnss)
    if problem.options.gravity_variables:
        for f in problem.gravity_factors(state, values):
            graph.add(f)
    return graph, cache


def _to_rebuild(problem: Problem, state: State, cache: GraphCache
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`build_graph` rebuilds on ``state`` from ``cache``: the IMU intervals with an end point moved by
    more than ``imu_rebuild_m``, the used GNSS rows of keyframes moved by more than ``GNSS_REBUILD_M``, the
    keyframes so moved (mask) and the keyframe of every used GNSS row."""
    moved = np.linalg.norm(state.path.r - cache.imu_r, axis=1)
    redo = np.flatnonzero(np.maximum(moved[:-1], moved[1:]) > problem.options.imu_rebuild_m)
    moved_g = np.linalg.norm(state.path.r - cache.gnss_r, axis=1) > GNSS_REBUILD_M
    used_k = problem.gnss.k[problem.gnss_used] if problem.gnss is not None else np.zeros(0, dtype=int)
    return redo, np.flatnonzero(moved_g[used_k]), moved_g, used_k


def _candidates(problem: Problem, cache: GraphCache, first_gnss: int) -> dict:
    """Graph index and row of every measurement factor that may be an outlier (see build_graph)."""
    gnss_rows = np.array([r for rs in cache.gnss_rows for r in rs], dtype=int)
    is_rho = np.flatnonzero(gnss_rows >= 0)
    out = {"pseudorange": (first_gnss + is_rho, gnss_rows[is_rho])}
    first_star = len(cache.fixed) - cache.n_star
    if problem.star is not None:
        rows = np.flatnonzero(problem.star.used)
        out["star"] = (first_star + np.arange(len(rows)), rows)
    if problem.star_vectors is not None:
        rows = np.flatnonzero(problem.star_vectors.used)
        out["star_vector"] = (first_star + np.arange(len(rows)), rows)
    return out


def gnc_outer_iteration(outer_iterations: int) -> int:
    """The outer iteration in which GNC finds the outliers (``GNC_OUTER_ITERATION``, or the last one)."""
    return min(GNC_OUTER_ITERATION, max(outer_iterations, 1) - 1)


def _outlier_factors(cache: GraphCache, weights: dict) -> np.ndarray:
    """Graph indices of the candidates whose GNC weight (``weights``: kind -> weight per row) is an outlier's."""
    drop = [idx[weights[kind][rows] < OUTLIER_WEIGHT] for kind, (idx, rows) in cache.candidates.items()]
    return np.concatenate(drop) if drop else np.zeros(0, dtype=int)


def _exclude_rates_of_rejected(problem: Problem, cache: GraphCache, weights: dict) -> int:
    """Leave out the pseudorange rate of every GNSS row whose pseudorange GNC rejected (per satellite and
    epoch: a satellite clock failing by a ramp is wrong in both, and its rate alone, 5 sigma off for minutes,
    would pull the velocity); the GNSS factors of those keyframes are rebuilt by the next outer iteration.
    Returns the number of rates left out."""
    if problem.gnss is None or "pseudorange" not in weights:
        return 0
    rows = problem.gnss_used[weights["pseudorange"] < OUTLIER_WEIGHT]
    rows = rows[np.isfinite(problem.gnss.pseudorange_rate[rows]) & ~problem.rate_excluded[rows]]
    if not len(rows):
        return 0
    problem.rate_excluded[rows] = True
    cache.gnss_r[np.unique(problem.gnss.k[rows])] = np.inf
    return int(len(rows))


def _weights_by_kind(problem: Problem, cache: GraphCache, w: np.ndarray) -> dict:
    """GNC weights of the candidates (in the order of ``cache.candidates``) as one array per kind over its rows."""
    sizes = {"pseudorange": len(problem.gnss_used),
             "star": 0 if problem.star is None else len(problem.star.k),
             "star_vector": 0 if problem.star_vectors is None else len(problem.star_vectors.k)}
    out, at = {}, 0
    for kind, (idx, rows) in cache.candidates.items():
        full = np.ones(sizes[kind])
        full[rows] = w[at : at + len(idx)]
        out[kind] = full
        at += len(idx)
    return out


def solve_batch(
    problem: Problem, progress: bool = False, state: State | None = None, keep_tree: bool = False
) -> tuple[State, gtsam.NonlinearFactorGraph, gtsam.Values, dict]:
    """Outer-iterated LM solve; returns (state, final graph, final values, info).

    Each LM solve ends on a QR Gauss-Newton step (:func:`fgnav.smoother.lm_qr.solve_lm_with_qr_finish`);
    ``keep_tree``: ``info["tree"]`` holds its Bayes tree when it is the final graph's at the final values (else
    None), for the marginals. Release it on the thread that solved (its destruction recurses down the tree).

    With ``robust = "gnc"`` the outer iteration :func:`gnc_outer_iteration` solves by GNC-TLS
    (``fgnav.smoother.gnc``) and the others by LM with the factors GNC rejected left out (their weights fixed
    at 0, the rest at 1); ``info["gnc_weights"]`` holds the weight of every candidate row by kind, and the
    returned graph is the one without the outliers. GNC runs in the second outer iteration (measured on a
    300 s run with 5 % of the pseudoranges 10 sigma off: the first, second and third give the same weights and
    errors within 2 mm): its linearisation has the light time and gravity rebuilt on an LM solution rather
    than on the INS guess (a cold start's 10 km), and the fixed-weight pass after it rebuilds them on the
    robust solution."""
    opt = problem.options
    info = {"outer_steps": [], "time_build_s": 0.0, "time_solve_s": 0.0, "guess_fixes": 0, "lm_iterations": []}
    if state is None:
        state, info["guess_fixes"] = gnss_held_guess(problem)
    graph = values = cache = tree = None
    gnc_at = gnc_outer_iteration(opt.outer_iterations) if opt.robust == "gnc" else -1
    weights = None
    for it in range(max(opt.outer_iterations, 1)):
        t0 = time.perf_counter()
        if values is None:
            values = state_values(state, problem.zero_values())
        if it >= (gnc_at + 2 if gnc_at >= 0 else 1) and _unchanged(problem, state, cache, info["outer_steps"][-1]):
            break  # the graph just solved would be built again: its solution stands
        tree = None
        graph, cache = build_graph(problem, state, values=values, cache=cache)
        t1 = time.perf_counter()
        info["time_build_s"] += t1 - t0
        lm = lm_params(opt.lm_max_iterations)
        if it == gnc_at:
            idx = np.concatenate([c[0] for c in cache.candidates.values()])
            result, w = gnc_solve(graph, values, idx, opt.robust_k, lm)
            weights = _weights_by_kind(problem, cache, w)
            info["gnc_weights"] = weights
            graph = without_factors(graph, _outlier_factors(cache, weights))
            rates_dropped = _exclude_rates_of_rejected(problem, cache, weights)
            info["gnc_rates_excluded"] = rates_dropped
        else:
            if weights is not None:
                graph = without_factors(graph, _outlier_factors(cache, weights))
            solved = solve_lm_with_qr_finish(graph, values, lm)
            result, tree = solved.values, solved.tree
            info["lm_iterations"].append(solved.iterations)
        t2 = time.perf_counter()
        new = state.copy()
        read_keyframes(result, new, range(len(problem.t_key)), problem.zero_values())
        step = float(np.max(np.linalg.norm(new.path.r - state.path.r, axis=1)))
        state, values = new, result
        info["time_solve_s"] += t2 - t1
        info["outer_steps"].append(step)
        if progress:
            print(f"batch outer {it}: max position change {step:.3f} m, error {graph.error(result):.1f}, "
                  f"build {t1 - t0:.1f} s ({cache.rebuilt_imu} IMU factors, {cache.rebuilt_gnss_epochs} GNSS "
                  f"epochs), solve {t2 - t1:.1f} s")
        if step < opt.outer_tol_m and it >= gnc_at and not (it == gnc_at and info.get("gnc_rates_excluded")):
            break
    if keep_tree:
        info["tree"] = tree
    return state, graph, values, info


def gravity_tie_step_m(problem: Problem, state: State) -> float:
    """The largest position step after which the gravity tie factors, relinearised, change by less than
    ``GRAVITY_TIE_TOLERANCE`` of their sigma per keyframe interval.

    A tie holds the gravity variable of an interval to the model at the path, linearised: relinearising at a
    point moved by dr changes it by the second-order term |grad Gamma| dr^2 / 2, |grad Gamma| ~ 6 mu / r^4
    (1.0e-12 /(m s^2) at 6930 km), against the Gauss-Markov step sigma s = sigma_g sqrt(1 - phi^2) (5.7e-6 m/s^2
    on the paper runs: sigma_g 7.3e-5 m/s^2, tau 332 s, 1 s keyframes). So dr < sqrt(2 tol s / |grad Gamma|):
    322 m there. Without gravity variables (no ties), ``GNSS_REBUILD_M``."""
    opt = problem.options
    if not opt.gravity_variables:
        return GNSS_REBUILD_M
    phi = float(np.exp(-opt.keyframe_interval_s / opt.gravity_error_tau_s))
    step_sigma = opt.gravity_error_sigma * np.sqrt(-np.expm1(2.0 * np.log(phi)))
    r_min = float(np.min(np.linalg.norm(state.path.r, axis=1)))
    curvature = 6.0 * GM_WGS84 / r_min**4
    return max(GNSS_REBUILD_M, float(np.sqrt(2.0 * GRAVITY_TIE_TOLERANCE * step_sigma / curvature)))


def _unchanged(problem: Problem, state: State, cache: GraphCache, last_step_m: float) -> bool:
    """True when an outer iteration on ``state`` would rebuild no IMU or GNSS factor (:func:`_to_rebuild`) after a
    step below :func:`gravity_tie_step_m`: its graph would differ from the one just solved only in the gravity tie
    factors, each by less than a hundredth of its sigma, and solving it again would return the same solution
    (GNSS factors are rebuilt only after a 20 m move, IMU factors after ``imu_rebuild_m``)."""
    redo, rows, _, _ = _to_rebuild(problem, state, cache)
    return not len(redo) and not len(rows) and last_step_m < gravity_tie_step_m(problem, state)


def qr_marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, ks) -> tuple[np.ndarray, np.ndarray]:
    """Marginal covariances of pose (K,6,6) [rot body, trans body] and velocity (K,3,3) by QR.

    The graph linearised at ``values`` is eliminated by QR once, and every marginal is read from the Bayes tree
    in one pass (:mod:`fgnav.smoother.tree_covariance`)."""
    tree = eliminate_qr(graph, values)
    return keyframe_marginals(tree, values, ks)


def keyframe_marginals(tree: gtsam.GaussianBayesTree, values: gtsam.Values, ks) -> tuple[np.ndarray, np.ndarray]:
    """Pose (K,6,6) and velocity (K,3,3) marginal covariances of keyframes ``ks`` from the QR Bayes tree of a graph
    over ``values``."""
    ks = [int(k) for k in ks]
    cov = marginal_covariances(tree, values, [X(k) for k in ks] + [V(k) for k in ks])
    n = len(ks)
    return np.array(cov[:n]).reshape(n, 6, 6), np.array(cov[n:]).reshape(n, 3, 3)


def _solve_and_marginals(problem: Problem, progress: bool):
    """:func:`solve_batch` and, with covariances on, every keyframe's pose and velocity marginals (from the final
    LM solve's QR tree where it ended on one, else from a QR elimination of the final graph). Run on the deep-stack
    thread: the Bayes tree is released here."""
    state, graph, values, info = solve_batch(problem, progress, keep_tree=True)
    t0 = time.perf_counter()
    tree = info.pop("tree")
    marginals = None
    if problem.options.covariance:
        ks = np.arange(len(problem.t_key))
        marginals = (keyframe_marginals(tree, values, ks) if tree is not None else qr_marginals(graph, values, ks))
    del tree
    info["time_marginals_s"] = time.perf_counter() - t0
    return state, graph, values, info, marginals


def run_batch(log_or_path, options: SmootherOptions | None = None, *, progress: bool = False,
              live=None) -> dict[str, Estimate]:
    """Batch factor-graph smoother over a whole run log (method ``batch``): {"batch": Estimate}.

    ``log_or_path``: a run log already read, a path, or a :class:`Problem`. The smoothed keyframe trajectory
    with covariance blocks from QR marginals, per-measurement monitors and timing attributes. A batch solve
    has no intermediate estimate: a ``live`` logger is only closed."""
    try:
        t_start = time.perf_counter()
        if isinstance(log_or_path, (str, os.PathLike)):
            opts = SmootherOptions() if options is None else options
            check_batch_memory(log_or_path, opts.keyframe_interval_s, opts.memory_limit_gb)
        problem = log_or_path if isinstance(log_or_path, Problem) else load_problem(log_or_path, options)
        t_load = time.perf_counter()
        state, graph, values, info, marginals = call_with_deep_stack(len(problem.t_key), _solve_and_marginals,
                                                                     problem, progress)
        t_solved = time.perf_counter()
        monitor = measurement_monitor(problem, state, info.get("gnc_weights"))
        cov = None
        if marginals is not None:
            cov_pose, cov_vel = marginals
            cov = covariance_blocks(state.path.rot, cov_pose, cov_vel)
            monitor.update(covariance_health(cov_pose))
        t_end = time.perf_counter()
        attrs = {
            "keyframe_interval_s": problem.options.keyframe_interval_s,
            "outer_iterations": len(info["outer_steps"]),
            "outer_max_position_change_m": np.asarray(info["outer_steps"]),
            "guess_fixes": int(info["guess_fixes"]),
            "time_load_s": t_load - t_start,
            "time_build_s": info["time_build_s"],
            "time_solve_s": info["time_solve_s"],
            "time_marginals_s": info["time_marginals_s"] + t_end - t_solved,
            "lm_iterations": np.asarray(info["lm_iterations"], dtype=int),
            "gravity_mode": problem.options.gravity_mode,
            "use_pseudorange_rate": int(problem.options.use_pseudorange_rate),
            "final_error": float(graph.error(values)),
        }
        attrs.update(star_attrs(problem))
        if "gnc_weights" in info:
            w = info["gnc_weights"]
            attrs["gnc_outer_iteration"] = gnc_outer_iteration(problem.options.outer_iterations)
            attrs["gnc_rejected"] = int(sum(int(np.sum(v < OUTLIER_WEIGHT)) for v in w.values()))
            attrs["gnc_rates_excluded"] = int(info.get("gnc_rates_excluded", 0))
        return {"batch": make_estimate(problem, state, "batch", cov, t_end - t_start, attrs, monitor)}
    finally:
        if live is not None:
            live.close()
