"""Simulated dual-frequency observation records (/obs) against truth recomputed here from /truth and the ephemeris.

The geometry below is written independently of the simulator: light time by plain fixed-point iteration
on the broadcast ephemeris in ITRF rotated to J2000 at transmit time, the satellite clock without T_GD
(IS-GPS-200 20.3.3.3.3.2: the iono-free combination refers to it), the antenna offset rotated by the truth
attitude, the Earth's Shapiro delay, the topside ionosphere from the scenario's stated model.
"""

from pathlib import Path

import h5py
import numpy as np
import pytest

from fgnav.attitude import quat_to_rotmat
from fgnav.cli import main
from fgnav.constants import SPEED_OF_LIGHT
from fgnav.ephemerides import sun_direction_j2000
from fgnav.frames import EarthOrientation
from fgnav.gnss.corrections import F_L1, F_L2, shapiro_delay
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.runlog import read_runlog

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "leo_gps_only.toml"
GAMMA = (F_L1 / F_L2) ** 2
#: Noise amplification of the iono-free combination of two equal-noise codes: sqrt(f1^4 + f2^4)/(f1^2 - f2^2).
IF_AMPLIFICATION = 2.98
SIGMA_ZENITH = 0.3


def _scenario(tmp: Path, time_tags: str) -> Path:
    text = SCENARIO.read_text()
    for old, new in (("duration_s = 7200.0", "duration_s = 1800.0"),
                     ('time_tags = "receiver"', f'time_tags = "{time_tags}"'),
                     ("clock_bias0_m = 30000.0", "clock_bias0_m = 0.0"),
                     ("clock_drift0_mps = 30.0", "clock_drift0_mps = 300.0"),
                     ("c1_sigma_zenith_m = 0.1", f"c1_sigma_zenith_m = {SIGMA_ZENITH}"),
                     ("p1_sigma_zenith_m = 0.1", f"p1_sigma_zenith_m = {SIGMA_ZENITH}"),
                     ("p2_sigma_zenith_m = 0.1", f"p2_sigma_zenith_m = {SIGMA_ZENITH}")):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp / f"gps_only_{time_tags}.toml"
    path.write_text(text)
    return path


def _simulate(tmp_path_factory, time_tags: str) -> Path:
    tmp = tmp_path_factory.mktemp(f"obs_{time_tags}")
    out = tmp / "run.h5"
    assert main(["simulate", str(_scenario(tmp, time_tags)), "-o", str(out), "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def gps_run(tmp_path_factory) -> Path:
    return _simulate(tmp_path_factory, "gps")


@pytest.fixture(scope="module")
def receiver_run(tmp_path_factory) -> Path:
    return _simulate(tmp_path_factory, "receiver")


def _hermite(truth, t):
    """Truth position at times t: cubic Hermite between the 1 Hz samples (r and v at both ends)."""
    i = np.clip(np.searchsorted(truth.t, t, side="right") - 1, 0, truth.t.size - 2)
    h = (truth.t[i + 1] - truth.t[i])[:, None]
    s = ((t - truth.t[i]) / (truth.t[i + 1] - truth.t[i]))[:, None]
    return ((2 * s**3 - 3 * s**2 + 1) * truth.r_eci[i] + (s**3 - 2 * s**2 + s) * h * truth.v_eci[i]
            + (-2 * s**3 + 3 * s**2) * truth.r_eci[i + 1] + (s**3 - s**2) * h * truth.v_eci[i + 1])


def _clock_step_rows(log):
    """Rows whose bracketing truth interval holds a clock step (the truth clock is not linear there)."""
    steps = np.flatnonzero(np.abs(np.diff(log.truth.clock_bias)) > 1e4)
    return np.isin(np.searchsorted(log.truth.t, log.obs.t, side="right") - 1, steps)


def _truth_geometry(log):
    """Per /obs row: geometric range + receiver clock - c dt_sv (no T_GD) + Shapiro (m), elevation (rad),
    c T_GD (m), antenna position (J2000, m)."""
    obs, truth = log.obs, log.truth
    t = obs.t
    nearest = np.clip(np.rint(np.interp(t, truth.t, np.arange(truth.t.size))).astype(int), 0, truth.t.size - 1)
    r_ant = _hermite(truth, t) + np.einsum("nij,j->ni", quat_to_rotmat(truth.q_ib[nearest]), obs.spec.antenna_offset_b)
    eph = BroadcastEphemeris.from_datasets(log.ephemeris)
    earth = EarthOrientation(log.epoch_gps_s, -1.0, float(t.max()) + 1.0)
    tau = np.full(t.size, 0.07)
    for _ in range(5):
        pos, vel, clk, _ = eph.sat_state_ecef(obs.prn, log.epoch_gps_s, t - tau, tgd=False)
        r_sat, _ = earth.itrf_to_j2000(t - tau, pos, vel)
        tau = np.linalg.norm(r_sat - r_ant, axis=1) / SPEED_OF_LIGHT
    clk_l1 = eph.sat_state_ecef(obs.prn, log.epoch_gps_s, t - tau, tgd=True)[2]
    up = r_ant / np.linalg.norm(r_ant, axis=1, keepdims=True)
    los = (r_sat - r_ant) / np.linalg.norm(r_sat - r_ant, axis=1, keepdims=True)
    elevation = np.arcsin(np.einsum("ni,ni->n", los, up))
    clock = np.interp(t, truth.t, truth.clock_bias)
    model = np.linalg.norm(r_sat - r_ant, axis=1) + clock - SPEED_OF_LIGHT * clk + shapiro_delay(r_sat, r_ant)
    return model, elevation, SPEED_OF_LIGHT * (clk - clk_l1), r_ant


def _sigma(elevation):
    return SIGMA_ZENITH / np.sin(np.maximum(elevation, np.radians(5.0)))


def _check_white(name, normalised, prn):
    """Normalised residuals: mean 0 and std 1 overall and per satellite, within 4.5 sigma of the sample error."""
    n = normalised.size
    assert abs(normalised.mean()) < 4.5 / np.sqrt(n), f"{name}: mean {normalised.mean():.4f} sigma over {n} rows"
    assert abs(normalised.std() - 1.0) < 4.5 / np.sqrt(2 * n), f"{name}: std {normalised.std():.4f} of 1"
    for k in np.unique(prn):
        z = normalised[prn == k]
        if z.size < 30:
            continue
        assert abs(z.mean()) < 4.5 / np.sqrt(z.size), f"{name} PRN {k}: mean {z.mean():.3f} over {z.size} rows"
        assert abs(z.std() - 1.0) < 4.5 / np.sqrt(2 * z.size), f"{name} PRN {k}: std {z.std():.3f} of 1"


def test_iono_free_code_matches_truth_geometry_with_predicted_noise(gps_run):
    log = read_runlog(gps_run)
    model, elevation, _, _ = _truth_geometry(log)
    a1, a2 = GAMMA / (GAMMA - 1.0), -1.0 / (GAMMA - 1.0)
    assert np.hypot(a1, a2) == pytest.approx(IF_AMPLIFICATION, abs=0.005)
    resid = a1 * log.obs.values["P1"] + a2 * log.obs.values["P2"] - model
    _check_white("iono-free P1/P2", resid / (IF_AMPLIFICATION * _sigma(elevation)), log.obs.prn)


def test_p1_minus_p2_is_the_topside_ionosphere_difference(gps_run):
    log = read_runlog(gps_run)
    _, elevation, tgd_m, r_ant = _truth_geometry(log)
    obs = log.obs
    # the scenario's model: VTEC = 1 + 4 max(cos chi, 0) TECU, shell 400 km above the satellite
    r = np.linalg.norm(r_ant, axis=1)
    cos_chi = np.einsum("ni,ni->n", sun_direction_j2000(log.epoch_gps_s, obs.t), r_ant) / r
    vtec = 1.0 + 4.0 * np.maximum(cos_chi, 0.0)
    sin_z = r / (r + 400e3) * np.cos(elevation)
    iono_l1 = 40.3e16 / F_L1**2 * vtec / np.sqrt(1.0 - sin_z**2)
    assert 0.1 < iono_l1.min() and iono_l1.max() < 5.0, "a topside ionosphere of a few decimetres to metres"
    products = log.products
    p1p2 = dict(zip(products["prn"].tolist(), products["p1p2_m"], strict=True))
    p1p2_rows = np.array([p1p2[int(k)] for k in obs.prn])
    assert np.allclose(p1p2_rows, (1.0 - GAMMA) * tgd_m, atol=1e-6), "P1-P2 product = (1 - gamma) c T_GD"
    resid = obs.values["P1"] - obs.values["P2"] - p1p2_rows - (1.0 - GAMMA) * iono_l1
    _check_white("P1 - P2", resid / (np.sqrt(2.0) * _sigma(elevation)), obs.prn)


def test_c1_minus_p1_averages_the_drawn_p1c1_bias(gps_run):
    log = read_runlog(gps_run)
    _, elevation, _, _ = _truth_geometry(log)
    from fgnav.gnss.products import SatelliteProducts

    products = log.products
    assert np.all(products["pco_if"] == 0.0) and products["pco_l1"].shape == (products["prn"].size, 3)
    table = SatelliteProducts.from_datasets(products)
    bias = products["p1c1_m"]
    assert 0.25 < bias.std() < 0.8, f"P1-C1 biases drawn with sigma 0.5 m: std {bias.std():.2f} m"
    by_prn = dict(zip(products["prn"].tolist(), bias, strict=True))
    expected = -np.array([by_prn[int(k)] for k in log.obs.prn])  # C1 + B_P1C1 is P1-like
    assert np.array_equal(table.p1c1_for(log.obs.prn), -expected), "the products module reads the table back"
    resid = log.obs.values["C1"] - log.obs.values["P1"] - expected
    _check_white("C1 - P1 + B_P1C1", resid / (np.sqrt(2.0) * _sigma(elevation)), log.obs.prn)


def test_doppler_and_snr_follow_their_models(gps_run):
    log = read_runlog(gps_run)
    _, elevation, _, _ = _truth_geometry(log)
    obs = log.obs
    # D2 / D1 = f2 / f1 for the same range rate; the noise (0.1 Hz each) is far below the Doppler itself
    assert np.median(np.abs(obs.values["D1"])) > 1e3
    assert np.allclose(obs.values["D2"], obs.values["D1"] * F_L2 / F_L1, atol=0.1 * 6)
    s1 = obs.values["S1"] - (35.0 + 15.0 * np.sin(np.maximum(elevation, 0.0)))
    assert abs(s1.mean()) < 0.05 and abs(s1.std() - 0.5) < 0.05, f"S1 residual {s1.mean():.3f} +- {s1.std():.3f}"
    assert set(np.unique(obs.ssi["P1"])) <= set(range(5, 10))


def test_receiver_time_tags_carry_the_steered_clock(receiver_run):
    log = read_runlog(receiver_run)
    obs, truth = log.obs, log.truth
    assert obs.spec.time_tags == "receiver"
    interval = obs.spec.interval_s
    assert np.allclose(obs.t_tag / interval, np.round(obs.t_tag / interval), atol=1e-9), "tags on the receiver grid"
    jumps = np.diff(truth.clock_bias)
    steps = np.flatnonzero(np.abs(jumps) > 1e4)
    assert steps.size >= 1, "the clock (1e-6 s/s drift) crosses 0.5 ms within 1800 s"
    ms = (jumps[steps] - truth.clock_drift[steps]) / (SPEED_OF_LIGHT * 1e-3)
    assert np.allclose(ms, np.round(ms), atol=1e-3) and np.all(np.round(ms) != 0), f"steps of {ms} ms"
    clean = ~_clock_step_rows(log)
    clock_at_t = np.interp(obs.t, truth.t, truth.clock_bias)
    offset = obs.t_tag - obs.t
    assert np.max(np.abs(offset[clean] - clock_at_t[clean] / SPEED_OF_LIGHT)) < 1e-9
    assert np.max(np.abs(offset)) < 0.5e-3 + 1e-6 * interval, "steered within the 0.5 ms threshold"


def test_receiver_time_pseudoranges_follow_the_receiver_clock(receiver_run):
    log = read_runlog(receiver_run)
    model, elevation, _, _ = _truth_geometry(log)
    away = ~_clock_step_rows(log)
    a1, a2 = GAMMA / (GAMMA - 1.0), -1.0 / (GAMMA - 1.0)
    resid = a1 * log.obs.values["P1"] + a2 * log.obs.values["P2"] - model
    _check_white("iono-free P1/P2, receiver time", resid[away] / (IF_AMPLIFICATION * _sigma(elevation[away])),
                 log.obs.prn[away])


def test_gps_only_log_has_no_imu_and_no_star_and_reads_back(gps_run):
    with h5py.File(gps_run) as h5:
        assert "imu" not in h5 and "star" not in h5 and "obs" in h5
        assert "t" not in h5["gnss"], "no single-frequency /gnss records without an IMU"
        assert set(h5["obs/values"]) == {"C1", "P1", "P2", "D1", "D2", "S1", "S2", "L1", "L2"}
        assert set(h5["obs/lli"]) == {"L1", "L2"}
    log = read_runlog(gps_run)
    assert log.imu is None and log.star is None and log.gnss is None
    assert log.obs.spec.attitude_model == "lvlh" and log.obs.spec.interval_s == 10.0
    assert np.all(log.obs.gps_rows()) and np.array_equal(log.obs.t, log.obs.t_tag)
    assert np.all(np.diff(log.obs.t) >= 0)


def test_info_lists_the_observation_records(gps_run, capsys):
    assert main(["info", str(gps_run)]) == 0
    out = capsys.readouterr().out
    assert "/obs:" in out and "satellites: G " in out and "codes (rows with a value): C1" in out
    assert "absent groups: /imu, /star" in out


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_scenario_refuses_unknown_signals_and_receiver_tags_under_an_imu(tmp_path):
    from fgnav.config import load_scenario
    from fgnav.errors import FgnavInputError

    text = SCENARIO.read_text()
    with pytest.raises(FgnavInputError, match=r"signals = 'L5': expected signals among C1, .*L1, L2"):
        load_scenario(_write(tmp_path, text.replace('signals = ["C1", "P1", "P2", "D1", "D2", "S1", "S2", "L1", "L2"]',
                                                     'signals = ["C1", "L5"]')))
    with pytest.raises(FgnavInputError, match=r"unknown key \[gnss.observations\].snr_l3_base_dbhz = 3.0; did you"):
        load_scenario(_write(tmp_path, text.replace("interval_s = 10.0", "interval_s = 10.0\nsnr_l3_base_dbhz = 3.0")))
    paper = (SCENARIO.parent / "lu2011_continuous.toml").read_text()
    with pytest.raises(FgnavInputError, match=r"time_tags = 'receiver'.*without \[imu\]"):
        load_scenario(_write(tmp_path, paper + '\n[gnss.observations]\ntime_tags = "receiver"\n'))
    sc = load_scenario(_write(tmp_path, text))
    assert not sc.imu.enabled and not sc.star_tracker.enabled and sc.imu.rate_hz is None
    assert sc.observations.enabled and not sc.writes_gnss_pseudoranges


def test_imu_run_with_observations_shares_one_receiver_clock(tmp_path):
    paper = (SCENARIO.parent / "lu2011_continuous.toml").read_text().replace("duration_s = 6000.0", "duration_s = 60.0")
    out = tmp_path / "run.h5"
    scenario = _write(tmp_path, paper + '\n[gnss.observations]\nsignals = ["C1", "P1", "P2"]\ninterval_s = 10.0\n')
    assert main(["simulate", str(scenario), "-o", str(out), "-q"]) == 0
    log = read_runlog(out)
    assert log.imu is not None and log.star is not None and log.gnss is not None and len(log.obs) > 0
    key = {(round(t, 6), int(k)): i for i, (t, k) in enumerate(zip(log.gnss.t, log.gnss.prn, strict=True))}
    rows = [(j, key[(round(t, 6), int(k))]) for j, (t, k) in enumerate(zip(log.obs.t, log.obs.prn, strict=True))
            if (round(t, 6), int(k)) in key]
    assert len(rows) > 30
    j, i = np.array(rows).T
    # same clock and geometry: P1 - /gnss pseudorange is 15 m noise plus ionosphere (< 5 m) and Shapiro
    diff = log.obs.values["P1"][j] - log.gnss.pseudorange[i]
    assert abs(diff.mean()) < 4.5 * 15.0 / np.sqrt(diff.size) + 5.0, f"mean {diff.mean():.1f} m"
    assert 10.0 < diff.std() < 20.0
