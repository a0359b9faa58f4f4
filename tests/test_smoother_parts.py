"""The smoother's parts on their own: keyframe association of off-grid rows, the State <-> Values round trip,
and a graph without GNSS carrying no receiver clock."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run

from fgnav.runlog import GnssLog
from fgnav.smoother.association import KeyframeGrid, associate_gnss
from fgnav.smoother.batch import build_graph
from fgnav.smoother.factors import B, C, D, X
from fgnav.smoother.graph import Problem
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.state import read_keyframes, state_values


def test_off_grid_gnss_rows_are_kept_and_marked_unused():
    """Rows 0.4 s and 2 ms from a keyframe go to the nearest keyframe and are not used; a row 0.5 ms from
    one is used at it; a non-finite pseudorange is not used; times before/after the grid clip to its ends."""
    grid = KeyframeGrid.over(np.arange(0.0, 10.01, 0.01), 1.0, "test")
    t = np.array([3.0, 3.4, 5.0005, 6.002, 7.0, -0.3, 12.0])
    rho = np.array([2e7, 2e7, 2e7, 2e7, np.nan, 2e7, 2e7])
    log, _, _ = make_run(duration_s=20.0, gps_outage=None)
    gnss = GnssLog(t=t, prn=np.arange(7), pseudorange=rho, pseudorange_rate=np.zeros(7), spec=log.gnss.spec)
    rows = associate_gnss(gnss, grid)
    assert rows.k.tolist() == [3, 3, 5, 6, 7, 0, 10]
    assert rows.used.tolist() == [True, False, True, False, False, False, False]
    with pytest.raises(ValueError):
        rows.k[0] = 1  # frozen arrays


@pytest.fixture(scope="module")
def problem():
    log, _, model = make_run(duration_s=30.0, gps_outage=None)
    return Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)


def test_state_values_round_trip(problem):
    """Every keyframe variable written to Values and read back into a state of zeros gives the same numbers; the
    Values made by retracting the zero point hold the same variables to the last bit."""
    state = problem.initial_state()
    values = state_values(state)
    retracted = state_values(state, problem.zero_values())
    assert retracted.size() == values.size()
    for k in range(len(problem.t_key)):
        np.testing.assert_array_equal(retracted.atConstantBias(B(k)).vector(), values.atConstantBias(B(k)).vector())
        assert retracted.atDouble(C(k)) == values.atDouble(C(k)) and retracted.atDouble(D(k)) == values.atDouble(D(k))
        np.testing.assert_array_equal(retracted.atPose3(X(k)).matrix(), values.atPose3(X(k)).matrix())
    back = state.copy()
    for arr in (back.path.r, back.path.v, back.path.rot, back.path.gyro_bias, back.path.accel_bias,
                back.clock_bias_s, back.clock_drift, back.gravity):
        arr[...] = 0.0
    n = len(problem.t_key)
    # every keyframe as arrays (with and without the zero point for the biases and clocks), and one at a time
    for ks, zero in ((range(n), problem.zero_values()), (range(n), None), (list(range(n - 1)) + [n - 1], None)):
        for arr in (back.path.r, back.path.v, back.path.rot, back.path.gyro_bias, back.path.accel_bias,
                    back.clock_bias_s, back.clock_drift, back.gravity):
            arr[...] = 0.0
        if zero is None and isinstance(ks, list):
            for k in ks:
                read_keyframes(values, back, [k])
        else:
            read_keyframes(values, back, ks, zero)
        for name in ("r", "v", "gyro_bias", "accel_bias"):
            np.testing.assert_array_equal(getattr(back.path, name), getattr(state.path, name), err_msg=name)
        np.testing.assert_allclose(back.path.rot, state.path.rot, atol=1e-15)
        np.testing.assert_array_equal(back.clock_bias_s, state.clock_bias_s)
        np.testing.assert_array_equal(back.clock_drift, state.clock_drift)
        np.testing.assert_array_equal(back.gravity, state.gravity)


def test_no_gnss_means_no_clock_in_the_graph():
    """Without /gnss no clock variable, prior or transition is in the graph (the clock would be unobservable)
    and the graph still solves to a finite error."""
    log, _, _ = make_run(duration_s=30.0, gps_outage=None)
    log.gnss = None
    pb = Problem(log, SmootherOptions(), gravity=GRAVITY)
    state = pb.initial_state()
    assert not state.has_clock
    values = state_values(state)
    graph, _ = build_graph(pb, state, values)
    keys = {k for i in range(graph.size()) for k in graph.at(i).keys()}
    assert not any(key in keys for k in range(len(pb.t_key)) for key in (C(k), D(k))), "clock keys in the graph"
    assert X(len(pb.t_key) - 1) in keys
    assert np.isfinite(graph.error(values))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    assert graph.error(result) <= graph.error(values)
