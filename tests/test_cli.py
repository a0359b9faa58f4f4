"""The command line a user meets: version, option refusals, info, evaluate, regress, export, stage lines."""

import json

import h5py
import numpy as np
import pytest
from test_evaluate_metrics import make_estimate, make_runlog

from fgnav import __version__
from fgnav.cli import main
from fgnav.evaluate.metrics import evaluate_files


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A synthetic run log (GNSS out 0-200 s and 700-800 s) and two estimates with known errors."""
    tmp = tmp_path_factory.mktemp("cli")
    run = tmp / "run.h5"
    log = make_runlog(run, t_end=1200.0, truth_dt=0.5)
    ekf = tmp / "est_ekf.h5"
    batch = tmp / "est_batch.h5"
    make_estimate(ekf, log, dr=[2.0, 0, 0], dv=[0, 0, 0.01], dtheta=[0, 0, 1e-5], method="ekf")
    make_estimate(batch, log, dr=[0.5, 0, 0], dv=[0, 0, 0.005], dtheta=[0, 0, 5e-6], method="batch")
    return run, ekf, batch


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"fgnav {__version__}"


@pytest.mark.parametrize("argv, message", [
    (["--method", "batch", "--lag", "30"], "fgnav: error: --lag does not apply to method batch"),
    (["--method", "ekf", "--keyframe-interval", "2"], "fgnav: error: --keyframe-interval does not apply to method ekf"),
    (["--method", "fixedlag", "--lag", "-1"], "fgnav: error: --lag: [fixedlag].lag_s = -1.0: must be positive"),
])
def test_estimate_refuses_options_that_do_not_apply(files, tmp_path, capsys, argv, message):
    out = tmp_path / "x.h5"
    assert main(["estimate", str(files[0]), *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1, err
    assert not out.exists()


def test_estimate_refuses_a_config_with_a_typo_naming_file_section_key_and_suggestion(files, tmp_path, capsys):
    nav = tmp_path / "nav.toml"
    nav.write_text("[smoother]\nkeyframe_interval = 2.0\n")
    argv = ["estimate", str(files[0]), "--method", "batch", "--config", str(nav), "-o", str(tmp_path / "b.h5")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{nav}: unknown key [smoother].keyframe_interval = 2.0; did you mean 'keyframe_interval_s'?" in err


def test_evaluate_writes_the_metrics_of_existing_files(files, tmp_path, capsys):
    run, ekf, batch = files
    out = tmp_path / "metrics.json"
    assert main(["evaluate", str(run), str(ekf), str(batch), "-o", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["methods"]) == {"ekf", "batch"}
    np.testing.assert_allclose(doc["methods"]["ekf"]["all"]["pos_rms_m"], [2.0, 0, 0, 2.0], atol=1e-6)
    np.testing.assert_allclose(doc["methods"]["batch"]["signal"]["pos_max_m"][0], 0.5, atol=1e-6)
    direct = evaluate_files(run, batch)
    assert doc["methods"]["batch"]["outage"]["pos_rms_m"] == pytest.approx(direct["outage"]["pos_rms_m"])
    assert doc["windows"]["outages_s"][0][0] == 0.0
    assert main(["evaluate", str(run), str(ekf), str(ekf), "-o", str(out)]) == 2
    assert "a second estimate of method 'ekf'" in capsys.readouterr().err


def _metrics(tmp_path, files, name, ekf_error):
    run, _, batch = files
    log = make_runlog(tmp_path / f"{name}_run.h5", t_end=1200.0, truth_dt=0.5)
    ekf = tmp_path / f"{name}_ekf.h5"
    make_estimate(ekf, log, dr=[ekf_error, 0, 0], dv=[0, 0, 0.01], dtheta=[0, 0, 1e-5], method="ekf")
    out = tmp_path / f"{name}.json"
    assert main(["evaluate", str(run), str(ekf), str(batch), "-o", str(out)]) == 0
    return out


def test_regress_exits_1_naming_every_worse_figure_and_0_within_tolerance(files, tmp_path, capsys):
    base = _metrics(tmp_path, files, "base", 2.0)
    same = _metrics(tmp_path, files, "same", 2.05)  # 2.5 % worse error, 5 % worse NEES
    worse = _metrics(tmp_path, files, "worse", 3.0)  # 50 % worse
    capsys.readouterr()
    assert main(["regress", str(same), "--baseline", str(base), "--tolerance", "10%"]) == 0
    assert " 0 of " in capsys.readouterr().out
    assert main(["regress", str(same), "--baseline", str(base), "--tolerance", "0.01"]) == 1
    assert main(["regress", str(base), "--baseline", str(worse)]) == 0, "better figures are never reported"
    capsys.readouterr()
    assert main(["regress", str(worse), "--baseline", str(base)]) == 1
    out = capsys.readouterr().out
    assert "worse: ekf all.pos_rms_m[x]: 3 > baseline 2 + 10%" in out
    assert "worse: ekf all.pos_rms_m[3d]" in out and "batch" not in out.replace(str(base), "")
    # position NEES grows by (3/2)^2 with the same sigmas: farther from its dof
    assert "ekf nees.pos.mean" in out


def test_regress_judges_nees_by_its_distance_from_the_dof(tmp_path):
    from fgnav.evaluate.regress import regressions

    def doc(nees):
        return {"methods": {"ekf": {"nees": {"pos": {"mean": nees, "dof": 3}}}}}

    assert regressions(doc(3.2), doc(2.5), 0.1) == [], "closer to 3 is better"
    assert regressions(doc(2.6), doc(3.4), 0.1) == [], "1.15x pessimistic against 1.13x optimistic: within 10 %"
    assert regressions(doc(1.5), doc(3.0), 0.1), "from consistent to 2x pessimistic (NEES below dof) is worse"
    assert regressions(doc(9.0), doc(4.0), 0.1), "from 1.33x to 3x optimistic (NEES above dof) is worse"
    assert regressions({"methods": {}}, doc(3.0), 0.1) == ["ekf nees.pos.mean: missing (baseline 3)"]


def test_regress_refuses_a_bad_tolerance_and_a_baseline_without_figures(files, tmp_path, capsys):
    base = _metrics(tmp_path, files, "b", 2.0)
    assert main(["regress", str(base), "--baseline", str(base), "--tolerance", "ten"]) == 2
    assert "--tolerance 'ten'" in capsys.readouterr().err
    empty = tmp_path / "empty.json"
    empty.write_text("{}")
    assert main(["regress", str(base), "--baseline", str(empty)]) == 2
    assert "holds no method figures" in capsys.readouterr().err


def test_info_describes_a_run_log_with_its_outages_and_an_estimate(files, capsys):
    run, ekf, _ = files
    assert main(["info", str(run)]) == 0
    out = capsys.readouterr().out
    assert "fgnav run log" in out and "/truth:" in out and "/imu:" in out
    gnss = out[out.index("/gnss:"):out.index("/imu:")]
    # GNSS epochs at 1 Hz without 0-200 s and 700-800 s: gaps from the last epoch before to the first after
    assert "901 epochs, 1 Hz" in gnss and "outages (gaps): 0.0-200.0 s, 699.0-800.0 s" in gnss, gnss
    star = out[out.index("/star:"):out.index("/truth:")]
    assert "2 Hz" in star and "999.5-1050.0 s" in star, star
    assert main(["info", str(ekf)]) == 0
    out = capsys.readouterr().out
    assert "fgnav estimate, method ekf" in out and "span 0.000 .. 1200.000 s, 1201 samples, 1 Hz" in out


def test_info_refuses_other_files(tmp_path, capsys):
    other = tmp_path / "x.h5"
    with h5py.File(other, "w") as h5:
        h5.attrs["format"] = "something"
    assert main(["info", str(other)]) == 2
    assert "root attribute 'format' is 'something'" in capsys.readouterr().err


def test_export_csv_and_tum_hold_the_estimate(files, tmp_path):
    from fgnav.estimate import read_estimate

    _, ekf, _ = files
    est = read_estimate(ekf)
    assert main(["export", str(ekf), "--format", "csv", "-o", str(tmp_path / "e.csv")]) == 0
    header, *rows = (tmp_path / "e.csv").read_text().splitlines()
    assert header.startswith("t,x,y,z,vx,vy,vz,qw,qx,qy,qz,sigma_x")
    table = np.loadtxt(rows, delimiter=",")
    np.testing.assert_array_equal(table[:, 0], est.t)
    np.testing.assert_array_equal(table[:, 1:4], est.r_eci)
    np.testing.assert_array_equal(table[:, 7:11], est.q_ib)
    np.testing.assert_array_equal(table[:, 17:20], est.sigma_att)
    assert main(["export", str(ekf), "--format", "tum", "-o", str(tmp_path / "e.tum")]) == 0
    tum = np.loadtxt(tmp_path / "e.tum")
    assert tum.shape == (est.t.size, 8)
    np.testing.assert_array_equal(tum[:, 4:7], est.q_ib[:, 1:])  # qx qy qz
    np.testing.assert_array_equal(tum[:, 7], est.q_ib[:, 0])  # qw last


def test_simulate_to_a_log_file_writes_stage_lines_not_carriage_returns(tmp_path, capfd):
    from test_sim import short_scenario

    assert main(["simulate", str(short_scenario(tmp_path, duration=20.0)), "-o", str(tmp_path / "r.h5")]) == 0
    err = capfd.readouterr().err
    assert "\r" not in err and err.startswith("fgnav: simulate "), err
