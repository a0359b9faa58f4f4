"""Incremental smoothers: iSAM2 (one update per keyframe) and GTSAM's incremental fixed-lag smoother.

Each keyframe k: predict its state from the latest estimate of k-1 with the interval's preintegration
(gravity along the predicted path), add the IMU factor k-1 -> k, the bias Markov and clock transitions,
the pseudoranges (and rates) and star-tracker attitudes (or star directions) of keyframe k, and update.
The online estimate (``isam2-online``) is the estimate of keyframe k right after its update, with its
marginal covariance: what a flight computer would have had at t_k.

With gravity variables (the default) each interval's gravity is a variable tied to the model by the
gradient, so the factors stay valid when the estimate moves (second-order error 5e-9 m/s^2 for 100 m)
and nothing is rebuilt while running; at the end the IMU factors whose path moved by more than
``refresh_m`` (50 m) are rebuilt and everything is relinearised once by a restart. Without gravity
variables, IMU factors whose end points moved by more than 10 m are rebuilt after large corrections
(GPS back after an outage) and every ``refresh_every`` keyframes. iSAM2 rebuilds by restarting: a
fresh ISAM2 on all factors with the latest keyframe at the root (0.05 s per 1000 keyframes, against
seconds for removing hundreds of factors from a chain's path-shaped Bayes tree).

ISAM2 runs with QR factorisation, a relinearisation threshold for every key letter
(``graph.threshold_map``), relinearisation only with robust losses (the factors are linear but for
rotation, whose errors stay < 5e-4 rad), and a wildfire threshold of 0.05. The fixed-lag smoother
marginalises its old end once per read-out block of ``LAG_BLOCK`` keyframes and reads each block with a
full back-substitution of the window (the wildfire cut-off leaves centimetre-stale deltas there).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np

from fgnav.attitude import rotmat_to_quat
from fgnav.estimate import Estimate
from fgnav.smoother import factors as F
from fgnav.smoother import preintegration as P
from fgnav.smoother.batch import (
    covariance_health,
    load_problem,
    make_estimate,
    measurement_monitor,
    qr_marginals,
    sigmas_j2000,
    star_attrs,
)
from fgnav.smoother.graph import Problem, State, threshold_map

__all__ = ["run_isam2", "run_fixedlag", "isam2_params"]

LAG_BLOCK = 10


def isam2_params(relinearize_skip: int = 10, wildfire: float = 0.05, relinearize: bool = True) -> gtsam.ISAM2Params:
    """ISAM2 parameters: QR factorisation, per-letter relinearisation thresholds, relinearisation checked
    every ``relinearize_skip`` updates, and a wildfire threshold of 0.05 (tangent units: m, m/s, rad):
    the back-substitution stops descending the tree where the solution changes less than that, which
    keeps calculateEstimate of the latest keyframe from walking the whole chain every update."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.setRelinearizeThreshold(threshold_map())
    params.relinearizeSkip = relinearize_skip
    params.enableRelinearization = relinearize
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(wildfire))
    return params


class _Backend:
    """Uniform calls over ISAM2 and IncrementalFixedLagSmoother."""

    def __init__(self, lag_s: float | None, params: gtsam.ISAM2Params) -> None:
        self.lag_s = lag_s
        self.params = params
        if lag_s is None:
            self.isam = gtsam.ISAM2(params)
            self.smoother = None
        else:
            self.smoother = gtsam.IncrementalFixedLagSmoother(float(lag_s), params)
            self.isam = None

    def update(self, graph, values, stamps: dict, remove: list[int]) -> list[int]:
        if self.isam is not None:
            result = self.isam.update(graph, values, remove)
            return list(result.getNewFactorsIndices())
        self.smoother.update(graph, values, stamps, remove)
        return list(self.smoother.getISAM2Result().getNewFactorsIndices())

    def restart(self, refresh_graph, rebuilt, remove, step_graph, current, step_values, imu_index) -> np.ndarray:
        """Replace the ISAM2 by a fresh one holding every factor (the IMU factors of ``rebuilt`` intervals
        swapped for ``refresh_graph``) plus this step's factors, linearised at ``current``; returns the new
        factor index of every interval's IMU factor."""
        old = self.isam.getFactorsUnsafe()
        removed = set(remove)
        remap = np.full(old.size(), -1, dtype=int)
        graph = gtsam.NonlinearFactorGraph()
        for i in range(old.size()):
            if i not in removed and old.exists(i):
                remap[i] = graph.size()
                graph.add(old.at(i))
        new_index = np.where(imu_index >= 0, remap[np.maximum(imu_index, 0)], -1)
        for j, i in enumerate(rebuilt):
            new_index[i] = graph.size()
            graph.add(refresh_graph.at(j))
        first_step = graph.size()
        for i in range(step_graph.size()):
            graph.add(step_graph.at(i))
        values = gtsam.Values(current)
        values.insert(step_values)
        self.isam = gtsam.ISAM2(self.params)
        # the latest keyframe's variables at the root (eliminated last), the rest ordered by COLAMD below
        # them, so that the next incremental updates touch only the top of the tree
        groups = gtsam.KeyGroupMap()
        for key in step_values.keys():
            groups.insert2(key, 1)
        self.isam.update(graph, values, [], groups)
        self.restart_step_index = first_step
        return new_index

    def extra_iteration(self) -> None:
        if self.isam is not None:
            self.isam.update()
        else:
            self.smoother.update()

    def estimate(self, exact: bool = False) -> gtsam.Values:
        """Current estimate; ``exact`` back-substitutes through the whole tree (no wildfire cut-off, whose
        stale deltas reach centimetres at the old end of a fixed-lag window)."""
        if exact:
            return (self.isam if self.isam is not None else self.smoother.getISAM2()).calculateBestEstimate()
        return self.isam.calculateEstimate() if self.isam is not None else self.smoother.calculateEstimate()

    def marginal(self, key: int) -> np.ndarray:
        return (self.isam if self.isam is not None else self.smoother).marginalCovariance(key)

    def block_marginals(self, ks: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Pose and velocity marginals of keyframes ``ks``, one query per variable (measured on the paper run:
        3.4 ms for a block of 10 keyframes, against 14 ms for one joint query over the block's variables)."""
        isam = self.isam if self.isam is not None else self.smoother.getISAM2()
        return [(isam.marginalCovariance(F.X(k)), isam.marginalCovariance(F.V(k))) for k in ks]

    def pose_velocity_marginals(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Marginal covariances of X(k) and V(k) from one joint query (one walk up the Bayes tree)."""
        isam = self.isam if self.isam is not None else self.smoother.getISAM2()
        joint = isam.jointMarginalCovariance([F.X(k), F.V(k)])
        return joint.at(F.X(k), F.X(k)), joint.at(F.V(k), F.V(k))


def _run(problem: Problem, lag_s: float | None, progress: bool, refresh_every: int, refresh_m: float | None,
         online_covariance: bool, refresh_window: int = 1000, refresh_min_gap: int = 60, final_passes: int = 1,
         marginalise: bool = True, live=None):
    """The keyframe loop shared by iSAM2 (lag_s None) and the fixed-lag smoother.

    ``live``: an optional ``fgnav.evaluate.view.LiveLogger`` fed with the latest keyframe's estimate."""
    opt = problem.options
    n_key = len(problem.t_key)
    if refresh_m is None:
        # with gravity variables the IMU factors hardly depend on the path (see SmootherOptions.refresh_m):
        # no refresh while running; without them, refresh when the path moved 10 m (2.4e-5 m/s^2)
        refresh_m = np.inf if opt.gravity_variables else 10.0
    # relinearisation only for robust losses (reweighting); otherwise the factors are linear but for
    # rotation (errors < 5e-4 rad even after an outage: second-order effects < 1e-7) and gravity, which the
    # refresh restarts handle by relinearising everything at the current estimate
    # fixed lag: keyframes are read out in blocks of LAG_BLOCK, each block when its newest keyframe has lag_s
    # of later data, and marginalised together right after (all variables of a block carry the timestamp of
    # the block's first keyframe, and the window is as long as the read-out needs). Marginalising re-eliminates
    # the whole window; doing it once per block instead of at every keyframe divides that cost by LAG_BLOCK.
    # Without relinearisation the marginal factors are exact, so the estimates do not depend on when a
    # keyframe leaves the window.
    lag_keys = None if lag_s is None else int(round(lag_s / opt.keyframe_interval_s))
    internal_lag = None if lag_s is None else opt.keyframe_interval_s * (
        LAG_BLOCK * ((LAG_BLOCK - 1 + lag_keys) // LAG_BLOCK) + 0.5)
    if lag_s is not None and not marginalise:
        internal_lag = 1e12  # the same read-out from a window that keeps every keyframe (reference)
    backend = _Backend(internal_lag, isam2_params(relinearize=opt.robust is not None))
    guess = problem.initial_state()  # keyframe 0 and the single-epoch GNSS clocks are used from it
    online = guess.copy()
    gravity_vars = opt.gravity_variables
    bias_rows = np.zeros((n_key, 6))
    online_sig = [np.full((n_key, 3), np.nan) for _ in range(3)]
    online_cov_pose = np.full((n_key, 6, 6), np.nan)
    imu_index = np.full(n_key - 1, -1, dtype=int)
    imu_r_used = np.zeros((n_key - 1, 2, 3))
    ok_k = problem.gnss_k[problem.gnss_ok]
    rows_by_key = np.split(np.arange(len(ok_k)), np.searchsorted(ok_k, np.arange(1, n_key)))
    star_order = np.argsort(problem.star_k, kind="stable")
    star_by_key = np.split(star_order, np.searchsorted(problem.star_k[star_order], np.arange(1, n_key)))
    vec_order = np.argsort(problem.vec_k, kind="stable")
    vec_by_key = np.split(vec_order, np.searchsorted(problem.vec_k[vec_order], np.arange(1, n_key)))
    lag_rows: dict[int, tuple] = {}  # keyframe -> (values, cov_pose, cov_vel) when it leaves the window
    g_model = np.zeros((n_key - 1, 3))  # model gravity and gradient of the intervals (tie factors)
    grad_model = np.zeros((n_key - 1, 3, 3))
    transmit = _TransmitStates(problem, rows_by_key)
    latency = np.zeros(n_key)
    n_refreshed = n_restarts = 0
    refresh_due = False
    last_refresh = 0

    for k in range(n_key):
        t0 = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            for f in problem.prior_factors():
                graph.add(f)
        else:
            # predict keyframe k from the latest estimate of k-1 (same preintegration as the factor)
            pims: list = []
            bias_rows[k - 1, :3] = online.path.accel_bias[k - 1]  # [accel, gyro] rows kept up to date
            bias_rows[k - 1, 3:] = online.path.gyro_bias[k - 1]
            P.propagate(problem.gyro, problem.accel, problem.seg, problem.t_key, online.path.r[k - 1],
                        online.path.v[k - 1], online.path.rot[k - 1], bias_rows, problem.gravity, problem.noise,
                        mode=opt.gravity_mode, start=k - 1, path=online.path, stop=k, pims=pims)
            online.path.gyro_bias[k] = online.path.gyro_bias[k - 1]
            online.path.accel_bias[k] = online.path.accel_bias[k - 1]
            online.clock_drift[k] = online.clock_drift[k - 1]
            dt = problem.t_key[k] - problem.t_key[k - 1]
            online.clock_bias_s[k] = online.clock_bias_s[k - 1] + online.clock_drift[k - 1] * dt
            if len(rows_by_key[k]):
                online.clock_bias_s[k] = guess.clock_bias_s[k]  # single-epoch least-squares clock
            graph.add(problem.imu_factor(k - 1, pims[0]))
            imu_r_used[k - 1] = online.path.r[k - 1 : k + 1]
            for f in problem.process_factors(k - 1):
                graph.add(f)
            if gravity_vars:
                # the interval's gravity variable, initialised at the model, tied to it with the gradient
                need = [max(k - 2, 0), k - 1] if k > 1 else [0]
                g_need, grad_need = problem.gravity_model(online, need)
                g_model[need], grad_model[need] = g_need, grad_need
                online.gravity[k - 1] = g_need[-1]
                values.insertPoint3(F.G(k - 1), online.gravity[k - 1])
                lin = gtsam.Values()
                for j in range(max(k - 2, 0), k + 1):
                    lin.insert(F.X(j), gtsam.Pose3(gtsam.Rot3(online.path.rot[j]), online.path.r[j]))
                for j in range(max(k - 2, 0), k):
                    lin.insertPoint3(F.G(j), online.gravity[j])
                for f in problem.gravity_factors(online, lin, [k - 1], model=(g_model, grad_model)):
                    graph.add(f)
        if len(rows_by_key[k]):
            for f in problem.gnss_factors(online, transmit.states(k, online), rows_by_key[k])[0]:
                graph.add(f)
        star_sel = np.zeros(len(problem.star_k), dtype=bool)
        star_sel[star_by_key[k]] = True
        for f in problem.star_factors(star_sel)[0]:
            graph.add(f)
        if len(vec_by_key[k]):
            vec_sel = np.zeros(len(problem.vec_k), dtype=bool)
            vec_sel[vec_by_key[k]] = True
            for f in problem.star_vector_factors(vec_sel)[0]:
                graph.add(f)
        Problem.insert_values(values, online, [k])
        stamps = {key: _block_stamp(problem, k) for key in (F.X(k), F.V(k), F.B(k), F.C(k), F.D(k))}
        if gravity_vars and k > 0:
            stamps[F.G(k - 1)] = _block_stamp(problem, k - 1)

        # gravity refresh of IMU factors whose path moved (after a large correction, periodically, at the end)
        remove: list[int] = []
        rebuilt: list[int] = []
        restarted = False
        due = refresh_due and k - last_refresh >= refresh_min_gap
        if k > 1 and (due or k % refresh_every == 0 or k == n_key - 1):
            refresh_due = False
            last_refresh = k
            current = backend.estimate()
            lo = 0 if k == n_key - 1 else max(0, k - refresh_window)
            cur = _state_from(current, online, lo, k)
            m0 = np.linalg.norm(cur.path.r[lo : k - 1] - imu_r_used[lo : k - 1, 0], axis=1)
            m1 = np.linalg.norm(cur.path.r[lo + 1 : k] - imu_r_used[lo : k - 1, 1], axis=1)
            cand = lo + np.flatnonzero(np.maximum(m0, m1) > refresh_m)
            cand = cand[imu_index[cand] >= 0]
            if lag_s is not None:
                cand = np.array([i for i in cand if current.exists(F.X(i)) and current.exists(F.X(i + 1))], dtype=int)
            refresh_graph = gtsam.NonlinearFactorGraph()
            for i in cand:
                pim_i = P.preintegrate_interval(problem.gyro, problem.accel, problem.seg, cur.path, i,
                                                problem.gravity, problem.noise, cur.bias[i], opt.gravity_mode)
                refresh_graph.add(problem.imu_factor(int(i), pim_i))
                imu_r_used[i] = cur.path.r[i : i + 2]
            rebuilt = [int(i) for i in cand]
            remove = [int(imu_index[i]) for i in cand]
            n_refreshed += len(rebuilt)
            if rebuilt and lag_s is None:
                # ISAM2: re-eliminating from scratch (balanced tree, 0.05 s per 1000 keyframes) is two orders of
                # magnitude faster than removing hundreds of factors from a chain's path-shaped Bayes tree
                imu_index[:] = backend.restart(refresh_graph, rebuilt, remove, graph, current, values, imu_index)
                imu_index[k - 1] = backend.restart_step_index
                n_restarts += 1
                restarted = True
            else:
                for i in range(refresh_graph.size()):
                    graph.add(refresh_graph.at(i))
        if not restarted:
            new_idx = backend.update(graph, values, stamps, remove)
            if k > 0:
                imu_index[k - 1] = new_idx[0]
            for j, i in enumerate(rebuilt):
                imu_index[i] = new_idx[len(new_idx) - len(rebuilt) + j]

        r_predicted = online.path.r[k].copy()
        read_out = lag_keys is not None and k >= lag_keys and (k - lag_keys) % LAG_BLOCK == LAG_BLOCK - 1
        window = backend.estimate(exact=True) if read_out else None  # the fixed-lag window is small
        Problem.read_values(window if window is not None else _latest(backend, k), online, [k])
        if np.linalg.norm(online.path.r[k] - r_predicted) > refresh_m:
            refresh_due = True  # a large correction (GPS back after an outage): re-check gravity soon
        if live is not None:
            live.log_state(float(problem.t_key[k]), online.path.r[k], online.path.v[k],
                           rotmat_to_quat(online.path.rot[k]), n_gnss_used=len(rows_by_key[k]))
        if read_out:
            block = list(range(k - lag_keys - LAG_BLOCK + 1, k - lag_keys + 1))
            covs = backend.block_marginals(block)
            for j, (cp, cv) in zip(block, covs, strict=True):
                lag_rows[j] = (_row_values(window, j), cp, cv)
        latency[k] = time.perf_counter() - t0
        if online_covariance:
            cp, cv = backend.pose_velocity_marginals(k)
            online_cov_pose[k] = cp
            sig = sigmas_j2000(online, [k], cp[None], cv[None])
            for a in range(3):
                online_sig[a][k] = sig[a][0]
        if progress and k % 500 == 0:
            print(f"{'fixedlag' if lag_s else 'isam2'} keyframe {k}/{n_key}: update {latency[k] * 1e3:.1f} ms, "
                  f"{n_refreshed} IMU factors refreshed, {n_restarts} restarts")
    final_refresh_m = opt.refresh_m if gravity_vars else 1.0
    if lag_s is None:
        # final passes (the batch solver's outer iterations): refresh gravity where the path moved by more
        # than a metre and relinearise everything at the current estimate
        for _ in range(final_passes):
            current = backend.estimate()
            cur = _state_from(current, online, 0, n_key)
            m0 = np.linalg.norm(cur.path.r[:-1] - imu_r_used[:, 0], axis=1)
            m1 = np.linalg.norm(cur.path.r[1:] - imu_r_used[:, 1], axis=1)
            cand = np.flatnonzero(np.maximum(m0, m1) > final_refresh_m)
            refresh_graph = gtsam.NonlinearFactorGraph()
            for i in cand:
                pim_i = P.preintegrate_interval(problem.gyro, problem.accel, problem.seg, cur.path, i,
                                                problem.gravity, problem.noise, cur.bias[i], opt.gravity_mode)
                refresh_graph.add(problem.imu_factor(int(i), pim_i))
                imu_r_used[i] = cur.path.r[i : i + 2]
            imu_index[:] = backend.restart(refresh_graph, [int(i) for i in cand], [int(imu_index[i]) for i in cand],
                                           gtsam.NonlinearFactorGraph(), current, gtsam.Values(), imu_index)
            n_refreshed += len(cand)
            n_restarts += 1
    else:
        backend.extra_iteration()
    return backend, online, online_sig, online_cov_pose, lag_rows, latency, (n_refreshed, n_restarts)


class _TransmitStates:
    """Satellite transmit states of the incremental smoothers' GNSS rows, solved for blocks of upcoming
    keyframes in one vectorised call (``fgnav.gnss.geometry.transmit_states_eci`` costs ~1 ms a call, little
    more for 20 epochs than for one).

    The receiver positions of a block are extrapolated from keyframe k's prediction by the Taylor series
    r + v s + g s^2/2 + (G v) s^3/6 (gravity g and gradient G of the estimator model; neglected snap
    ~w^4 r s^4/24 < 0.1 m for s < 20 s). A keyframe's cached rows are used while its own predicted antenna
    position is within ``tol_m`` of the one they were solved for (the light time then moves the satellite
    by at most |v_sat| tol_m / c = 3e-5 m for 2 m); otherwise the block is solved again from that keyframe
    (after every large correction, e.g. GPS back after an outage)."""

    def __init__(self, problem: Problem, rows_by_key: list[np.ndarray], block: int = 20, tol_m: float = 2.0):
        self.problem = problem
        self.rows_by_key = rows_by_key
        self.block = block
        self.tol_m = tol_m
        self.cached: dict[int, tuple[np.ndarray, object]] = {}  # keyframe -> (antenna position used, states)
        self.ok_idx = np.flatnonzero(problem.gnss_ok)

    def _antenna(self, rot: np.ndarray, r: np.ndarray) -> np.ndarray:
        return r + rot @ self.problem.lever_arm

    def states(self, k: int, state: State):
        """TransmitStates of the rows of keyframe k for ``state``'s predicted antenna position."""
        r_ant = self._antenna(state.path.rot[k], state.path.r[k])
        hit = self.cached.get(k)
        if hit is not None and np.linalg.norm(hit[0] - r_ant) <= self.tol_m:
            return hit[1]
        pb = self.problem
        t_key = pb.t_key
        ks = [j for j in range(k, min(k + self.block, len(t_key))) if len(self.rows_by_key[j])]
        s = (t_key[ks] - t_key[k])[:, None]
        r, v = state.path.r[k], state.path.v[k]
        g, grad = pb.gravity.accel_and_gradient(r)
        r_blk = r + v * s + 0.5 * np.asarray(g) * s**2 + (np.asarray(grad) @ v) * s**3 / 6.0
        r_ant_blk = r_blk + state.path.rot[k] @ pb.lever_arm
        r_ant_blk[0] = r_ant
        counts = [len(self.rows_by_key[j]) for j in ks]
        rows = np.concatenate([self.rows_by_key[j] for j in ks])
        idx = self.ok_idx[rows]
        sats = pb.gnss_model.states(pb.gnss_t[idx], pb.gnss_prn[idx], np.repeat(r_ant_blk, counts, axis=0))
        self.cached = {}
        start = 0
        for j, r_j, n in zip(ks, r_ant_blk, counts, strict=True):
            self.cached[j] = (r_j, _rows_of(sats, slice(start, start + n)))
            start += n
        return self.cached[k][1]


def _rows_of(sats, rows: slice):
    """The transmit states of a slice of rows (``TransmitStates.subset``, or any namespace of row arrays)."""
    if hasattr(sats, "subset"):
        return sats.subset(rows)
    return type(sats)(**{name: np.asarray(val)[rows] for name, val in vars(sats).items()})


def _block_stamp(problem: Problem, k: int) -> float:
    """Fixed-lag timestamp of keyframe k's variables: the time of the first keyframe of its read-out block."""
    return float(problem.t_key[0] + problem.options.keyframe_interval_s * (LAG_BLOCK * (k // LAG_BLOCK)))


def _state_from(values: gtsam.Values, template: State, lo: int, k: int) -> State:
    """A State equal to ``template`` with keyframes lo..k-1 (those present) read from ``values``."""
    st = State(P.KeyframePath(template.path.t, template.path.r.copy(), template.path.v.copy(),
                              template.path.rot.copy(), template.path.gyro_bias.copy(),
                              template.path.accel_bias.copy()),
               template.clock_bias_s.copy(), template.clock_drift.copy())
    Problem.read_values(values, st, [i for i in range(lo, k) if values.exists(F.X(i))])
    return st


def _row_values(values: gtsam.Values, k: int) -> tuple:
    """Keyframe k's estimate from ``values`` as arrays (rotation, position, velocity, bias, clock, drift)."""
    pose = values.atPose3(F.X(k))
    bias = values.atConstantBias(F.B(k))
    return (pose.rotation().matrix(), pose.translation(), values.atVector(F.V(k)), bias.accelerometer(),
            bias.gyroscope(), values.atDouble(F.C(k)), values.atDouble(F.D(k)))


def _latest(backend: _Backend, k: int) -> gtsam.Values:
    """Estimate of keyframe k's variables (without computing the whole solution)."""
    values = gtsam.Values()
    src = backend.isam if backend.isam is not None else backend.smoother
    values.insert(F.X(k), src.calculateEstimatePose3(F.X(k)))
    values.insert(F.V(k), src.calculateEstimateVector(F.V(k)))
    values.insert(F.B(k), src.calculateEstimateConstantBias(F.B(k)))
    values.insert(F.C(k), src.calculateEstimateDouble(F.C(k)))
    values.insert(F.D(k), src.calculateEstimateDouble(F.D(k)))
    return values


def _live_factors(graph: gtsam.NonlinearFactorGraph) -> gtsam.NonlinearFactorGraph:
    out = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        if graph.exists(i):
            out.add(graph.at(i))
    return out


def _latency_attrs(latency: np.ndarray) -> dict:
    ms = latency * 1e3
    return {"latency_median_ms": float(np.median(ms)), "latency_p99_ms": float(np.percentile(ms, 99)),
            "latency_max_ms": float(np.max(ms)), "latency_total_s": float(np.sum(latency))}


def run_isam2(runlog_path, keyframe_interval_s: float = 1.0, progress: bool = False, refresh_every: int = 500,
              refresh_m: float | None = None, online_covariance: bool = True, live=None,
              **opts) -> tuple[Estimate, Estimate]:
    """iSAM2 over a run log: returns (final smoothed ``isam2``, online ``isam2-online``) estimates.

    One ISAM2 update per keyframe (QR, threshold map); per-update latency median/p99/max in the attrs."""
    t_start = time.perf_counter()
    problem = runlog_path if isinstance(runlog_path, Problem) else load_problem(
        runlog_path, keyframe_interval_s, **opts)
    backend, online, online_sig, online_cov, _, latency, (n_ref, n_restart) = _run(
        problem, None, progress, refresh_every, refresh_m, online_covariance, live=live)
    t_loop = time.perf_counter()
    final = online.copy()
    values = backend.estimate()
    ks = np.arange(len(problem.t_key))
    Problem.read_values(values, final, ks)
    monitor = measurement_monitor(problem, final)
    sig = None
    if problem.options.covariance:
        # marginals from a fresh QR elimination of the final factors: the incremental tree of a chain is a
        # path, where each old marginal costs O(N)
        cov_pose, cov_vel = qr_marginals(_live_factors(backend.isam.getFactorsUnsafe()), values, ks)
        sig = sigmas_j2000(final, ks, cov_pose, cov_vel)
        monitor.update(covariance_health(cov_pose))
    t_end = time.perf_counter()
    attrs = dict(_latency_attrs(latency), keyframe_interval_s=problem.options.keyframe_interval_s,
                 imu_factors_refreshed=n_ref, isam2_restarts=n_restart, time_updates_s=t_loop - t_start,
                 time_marginals_s=t_end - t_loop,
                 factorization="QR", **star_attrs(problem))
    final_est = make_estimate(problem, final, "isam2", sig, t_end - t_start, attrs, monitor)
    mon_online = measurement_monitor(problem, online)
    if online_covariance:
        mon_online.update(covariance_health(np.nan_to_num(online_cov, nan=0.0)))
    online_est = make_estimate(problem, online, "isam2-online", tuple(online_sig), t_end - t_start,
                               dict(attrs), mon_online)
    return final_est, online_est


def run_fixedlag(runlog_path, lag_s: float = 60.0, keyframe_interval_s: float = 1.0, progress: bool = False,
                 refresh_every: int = 500, refresh_m: float | None = None, marginalise: bool = True,
                 live=None, **opts) -> Estimate:
    """GTSAM IncrementalFixedLagSmoother over a run log (method ``fixedlag``).

    Keyframes are read out (estimate and marginal covariance) in blocks of ``LAG_BLOCK``, when the block's
    newest keyframe has ``lag_s`` seconds of later data, so each has lag_s to lag_s + (LAG_BLOCK - 1)
    intervals of later data; the last window comes from the final solution. Per-update latency is that of
    one keyframe step (factors, update, read-out); every LAG_BLOCK-th step also marginalises a block.
    ``marginalise=False`` keeps every keyframe in the window (the exact reference of the same read-out)."""
    t_start = time.perf_counter()
    problem = runlog_path if isinstance(runlog_path, Problem) else load_problem(
        runlog_path, keyframe_interval_s, **opts)
    backend, online, _, _, lag_rows, latency, (n_ref, _) = _run(problem, lag_s, progress, refresh_every, refresh_m,
                                                           online_covariance=False, marginalise=marginalise,
                                                           live=live)
    n_key = len(problem.t_key)
    out = online.copy()
    cov_pose = np.full((n_key, 6, 6), np.nan)
    cov_vel = np.full((n_key, 3, 3), np.nan)
    values = backend.estimate()
    for k in range(n_key):
        if k in lag_rows:
            row, cp, cv = lag_rows.pop(k)
            (out.path.rot[k], out.path.r[k], out.path.v[k], out.path.accel_bias[k], out.path.gyro_bias[k],
             out.clock_bias_s[k], out.clock_drift[k]) = row
        else:
            Problem.read_values(values, out, [k])
            cp, cv = backend.marginal(F.X(k)), backend.marginal(F.V(k))
        cov_pose[k], cov_vel[k] = cp, cv
    sig = sigmas_j2000(out, np.arange(n_key), cov_pose, cov_vel)
    monitor = measurement_monitor(problem, out)
    monitor.update(covariance_health(cov_pose))
    t_end = time.perf_counter()
    attrs = dict(_latency_attrs(latency), lag_s=float(lag_s),
                 keyframe_interval_s=problem.options.keyframe_interval_s, imu_factors_refreshed=n_ref,
                 **star_attrs(problem))
    return make_estimate(problem, out, "fixedlag", sig, t_end - t_start, attrs, monitor)
