"""Run-log and estimate files: round trip, schema checks, atomic writes."""

import h5py
import numpy as np
import pytest
from sensor_specs import IMU_SPEC, STAR_SPEC, gnss_spec

from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, read_estimate, write_estimate
from fgnav.runlog import GnssLog, ImuLog, InitialState, RunLog, StarLog, read_runlog, write_runlog


def _initial() -> InitialState:
    return InitialState(
        r_eci=np.array([6938e3, -17e3, 120e3]), v_eci=np.array([-132.0, -1066.0, 7506.5]),
        q_ib=np.array([1.0, 0, 0, 0]), gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
        clock_bias=100.0, clock_drift=0.1, sigma_r=np.full(3, 5.0), sigma_v=np.full(3, 0.1),
        sigma_att=np.full(3, 1.7e-3), sigma_gyro_bias=np.full(3, 4.8e-7), sigma_accel_bias=np.full(3, 2e-4),
        sigma_clock_bias=1e3, sigma_clock_drift=10.0,
    )


def _log() -> RunLog:
    rng = np.random.default_rng(1)
    t = np.arange(0, 2, 0.01)
    tg = np.repeat(np.arange(0.0, 2.0), 3)
    return RunLog(
        epoch_gps_s=1325037600,
        initial=_initial(),
        imu=ImuLog(t=t, gyro=rng.normal(size=(len(t), 3)), accel=rng.normal(size=(len(t), 3)), spec=IMU_SPEC),
        gnss=GnssLog(t=tg, prn=np.tile([1, 5, 9], 2), pseudorange=rng.normal(2e7, 1e6, len(tg)),
                     pseudorange_rate=rng.normal(0, 1e3, len(tg)),
                     spec=gnss_spec(lever_arm_b=np.array([0.0, 0.0, -1.0]))),
        ephemeris={"prn": np.array([1, 5, 9]), "sqrta": np.full(3, 5153.7)},
        star=StarLog(t=np.array([0.0, 1.0]), q_ib=np.tile([1.0, 0, 0, 0], (2, 1)), spec=STAR_SPEC),
        attrs={"seed": 3},
    )


def test_runlog_round_trip_keeps_every_value(tmp_path):
    path = write_runlog(tmp_path / "run.h5", _log())
    back = read_runlog(path)
    ref = _log()
    assert back.epoch_gps_s == ref.epoch_gps_s
    np.testing.assert_array_equal(back.imu.gyro, ref.imu.gyro)
    np.testing.assert_array_equal(back.gnss.prn, ref.gnss.prn)
    np.testing.assert_array_equal(back.ephemeris["sqrta"], ref.ephemeris["sqrta"])
    assert back.imu.spec == ref.imu.spec
    assert back.star.spec.sigma_roll == ref.star.spec.sigma_roll
    np.testing.assert_array_equal(back.gnss.spec.lever_arm_b, ref.gnss.spec.lever_arm_b)
    assert back.attrs["seed"] == 3
    assert back.truth is None
    with h5py.File(path) as h5:
        assert h5["imu/gyro"].attrs["units"] == "rad/s"
        assert h5["gnss/pseudorange"].attrs["units"] == "m"


def test_runlog_wrong_version_names_file_and_value(tmp_path):
    path = write_runlog(tmp_path / "run.h5", _log())
    with h5py.File(path, "a") as h5:
        h5.attrs["version"] = 99
    with pytest.raises(FgnavInputError, match=r"run\.h5.*'version' is 99"):
        read_runlog(path)


def test_runlog_bad_shape_names_dataset(tmp_path):
    path = write_runlog(tmp_path / "run.h5", _log())
    with h5py.File(path, "a") as h5:
        del h5["imu/accel"]
        h5["imu/accel"] = np.zeros((5, 3))
    with pytest.raises(FgnavInputError, match=r"/imu/accel' has shape \(5, 3\)"):
        read_runlog(path)


def test_failed_write_keeps_previous_file(tmp_path):
    path = write_runlog(tmp_path / "run.h5", _log())
    before = path.read_bytes()
    bad = _log()
    bad.imu.gyro = object()  # cannot be stored: the write fails midway
    with pytest.raises(TypeError):
        write_runlog(path, bad)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.h5"]


def test_estimate_round_trip_and_shape_check(tmp_path):
    n = 4
    est = Estimate(
        method="ekf", epoch_gps_s=1325037600, t=np.arange(n, dtype=float), r_eci=np.ones((n, 3)),
        v_eci=np.ones((n, 3)), q_ib=np.tile([1.0, 0, 0, 0], (n, 1)), gyro_bias=np.zeros((n, 3)),
        accel_bias=np.zeros((n, 3)), clock_bias=np.zeros(n), clock_drift=np.zeros(n), sigma_r=np.ones((n, 3)),
        sigma_v=np.ones((n, 3)), sigma_att=np.ones((n, 3)), cov_r=np.tile(np.eye(3), (n, 1, 1)),
        cov_v=np.tile(np.eye(3), (n, 1, 1)), cov_att=np.tile(np.eye(3), (n, 1, 1)), cov=np.tile(np.eye(17), (n, 1, 1)),
        state_order="dr3 dv3 dth3 bg3 ba3 cb cd", wall_time_s=1.5, attrs={"n_gated": 2},
        monitor={"t": np.arange(n, dtype=float), "n_gnss_used": np.full(n, 8)},
    )
    path = write_estimate(tmp_path / "est.h5", est)
    back = read_estimate(path)
    assert back.method == "ekf" and back.attrs["n_gated"] == 2 and back.wall_time_s == 1.5
    np.testing.assert_array_equal(back.cov, est.cov)
    assert back.state_order.startswith("dr3")
    np.testing.assert_array_equal(back.monitor["n_gnss_used"], 8)
    with pytest.raises(ValueError, match="sigma_r has shape"):
        Estimate(**{**est.__dict__, "sigma_r": np.ones((n, 2))})


def test_estimate_reader_rejects_a_runlog(tmp_path):
    path = write_runlog(tmp_path / "run.h5", _log())
    with pytest.raises(FgnavInputError, match="'format' is 'fgnav-runlog', expected 'fgnav-estimate'"):
        read_estimate(path)
