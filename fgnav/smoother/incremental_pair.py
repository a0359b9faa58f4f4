"""iSAM2 and the fixed-lag smoother from one pass over the keyframes, when nothing relinearises while running.

Both smoothers add the same factors at each keyframe: the prediction from the latest estimate, the IMU, process
and gravity tie factors, the pseudoranges and the star-tracker attitudes. Without relinearisation (no robust
loss) and with nothing rebuilt while running (gravity variables), both solve one fixed linear problem whose
old variables are marginalised exactly, so the newest keyframe's estimate and covariance do not depend on the
window: the fixed-lag smoother's window gives iSAM2's online estimate as well as its own read-outs, and the
factors it keeps with the estimates of the variables as they leave it are iSAM2's final pass
(:class:`fgnav.smoother.incremental.WindowedIsam2Backend` on the fixed-lag window). One pass then costs the
keyframe loop once instead of twice.

The estimates are those of the two runs apart: the fixed-lag estimate and iSAM2's online one to round-off; the
final iSAM2 estimate to the convergence of its final Gauss-Newton steps, which start from the estimates of
variables leaving the 70 s window instead of the 10 s one (``tests/test_incremental_pair.py``). Each estimate's
``wall_time_s`` is what its run alone would have cost: the shared pass less the other's own work in it (the
online covariances, the read-out block marginals), plus its own ending; ``time_shared_pass_s`` is the pass.
"""

from __future__ import annotations

import os
import time

import numpy as np

from fgnav.estimate import Estimate
from fgnav.smoother.deep_stack import call_with_deep_stack
from fgnav.smoother.incremental import (
    IncrementalSmoother,
    _problem,
    final_pass_and_marginals,
    fixedlag_estimate,
    isam2_estimates,
    run_fixedlag,
    run_isam2,
)
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions

__all__ = ["shares_pass", "run_isam2_and_fixedlag"]


def shares_pass(options: SmootherOptions, isam2: Isam2Options, fixedlag: FixedLagOptions) -> bool:
    """True when the two smoothers with these options can come from one pass: nothing relinearises (no robust
    loss) and nothing is rebuilt while running (gravity variables, no running rebuild distance), iSAM2 runs on a
    window, the fixed-lag smoother marginalises, and both gate GNSS rows alike."""
    running = [isam2.running_rebuild_m, fixedlag.running_rebuild_m]
    return (options.robust is None and options.star_robust is None and options.gravity_variables
            and all(r is None or np.isinf(r) for r in running) and isam2.online_window_s > 0
            and fixedlag.marginalise and isam2.reject_sigma == fixedlag.reject_sigma)


def _streams(log_or_path, fixedlag: FixedLagOptions) -> bool:
    """True for a run-log file the fixed-lag smoother would read window by window (longer than its stream
    window): there it holds only the window in memory, which a shared pass keeping every factor would not."""
    if not isinstance(log_or_path, (str, os.PathLike)):
        return False  # a run log already read: nothing to stream
    from fgnav.runlog import log_span

    t0, t1 = log_span(log_or_path)
    return fixedlag.stream_window_s > 0 and t1 - t0 > fixedlag.stream_window_s


def run_isam2_and_fixedlag(log_or_path, options: SmootherOptions | None = None, isam2: Isam2Options | None = None,
                           fixedlag: FixedLagOptions | None = None, *,
                           progress: bool = False) -> dict[str, Estimate]:
    """{"isam2", "isam2-online", "fixedlag"} estimates of a run log: one shared pass when :func:`shares_pass`
    (and the log is not one the fixed-lag smoother streams), else the two runs one after the other."""
    options = SmootherOptions() if options is None else options
    isam2 = Isam2Options() if isam2 is None else isam2
    fixedlag = FixedLagOptions() if fixedlag is None else fixedlag
    if not shares_pass(options, isam2, fixedlag) or _streams(log_or_path, fixedlag):
        out = run_isam2(log_or_path, options, isam2, progress=progress)
        out.update(run_fixedlag(log_or_path, options, fixedlag, progress=progress))
        return out
    t_start = time.perf_counter()
    problem = _problem(log_or_path, options)
    sm = IncrementalSmoother(problem, fixedlag.lag_s, fixedlag.refresh_every, fixedlag.running_rebuild_m,
                             fixedlag.correction_check_m, online_covariance=isam2.online_covariance,
                             progress=progress, reject_sigma=fixedlag.reject_sigma, keep_factors=True)
    times: dict[str, float] = {}

    def run_all():
        for k in range(sm.n_key):
            sm.step(k)
        sm.finish()  # the fixed-lag smoother's last iteration on its window
        times["pass"] = time.perf_counter()
        lagged = fixedlag_estimate(sm, fixedlag, 0.0)
        times["fixedlag"] = time.perf_counter()
        return lagged, final_pass_and_marginals(sm)

    lagged, marginals = call_with_deep_stack(sm.n_key, run_all)
    t_marginals = time.perf_counter()
    t_pass, t_fixedlag = times["pass"], times["fixedlag"]
    shared = t_pass - t_start
    shared_attrs = {"shared_pass": "isam2+fixedlag", "time_shared_pass_s": shared}
    lagged.wall_time_s = shared - sm.time_online_covariance_s + (t_fixedlag - t_pass)
    lagged.attrs.update(shared_attrs)
    own_before = shared - sm.time_block_marginals_s  # the pass without the fixed-lag read-out marginals
    final_pass_s = sm.final_pass_done_at - t_fixedlag
    out = isam2_estimates(sm, marginals, isam2, own_before + final_pass_s, t_marginals - sm.final_pass_done_at,
                          shared_attrs)
    isam2_wall = own_before + (time.perf_counter() - t_fixedlag)
    for est in out.values():
        est.wall_time_s = isam2_wall
    out["fixedlag"] = lagged
    return out
