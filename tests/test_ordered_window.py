"""The ordered fixed-lag window (fgnav.smoother.ordered_window) against GTSAM's IncrementalFixedLagSmoother."""

import re
from pathlib import Path

import gtsam
import numpy as np
import pytest

import fgnav.smoother.incremental as incremental
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file
from fgnav.smoother.factors import X
from fgnav.smoother.incremental import IncrementalSmoother, _problem, run_fixedlag
from fgnav.smoother.options import FixedLagOptions
from fgnav.smoother.ordered_window import OrderedFixedLag
from tests.scenario_cuts import cut_scenario

LAG_S = 30.0
INDEX_MASK = (1 << 56) - 1


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """200 s of the paper's outage scenario with a 40 s outage of GNSS and star tracker alike."""
    tmp = tmp_path_factory.mktemp("orderedwindow")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 200.0, [(60.0, 100.0)]), out)
    return out


def _fixedlag(run_log, monkeypatch, backend_class):
    """A fixed-lag run whose window is ``backend_class`` (the ordered window or GTSAM's smoother)."""
    with monkeypatch.context() as m:
        m.setattr(incremental, "OrderedFixedLag", backend_class)
        return run_fixedlag(_problem(read_runlog(run_log), None), fixedlag=FixedLagOptions(lag_s=LAG_S))["fixedlag"]


def test_estimates_and_marginals_are_gtsam_smoothers(run_log, monkeypatch):
    """The same run through both windows, through the outage, the marginalised blocks and the last window: the
    same estimates to round-off and the same covariances to 1e-8 of their size."""
    ordered = _fixedlag(run_log, monkeypatch, OrderedFixedLag)
    gtsam_smoother = _fixedlag(run_log, monkeypatch, incremental.FixedLagBackend)
    dr = np.linalg.norm(ordered.r_eci - gtsam_smoother.r_eci, axis=1).max()
    assert dr < 1e-6, f"positions differ by {dr:.1e} m"
    dv = np.linalg.norm(ordered.v_eci - gtsam_smoother.v_eci, axis=1).max()
    assert dv < 1e-9, f"velocities differ by {dv:.1e} m/s"
    dq = np.abs(np.abs(np.sum(ordered.q_ib * gtsam_smoother.q_ib, axis=1)) - 1.0).max()
    assert dq < 1e-12
    for name in ("sigma_r", "sigma_v", "sigma_att"):
        a, b = getattr(ordered, name), getattr(gtsam_smoother, name)
        rel = np.abs(a / b - 1.0).max()
        assert rel < 1e-8, f"{name} differs by {rel:.1e} of itself"


def _cliques(tree: gtsam.ISAM2) -> tuple[dict[str, list[int]], dict[str, list[str]]]:
    """The Bayes tree's cliques (id -> keyframe indices of its frontal variables) and children (id -> ids), from
    its graphviz text."""
    frontals, children = {}, {}
    for line in tree.dot().splitlines():
        node = re.match(r'\s*(\d+)\[label="([^"]*)"\]', line)
        edge = re.match(r"\s*(\d+)->(\d+)", line)
        if node:
            names = node.group(2).split(":")[0].split(",")
            frontals[node.group(1)] = [int(name.strip()[1:]) for name in names if name.strip()]
        elif edge:
            children.setdefault(edge.group(1), []).append(edge.group(2))
    return frontals, children


@pytest.mark.parametrize("steps", [25, 64, 90, 130])
def test_tree_stays_a_time_ordered_path(run_log, steps):
    """Before the first block leaves, around the outage and after blocks left: the Bayes tree is one path from the
    newest keyframe down, each clique's variables no newer than those above it, so the oldest block is always
    made of leaves; and an update re-eliminates only the top (new and reached variables: at most 24)."""
    sm = IncrementalSmoother(_problem(read_runlog(run_log), None), LAG_S, 500, None, None, False)
    assert isinstance(sm.backend, OrderedFixedLag)
    for k in range(steps):
        sm.step(k)
        if k > 3:
            assert sm.backend.last_result.getVariablesReeliminated() <= 24
    frontals, children = _cliques(sm.backend.tree)
    assert all(len(c) == 1 for c in children.values()), "the Bayes tree branches"
    roots = set(frontals) - {c for cs in children.values() for c in cs}
    assert len(roots) == 1
    clique, newest_above = roots.pop(), steps
    seen = 0
    while True:
        assert max(frontals[clique]) <= newest_above, "a clique holds a newer keyframe than one above it"
        newest_above = max(frontals[clique])
        seen += 1
        if clique not in children:
            break
        clique = children[clique][0]
    assert seen == len(frontals)


def test_refuses_what_its_order_cannot_hold(run_log):
    """A factor reaching a variable outside the groups, a factor removal, and an update without groups."""
    sm = IncrementalSmoother(_problem(read_runlog(run_log), None), LAG_S, 500, None, None, False)
    for k in range(20):
        sm.step(k)
    backend = sm.backend
    old_prior = gtsam.NonlinearFactorGraph()
    old_prior.add(gtsam.PriorFactorPose3(X(5), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0)))
    groups = sm._elimination_groups(19)
    with pytest.raises(ValueError, match="x5, outside the elimination groups"):
        backend.update(old_prior, gtsam.Values(), {}, [], groups)
    with pytest.raises(ValueError, match="removes no factors"):
        backend.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, [0], groups)
    with pytest.raises(ValueError, match="needs the elimination groups"):
        backend.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), {}, [])
