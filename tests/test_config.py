"""Scenario loading: the paper's tables arrive in SI units, and every malformed file is refused clearly; scenario
overrides act on the parsed file, so its layout cannot defeat them."""

import math
from pathlib import Path

import pytest
from scenario_cuts import cut_scenario

from fgnav.config import load_scenario, scenario_text_with
from fgnav.errors import FgnavInputError

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def test_paper_tables_converted_to_si():
    sc = load_scenario(SCENARIOS / "lu2011_outage.toml")
    assert sc.orbit.r0_eci == (6938e3, -17.032e3, 119.9e3)  # Table 3
    assert sc.orbit.v0_eci == (-132.0, -1066.0, 7506.5)
    assert math.isclose(sc.imu.gyro_bias_sigma, 0.1 * math.pi / 180 / 3600)  # Table 1, rad/s
    assert math.isclose(sc.imu.gyro_bias_tau_s, 5400.0)
    assert math.isclose(sc.imu.accel_bias_sigma, 20e-6 * 9.80665)
    assert math.isclose(sc.star_tracker.sigma_cross, 20 / 3600 * math.pi / 180)
    assert math.isclose(sc.attitude.offset_rpy[0], math.pi / 180)
    assert sc.outage_windows("gnss") == [(0.0, 600.0), (4000.0, 4800.0)]  # Table 2
    assert sc.outage_windows("star_tracker") == [(0.0, 600.0), (4000.0, 4800.0)]
    assert sc.epoch_gps_s == 1325037600  # 2022-01-01T02:00:00 GPST: GPS week 2190, sow 525600
    cont = load_scenario(SCENARIOS / "lu2011_continuous.toml")
    assert cont.outages == ()


def _write(tmp_path: Path, old: str, new: str) -> Path:
    text = (SCENARIOS / "lu2011_outage.toml").read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("gyro_bias_tau_h = 1.5", "gyro_bias_tua_h = 1.5",
         r"bad\.toml: unknown key \[imu\]\.gyro_bias_tua_h = 1\.5; did you mean 'gyro_bias_tau_h'\?"),
        ("pseudorange_sigma_m = 15.0", "pseudorange_sigma_m = \"fifteen\"",
         r"\[gnss\]\.pseudorange_sigma_m = 'fifteen': expected a number"),
        ("accel_bias_sigma_ug = 20.0", "accel_bias_sigma_ug = -20.0",
         r"\[imu\]\.accel_bias_sigma_ug = -20\.0: must be at least 0"),
        ("end_s = 4800.0", "end_s = 6100.0",
         r"\[\[outage\]\]\[1\]\.end_s = 6100\.0: ends after the run"),
        ("rate_hz = 100.0\n", "", r"missing key \[imu\]\.rate_hz"),
        ("v0_mps = [-132.0, -1066.0, 7506.5]", "v0_mps = [-132.0, -1066.0]",
         r"\[orbit\]\.v0_mps = \[-132\.0, -1066\.0\]: expected a list of 3 numbers"),
        ('start_gps = "2022-01-01T02:00:00"', 'start_gps = "yesterday"', r"\[run\]\.start_gps = 'yesterday'"),
        ('sensors = ["gnss", "star_tracker"]', 'sensors = ["gnss", "star_traker"]',
         r"did you mean 'star_tracker'"),
    ],
)
def test_malformed_scenario_names_file_key_and_value(tmp_path, old, new, message):
    with pytest.raises(FgnavInputError, match=message) as info:
        load_scenario(_write(tmp_path, old, new))
    assert "\n" not in str(info.value)


def test_unknown_section_suggests_the_closest(tmp_path):
    path = _write(tmp_path, "[star_tracker]", "[star_traker]")
    with pytest.raises(FgnavInputError, match=r"unknown key \[star_traker\].*did you mean 'star_tracker'"):
        load_scenario(path)


def test_not_toml_is_refused(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("this is [not toml")
    with pytest.raises(FgnavInputError, match=r"x\.toml: not valid TOML"):
        load_scenario(path)


def _reformatted(tmp_path: Path) -> Path:
    """The outage scenario with the same values laid out differently: no spaces around '=', the duration in
    exponent notation, comments moved onto the keys' lines, the [[outage]] tables as one inline array."""
    text = (SCENARIOS / "lu2011_outage.toml").read_text()
    head = text.partition("# Table 2")[0]
    for old, new in (("duration_s = 6000.0", "duration_s=6.0e3  # 100 min"), ("seed = 1", "seed=1"),
                     ("[run]", "[ run ]")):
        assert old in head
        head = head.replace(old, new, 1)
    outages = 'outage = [{start_s = 0.0, end_s = 600.0}, {start_s = 4000.0, end_s = 4800.0}]\n'
    path = tmp_path / "reformatted.toml"
    path.write_text(outages + head)
    return path


def test_reformatted_scenario_has_the_same_values(tmp_path):
    """The reformatted file is the same scenario: the override tests below start from equal ground."""
    assert load_scenario(_reformatted(tmp_path)).run.duration_s == 6000.0
    assert load_scenario(_reformatted(tmp_path)).outages == load_scenario(SCENARIOS / "lu2011_outage.toml").outages


def test_override_cuts_a_reformatted_scenario(tmp_path):
    """A 200 s cut with one outage and another seed stays a 200 s cut whatever the file's layout, and every
    other value is the original's."""
    overrides = {"run.duration_s": 200.0, "run.seed": 4,
                 "outage": [{"start_s": 50.0, "end_s": 80.0, "sensors": ["gnss"]}]}
    cut = tmp_path / "cut.toml"
    cut.write_text(scenario_text_with(_reformatted(tmp_path), overrides))
    sc = load_scenario(cut)
    assert sc.run.duration_s == 200.0 and sc.run.seed == 4
    assert sc.outage_windows("gnss") == [(50.0, 80.0)] and sc.outage_windows("star_tracker") == []
    full = load_scenario(SCENARIOS / "lu2011_outage.toml")
    for name in ("orbit", "attitude", "imu", "gnss", "star_tracker", "initial_error", "star_camera"):
        assert getattr(sc, name) == getattr(full, name), f"[{name}] changed by an override of [run] and outages"


def test_cut_scenario_helper_cuts_and_drops_outages(tmp_path):
    sc = load_scenario(cut_scenario(tmp_path, "lu2011_outage", 300.0, outages=[(100.0, 150.0)], seed=2))
    assert sc.run.duration_s == 300.0 and sc.run.seed == 2
    assert sc.outage_windows("gnss") == [(100.0, 150.0)] == sc.outage_windows("star_tracker")
    assert load_scenario(cut_scenario(tmp_path, "lu2011_outage", 300.0)).outages == ()


def test_override_drops_tables(tmp_path):
    text = scenario_text_with(_reformatted(tmp_path), {"run.duration_s": 900.0}, drop_tables=("outage",))
    path = tmp_path / "no_outage.toml"
    path.write_text(text)
    assert load_scenario(path).outages == ()


@pytest.mark.parametrize(("overrides", "drop", "message"), [
    ({"run.duraton_s": 100.0}, (), "unknown key [run].duraton_s = 100.0; did you mean 'duration_s'?"),
    ({"rnu.duration_s": 100.0}, (), "unknown key [rnu] = 100.0; did you mean 'run'?"),
    ({"outage.start_s": 1.0}, (), "the [[outage]] list is replaced whole"),
    ({}, ("outages",), "unknown key [outages]"),
])
def test_override_of_unknown_key_refused_naming_file_and_key(tmp_path, overrides, drop, message):
    with pytest.raises(FgnavInputError) as info:
        scenario_text_with(SCENARIOS / "lu2011_outage.toml", overrides, drop_tables=drop)
    assert "lu2011_outage.toml" in str(info.value) and message in str(info.value), str(info.value)
