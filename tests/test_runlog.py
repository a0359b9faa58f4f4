"""Run-log records are typed and checked once, at read: each defect is one error naming file, group and field."""

import h5py
import numpy as np
import pytest
from test_files import _log

from fgnav.errors import FgnavInputError
from fgnav.runlog import StarVectorLog, read_runlog, write_runlog


@pytest.fixture()
def path(tmp_path):
    return write_runlog(tmp_path / "run.h5", _log())


@pytest.mark.parametrize(("group", "attr"), [("imu", "gyro_noise_sigma"), ("gnss", "clock_q_drift"),
                                             ("star", "q_bs")])
def test_missing_sensor_spec_is_refused_naming_group_and_attribute(path, group, attr):
    with h5py.File(path, "a") as h5:
        del h5[group].attrs[attr]
    with pytest.raises(FgnavInputError, match=rf"run\.h5: '/{group}' attribute '{attr}' is missing"):
        read_runlog(path)


@pytest.mark.parametrize(("group", "attr", "value", "message"), [
    ("imu", "gyro_bias_tau_s", 0.0, "must be > 0"),
    ("gnss", "pseudorange_sigma", -15.0, "must be > 0"),
    ("gnss", "clock_beta", -1e-3, "must be >= 0"),
    ("gnss", "lever_arm_b", np.zeros(2), r"shape \(3,\)"),
    ("star", "q_bs", np.array([1.0, 1.0, 0.0, 0.0]), "unit quaternion"),
    ("star", "sigma_cross", np.nan, "finite"),
])
def test_bad_sensor_spec_value_is_refused_with_value(path, group, attr, value, message):
    with h5py.File(path, "a") as h5:
        h5[group].attrs[attr] = value
    with pytest.raises(FgnavInputError, match=rf"'/{group}' attribute '{attr}' is .*{message}"):
        read_runlog(path)


def test_specs_are_typed_fields_not_strings(path):
    log = read_runlog(path)
    assert isinstance(log.imu.spec.gyro_bias_tau_s, float)
    assert log.gnss.spec.lever_arm_b.shape == (3,)
    assert log.gnss.spec.ephemeris_source == "builtin"
    with pytest.raises(AttributeError):
        log.imu.spec.rate_hz = 50.0  # frozen: read once, trusted inside


def test_star_covariance_not_positive_definite_is_refused_with_its_row(path):
    cov = np.tile(np.diag([1e-8, 1e-8, 1e-7]), (2, 1, 1))
    cov[1, 2, 2] = -1e-7
    with h5py.File(path, "a") as h5:
        h5["star"]["cov"] = cov
    with pytest.raises(FgnavInputError, match=r"'/star/cov' row 1 is not a positive-definite covariance"):
        read_runlog(path)


def test_star_covariance_is_symmetrised_at_read(path):
    cov = np.tile(np.diag([1e-8, 2e-8, 1e-7]), (2, 1, 1))
    cov[:, 0, 1] = 2e-9
    with h5py.File(path, "a") as h5:
        h5["star"]["cov"] = cov
    back = read_runlog(path).star.cov
    np.testing.assert_array_equal(back, np.swapaxes(back, 1, 2))
    np.testing.assert_allclose(back[:, 0, 1], 1e-9, rtol=1e-12)


def test_unsorted_group_time_is_refused_with_its_row(path):
    with h5py.File(path, "a") as h5:
        t = h5["gnss/t"][()]
        t[4] = -1.0
        h5["gnss/t"][...] = t
    with pytest.raises(FgnavInputError, match=r"'/gnss/t' is not sorted in time \(row 4"):
        read_runlog(path)


def _vectors(n: int = 4) -> dict:
    rng = np.random.default_rng(2)
    return {"t": np.repeat([0.0, 1.0], n // 2), "body": rng.normal(size=(n, 3)) * 3.0,
            "catalog": rng.normal(size=(n, 3)), "sigma": np.full(n, 2e-5)}


def test_star_vectors_are_unit_vectors_with_frame_bounds():
    vec = StarVectorLog.from_arrays(None, _vectors(6))
    np.testing.assert_allclose(np.linalg.norm(vec.body, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(vec.catalog, axis=1), 1.0, rtol=1e-15)
    t_unique, bounds = vec.frame_bounds()
    np.testing.assert_array_equal(t_unique, [0.0, 1.0])
    np.testing.assert_array_equal(bounds, [0, 3, 6])
    np.testing.assert_array_equal(vec.frame, [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(vec.hip, 0)


@pytest.mark.parametrize(("name", "value", "message"), [
    ("sigma", np.array([2e-5, 0.0, 2e-5, 2e-5]), r"'/star_vectors/sigma' row 1 is 0.0; needs > 0 rad"),
    ("body", np.zeros((3, 3)), r"'/star_vectors/body' has shape \(3, 3\), expected \(4, 3\)"),
    ("catalog", np.array([[1.0, 0, 0], [0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]),
     r"'/star_vectors/catalog' row 1 is not a direction"),
])
def test_bad_star_vectors_are_refused_naming_the_dataset(name, value, message):
    arrays = _vectors()
    arrays[name] = value
    with pytest.raises(FgnavInputError, match=message):
        StarVectorLog.from_arrays("run.h5", arrays)


def test_star_vectors_round_trip(tmp_path):
    log = _log()
    log.star_vectors = StarVectorLog.from_arrays(None, _vectors())
    back = read_runlog(write_runlog(tmp_path / "run.h5", log)).star_vectors
    for name in ("t", "frame", "body", "catalog", "sigma", "hip"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log.star_vectors, name))
