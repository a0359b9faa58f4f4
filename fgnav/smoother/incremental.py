"""Incremental smoothers: iSAM2 (one update per keyframe) and GTSAM's incremental fixed-lag smoother.

Each keyframe k (:meth:`IncrementalSmoother.step`): predict its state from the latest estimate of k-1
with the interval's preintegration (gravity along the predicted path), add the IMU factor k-1 -> k, the
bias Markov and clock transitions, the pseudoranges (and rates) and star-tracker attitudes (or star
directions) of keyframe k, and update. The online estimate (``isam2-online``) is the estimate of keyframe
k right after its update, with its marginal covariance: what a flight computer would have had at t_k.

With gravity variables (the default) each interval's gravity is a variable tied to the model by the
gradient, so the factors stay valid when the estimate moves (second-order error 5e-9 m/s^2 for 100 m)
and nothing is rebuilt while running; at the end (:meth:`IncrementalSmoother.finish`) the IMU factors
whose path moved by more than ``imu_rebuild_m`` (10 km) are rebuilt and everything is relinearised by a
Gauss-Newton step of the whole run (QR; :class:`SolvedBackend`), repeated while a step moves a keyframe by
metres. Without gravity variables, IMU factors whose end points moved by more than ``running_rebuild_m``
(10 m) are rebuilt (:meth:`IncrementalSmoother.refresh`) every ``refresh_every`` keyframes and soon after an
update corrected the newest keyframe by more than ``correction_check_m`` (GPS back after an outage). While
running, iSAM2 rebuilds by restarting: a fresh ISAM2 on all factors with the latest
keyframe at the root (0.05 s per 1000 keyframes, against seconds for removing hundreds of factors from a
chain's path-shaped Bayes tree).

ISAM2 runs with QR factorisation, a relinearisation threshold for every key letter
(:func:`threshold_map`), relinearisation only with robust losses (the factors are linear but for
rotation, whose errors stay < 5e-4 rad), and back-substitution below the replaced cliques only when it
relinearises (:func:`isam2_params`); every full estimate is read exactly. When nothing relinearises or is rebuilt
while running, iSAM2's updates run on a bounded window, where marginalising is exact, and every factor is kept
for the final pass (:class:`WindowedIsam2Backend`): the same online estimate at a cost per update that does
not grow with the run. The fixed-lag smoother
marginalises its old end once per read-out block of ``LAG_BLOCK`` keyframes and reads each block with a
full back-substitution of the window (the wildfire cut-off leaves centimetre-stale deltas there).

With ``reject_sigma`` > 0 (``[isam2]``, ``[fixedlag]``) each keyframe's GNSS rows are gated before they enter
(:func:`screen_gnss_rows`, as a flight smoother would): residuals at the prediction, the receiver clock taken
out as the epoch's median, against the previous keyframe's marginal carried over the interval plus the
measurement variance; a row failing in pseudorange or rate is left out whole and reported GATED. A rejected
row never comes back (the binary decision of the batch smoother's graduated non-convexity, made online).
"""

from __future__ import annotations

import math
import time

import gtsam
import numpy as np

from fgnav.attitude import rotmat_to_quat
from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate
from fgnav.smoother.batch import keyframe_marginals, load_problem
from fgnav.smoother.chain_marginals import ChainBroken, SquareRootChain
from fgnav.smoother.deep_stack import call_with_deep_stack
from fgnav.smoother.factors import C_LIGHT, B, C, D, G, V, X
from fgnav.smoother.graph import Problem
from fgnav.smoother.monitor import measurement_monitor
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions
from fgnav.smoother.ordered_window import OrderedFixedLag
from fgnav.smoother.output import CovarianceBlocks, covariance_blocks, covariance_health, make_estimate, star_attrs
from fgnav.smoother.preintegration import block_view, gravity_inputs, hermite_midpoints, preintegrate, propagate
from fgnav.smoother.state import (
    State,
    insert_keyframes,
    keyframe_keys,
    keyframe_row,
    read_keyframes,
    read_latest_keyframe,
    write_row,
)
from fgnav.smoother.transmit import TransmitStateCache
from fgnav.smoother.tree_covariance import eliminate_qr
from fgnav.smoother.window_marginals import oldest_block_marginals

__all__ = ["run_isam2", "run_fixedlag", "isam2_estimates", "fixedlag_estimate", "final_pass_and_marginals",
           "isam2_params", "threshold_map", "screen_gnss_rows", "IncrementalSmoother",
           "LAG_BLOCK"]

LAG_BLOCK = 10  # keyframes read out and marginalised together by the fixed-lag smoother
CHAIN_STEP_KEYFRAMES = 2  # keyframes per step of the fixed-lag read-outs' square-root chain
PIM_BLOCK = 200  # IMU intervals preintegrated at once along the initial guess (see IncrementalSmoother._block_pim)
REFRESH_WINDOW = 1000  # keyframes back from the newest that a running refresh checks
REFRESH_MIN_GAP = 60  # keyframes between a correction-triggered refresh and the previous one
FINAL_REBUILD_NO_GRAVITY_VARIABLES_M = 1.0  # final-pass rebuild distance without gravity variables
# a final restart that moved a keyframe this far is followed by another: Gauss-Newton converges quadratically
# here (cold start: 2011 m, 9.8 m, 2e-5 m; the paper runs' one final restart moves 0.34 m and 0.87 m, and a
# second one after it would move 6e-5 m)
FINISH_RELINEARISE_M = 3.0
FINISH_MAX_RESTARTS = 4  # final restarts at most
# the final pass rebuilds the GNSS factors of a keyframe built this far from the final estimate: a cold start's
# first keyframes, built on the INS guess (km off; line-of-sight error 5e-5 rad per km, 0.4 m/s of rate). The
# batch rebuilds from 20 m; here a cold start (30 km) converges the same with 20 m and with 1 km (0.54 and 0.55
# sigma from the warm start), and the running smoother's own predictions stay below it (worst on the outage
# paper run: the first epoch after the 600 s outage, 98 m, 0.03 m/s of rate), so those are left as built.
FINAL_GNSS_REBUILD_M = 1000.0


def threshold_map() -> gtsam.ISAM2ThresholdMap:
    """ISAM2 relinearisation thresholds for every key letter (tangent-space units).

    Only rotation is strongly nonlinear here: pseudoranges are linear in position to (dr)^2 / (2 * 2e7 m)
    (5 m of change leaves 6e-7 m of linearisation error), the IMU factors are linear in the nav-frame
    velocity and position and (through the first-order bias correction about the preintegration's bias)
    in the biases, and the clock, rate and process factors are linear. So: rotation 1e-5 rad (2 arcsec, a
    tenth of the star-tracker noise), translation 5 m, velocity 0.1 m/s, bias 1e-4 m/s^2 / 1e-6 rad/s,
    clock 1e-8 s (3 m, a fifth of the pseudorange sigma, so that robust weights follow the residuals) and
    drift 1e-9 (0.3 m/s), gravity variables 1e-4 m/s^2. ISAM2 refuses a letter without an entry once
    relinearisation is enabled (robust losses)."""
    tm = gtsam.ISAM2ThresholdMap()
    tm.insert(("x", np.array([1e-5, 1e-5, 1e-5, 5.0, 5.0, 5.0])))
    tm.insert(("v", np.full(3, 0.1)))
    tm.insert(("b", np.array([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])))
    tm.insert(("c", np.array([1e-8])))
    tm.insert(("d", np.array([1e-9])))
    tm.insert(("g", np.full(3, 1e-4)))  # gravity variables enter the IMU factor and the tie linearly
    return tm


#: Wildfire threshold of the back-substitution when ISAM2 relinearises (robust losses; tangent units m, m/s, rad)
WILDFIRE_RELINEARISING = 0.05


def isam2_params(relinearize_skip: int = 10, relinearize: bool = True) -> gtsam.ISAM2Params:
    """ISAM2 parameters: QR factorisation, per-letter relinearisation thresholds, relinearisation checked
    every ``relinearize_skip`` updates.

    Back-substitution (wildfire threshold): ISAM2 re-solves the cliques an update replaced (the newest keyframe is
    at the root, so always among them) and descends further only where the solution moved more than the
    threshold. With relinearisation (robust losses) the deltas below decide what is relinearised: threshold
    ``WILDFIRE_RELINEARISING``. Without, nothing between two exact read-outs (``estimate()``: the
    restarts and the final estimates) reads a delta below the replaced cliques, so the descent is skipped
    (infinite threshold): the online estimate is bit for bit the same and each update ~30 % cheaper (measured on
    the 1500 s paper run: median 4.0 -> 2.8 ms)."""
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.setRelinearizeThreshold(threshold_map())
    params.relinearizeSkip = relinearize_skip
    params.enableRelinearization = relinearize
    params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(WILDFIRE_RELINEARISING if relinearize else np.inf))
    return params


MIN_SCREEN_ROWS = 3  # an epoch's median is a clock estimate robust to one faulty row only from 3 rows


def screen_gnss_rows(rho_res: np.ndarray, rate_res: np.ndarray, los: np.ndarray, cov_r: np.ndarray,
                     cov_v: np.ndarray, sigma_rho: float, sigma_rate: float,
                     reject_sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chi-square (1 dof) gate on one epoch's GNSS rows against the prediction; returns (rejected, z_rho, z_rate).

    ``rho_res``, ``rate_res`` (M,): measured minus predicted pseudorange (m) and rate (m/s, NaN: none);
    ``los`` (M,3) unit lines of sight; ``cov_r``, ``cov_v`` (3,3) the predicted position and velocity
    covariance (J2000). The receiver clock (bias and drift) is taken out as the epoch's median residual,
    so that a clock error or jump is common to all rows and no row's fault:
    z_i = (e_i - median(e)) / sqrt(u_i^T P u_i + sigma^2). A row is rejected when |z_rho| or |z_rate| exceeds
    ``reject_sigma`` (a failing satellite clock's ramp is in both). Nothing is rejected with fewer than
    ``MIN_SCREEN_ROWS`` rows, nor when more than half would be: then the prediction is what is off."""
    n = len(rho_res)
    z_rho = np.zeros(n)
    z_rate = np.zeros(n)
    rejected = np.zeros(n, dtype=bool)
    if n < MIN_SCREEN_ROWS:
        return rejected, z_rho, z_rate
    var_rho = np.einsum("ni,ij,nj->n", los, cov_r, los) + sigma_rho**2
    z_rho = (rho_res - np.median(rho_res)) / np.sqrt(var_rho)
    finite = np.isfinite(rate_res)
    if finite.sum() >= MIN_SCREEN_ROWS:
        var_rate = np.einsum("ni,ij,nj->n", los, cov_v, los) + sigma_rate**2
        z_rate = np.where(finite, (rate_res - np.median(rate_res[finite])) / np.sqrt(var_rate), 0.0)
    rejected = (np.abs(z_rho) > reject_sigma) | (np.abs(z_rate) > reject_sigma)
    if 2 * rejected.sum() > n:
        rejected[:] = False
    return rejected, z_rho, z_rate


def assemble_factors(old: gtsam.NonlinearFactorGraph, refresh_graph, rebuilt, remove, step_graph,
                     imu_index) -> tuple[gtsam.NonlinearFactorGraph, np.ndarray, int]:
    """The factors of ``old`` (those at the indices ``remove`` left out, the IMU factors of the ``rebuilt``
    intervals swapped for ``refresh_graph``) followed by ``step_graph``. Returns (the graph, the new factor index
    of every interval's IMU factor, the index of the first factor of ``step_graph``)."""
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
    return graph, new_index, first_step


def restart_isam2(params: gtsam.ISAM2Params, old: gtsam.NonlinearFactorGraph, refresh_graph, rebuilt, remove,
                  step_graph, current, step_values, imu_index) -> tuple[gtsam.ISAM2, np.ndarray, int]:
    """A fresh ISAM2 holding :func:`assemble_factors` of the arguments, linearised at ``current`` and
    ``step_values``. Returns (the ISAM2, the new factor index of every interval's IMU factor, the index of the
    first factor of ``step_graph``)."""
    graph, new_index, first_step = assemble_factors(old, refresh_graph, rebuilt, remove, step_graph, imu_index)
    values = gtsam.Values(current)
    values.insert(step_values)
    isam = gtsam.ISAM2(params)
    # the latest keyframe's variables at the root (eliminated last), the rest ordered by COLAMD below
    # them, so that the next incremental updates touch only the top of the tree
    groups = gtsam.KeyGroupMap()
    for key in step_values.keys():
        groups.insert2(key, 1)
    isam.update(graph, values, [], groups)
    return isam, new_index, first_step


class SolvedBackend:
    """The final pass of iSAM2: every factor of the run, their QR elimination at a linearisation point and the
    Gauss-Newton step from it. This is what a fresh ISAM2 holds after its one update from the same point (the
    same QR elimination, in the same COLAMD order), without its incremental bookkeeping; every marginal then comes
    from one pass down the tree (:mod:`fgnav.smoother.tree_covariance`) instead of a query per variable."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, linearisation: gtsam.Values) -> None:
        self.graph = graph
        self.linearisation = linearisation
        self.bayes_tree: gtsam.GaussianBayesTree | None = eliminate_qr(graph, linearisation)
        self.values = linearisation.retract(self.bayes_tree.optimize())

    @classmethod
    def from_factors(cls, old: gtsam.NonlinearFactorGraph, refresh_graph, rebuilt, remove, step_graph,
                     current: gtsam.Values, imu_index) -> tuple[SolvedBackend, np.ndarray]:
        """The step from ``current`` on :func:`assemble_factors` of the arguments; returns (it, the new factor
        index of every interval's IMU factor)."""
        graph, new_index, _ = assemble_factors(old, refresh_graph, rebuilt, remove, step_graph, imu_index)
        return cls(graph, current), new_index

    def factors(self) -> gtsam.NonlinearFactorGraph:
        return self.graph

    def estimate(self) -> gtsam.Values:
        return self.values

    def keyframe_marginals(self, ks) -> tuple[np.ndarray, np.ndarray]:
        """Pose (K,6,6) and velocity (K,3,3) marginals of keyframes ``ks`` at the linearisation point; the Bayes
        tree is released afterwards (call this on the deep-stack thread: its destruction recurses down the tree,
        fgnav.smoother.deep_stack)."""
        try:
            return keyframe_marginals(self.bayes_tree, self.linearisation, ks)
        finally:
            self.bayes_tree = None


class Isam2Backend:
    """ISAM2 over the whole run: updates, restarts (re-elimination from scratch) and read-outs."""

    def __init__(self, params: gtsam.ISAM2Params) -> None:
        self.params = params
        self.isam = gtsam.ISAM2(params)
        self.can_restart = True
        self.restart_step_index = -1

    @property
    def tree(self) -> gtsam.ISAM2:
        """The ISAM2 holding the Bayes tree (marginals, exact estimates)."""
        return self.isam

    @property
    def solver(self):
        """The object answering ``calculateEstimate*`` for single keys."""
        return self.isam

    def update(self, graph, values, stamps: dict, remove: list[int], groups: dict | None = None) -> list[int]:
        """Add the factors and variables (``stamps`` and the elimination ``groups`` are not used here)."""
        return list(self.isam.update(graph, values, remove).getNewFactorsIndices())

    def factors(self) -> gtsam.NonlinearFactorGraph:
        """Every factor of the run by the index :meth:`update` returned for it (removed slots empty)."""
        return self.isam.getFactorsUnsafe()

    def restart(self, refresh_graph, rebuilt, remove, step_graph, current, step_values, imu_index) -> np.ndarray:
        """Replace the ISAM2 by a fresh one holding every factor (:func:`restart_isam2`); returns the new factor
        index of every interval's IMU factor."""
        self.isam, new_index, self.restart_step_index = restart_isam2(
            self.params, self.factors(), refresh_graph, rebuilt, remove, step_graph, current, step_values, imu_index)
        return new_index

    def extra_iteration(self) -> None:
        self.isam.update()

    def estimate(self) -> gtsam.Values:
        """Current estimate of every variable, back-substituted through the whole tree (no wildfire cut-off:
        see :func:`isam2_params`)."""
        return self.isam.calculateBestEstimate()

    def marginal(self, key: int) -> np.ndarray:
        return self.isam.marginalCovariance(key)


class FixedLagBackend(Isam2Backend):
    """GTSAM's IncrementalFixedLagSmoother with window ``lag_s`` (s): the same calls, no restarts."""

    def __init__(self, lag_s: float, params: gtsam.ISAM2Params) -> None:
        self.params = params
        self.smoother = gtsam.IncrementalFixedLagSmoother(float(lag_s), params)
        self.can_restart = False

    @property
    def tree(self) -> gtsam.ISAM2:
        return self.smoother.getISAM2()

    @property
    def solver(self):
        return self.smoother

    def update(self, graph, values, stamps: dict, remove: list[int], groups: dict | None = None) -> list[int]:
        """Add the factors and timestamped variables (GTSAM's smoother orders them itself: ``groups`` unused)."""
        self.smoother.update(graph, values, stamps, remove)
        return list(self.smoother.getISAM2Result().getNewFactorsIndices())

    def extra_iteration(self) -> None:
        self.smoother.update()

    def estimate(self) -> gtsam.Values:
        """Current estimate of the window, back-substituted through all of it (the wildfire cut-off's stale
        deltas reach centimetres at the old end of a fixed-lag window)."""
        return self.tree.calculateBestEstimate()

    def window_estimate(self) -> gtsam.Values:
        """The estimate of the variables in the window (here: every variable held)."""
        return self.estimate()

    def marginal(self, key: int) -> np.ndarray:
        return self.smoother.marginalCovariance(key)

    def factors(self) -> gtsam.NonlinearFactorGraph:
        return self.tree.getFactorsUnsafe()


class WindowedIsam2Backend:
    """iSAM2 whose updates run on a window of the newest ``window_s`` seconds, every factor kept for the final pass.

    Without relinearisation every factor stays linearised where it entered, so iSAM2 solves one fixed linear
    least-squares problem, and marginalising the oldest variables of a linear problem is exact (the Schur
    complement): the newest keyframe's estimate and marginal are those of an ISAM2 over the whole run, to
    round-off. Each update then costs the window's size, not the run's (an ISAM2 update re-eliminates the top of
    the tree but, in GTSAM 4.3, walks all of the tree below it: 0.07 ms more per 1000 keyframes,
    ``tools/bench_isam2_chain.py``). The estimate of a variable as it leaves the window is kept; the final pass
    (:meth:`IncrementalSmoother.finish`) solves every factor from those estimates and the window's. It cannot
    restart while running (nothing is rebuilt while running when it is used)."""

    can_restart = False

    def __init__(self, window_s: float, params: gtsam.ISAM2Params) -> None:
        self.params = params
        self.window_s = float(window_s)
        self.window = OrderedFixedLag(window_s, params)
        self.all_factors = gtsam.NonlinearFactorGraph()
        self.left = gtsam.Values()  # estimates of the variables that left the window, as they left
        self._window_values: gtsam.Values | None = None  # the window's estimate since the last update

    @property
    def tree(self) -> gtsam.ISAM2:
        return self.window.tree

    @property
    def solver(self):
        return self.window.solver

    def update(self, graph, values, stamps: dict, remove: list[int], groups: dict | None = None) -> list[int]:
        """Add ``graph`` and ``values`` (variables timestamped by ``stamps``, re-eliminated in ``groups``, see
        :class:`OrderedFixedLag`); returns the factors' run-wide indices. Before the window's update, the
        variables it will marginalise (GTSAM's rule: timestamp older than the newest less ``window_s``) are read
        from an exact back-substitution of the window."""
        if remove:
            raise ValueError("a windowed iSAM2 removes no factors while running")
        first = self.all_factors.size()
        self.all_factors.push_back(graph)
        leaving = self.window.due_to_leave(stamps)
        if leaving:
            self.left.insert(self.window_estimate().extract(leaving))
        self.window.update(graph, values, stamps, [], groups)
        self._window_values = None
        return list(range(first, self.all_factors.size()))

    def factors(self) -> gtsam.NonlinearFactorGraph:
        return self.all_factors

    def estimate(self) -> gtsam.Values:
        """Every variable: the window's exact estimate beside the estimates of the variables that left it."""
        values = gtsam.Values(self.left)
        values.insert(self.window_estimate())
        return values

    def window_estimate(self) -> gtsam.Values:
        """The window's exact estimate alone (one back-substitution per update: the fixed-lag read-out and the
        variables leaving at the next update read the same)."""
        if self._window_values is None:
            self._window_values = self.window.estimate()
        return self._window_values

    def extra_iteration(self) -> None:
        self.window.extra_iteration()
        self._window_values = None

    def marginal(self, key: int) -> np.ndarray:
        return self.window.marginal(key)


class IncrementalSmoother:
    """The keyframe loop shared by iSAM2 (``lag_s`` None) and the fixed-lag smoother.

    ``step(k)`` for k = 0, 1, ... adds keyframe k and updates; ``finish()`` ends the run (iSAM2: final
    gravity refresh and relinearisation by a restart; fixed lag: one more iteration). Afterwards
    ``online`` holds every keyframe's estimate right after its own update, ``online_cov`` its covariance
    blocks and ``online_cov_pose`` its pose marginal (with ``online_covariance``), ``lag_rows`` the fixed-lag read-outs,
    ``latency`` the time of each step (s). ``live``: an optional ``fgnav.evaluate.view.LiveLogger`` fed with
    the latest keyframe's estimate."""

    def __init__(self, problem: Problem, lag_s: float | None, refresh_every: int, running_rebuild_m: float | None,
                 correction_check_m: float | None, online_covariance: bool, marginalise: bool = True,
                 live=None, progress: bool = False, reject_sigma: float = 0.0, online_window_s: float = 0.0,
                 keep_factors: bool = False) -> None:
        opt = problem.options
        self.problem = problem
        n_key = len(problem.t_key)
        self.n_key = n_key
        # with gravity variables the IMU factors hardly depend on the path (see SmootherOptions.imu_rebuild_m):
        # no rebuild while running; without them, rebuild when the path moved 10 m (2.4e-5 m/s^2)
        default_m = np.inf if opt.gravity_variables else 10.0
        self.running_rebuild_m = default_m if running_rebuild_m is None else running_rebuild_m
        self.correction_check_m = default_m if correction_check_m is None else correction_check_m
        self.refresh_every = refresh_every
        self.online_covariance = online_covariance
        self.live = live
        self.progress = progress
        self.lag_s = lag_s
        # relinearisation only for robust losses (reweighting); otherwise the factors are linear but for
        # rotation (errors < 5e-4 rad even after an outage: second-order effects < 1e-7) and gravity, which
        # the refresh restarts handle by relinearising everything at the current estimate
        if opt.robust == "gnc":
            raise FgnavInputError("smoother option robust='gnc' is for the batch smoother only (graduated "
                                  "non-convexity re-solves the whole graph); iSAM2 and fixed lag take 'huber' or "
                                  "'cauchy'")
        relinearize = opt.robust is not None or opt.star_robust is not None
        params = isam2_params(relinearize=relinearize)
        # nothing relinearises and nothing is rebuilt while running: the factors form a chain that grows at its
        # end, whose windows re-eliminate in the keyframes' order (fgnav.smoother.ordered_window)
        self.ordered = not relinearize and np.isinf(self.running_rebuild_m)
        self.chain: SquareRootChain | None = None
        if lag_s is None:
            self.lag_keys = None
            # the updates on a bounded window when marginalising is exact: nothing relinearises and nothing is
            # rebuilt while running (WindowedIsam2Backend); variables leave it a timestamp block (LAG_BLOCK
            # keyframes) at a time, and the window holds at least one block beside the newest
            if online_window_s > 0 and self.ordered:
                window_s = max(float(online_window_s), LAG_BLOCK * opt.keyframe_interval_s)
                self.backend = WindowedIsam2Backend(window_s, params)
            else:
                self.backend = Isam2Backend(params)
        else:
            # keyframes are read out in blocks of LAG_BLOCK, each block when its newest keyframe has lag_s of
            # later data, and marginalised together right after (all variables of a block carry the timestamp
            # of the block's first keyframe, and the window is as long as the read-out needs). GTSAM's smoother
            # re-eliminates the whole window to marginalise (relinearising or rebuilding runs); doing it once
            # per block instead of at every keyframe divides that cost by LAG_BLOCK. The ordered window
            # marginalises its leaves as they are. Without relinearisation the marginal factors are exact, so
            # the estimates do not depend on when a keyframe leaves the window.
            self.lag_keys = int(round(lag_s / opt.keyframe_interval_s))
            internal_lag = opt.keyframe_interval_s * (LAG_BLOCK * ((LAG_BLOCK - 1 + self.lag_keys) // LAG_BLOCK) + 0.5)
            if not marginalise:
                internal_lag = 1e12  # the same read-out from a window that keeps every keyframe (reference)
            if keep_factors:
                # every factor and the estimates of the variables leaving the window kept for iSAM2's final pass
                # (the fixed-lag smoother and iSAM2 in one pass, fgnav.smoother.incremental_pair)
                if not self.ordered:
                    raise ValueError("the fixed-lag window keeps its factors for a final pass only when nothing "
                                     "relinearises or is rebuilt while running")
                self.backend = WindowedIsam2Backend(internal_lag, params)
            elif self.ordered:
                self.backend = OrderedFixedLag(internal_lag, params)
            else:
                self.backend = FixedLagBackend(internal_lag, params)
            if marginalise and self.ordered:
                # one linear problem whose steps form a chain: the read-out blocks' marginals from a square-root
                # filter along it (fgnav.smoother.chain_marginals), the conditionals of the lag and a block kept
                self.chain = SquareRootChain((self.lag_keys + LAG_BLOCK) // CHAIN_STEP_KEYFRAMES + 2,
                                             group_steps=LAG_BLOCK // CHAIN_STEP_KEYFRAMES)
        self._chain_pending: list[tuple] = []  # (keyframe, factors, variables) of the steps not yet in the chain
        self._chain_values: list[gtsam.Values] = []  # the variables of the last two keyframes in it, as they entered
        self.guess = problem.initial_state()  # keyframe 0 and the single-epoch GNSS clocks are used from it
        self.online = self.guess.copy()
        # the key of letter L at keyframe j is L(0) + j: the letters retiring one keyframe on and two keyframes on
        # (pose first: a gravity variable exists for the intervals before the newest keyframe only)
        self._retire_letters = (
            [V(0), B(0)] + ([C(0), D(0)] if self.online.has_clock else []),
            [X(0)] + ([G(0)] if opt.gravity_variables else []))
        self.bias_rows = np.zeros((n_key, 6))
        self.online_cov_pose = np.full((n_key, 6, 6), np.nan)
        self.online_cov = CovarianceBlocks.unknown(n_key)
        self.imu_index = np.full(n_key - 1, -1, dtype=int)
        self.finish_moves: list[float] = []  # largest keyframe move of each final restart, m
        self.gnss_r_built = np.full((n_key, 3), np.nan)  # position each keyframe's GNSS factors were built at
        self.n_gnss_rebuilt = 0  # keyframes whose GNSS factors the final pass rebuilt
        self.imu_r_used = np.zeros((n_key - 1, 2, 3))
        self._pims: dict[int, tuple] = {}  # interval -> (preintegration, navigation gravity) of the current block
        grid = problem.grid
        used_k = problem.gnss.k[problem.gnss_used] if problem.gnss is not None else np.zeros(0, dtype=int)
        self.gnss_by_key = grid.rows_by_keyframe(used_k)
        self.star_by_key = grid.rows_by_keyframe(problem.star.k) if problem.star is not None else None
        self.vec_by_key = grid.rows_by_keyframe(problem.star_vectors.k) if problem.star_vectors is not None else None
        self.lag_rows: dict[int, tuple] = {}  # keyframe -> (row, cov_pose, cov_vel) when it leaves the window
        self.g_model = np.zeros((n_key - 1, 3))  # model gravity and gradient of the intervals (tie factors)
        self.grad_model = np.zeros((n_key - 1, 3, 3))
        self.transmit = TransmitStateCache(problem, self.gnss_by_key) if problem.gnss is not None else None
        self.latency = np.zeros(n_key)
        self.n_refreshed = self.n_restarts = 0
        self.refresh_due = False
        self.last_refresh = 0
        self.reject_sigma = reject_sigma
        self.n_screen_rejected = 0  # GNSS rows the online gate left out
        self.time_online_covariance_s = 0.0  # the online covariance of each keyframe (isam2-online)
        self.time_block_marginals_s = 0.0  # the marginals of the fixed-lag read-out blocks
        self.final_pass_done_at = float("nan")  # perf_counter time at the end of iSAM2's final pass

    # ---- one keyframe ---------------------------------------------------------------------------
    def _predict(self, k: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Keyframe k predicted from the latest estimate of k-1 (same preintegration as the factor), and the
        factors of interval k-1 -> k: IMU, process and (with gravity variables) the gravity tie."""
        pb, online = self.problem, self.online
        opt = pb.options
        pims: list = []
        self.bias_rows[k - 1, :3] = online.path.accel_bias[k - 1]  # [accel, gyro] rows kept up to date
        self.bias_rows[k - 1, 3:] = online.path.gyro_bias[k - 1]
        pb.ensure_imu(k - 1, k)
        guess_r = self.guess.path.r
        off_guess = online.path.r[k - 1] - guess_r[k - 1]
        if opt.gravity_variables and math.sqrt(off_guess @ off_guess) <= opt.imu_rebuild_m:
            pims.append(self._predict_block_pim(k))
            self.imu_r_used[k - 1] = guess_r[k - 1 : k + 1]
        else:
            propagate(pb.gyro, pb.accel, pb.seg, pb.t_key, online.path.r[k - 1], online.path.v[k - 1],
                      online.path.rot[k - 1], self.bias_rows, pb.gravity, pb.noise, mode=opt.gravity_mode,
                      start=k - 1, path=online.path, stop=k, pims=pims)
            self.imu_r_used[k - 1] = online.path.r[k - 1 : k + 1]
        online.path.gyro_bias[k] = online.path.gyro_bias[k - 1]
        online.path.accel_bias[k] = online.path.accel_bias[k - 1]
        if online.has_clock:
            online.clock_drift[k] = online.clock_drift[k - 1]
            dt = pb.t_key[k] - pb.t_key[k - 1]
            online.clock_bias_s[k] = online.clock_bias_s[k - 1] + online.clock_drift[k - 1] * dt
            if len(self.gnss_by_key[k]):
                online.clock_bias_s[k] = self.guess.clock_bias_s[k]  # single-epoch least-squares clock
        graph.add(pb.imu_factor(k - 1, pims[0]))
        for f in pb.process_factors(k - 1):
            graph.add(f)
        if opt.gravity_variables:
            # the interval's gravity variable, initialised at the model, tied to it with the gradient
            need = [max(k - 2, 0), k - 1] if k > 1 else [0]
            g_need, grad_need = pb.gravity_model(online, need)
            self.g_model[need], self.grad_model[need] = g_need, grad_need
            online.gravity[k - 1] = g_need[-1]
            values.insertPoint3(G(k - 1), online.gravity[k - 1])
            lin = gtsam.Values()
            for j in range(max(k - 2, 0), k + 1):
                lin.insert(X(j), pose3=gtsam.Pose3(gtsam.Rot3(online.path.rot[j]), online.path.r[j]))
            for j in range(max(k - 2, 0), k):
                lin.insertPoint3(G(j), online.gravity[j])
            for f in pb.gravity_factors(online, lin, [k - 1], model=(self.g_model, self.grad_model)):
                graph.add(f)

    def _block_pim(self, i: int) -> tuple[gtsam.PreintegratedImuMeasurements, np.ndarray]:
        """Interval i's preintegration and its navigation gravity, from a block of ``PIM_BLOCK`` intervals
        preintegrated at once along the initial guess (gravity variation and bias estimate of the guess): with
        gravity variables a factor depends on the path only to second order (``SmootherOptions.imu_rebuild_m``),
        and :meth:`_predict` takes this path only while the estimate is within that distance of the guess."""
        if i not in self._pims:
            pb = self.problem
            k1 = min(i + PIM_BLOCK, self.n_key - 1)
            pb.ensure_imu(i, k1)
            local, seg = block_view(self.guess.path, pb.seg, i, k1)
            g_nav, dg_body = gravity_inputs(local, seg, pb.gravity, pb.options.gravity_mode)
            bias = np.hstack([local.accel_bias, local.gyro_bias])
            pims = preintegrate(pb.gyro, pb.accel, seg, g_nav, dg_body, pb.noise, bias)
            self._pims = {i + j: (pim, g_nav[j]) for j, pim in enumerate(pims)}
        return self._pims.pop(i)

    def _predict_block_pim(self, k: int) -> gtsam.PreintegratedImuMeasurements:
        """Keyframe k predicted from the latest estimate of k-1 through interval k-1's block preintegration
        (:meth:`_block_pim`), with the gravity at the interval's midpoint along the free-fall guess from k-1 (as
        :func:`fgnav.smoother.preintegration.propagate`): gravity enters the prediction linearly, so the
        prediction with the block's own gravity g_b is corrected by (g - g_b) h^2 / 2 and (g - g_b) h.
        Returns the preintegration (for the interval's factor)."""
        pb, path = self.problem, self.online.path
        pim, g_block = self._block_pim(k - 1)
        h = float(pb.t_key[k] - pb.t_key[k - 1])
        g0 = np.asarray(pb.gravity.accel(path.r[k - 1]), dtype=float).reshape(3)
        path.r[k] = path.r[k - 1] + path.v[k - 1] * h + 0.5 * g0 * h * h
        path.v[k] = path.v[k - 1] + g0 * h
        g_mid = np.asarray(pb.gravity.accel(hermite_midpoints(path, k - 1)), dtype=float)
        dg = g_mid.reshape(3) - g_block
        b = self.bias_rows[k - 1]
        nxt = pim.predict(gtsam.NavState(gtsam.Rot3(path.rot[k - 1]), path.r[k - 1], path.v[k - 1]),
                          gtsam.imuBias.ConstantBias(b[:3], b[3:]))
        path.r[k] = nxt.position() + 0.5 * dg * h * h
        path.v[k] = nxt.velocity() + dg * h
        path.rot[k] = nxt.attitude().matrix()
        return pim

    def _measurements(self, k: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """The pseudoranges (and rates) and star factors of keyframe k (``values``: keyframe k's variables at the
        prediction, the rate factors' linearisation point)."""
        pb = self.problem
        if len(self.gnss_by_key[k]):
            sats = self.transmit.states(k, self.online)
            if self.reject_sigma > 0:
                sats = self._screen(k, sats)
        if len(self.gnss_by_key[k]):
            for f in pb.gnss_factors(self.online, sats, self.gnss_by_key[k], linpoint=values)[0]:
                graph.add(f)
            self.gnss_r_built[k] = self.online.path.r[k]
        if self.star_by_key is not None and len(self.star_by_key[k]):
            for f in pb.star_factors(rows=self.star_by_key[k])[0]:
                graph.add(f)
        if self.vec_by_key is not None and len(self.vec_by_key[k]):
            for f in pb.star_vector_factors(rows=self.vec_by_key[k])[0]:
                graph.add(f)

    def _predicted_covariance(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity covariance (J2000) of keyframe k's prediction: the marginal of keyframe k-1
        after its update carried over the interval, P_r + dt (P_rv + P_vr) + dt^2 P_v and P_v (the IMU noise of
        one interval and the attitude coupling, < 1e-6 m^2 here, left out); keyframe 0: the /initial sigmas."""
        if k == 0:
            ini = self.problem.runlog.initial
            return np.diag(np.ravel(ini.sigma_r) ** 2), np.diag(np.ravel(ini.sigma_v) ** 2)
        joint = self.backend.tree.jointMarginalCovariance([X(k - 1), V(k - 1)])
        rot = self.online.path.rot[k - 1]
        p_r = rot @ joint.at(X(k - 1), X(k - 1))[3:, 3:] @ rot.T
        p_rv = rot @ joint.at(X(k - 1), V(k - 1))[3:, :]
        p_v = joint.at(V(k - 1), V(k - 1))
        dt = float(self.problem.t_key[k] - self.problem.t_key[k - 1])
        return p_r + dt * (p_rv + p_rv.T) + dt**2 * p_v, p_v

    def _screen(self, k: int, sats):
        """Leave keyframe k's GNSS rows that fail :func:`screen_gnss_rows` at the prediction out of the graph
        (``gnss_by_key[k]`` keeps the rest; ``Problem.pseudorange_gated`` and ``rate_excluded`` mark them);
        returns the transmit states of the rows kept."""
        pb, online = self.problem, self.online
        rows = self.gnss_by_key[k]
        idx = pb.gnss_used[rows]
        g = pb.gnss
        kk = np.full(len(rows), k)
        r_ant = pb.antenna_positions(online, kk)
        rho, rate = pb.gnss_model.predict(r_ant, online.path.v[kk], online.clock_bias_s[kk] * C_LIGHT,
                                          online.clock_drift[kk] * C_LIGHT, sats)
        rate_meas = g.pseudorange_rate[idx] if pb.options.use_pseudorange_rate else np.full(len(idx), np.nan)
        los = sats.sat_pos_eci - r_ant
        los /= np.linalg.norm(los, axis=1, keepdims=True)
        cov_r, cov_v = self._predicted_covariance(k)
        rejected, _, _ = screen_gnss_rows(g.pseudorange[idx] - rho, rate_meas - rate, los, cov_r, cov_v,
                                          g.pseudorange_sigma, g.pseudorange_rate_sigma, self.reject_sigma)
        if not rejected.any():
            return sats
        pb.pseudorange_gated[idx[rejected]] = True
        pb.rate_excluded[idx[rejected & np.isfinite(g.pseudorange_rate[idx])]] = True
        self.n_screen_rejected += int(rejected.sum())
        self.gnss_by_key[k] = rows[~rejected]
        return sats.subset(~rejected)

    def _elimination_groups(self, k: int) -> dict[int, int]:
        """The elimination groups of the update adding keyframe k (:class:`OrderedFixedLag`): every variable of
        keyframes k-3..k by the last keyframe whose factors reach it, counted from the oldest. The IMU and
        process factors of j -> j+1 are the last to reach keyframe j's velocity, bias and clock; the gravity tie
        of keyframe j+2 is the last to reach its pose and the gravity variable of interval j."""
        lo = max(k - 3, 0)
        firsts, seconds = self._retire_letters
        groups = {}
        for j in range(lo, k + 1):
            first = j - lo
            for base in firsts:
                groups[base + j] = first
            for base in seconds if j < k else seconds[:1]:
                groups[base + j] = first + 1
        return groups

    def _stamp(self, k: int) -> float:
        """Fixed-lag timestamp of keyframe k's variables: the time of the first keyframe of its read-out block."""
        pb = self.problem
        return float(pb.t_key[0] + pb.options.keyframe_interval_s * (LAG_BLOCK * (k // LAG_BLOCK)))

    def step(self, k: int) -> None:
        """Add keyframe k (prediction, factors), refresh gravity if due, update, read the estimate out."""
        t0 = time.perf_counter()
        pb, online = self.problem, self.online
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        if k == 0:
            for f in pb.prior_factors():
                graph.add(f)
        else:
            self._predict(k, graph, values)
        insert_keyframes(values, online, [k], pb.zero_values())
        self._measurements(k, graph, values)
        stamps = {key: self._stamp(k) for key in keyframe_keys(k, online.has_clock)}
        if pb.options.gravity_variables and k > 0:
            stamps[G(k - 1)] = self._stamp(k - 1)

        due = self.refresh_due and k - self.last_refresh >= REFRESH_MIN_GAP
        remove: list[int] = []
        rebuilt: list[int] = []
        restarted = False
        if k > 1 and (due or k % self.refresh_every == 0 or k == self.n_key - 1):
            restarted, rebuilt, remove = self.refresh(k, graph, values)
        if not restarted:
            groups = self._elimination_groups(k) if self.ordered else None
            new_idx = self.backend.update(graph, values, stamps, remove, groups)
            if k > 0:
                self.imu_index[k - 1] = new_idx[0]
            for j, i in enumerate(rebuilt):
                self.imu_index[i] = new_idx[len(new_idx) - len(rebuilt) + j]
        if self.chain is not None:
            self._chain_pending.append((k, graph, values))
        self._read_out(k)
        self.latency[k] = time.perf_counter() - t0
        if self.online_covariance:
            t_cov = time.perf_counter()
            joint = self.backend.tree.jointMarginalCovariance([X(k), V(k)])
            cov_pose = joint.at(X(k), X(k))
            self.online_cov_pose[k] = cov_pose
            blocks = covariance_blocks(online.path.rot[[k]], cov_pose[None], joint.at(V(k), V(k))[None])
            self.online_cov.cov_r[k], self.online_cov.cov_v[k], self.online_cov.cov_att[k] = (
                blocks.cov_r[0], blocks.cov_v[0], blocks.cov_att[0])
            self.time_online_covariance_s += time.perf_counter() - t_cov
        if self.progress and k % 500 == 0:
            print(f"{'fixedlag' if self.lag_s else 'isam2'} keyframe {k}/{self.n_key}: update "
                  f"{self.latency[k] * 1e3:.1f} ms, {self.n_refreshed} IMU factors refreshed, "
                  f"{self.n_restarts} restarts")

    def _chain_flush(self) -> None:
        """The keyframe steps since the last read-out into the square-root chain, in one run and two keyframes per
        chain step (their factors linearised where ISAM2 holds them: nothing relinearises, so each variable as it
        entered; one pass over ten keyframes runs at half the cost of ten passes between ISAM2 updates, and a QR
        of two keyframes' rows costs less than two). Later steps reach the newest keyframe's variables and,
        through the gravity tie, the pose and gravity variable of the one before; the rest is eliminated. A
        problem that turns out not to be a chain falls back to the window's elimination for every later block."""
        pending, self._chain_pending = self._chain_pending, []
        for first in range(0, len(pending), CHAIN_STEP_KEYFRAMES):
            steps = pending[first:first + CHAIN_STEP_KEYFRAMES]
            graph = gtsam.NonlinearFactorGraph()
            lin = gtsam.Values()
            for _, step_graph, values in steps:
                graph.push_back(step_graph)
                lin.insert(values)
            for earlier in self._chain_values:
                lin.insert(earlier)
            self._chain_values = (self._chain_values + [values for _, _, values in steps])[-2:]
            k = steps[-1][0]
            keep = set(keyframe_keys(k, self.online.has_clock))
            if k > 0:
                keep.update((X(k - 1), G(k - 1)))
            try:
                self.chain.add(graph.linearize(lin), lin.dims(), keep)
            except ChainBroken:
                self.chain = None
                return

    def _chain_block_marginals(self, block: list[int]) -> tuple[np.ndarray, np.ndarray] | None:
        """Pose (n,6,6) and velocity (n,3,3) marginals of keyframes ``block`` from the square-root chain; None (and
        no chain from here on) where its frontier turns out undetermined."""
        try:
            cov = self.chain.covariances([X(j) for j in block] + [V(j) for j in block])
        except ChainBroken:
            self.chain = None
            return None
        return np.array([cov[X(j)] for j in block]), np.array([cov[V(j)] for j in block])

    def _read_out(self, k: int) -> None:
        """Keyframe k's estimate into ``online`` (and the live logger); a fixed-lag block read-out when due."""
        pb, online, backend = self.problem, self.online, self.backend
        r_predicted = online.path.r[k].copy()
        lag_keys = self.lag_keys
        read_out = lag_keys is not None and k >= lag_keys and (k - lag_keys) % LAG_BLOCK == LAG_BLOCK - 1
        window = backend.window_estimate() if read_out else None  # the fixed-lag window is small
        if window is not None:
            read_keyframes(window, online, [k])
        else:
            read_latest_keyframe(backend.solver, online, k)
        correction = online.path.r[k] - r_predicted
        if math.sqrt(correction @ correction) > self.correction_check_m:
            self.refresh_due = True  # a large correction (GPS back after an outage): re-check gravity soon
        if self.live is not None:
            self.live.log_state(float(pb.t_key[k]), online.path.r[k], online.path.v[k],
                                rotmat_to_quat(online.path.rot[k]), n_gnss_used=len(self.gnss_by_key[k]))
        if read_out:
            # the block is the oldest of the window: its marginals from the square-root chain along the keyframes
            # (fgnav.smoother.chain_marginals), else from an elimination of the window ending on it
            # (fgnav.smoother.window_marginals: 10 ms, against 16 ms for ISAM2's queries down the tree)
            t_marg = time.perf_counter()
            block = list(range(k - lag_keys - LAG_BLOCK + 1, k - lag_keys + 1))
            if self.chain is not None:
                self._chain_flush()
            marginals = self._chain_block_marginals(block) if self.chain is not None else None
            if marginals is None:
                marginals = oldest_block_marginals(backend.tree, block)
            self.time_block_marginals_s += time.perf_counter() - t_marg
            for i, j in enumerate(block):
                self.lag_rows[j] = (keyframe_row(window, j, online.has_clock), marginals[0][i], marginals[1][i])

    # ---- gravity refresh ------------------------------------------------------------------------
    def _current_state(self, values: gtsam.Values, lo: int, k: int) -> State:
        """``online`` with keyframes lo..k-1 (those present in ``values``) read from ``values``."""
        cur = self.online.copy()
        cur.gravity = None
        read_keyframes(values, cur, [i for i in range(lo, k) if values.exists(X(i))], self.problem.zero_values())
        return cur

    def _rebuild(self, cur: State, intervals: np.ndarray) -> gtsam.NonlinearFactorGraph:
        """New IMU factors of ``intervals`` with gravity along ``cur``."""
        graph = gtsam.NonlinearFactorGraph()
        for i in intervals:
            graph.add(self.problem.interval_imu_factor(cur, int(i)))
            self.imu_r_used[i] = cur.path.r[i : i + 2]
        self.n_refreshed += len(intervals)
        return graph

    def _moved(self, cur: State, lo: int, hi: int, limit: float) -> np.ndarray:
        """Intervals lo..hi-1 whose end points moved more than ``limit`` since their IMU factor was built."""
        m0 = np.linalg.norm(cur.path.r[lo:hi] - self.imu_r_used[lo:hi, 0], axis=1)
        m1 = np.linalg.norm(cur.path.r[lo + 1 : hi + 1] - self.imu_r_used[lo:hi, 1], axis=1)
        return lo + np.flatnonzero(np.maximum(m0, m1) > limit)

    def refresh(self, k: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> tuple[bool, list, list]:
        """Rebuild the IMU factors (of the last REFRESH_WINDOW intervals; all at the last keyframe) whose path
        moved more than ``running_rebuild_m``, before keyframe k's update (``graph``, ``values``: its new
        factors and variables). iSAM2 restarts with them; the fixed-lag smoother swaps them in this update.
        Returns (restarted, rebuilt intervals, factor indices to remove)."""
        self.refresh_due = False
        self.last_refresh = k
        if np.isinf(self.running_rebuild_m):
            return False, [], []  # nothing moves farther than that
        current = self.backend.estimate()
        lo = 0 if k == self.n_key - 1 else max(0, k - REFRESH_WINDOW)
        cur = self._current_state(current, lo, k)
        cand = self._moved(cur, lo, k - 1, self.running_rebuild_m)
        cand = cand[self.imu_index[cand] >= 0]
        if not self.backend.can_restart:
            cand = np.array([i for i in cand if current.exists(X(i)) and current.exists(X(i + 1))], dtype=int)
        refresh_graph = self._rebuild(cur, cand)
        rebuilt = [int(i) for i in cand]
        remove = [int(self.imu_index[i]) for i in cand]
        if rebuilt and self.backend.can_restart:
            # ISAM2: re-eliminating from scratch (balanced tree, 0.05 s per 1000 keyframes) is two orders of
            # magnitude faster than removing hundreds of factors from a chain's path-shaped Bayes tree
            self.imu_index[:] = self.backend.restart(refresh_graph, rebuilt, remove, graph, current, values,
                                                     self.imu_index)
            self.imu_index[k - 1] = self.backend.restart_step_index
            self.n_restarts += 1
            return True, rebuilt, remove
        for i in range(refresh_graph.size()):
            graph.add(refresh_graph.at(i))
        return False, rebuilt, remove

    def finish(self) -> None:
        """End of the run. iSAM2 (the batch solver's outer iteration): rebuild the IMU factors whose path
        moved by more than ``imu_rebuild_m`` (1 m without gravity variables) and relinearise everything at
        the current estimate by a Gauss-Newton step of the whole run (:class:`SolvedBackend`, what an ISAM2
        restart would do: the same QR elimination); repeated (at most ``FINISH_MAX_RESTARTS`` times) while a restart
        moved a keyframe by more than ``FINISH_RELINEARISE_M``; the GNSS factors of keyframes that moved more
        than ``FINAL_GNSS_REBUILD_M`` since they were built are rebuilt too. One Gauss-Newton step from a cold start's
        linearisation point (10 km, 10 deg at keyframe 0, where the pose prior and the pseudoranges were
        linearised) leaves metres. Fixed lag: one more iteration."""
        if self.lag_s is not None:
            self.backend.extra_iteration()
            return
        self.final_pass()

    def final_pass(self) -> None:
        """iSAM2's end of the run (:meth:`finish`): Gauss-Newton steps of every factor from the current estimate
        (:class:`SolvedBackend`); the backend is the last step's afterwards."""
        opt = self.problem.options
        limit = opt.imu_rebuild_m if opt.gravity_variables else FINAL_REBUILD_NO_GRAVITY_VARIABLES_M
        for _ in range(FINISH_MAX_RESTARTS):
            current = self.backend.estimate()
            cur = self._current_state(current, 0, self.n_key)
            cand = self._moved(cur, 0, self.n_key - 1, limit)
            refresh_graph = self._rebuild(cur, cand)
            gnss_graph, gnss_remove = self._rebuild_gnss(cur)
            self.backend, self.imu_index[:] = SolvedBackend.from_factors(
                self.backend.factors(), refresh_graph, [int(i) for i in cand],
                [int(self.imu_index[i]) for i in cand] + gnss_remove, gnss_graph, current, self.imu_index)
            self.n_restarts += 1
            after = self._current_state(self.backend.estimate(), 0, self.n_key)
            self.finish_moves.append(float(np.max(np.linalg.norm(after.path.r - cur.path.r, axis=1))))
            if self.finish_moves[-1] <= FINISH_RELINEARISE_M:
                break

    def _rebuild_gnss(self, cur: State) -> tuple[gtsam.NonlinearFactorGraph, list[int]]:
        """The GNSS factors of the keyframes whose position in ``cur`` is more than ``FINAL_GNSS_REBUILD_M`` from
        where they were built (light time and rate line of sight), rebuilt on ``cur``, and the ISAM2 indices of
        the old ones. Only a cold start's first keyframes get here: their factors were built on the INS guess
        (10 km: a line-of-sight error of 5e-4 rad, metres per second of rate)."""
        graph = gtsam.NonlinearFactorGraph()
        if self.problem.gnss is None:
            return graph, []
        moved = np.linalg.norm(cur.path.r - self.gnss_r_built, axis=1) > FINAL_GNSS_REBUILD_M  # NaN: no GNSS
        ks = set(np.flatnonzero(moved).tolist())
        if not ks:
            return graph, []
        old = self.backend.factors()
        remove = []
        for i in range(old.size()):
            if not old.exists(i):
                continue
            f = old.at(i)
            keys = list(f.keys())
            if isinstance(f, gtsam.PseudorangeFactorArm):
                k = gtsam.Symbol(keys[0]).index()
            elif isinstance(f, gtsam.LinearContainerFactor) and len(keys) == 2 and {
                    gtsam.Symbol(key).chr() for key in keys} == {ord("v"), ord("d")}:
                k = gtsam.Symbol(keys[0]).index()  # a rate factor: on (v_k, d_k) alone
            else:
                continue
            if k in ks:
                remove.append(i)
        rows = np.concatenate([self.gnss_by_key[k] for k in sorted(ks)])
        for f in self.problem.gnss_factors(cur, None, rows)[0]:
            graph.add(f)
        idx = sorted(ks)
        self.gnss_r_built[idx] = cur.path.r[idx]
        self.n_gnss_rebuilt += len(idx)
        return graph, remove

    def run(self) -> IncrementalSmoother:
        """Every keyframe in order, then :meth:`finish`."""
        for k in range(self.n_key):
            self.step(k)
        self.finish()
        return self


def _latency_attrs(latency: np.ndarray) -> dict:
    ms = latency * 1e3
    return {"latency_median_ms": float(np.median(ms)), "latency_p99_ms": float(np.percentile(ms, 99)),
            "latency_max_ms": float(np.max(ms)), "latency_total_s": float(np.sum(latency))}


def _problem(log_or_path, options: SmootherOptions | None, stream_window_s: float = 0.0) -> Problem:
    if isinstance(log_or_path, Problem):
        return log_or_path
    return load_problem(log_or_path, options, stream_window_s)


def final_pass_and_marginals(sm: IncrementalSmoother) -> tuple[np.ndarray, np.ndarray] | None:
    """iSAM2's final pass (:meth:`IncrementalSmoother.final_pass`) and the pose and velocity marginals of every
    keyframe from its last QR elimination (None without covariance). Run it on the deep stack
    (:func:`fgnav.smoother.deep_stack.call_with_deep_stack`): the pass re-eliminates the whole run, and its Bayes
    tree is released here too."""
    sm.final_pass()
    sm.final_pass_done_at = time.perf_counter()
    if not sm.problem.options.covariance:
        sm.backend.bayes_tree = None
        return None
    # linearised at the estimate before the last step, which moved the keyframes by finish_moves[-1] (below
    # FINISH_RELINEARISE_M; a change of the linearisation point by 2 m changes a sigma by ~1e-5 of itself,
    # tests/test_incremental_pair.py)
    return sm.backend.keyframe_marginals(np.arange(sm.n_key))


def isam2_estimates(sm: IncrementalSmoother, marginals, isam2: Isam2Options, time_updates_s: float,
                    time_marginals_s: float, extra_attrs: dict | None = None) -> dict[str, Estimate]:
    """{"isam2": final smoothed, "isam2-online": online} estimates of a run that ended with
    :func:`final_pass_and_marginals` (``marginals`` its result); the caller sets their ``wall_time_s``."""
    problem = sm.problem
    final = sm.online.copy()
    read_keyframes(sm.backend.estimate(), final, np.arange(sm.n_key), sm.problem.zero_values())
    monitor = measurement_monitor(problem, final)
    cov = None
    if marginals is not None:
        cov_pose, cov_vel = marginals
        cov = covariance_blocks(final.path.rot, cov_pose, cov_vel)
        monitor.update(covariance_health(cov_pose))
    attrs = dict(_latency_attrs(sm.latency), keyframe_interval_s=problem.options.keyframe_interval_s,
                 imu_factors_refreshed=sm.n_refreshed, isam2_restarts=sm.n_restarts,
                 finish_max_position_change_m=np.asarray(sm.finish_moves),
                 gnss_epochs_rebuilt=sm.n_gnss_rebuilt,
                 time_updates_s=time_updates_s, time_marginals_s=time_marginals_s,
                 factorization="QR", **star_attrs(problem), **(extra_attrs or {}))
    if isam2.reject_sigma > 0:
        attrs["gnss_rows_gated"] = sm.n_screen_rejected
    final_est = make_estimate(problem, final, "isam2", cov, attrs=attrs, monitor=monitor)
    mon_online = measurement_monitor(problem, sm.online)
    online_cov = None
    if isam2.online_covariance:
        mon_online.update(covariance_health(np.nan_to_num(sm.online_cov_pose, nan=0.0)))
        online_cov = sm.online_cov
    online_est = make_estimate(problem, sm.online, "isam2-online", online_cov, attrs=dict(attrs), monitor=mon_online)
    return {"isam2": final_est, "isam2-online": online_est}


def run_isam2(log_or_path, options: SmootherOptions | None = None, isam2: Isam2Options | None = None, *,
              progress: bool = False, live=None) -> dict[str, Estimate]:
    """iSAM2 over a run log: {"isam2": final smoothed, "isam2-online": online} estimates.

    One ISAM2 update per keyframe (QR, threshold map); per-update latency median/p99/max in the attrs."""
    try:
        isam2 = Isam2Options() if isam2 is None else isam2
        t_start = time.perf_counter()
        problem = _problem(log_or_path, options)
        sm = IncrementalSmoother(problem, None, isam2.refresh_every, isam2.running_rebuild_m,
                                 isam2.correction_check_m, isam2.online_covariance, live=live,
                                 progress=progress, reject_sigma=isam2.reject_sigma,
                                 online_window_s=isam2.online_window_s)

        def run_all():
            for k in range(sm.n_key):
                sm.step(k)
            return final_pass_and_marginals(sm)

        marginals = call_with_deep_stack(sm.n_key, run_all)
        t_loop, t_marginals = sm.final_pass_done_at, time.perf_counter()
        out = isam2_estimates(sm, marginals, isam2, t_loop - t_start, t_marginals - t_loop)
        for est in out.values():
            est.wall_time_s = time.perf_counter() - t_start
        return out
    finally:
        if live is not None:
            live.close()


def fixedlag_estimate(sm: IncrementalSmoother, fixedlag: FixedLagOptions, wall_s: float,
                      extra_attrs: dict | None = None) -> Estimate:
    """The ``fixedlag`` estimate of a finished fixed-lag run: the read-out blocks, and the last window from the
    window's final solution."""
    problem, n_key = sm.problem, sm.n_key
    out = sm.online.copy()
    cov_pose = np.full((n_key, 6, 6), np.nan)
    cov_vel = np.full((n_key, 3, 3), np.nan)
    values = sm.backend.window_estimate()
    for k in range(n_key):
        if k in sm.lag_rows:
            row, cov_pose[k], cov_vel[k] = sm.lag_rows.pop(k)
            write_row(out, k, row)
        else:
            read_keyframes(values, out, [k])
            cov_pose[k] = sm.backend.marginal(X(k))
            cov_vel[k] = sm.backend.marginal(V(k))
    cov = covariance_blocks(out.path.rot, cov_pose, cov_vel)
    monitor = measurement_monitor(problem, out)
    monitor.update(covariance_health(cov_pose))
    attrs = dict(_latency_attrs(sm.latency), lag_s=float(fixedlag.lag_s),
                 keyframe_interval_s=problem.options.keyframe_interval_s, imu_factors_refreshed=sm.n_refreshed,
                 **star_attrs(problem), **(extra_attrs or {}))
    if fixedlag.reject_sigma > 0:
        attrs["gnss_rows_gated"] = sm.n_screen_rejected
    return make_estimate(problem, out, "fixedlag", cov, wall_s, attrs, monitor)


def run_fixedlag(log_or_path, options: SmootherOptions | None = None, fixedlag: FixedLagOptions | None = None, *,
                 progress: bool = False, live=None) -> dict[str, Estimate]:
    """GTSAM IncrementalFixedLagSmoother over a run log: {"fixedlag": Estimate}.

    Keyframes are read out (estimate and marginal covariance) in blocks of ``LAG_BLOCK``, when the block's
    newest keyframe has ``lag_s`` seconds of later data, so each has lag_s to lag_s + (LAG_BLOCK - 1)
    intervals of later data; the last window comes from the final solution. Per-update latency is that of
    one keyframe step (factors, update, read-out); every LAG_BLOCK-th step also marginalises a block.
    ``marginalise=False`` keeps every keyframe in the window (the exact reference of the same read-out)."""
    try:
        fixedlag = FixedLagOptions() if fixedlag is None else fixedlag
        t_start = time.perf_counter()
        problem = _problem(log_or_path, options, fixedlag.stream_window_s)
        sm = IncrementalSmoother(problem, fixedlag.lag_s, fixedlag.refresh_every, fixedlag.running_rebuild_m,
                                 fixedlag.correction_check_m, online_covariance=False,
                                 marginalise=fixedlag.marginalise, live=live, progress=progress,
                                 reject_sigma=fixedlag.reject_sigma).run()
        est = fixedlag_estimate(sm, fixedlag, 0.0)
        est.wall_time_s = time.perf_counter() - t_start
        return {"fixedlag": est}
    finally:
        if live is not None:
            live.close()
