"""The simulator: a short version of the paper's outage scenario, end to end through the run log."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from fgnav.cli import main
from fgnav.runlog import read_runlog

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def short_scenario(tmp_path: Path, duration: float = 120.0, extra: str = "", name: str = "short.toml") -> Path:
    """The paper's outage scenario cut to ``duration`` s with one outage from 1/4 to 1/2 of the run."""
    text = (SCENARIOS / "lu2011_outage.toml").read_text()
    head, _, _ = text.partition("# Table 2")
    head = head.replace("duration_s = 6000.0", f"duration_s = {duration}")
    path = tmp_path / name
    outage = f'\n[[outage]]\nstart_s = {duration / 4}\nend_s = {duration / 2}\nsensors = ["gnss", "star_tracker"]\n'
    path.write_text(head + extra + outage)
    return path


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("sim")
    out = tmp / "run.h5"
    assert main(["simulate", str(short_scenario(tmp)), "-o", str(out), "-q"]) == 0
    return out


def test_run_log_holds_every_group_with_units(short_run):
    with h5py.File(short_run) as h5:
        assert h5.attrs["format"] == "fgnav-runlog" and h5.attrs["version"] == 1
        assert h5.attrs["epoch_gps_s"] == 1325037600
        for name in ("imu/t", "imu/gyro", "imu/accel", "gnss/t", "gnss/prn", "gnss/pseudorange",
                     "gnss/pseudorange_rate", "gnss/sat_pos_eci", "gnss/sat_clock", "star/t", "star/q_ib",
                     "truth/r_eci", "truth/v_eci", "truth/q_ib", "truth/clock_bias", "initial/r_eci"):
            assert "units" in h5[name].attrs, name
        assert len(h5["gnss/ephemeris"]) > 10
        assert "[orbit]" in h5.attrs["scenario"]


def test_outage_rows_are_removed(short_run):
    log = read_runlog(short_run)
    for t in (log.gnss.t, log.star.t):
        inside = (t >= 30.0) & (t < 60.0)
        assert not inside.any(), f"{inside.sum()} measurements inside the 30-60 s outage"
        assert (t < 30.0).any() and (t >= 60.0).any()
    assert len(log.imu.t) == 120 * 100 + 1  # the IMU never stops


def test_accelerometer_senses_no_gravity_in_free_fall(short_run):
    log = read_runlog(short_run)
    # specific force is zero without drag: the output is bias + noise, far below gravity (8.4 m/s^2 here)
    mean = log.imu.accel.mean(axis=0)
    err = mean - log.truth.accel_bias.mean(axis=0)
    sigma_mean = log.imu.spec.accel_noise_sigma / np.sqrt(len(log.imu.t))
    assert np.all(np.abs(err) < 5 * sigma_mean + 3 * log.imu.spec.accel_resolution / np.sqrt(12)), (err, sigma_mean)


def test_same_seed_same_run_and_streams_are_independent(tmp_path):
    a = tmp_path / "a.h5"
    b = tmp_path / "b.h5"
    c = tmp_path / "c.h5"
    sc = short_scenario(tmp_path, duration=20.0)
    no_star = short_scenario(tmp_path, duration=20.0, name="nostar.toml")
    no_star.write_text(no_star.read_text().replace('[star_tracker]\n', '[star_tracker]\nenabled = false\n'))
    for path, scen in ((a, sc), (b, sc), (c, no_star)):
        assert main(["simulate", str(scen), "-o", str(path), "-q"]) == 0
    la, lb, lc = read_runlog(a), read_runlog(b), read_runlog(c)
    np.testing.assert_array_equal(la.imu.gyro, lb.imu.gyro)
    np.testing.assert_array_equal(la.gnss.pseudorange, lb.gnss.pseudorange)
    # removing a sensor changes no other sensor's noise
    assert lc.star is None
    np.testing.assert_array_equal(la.imu.gyro, lc.imu.gyro)
    np.testing.assert_array_equal(la.gnss.pseudorange, lc.gnss.pseudorange)
    assert main(["simulate", str(sc), "-o", str(c), "-q", "--seed", "7"]) == 0
    assert not np.array_equal(read_runlog(c).imu.gyro, la.imu.gyro)


def test_malformed_scenario_writes_nothing(tmp_path, capsys):
    sc = short_scenario(tmp_path, duration=20.0)
    sc.write_text(sc.read_text().replace("rate_hz = 100.0", "rate_hz = \"fast\""))
    out = tmp_path / "run.h5"
    assert main(["simulate", str(sc), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "short.toml" in err and "[imu].rate_hz = 'fast'" in err
    assert not out.exists()


def test_star_image_tracker_feeds_star_and_star_vectors(tmp_path):
    text = (SCENARIOS / "lu2011_star_image.toml").read_text()
    head, _, _ = text.partition("# Table 2")
    sc = tmp_path / "img.toml"
    sc.write_text(head.replace("duration_s = 6000.0", "duration_s = 20.0"))
    out = tmp_path / "img.h5"
    assert main(["simulate", str(sc), "-o", str(out), "-q"]) == 0
    log = read_runlog(out)
    assert log.star is not None and len(log.star.t) >= 15
    assert log.star.cov is not None and log.star.cov.shape == (len(log.star.t), 3, 3)
    vec = log.star_vectors
    assert vec.body.shape == vec.catalog.shape and vec.body.shape[0] > 10 * len(log.star.t)
    # star directions measured in the body frame match the catalog directions seen at the true attitude
    from fgnav.attitude import quat_to_rotmat

    k = np.rint(vec.t * 100).astype(int)
    predicted = np.einsum("nji,nj->ni", quat_to_rotmat(log.truth.q_ib[k]), vec.catalog)
    angle = np.arccos(np.clip(np.sum(predicted * vec.body, axis=1), -1, 1))
    assert np.sqrt(np.mean(angle**2)) < 3 * np.sqrt(np.mean(vec.sigma ** 2)), "star vectors off their sigma"


def test_real_broadcast_file_scenario_has_no_rows_in_outages(tmp_path, shared_data):
    nav = shared_data / "gnss" / "broadcast" / "brdc0010.22n"
    text = (SCENARIOS / "lu2011_outage_brdc.toml").read_text()
    head, _, _ = text.partition("# Table 2")
    head = head.replace("duration_s = 6000.0", "duration_s = 200.0")
    head = head.replace('constellation = "../../shared/data/gnss/broadcast/brdc0010.22n"', f'constellation = "{nav}"')
    sc = tmp_path / "brdc.toml"
    sc.write_text(head + '\n[[outage]]\nstart_s = 50.0\nend_s = 120.0\nsensors = ["gnss", "star_tracker"]\n')
    out = tmp_path / "brdc.h5"
    assert main(["simulate", str(sc), "-o", str(out), "-q"]) == 0
    log = read_runlog(out)
    assert log.gnss.spec.ephemeris_source == "rinex:brdc0010.22n"
    inside = (log.gnss.t >= 50.0) & (log.gnss.t < 120.0)
    assert not inside.any()
    per_epoch = np.unique(log.gnss.t, return_counts=True)[1]
    assert per_epoch.min() >= 4, f"only {per_epoch.min()} satellites at some epoch with the real 2022-01-01 file"
    # the log's ephemeris datasets reproduce the satellite positions the simulator used
    from fgnav.attitude import quat_to_rotmat
    from fgnav.frames import EarthOrientation
    from fgnav.gnss.ephemeris import BroadcastEphemeris
    from fgnav.gnss.geometry import transmit_states_eci

    eph = BroadcastEphemeris.from_datasets(log.ephemeris)
    k = np.rint(log.gnss.t * 100).astype(int)
    earth = EarthOrientation(log.epoch_gps_s, -1.0, 201.0)
    sats = transmit_states_eci(eph, earth, log.epoch_gps_s, log.gnss.t, log.gnss.prn, log.truth.r_eci[k])
    lever = np.einsum("nij,j->ni", quat_to_rotmat(log.truth.q_ib[k]), log.gnss.spec.lever_arm_b)
    sats_lever = transmit_states_eci(eph, earth, log.epoch_gps_s, log.gnss.t, log.gnss.prn, log.truth.r_eci[k] + lever)
    err = np.linalg.norm(sats_lever.sat_pos_eci - log.gnss.sat_pos_eci, axis=1)
    assert err.max() < 1e-3, f"satellite positions from the logged ephemeris differ by {err.max():.2e} m"
    assert np.linalg.norm(sats.sat_pos_eci - log.gnss.sat_pos_eci, axis=1).max() < 1.0
