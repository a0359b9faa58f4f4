"""Campaign runs: seeds from (campaign seed, index) alone, the [campaign] table's checks, the dispersion draws
and the orbit elements they rewrite."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scenario_cuts import cut_scenario

from fgnav.campaign.dispersions import read_scenario_tables, run_scenario_tables, run_seeds, set_orbit_element
from fgnav.config import load_scenario
from fgnav.constants import GM_WGS84, RADIUS_WGS84
from fgnav.errors import FgnavInputError


def test_run_seed_is_the_spawned_child_of_its_index():
    """Run 37's seed is the same whatever the campaign size, equal to SeedSequence.spawn's 38th child."""
    children = np.random.SeedSequence(2026).spawn(50)
    expected = int(children[37].spawn(2)[0].generate_state(1, np.uint64)[0] >> np.uint64(1))
    assert run_seeds(2026, 37)[0] == expected
    assert run_seeds(2026, 37)[0] == run_seeds(2026, 37)[0]
    assert len({run_seeds(2026, k)[0] for k in range(200)}) == 200
    assert run_seeds(2027, 37)[0] != expected
    a, b = run_seeds(2026, 5)[1].normal(size=4), run_seeds(2026, 5)[1].normal(size=4)
    np.testing.assert_array_equal(a, b)


def _with_campaign(tmp_path: Path, table: str, outages=((30.0, 45.0),)) -> Path:
    path = cut_scenario(tmp_path, "lu2011_outage", 60.0, outages=outages)
    path.write_text(path.read_text() + "\n" + table)
    return path


@pytest.mark.parametrize(("table", "message"), [
    ('[campaign]\nsedd = 3\n', "[campaign].sedd"),
    ('[campaign]\ngrid_s = -1.0\n', "[campaign].grid_s"),
    ('[[campaign.dispersion]]\nkey = "imu.gyro_bias_sigma"\nuniform = [1, 2]\n', "has no key 'gyro_bias_sigma'"),
    ('[[campaign.dispersion]]\nkey = "imu.gyro_bias_sigma_deg_per_h"\nuniform = [2, 1]\n', "lo <= hi"),
    ('[[campaign.dispersion]]\nkey = "imu.gyro_bias_sigma_deg_per_h"\nnormal = [1, -1]\n', "sigma >= 0"),
    ('[[campaign.dispersion]]\nkey = "imu.gyro_bias_sigma_deg_per_h"\n', "exactly one of"),
    ('[[campaign.dispersion]]\nkey = "outage[3].start_s"\nuniform = [1, 2]\n', "1 [[outage]] table(s)"),
    ('[[campaign.dispersion]]\nkey = "run.seed"\nuniform = [1, 2]\n', "campaign seed"),
    ('[[campaign.dispersion]]\nkey = "star_tracker.model"\nuniform = [1, 2]\n', "only numeric keys"),
    ('[[campaign.dispersion]]\nkey = "orbit.inclination_deg"\nfactor = [0.9, 1.1]\n', "uniform or normal"),
    ('[[campaign.dispersion]]\nkey = "outage[0]"\nprobability = 0.5\n', "[[fault]] only"),
])
def test_campaign_table_errors_name_file_key_and_value(tmp_path, table, message):
    path = _with_campaign(tmp_path, table)
    with pytest.raises(FgnavInputError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_draws_follow_their_distributions_and_outage_lengths(tmp_path):
    """400 runs: uniform draws cover their range with the right mean, factors scale the scenario's value, an
    outage's length is drawn after its start, and a run's tables load as a scenario."""
    path = _with_campaign(tmp_path, """
[campaign]
seed = 5
[[campaign.dispersion]]
key = "imu.gyro_bias_sigma_deg_per_h"
factor = [0.5, 1.5]
[[campaign.dispersion]]
key = "gnss.pseudorange_sigma_m"
normal = [15.0, 2.0]
[[campaign.dispersion]]
key = "outage[0].start_s"
uniform = [20.0, 30.0]
[[campaign.dispersion]]
key = "outage[0].length_s"
uniform = [5.0, 10.0]
""")
    settings = load_scenario(path).campaign
    raw = read_scenario_tables(path)
    nominal = raw["imu"]["gyro_bias_sigma_deg_per_h"]
    factors, sigmas, starts, lengths = [], [], [], []
    for k in range(400):
        tables, _, drawn = run_scenario_tables(raw, settings, 5, k)
        factors.append(tables["imu"]["gyro_bias_sigma_deg_per_h"] / nominal)
        sigmas.append(tables["gnss"]["pseudorange_sigma_m"])
        o = tables["outage"][0]
        starts.append(o["start_s"])
        lengths.append(o["end_s"] - o["start_s"])
        assert "campaign" not in tables and drawn["outage[0].length_s"] == pytest.approx(lengths[-1])
    factors, sigmas, starts, lengths = map(np.asarray, (factors, sigmas, starts, lengths))
    assert 0.5 <= factors.min() and factors.max() <= 1.5 and abs(factors.mean() - 1.0) < 4 * 0.289 / 20
    assert abs(sigmas.mean() - 15.0) < 4 * 2.0 / 20 and abs(sigmas.std() - 2.0) < 0.3
    assert 20.0 <= starts.min() and starts.max() <= 30.0 and 5.0 <= lengths.min() and lengths.max() <= 10.0
    assert abs(np.corrcoef(starts, lengths)[0, 1]) < 0.2
    assert raw["imu"]["gyro_bias_sigma_deg_per_h"] == nominal  # the parsed scenario is not modified


def test_fault_presence_probability(tmp_path):
    path = _with_campaign(tmp_path, """
[[fault]]
type = "pseudorange_outlier"
start_s = 10.0
end_s = 20.0
rate = 0.01
size_sigma = 10.0
[[campaign.dispersion]]
key = "fault[0]"
probability = 0.3
[[campaign.dispersion]]
key = "fault[0].rate"
uniform = [0.0, 0.05]
""")
    settings = load_scenario(path).campaign
    raw = read_scenario_tables(path)
    runs = [run_scenario_tables(raw, settings, 1, k)[0] for k in range(500)]
    present = [bool(r.get("fault")) for r in runs]
    assert abs(np.mean(present) - 0.3) < 4 * math.sqrt(0.3 * 0.7 / 500)
    rates = [r["fault"][0]["rate"] for r in runs if r.get("fault")]
    assert 0.0 <= min(rates) and max(rates) <= 0.05 and abs(np.mean(rates) - 0.025) < 0.005


def _elements(r: np.ndarray, v: np.ndarray) -> tuple[float, float, float]:
    """(semi-major axis, eccentricity, inclination) from vis-viva and the eccentricity vector."""
    a = 1.0 / (2.0 / np.linalg.norm(r) - v @ v / GM_WGS84)
    h = np.cross(r, v)
    e = np.cross(v, h) / GM_WGS84 - r / np.linalg.norm(r)
    return a, float(np.linalg.norm(e)), math.degrees(math.acos(h[2] / np.linalg.norm(h)))


def test_orbit_elements_keep_the_orbit_shape():
    orbit = {"r0_km": [6378.137 + 561.0, 0.0, 0.0], "v0_mps": [0.0, -1053.0, 7507.0]}
    a0, e0, i0 = _elements(np.array(orbit["r0_km"]) * 1e3, np.array(orbit["v0_mps"]))
    set_orbit_element(orbit, "altitude_km", 1000.0)
    a1, e1, i1 = _elements(np.array(orbit["r0_km"]) * 1e3, np.array(orbit["v0_mps"]))
    assert a1 == pytest.approx(RADIUS_WGS84 + 1000e3, abs=1e-3)
    assert e1 == pytest.approx(e0, abs=1e-12) and i1 == pytest.approx(i0, abs=1e-9)
    set_orbit_element(orbit, "inclination_deg", 51.6)
    a2, e2, i2 = _elements(np.array(orbit["r0_km"]) * 1e3, np.array(orbit["v0_mps"]))
    assert i2 == pytest.approx(51.6, abs=1e-9)
    assert a2 == pytest.approx(a1, rel=1e-12) and e2 == pytest.approx(e1, abs=1e-12)


CAMPAIGNS = Path(__file__).resolve().parents[1] / "scenarios" / "campaigns"


@pytest.mark.parametrize("path", sorted(CAMPAIGNS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_campaign_scenarios_draw_valid_runs(path):
    """Every run of the shipped campaigns loads as a scenario, with its orbit inside the drawn ranges."""
    from fgnav.campaign.engine import campaign_jobs
    from fgnav.navconfig import NavConfig

    jobs, manifest = campaign_jobs(path, 12, ["ekf"], NavConfig())
    assert len(jobs) == 12 and manifest["campaign_seed"] == load_scenario(path).campaign.seed
    ranges = {d.target: d.params for d in load_scenario(path).campaign.dispersions}
    for job in jobs:
        orbit = tomllib.loads(job.scenario_text)["orbit"]
        a, _, incl = _elements(np.array(orbit["r0_km"]) * 1e3, np.array(orbit["v0_mps"]))
        lo, hi = ranges["orbit.altitude_km"]
        assert lo - 1e-6 <= (a - RADIUS_WGS84) / 1e3 <= hi + 1e-6
        lo, hi = ranges["orbit.inclination_deg"]
        assert lo - 1e-9 <= incl <= hi + 1e-9
