"""The oldest block's marginals of a fixed-lag window by one elimination ending on it, against ISAM2's queries."""

from pathlib import Path

import numpy as np
import pytest

from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.factors import V, X
from fgnav.smoother.incremental import LAG_BLOCK, IncrementalSmoother, _problem
from fgnav.smoother.window_marginals import oldest_block_marginals
from tests.scenario_cuts import cut_scenario

LAG_S = 30.0


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """200 s of the paper's outage scenario with a 40 s outage (the window holds outage and GNSS keyframes)."""
    tmp = tmp_path_factory.mktemp("windowmarg")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 200.0, [(60.0, 100.0)]), out)
    return out


@pytest.mark.parametrize("steps", [45, 75, 112, 150])
def test_oldest_block_marginals_are_isam2s(run_log, steps):
    """Before the first marginalisation (45 keyframes), with marginal factors of earlier blocks in the window, and
    at and after the outage: the same pose and velocity covariances to 1e-8 of their size."""
    sm = IncrementalSmoother(_problem(read_runlog(run_log), None), LAG_S, 500, None, None, False)
    for k in range(steps):
        sm.step(k)
    tree = sm.backend.tree
    held = sorted({int(key) & ((1 << 56) - 1) for key in tree.getLinearizationPoint().keys()})
    block = held[:LAG_BLOCK]
    pose, vel = oldest_block_marginals(tree, block)
    for i, j in enumerate(block):
        ref_pose, ref_vel = tree.marginalCovariance(X(j)), tree.marginalCovariance(V(j))
        np.testing.assert_allclose(pose[i], ref_pose, rtol=0, atol=1e-8 * np.abs(ref_pose).max())
        np.testing.assert_allclose(vel[i], ref_vel, rtol=0, atol=1e-8 * np.abs(ref_vel).max())
        assert np.all(np.linalg.eigvalsh(pose[i]) > 0)


def test_chain_read_outs_equal_the_window_elimination(run_log):
    """The fixed-lag run's block read-outs from the square-root chain (the default where nothing relinearises)
    against the same run read out by eliminating the window: the same covariances to 1e-8 of their size, the same
    estimates bit for bit, through the outage and the marginalised blocks."""
    runs = []
    for chain in (True, False):
        sm = IncrementalSmoother(_problem(read_runlog(run_log), None), LAG_S, 500, None, None, False)
        assert sm.chain is not None
        if not chain:
            sm.chain = None
        for k in range(sm.n_key):
            sm.step(k)
        if chain:
            assert sm.chain is not None  # held for the whole run
        runs.append(sm.lag_rows)
    assert runs[0].keys() == runs[1].keys() and len(runs[0]) > 10 * LAG_BLOCK
    for j, (row, pose, vel) in runs[1].items():
        row_c, pose_c, vel_c = runs[0][j]
        for a, b in zip(row_c, row, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(pose_c, pose, rtol=0, atol=1e-8 * np.abs(pose).max())
        np.testing.assert_allclose(vel_c, vel, rtol=0, atol=1e-8 * np.abs(vel).max())
