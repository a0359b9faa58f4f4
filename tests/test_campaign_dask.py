"""Campaigns on real dask.distributed clusters: a scheduler and two workers started on loopback (one of them
killed mid-campaign), a local cluster interrupted and resumed, failing runs recorded and retried, the
error budget adding up, and the command line."""

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scenario_cuts import cut_scenario

from fgnav.campaign.engine import CampaignInterrupted, finished_runs, run_campaign
from fgnav.campaign.run import read_run_file
from fgnav.campaign.statistics import load_campaign_runs
from fgnav.cli import main

CAMPAIGN = """
[campaign]
seed = 77
grid_s = 5.0
[[campaign.dispersion]]
key = "imu.gyro_bias_sigma_deg_per_h"
factor = [0.5, 1.5]
[[campaign.dispersion]]
key = "outage[0].start_s"
uniform = [25.0, 35.0]
"""


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("campaign")
    path = cut_scenario(folder, "lu2011_outage", 60.0, outages=[(30.0, 45.0)])
    path.write_text(path.read_text() + CAMPAIGN)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def test_scheduler_and_two_workers_on_loopback_survive_a_killed_worker(scenario, tmp_path):
    """20 runs on `dask scheduler` + two `dask worker` processes; one worker (with its nanny) is killed after
    the fifth run is written: the other finishes the campaign, every run is on disk once."""
    from dask.distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                     "--no-dashboard"], tmp_path / "scheduler.log")]
    try:
        for k in range(2):
            procs.append(_start(["distributed.cli.dask_worker", address, "--nworkers", "1", "--nthreads", "1",
                                 "--no-dashboard", "--name", f"w{k}"], tmp_path / f"worker{k}.log"))
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
        killed = []

        def kill_one(name: str) -> None:
            if len(finished_runs(tmp_path / "out")) >= 5 and not killed:  # two may land between calls
                _stop(procs[1])
                killed.append(name)

        outcome = run_campaign(scenario, tmp_path / "out", 20, ["ekf"], scheduler=address, progress=False,
                               on_written=kill_one)
        assert killed and outcome.workers == 2
    finally:
        for proc in procs:
            _stop(proc)
    assert sorted(outcome.computed) == list(range(20)) and not outcome.failed
    assert finished_runs(tmp_path / "out") == {f"run_{i:05d}" for i in range(20)}
    runs = load_campaign_runs(tmp_path / "out")
    assert [r["attrs"]["index"] for r in runs] == list(range(20))
    assert len({r["attrs"]["sim_seed"] for r in runs}) == 20
    assert len({r["attrs"]["pid"] for r in runs}) >= 2  # both workers took part


def test_interrupted_campaign_resumes_without_recomputing(scenario, tmp_path):
    """Ctrl-C after three runs are written; the same call resumes: the three are not recomputed, none is lost,
    and every run equals that of an uninterrupted campaign."""
    stop_after = 3

    def interrupt(name: str) -> None:
        if len(finished_runs(tmp_path / "cut")) >= stop_after:
            raise KeyboardInterrupt

    with pytest.raises(CampaignInterrupted):
        run_campaign(scenario, tmp_path / "cut", 8, ["ekf"], workers=2, progress=False, on_written=interrupt)
    first = sorted(finished_runs(tmp_path / "cut"))
    assert len(first) == stop_after
    stamps = {n: (tmp_path / "cut" / "runs" / f"{n}.h5").stat().st_mtime_ns for n in first}
    resumed = run_campaign(scenario, tmp_path / "cut", 8, ["ekf"], workers=2, progress=False)
    assert sorted(resumed.skipped) == first
    assert len(resumed.computed) == 8 - stop_after
    assert not set(resumed.computed) & {int(n[4:]) for n in first}
    assert {n: (tmp_path / "cut" / "runs" / f"{n}.h5").stat().st_mtime_ns for n in first} == stamps
    whole = run_campaign(scenario, tmp_path / "whole", 8, ["ekf"], workers=2, progress=False)
    assert sorted(whole.computed) == list(range(8))
    for i in range(8):
        a = read_run_file(tmp_path / "cut" / "runs" / f"run_{i:05d}.h5")
        b = read_run_file(tmp_path / "whole" / "runs" / f"run_{i:05d}.h5")
        assert a["attrs"]["sim_seed"] == b["attrs"]["sim_seed"] and a["attrs"]["draws"] == b["attrs"]["draws"]
        for name, series in a["methods"]["ekf"]["series"].items():
            np.testing.assert_array_equal(series, b["methods"]["ekf"]["series"][name], err_msg=name)
    # a resume with other methods would mix two campaigns in one folder: refused
    from fgnav.errors import FgnavInputError

    with pytest.raises(FgnavInputError, match="methods"):
        run_campaign(scenario, tmp_path / "cut", 8, ["ekf-rts"], workers=1, progress=False)


def _flaky(counter_dir: str):
    """An execute_run that raises on run 1's first attempt and on every attempt of run 2 (attempts counted in
    files, since the task may be serialised)."""
    from fgnav.campaign.run import execute_run

    def run(job):
        mark = Path(counter_dir) / f"{job.index}"
        n = int(mark.read_text()) + 1 if mark.exists() else 1
        mark.write_text(str(n))
        if job.index == 2 or (job.index == 1 and n == 1):
            raise RuntimeError(f"injected failure of run {job.index}, attempt {n}")
        return execute_run(job)

    return run


def test_failed_runs_are_recorded_and_retried_once(scenario, tmp_path, monkeypatch):
    from dask.distributed import LocalCluster

    import fgnav.campaign.run as run_module

    (tmp_path / "count").mkdir()
    monkeypatch.setattr(run_module, "execute_run", _flaky(str(tmp_path / "count")))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster:
        outcome = run_campaign(scenario, tmp_path / "out", 4, ["ekf"], scheduler=cluster.scheduler_address,
                               progress=False)
    assert sorted(outcome.computed) == [0, 1, 3]
    assert list(outcome.failed) == ["run_00002"] and "injected failure of run 2" in outcome.failed["run_00002"]
    text1 = (tmp_path / "out" / "failures" / "run_00001.txt").read_text()
    assert "attempt 1 of 2" in text1 and "RuntimeError: injected failure of run 1, attempt 1" in text1
    assert "Traceback" in text1
    text2 = (tmp_path / "out" / "failures" / "run_00002.txt").read_text()
    assert "attempt 1 of 2" in text2 and "attempt 2 of 2" in text2
    assert (tmp_path / "count" / "2").read_text() == "2"


def test_error_budget_sources_add_up(scenario, tmp_path):
    """Each source alone, all and none, two runs: the single-source errors add up to the all-sources error
    (the EKF is nearly linear in them), and each source shows where physics puts it."""
    from fgnav.campaign.report import write_campaign_report

    run_campaign(scenario, tmp_path / "b", 2, ["ekf"], workers=2, budget=True, progress=False)
    budget = write_campaign_report(tmp_path / "b")["budget"]
    assert budget["cases"] == {c: 2 for c in budget["cases"]} and len(budget["cases"]) == 12
    ekf = budget["methods"]["ekf"]
    for block, residual in ekf["superposition_residual"].items():
        assert residual < 0.01, (block, residual)
    table = ekf["all"]
    share = {fig: table[fig]["share_of_all"] for fig in table}
    assert max(share["pos_m"], key=share["pos_m"].get) in ("pseudorange_noise", "initial_error")
    assert share["att_rad"]["star_noise"] > 0.3
    assert share["vel_mps"]["accel_bias"] > share["vel_mps"]["gyro_noise"]
    for fig in table:
        assert table[fig]["none_rms"] < 0.1 * table[fig]["all_rms"]
    # the estimators saw the nominal sensor specs in every case
    runs = {r["attrs"]["case"]: r for r in load_campaign_runs(tmp_path / "b") if r["attrs"]["index"] == 0}
    assert runs["none"]["methods"]["ekf"]["series"]["sig_pos"][-1, 0] == pytest.approx(
        runs["all"]["methods"]["ekf"]["series"]["sig_pos"][-1, 0], rel=1e-6)


def test_command_line_campaign_and_report(scenario, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["campaign", str(scenario), "--runs", "2", "--methods", "ekf", "--workers", "1", "-q",
                 "-o", str(out)]) == 0
    assert "ekf: ANEES pos" in capsys.readouterr().out
    assert (out / "report.html").stat().st_size > 10_000 and (out / "summary.json").is_file()
    assert main(["campaign-report", str(out)]) == 0
    assert main(["campaign", str(scenario), "--runs", "0", "-o", str(out)]) == 2
    assert main(["campaign", str(scenario), "--runs", "2", "--methods", "ekff", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--runs 0" in err and "'ekff'" in err
    assert main(["campaign", str(scenario), "--runs", "2", "--methods", "ekf", "-q", "-o", str(out)]) == 0
    assert "0 runs computed, 2 already there" in capsys.readouterr().out
