"""iSAM2 and the fixed-lag smoother from one pass, against the two runs apart."""

from pathlib import Path

import numpy as np
import pytest

from fgnav.runlog import read_runlog
from fgnav.smoother.incremental import run_fixedlag, run_isam2
from fgnav.smoother.incremental_pair import run_isam2_and_fixedlag, shares_pass
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions


@pytest.fixture(scope="module")
def run_log(outage_cut_300s) -> Path:
    """300 s of the paper's outage scenario with a 60 s outage (the 70 s window spans it)."""
    return outage_cut_300s


@pytest.fixture(scope="module")
def both(run_log):
    """(the shared pass, the two runs apart) on the same run log."""
    log = read_runlog(run_log)
    apart = run_isam2(log)
    apart.update(run_fixedlag(log))
    return run_isam2_and_fixedlag(read_runlog(run_log)), apart


def _max_norm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.nanmax(np.linalg.norm(a - b, axis=1)))


@pytest.mark.parametrize(("method", "tol_m", "sigma_rtol"),
                         [("fixedlag", 1e-6, 1e-6), ("isam2-online", 1e-6, 1e-6), ("isam2", 1e-4, 1e-4)])
def test_shared_pass_gives_the_estimates_of_the_runs_apart(both, method, tol_m, sigma_rtol):
    """The fixed-lag read-outs and iSAM2's online estimates to round-off (exact marginalisation of one linear
    problem, whatever the window), sigmas to 1e-6 of themselves. iSAM2's final estimate to the convergence of its
    final Gauss-Newton steps: they start from the estimates leaving a 70 s window instead of a 10 s one, here
    2.1 m and 3.7 m from the solution, so the shared pass stops after one step (below FINISH_RELINEARISE_M) and
    the run alone takes a second (5e-5 m); position 2e-5 m apart, sigmas 1e-5 of themselves (the marginals are
    linearised before the last step)."""
    shared, apart = both
    a, b = shared[method], apart[method]
    assert a.attrs["shared_pass"] == "isam2+fixedlag" and "shared_pass" not in b.attrs
    dr, dv = _max_norm(a.r_eci, b.r_eci), _max_norm(a.v_eci, b.v_eci)
    moves = a.attrs.get("finish_max_position_change_m"), b.attrs.get("finish_max_position_change_m")
    print(f"{method}: position {dr:.1e} m, velocity {dv:.1e} m/s; final steps moved {moves[0]} and {moves[1]} m")
    assert dr < tol_m and dv < tol_m / 10
    np.testing.assert_allclose(a.sigma_r, b.sigma_r, rtol=sigma_rtol)
    np.testing.assert_allclose(a.sigma_v, b.sigma_v, rtol=sigma_rtol)


def test_each_estimate_is_timed_without_the_others_work(both):
    """The fixed-lag estimate's time leaves out the online covariances, iSAM2's the read-out block marginals:
    each is below the shared pass plus its own ending, and above the pass less the other's work."""
    shared, _ = both
    pass_s = shared["fixedlag"].attrs["time_shared_pass_s"]
    for method in ("fixedlag", "isam2"):
        wall = shared[method].wall_time_s
        assert 0.3 * pass_s < wall < pass_s + 5.0, method
    assert shared["isam2"].wall_time_s == shared["isam2-online"].wall_time_s


def test_shares_pass_only_where_nothing_relinearises():
    base = SmootherOptions(), Isam2Options(), FixedLagOptions()
    assert shares_pass(*base)
    assert not shares_pass(SmootherOptions(robust="huber"), Isam2Options(), FixedLagOptions())
    assert not shares_pass(SmootherOptions(star_robust="cauchy"), Isam2Options(), FixedLagOptions())
    assert not shares_pass(SmootherOptions(gravity_variables=False), Isam2Options(), FixedLagOptions())
    assert not shares_pass(SmootherOptions(), Isam2Options(online_window_s=0.0), FixedLagOptions())
    assert not shares_pass(SmootherOptions(), Isam2Options(reject_sigma=4.0), FixedLagOptions())
    assert not shares_pass(SmootherOptions(), Isam2Options(), FixedLagOptions(marginalise=False))
    assert not shares_pass(SmootherOptions(), Isam2Options(running_rebuild_m=10.0), FixedLagOptions())
    assert shares_pass(SmootherOptions(), Isam2Options(reject_sigma=4.0), FixedLagOptions(reject_sigma=4.0))


def test_options_that_relinearise_run_the_two_apart(run_log):
    """With a robust loss the two smoothers run one after the other (the same estimates as each alone)."""
    options = SmootherOptions(robust="huber")
    out = run_isam2_and_fixedlag(run_log, options)
    assert set(out) == {"isam2", "isam2-online", "fixedlag"}
    assert all("shared_pass" not in est.attrs for est in out.values())
    alone = run_fixedlag(run_log, options)["fixedlag"]
    np.testing.assert_array_equal(out["fixedlag"].r_eci, alone.r_eci)
