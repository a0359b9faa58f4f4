"""The incremental smoothers' IMU factors preintegrated in blocks along the initial guess (with gravity variables)
against the same smoothers preintegrating each interval along its own prediction (the path they took before)."""

from pathlib import Path

import numpy as np
import pytest

from fgnav.sim import simulate_to_file
from fgnav.smoother.incremental import PIM_BLOCK, run_fixedlag, run_isam2
from fgnav.smoother.options import FixedLagOptions, SmootherOptions
from tests.scenario_cuts import cut_scenario


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    """300 s of the paper's outage scenario with a 60 s outage (the guess and the estimate drift apart)."""
    tmp = tmp_path_factory.mktemp("blockpims")
    out = tmp / "run.h5"
    simulate_to_file(cut_scenario(tmp, "lu2011_outage", 300.0, [(120.0, 180.0)]), out)
    return out


def _positions(run, log: Path, rebuild_m: float | None, **kw) -> dict:
    opts = SmootherOptions() if rebuild_m is None else SmootherOptions(imu_rebuild_m=rebuild_m)
    return {k: e.r_eci for k, e in run(log, opts, **kw).items()}


@pytest.mark.parametrize("run, kw", [(run_isam2, {}), (run_fixedlag, {"fixedlag": FixedLagOptions(lag_s=30.0)})],
                         ids=["isam2", "fixedlag"])
def test_block_preintegration_matches_the_per_interval_path(run_log, run, kw):
    """``imu_rebuild_m`` = 0 keeps every interval on the per-interval path (the estimate is never within 0 m of
    the guess). The block path moves the smoothed and online positions by far less than a millimetre (second-order
    gravity-variation and bias-linearisation terms), against metres of error."""
    assert PIM_BLOCK < 300  # the run spans more than one block
    block = _positions(run, run_log, None, **kw)
    per_interval = _positions(run, run_log, 0.0, **kw)
    for name in block:
        diff = float(np.max(np.linalg.norm(block[name] - per_interval[name], axis=1)))
        print(name, f"block vs per-interval: {diff:.2e} m")
        assert 0.0 < diff < 1e-3, name
