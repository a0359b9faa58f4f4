"""One campaign run (`fgnav.campaign.run.execute_run`): the estimator runs it plans."""

from pathlib import Path

import pytest
from scenario_cuts import cut_scenario

import fgnav.methods
from fgnav.campaign.run import RunJob, execute_run
from fgnav.navconfig import NavConfig


@pytest.fixture(scope="module")
def scenario_text(tmp_path_factory) -> str:
    folder: Path = tmp_path_factory.mktemp("campaign_run")
    return cut_scenario(folder, "lu2011_outage", 60.0, outages=[(30.0, 45.0)]).read_text()


@pytest.mark.parametrize(("config", "runs"), [
    (NavConfig(), ["isam2+fixedlag"]),
    (NavConfig().with_values("smoother", {"robust": "huber"}, "robust"), ["isam2", "fixedlag"]),
])
def test_a_run_shares_the_incremental_pass_where_the_options_allow(scenario_text, monkeypatch, config, runs):
    """As in fgnav compare: isam2 and fixedlag from one pass unless an option makes them relinearise."""
    seen = []
    real = fgnav.methods.run_estimates

    def recording(run, *args, **kwargs):
        seen.append(run)
        return real(run, *args, **kwargs)

    monkeypatch.setattr(fgnav.methods, "run_estimates", recording)
    job = RunJob(index=0, scenario_text=scenario_text, sim_seed=3, draws={}, methods=("isam2", "fixedlag"),
                 config=config, grid_s=5.0)
    out = execute_run(job)
    assert seen == runs
    assert set(out["methods"]) == {"isam2", "fixedlag"}
