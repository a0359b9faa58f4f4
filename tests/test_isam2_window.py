"""iSAM2 with its updates on a bounded window (``Isam2Options.online_window_s``) against one ISAM2 over the whole run.

Without relinearisation both solve the same linear least-squares problem, and marginalising a linear problem's
oldest variables is exact: the online estimate and its marginal must agree to round-off. The final pass starts
from the variables' estimates as they left the window instead of the whole-run solution, and Gauss-Newton from
either point converges to the same smoothed result."""

from pathlib import Path

import gtsam
import numpy as np
import pytest

from fgnav.errors import FgnavInputError
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.incremental import (
    IncrementalSmoother,
    Isam2Backend,
    WindowedIsam2Backend,
    _problem,
    run_isam2,
)
from fgnav.smoother.options import Isam2Options, SmootherOptions
from tests.scenario_cuts import cut_scenario

WINDOW_S = 10.0


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """300 s of the paper's outage scenario with a 60 s outage: the lag estimates and the smoothed ones differ."""
    tmp = tmp_path_factory.mktemp("isam2window")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 300.0, [(120.0, 180.0)]), out)
    return out


@pytest.fixture(scope="module")
def both(run_log):
    log = read_runlog(run_log)
    whole = run_isam2(log, None, Isam2Options(online_window_s=0.0))
    windowed = run_isam2(log, None, Isam2Options(online_window_s=WINDOW_S))
    return whole, windowed


def _max_norm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(a - b, axis=1)))


def test_online_estimate_and_sigma_are_the_whole_run_ones(both):
    whole, windowed = both
    a, b = whole["isam2-online"], windowed["isam2-online"]
    print(f"online: position {_max_norm(a.r_eci, b.r_eci):.1e} m, velocity {_max_norm(a.v_eci, b.v_eci):.1e} m/s")
    assert _max_norm(a.r_eci, b.r_eci) < 1e-6
    assert _max_norm(a.v_eci, b.v_eci) < 1e-8
    np.testing.assert_allclose(b.sigma_r, a.sigma_r, rtol=1e-6)
    np.testing.assert_allclose(b.sigma_v, a.sigma_v, rtol=1e-6)


def test_final_smoothed_estimate_is_the_whole_run_one(both):
    whole, windowed = both
    a, b = whole["isam2"], windowed["isam2"]
    moves = np.asarray(b.attrs["finish_max_position_change_m"])
    print(f"final: position {_max_norm(a.r_eci, b.r_eci):.1e} m; final restarts moved {moves} m")
    # the outage makes the window's estimates metres from the smoothed ones: the final pass had work to do
    assert moves[0] > 1.0
    assert _max_norm(a.r_eci, b.r_eci) < 1e-4
    assert _max_norm(a.v_eci, b.v_eci) < 1e-6
    np.testing.assert_allclose(b.sigma_r, a.sigma_r, rtol=1e-4)


def _smoother(run_log, options: SmootherOptions | None, window_s: float) -> IncrementalSmoother:
    o = Isam2Options(online_window_s=window_s)
    return IncrementalSmoother(_problem(read_runlog(run_log), options), None, o.refresh_every, o.running_rebuild_m,
                               o.correction_check_m, o.online_covariance, online_window_s=window_s)


def test_window_holds_only_the_newest_keyframes(run_log):
    sm = _smoother(run_log, None, WINDOW_S)
    assert isinstance(sm.backend, WindowedIsam2Backend)
    n = sm.n_key // 2
    for k in range(n):
        sm.step(k)
    held = sm.backend.window.estimate()
    keyframes = {gtsam.Symbol(key).index() for key in held.keys() if gtsam.Symbol(key).chr() == ord("x")}
    interval = float(sm.problem.t_key[1] - sm.problem.t_key[0])
    print(f"after {n} keyframes the window holds {len(keyframes)} poses")
    assert len(keyframes) <= WINDOW_S / interval + 2 * 10 + 1  # the window plus at most two read-out blocks
    # every variable is either in the window or kept as it left it, once
    everything = sm.backend.estimate()
    assert everything.size() == held.size() + sm.backend.left.size()
    assert {gtsam.Symbol(key).index() for key in everything.keys() if gtsam.Symbol(key).chr() == ord("x")} == set(
        range(n))


def test_relinearising_or_rebuilding_runs_one_isam2_over_the_whole_run(run_log):
    assert isinstance(_smoother(run_log, SmootherOptions(robust="huber"), WINDOW_S).backend, Isam2Backend)
    assert isinstance(_smoother(run_log, SmootherOptions(gravity_variables=False), WINDOW_S).backend, Isam2Backend)
    assert isinstance(_smoother(run_log, None, 0.0).backend, Isam2Backend)


def test_a_negative_window_is_refused():
    with pytest.raises(FgnavInputError, match="online_window_s"):
        Isam2Options(online_window_s=-1.0)
