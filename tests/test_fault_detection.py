"""Every simulated fault type against the strongest filter (``ekf-robust``): detected with the expected
monitor entries, or absorbed, on a 300 s cut of the continuous paper scenario against the same seed's
fault-free run (the fault stream is separate: the sensor noise is the same)."""

from __future__ import annotations

import numpy as np
import pytest
from scenario_cuts import cut_scenario, rms3, state_errors

from fgnav.config import scenario_text_with
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.detections import detection_summary
from fgnav.methods import run_estimates
from fgnav.runlog import read_runlog
from fgnav.sim import simulate_to_file


def _run(tmp_path, name: str, faults: list[dict]):
    path = cut_scenario(tmp_path, "lu2011_continuous", 300.0, file_name=f"{name}.toml")
    if faults:
        path.write_text(scenario_text_with(path, {"fault": faults}))
    run, _ = simulate_to_file(path, tmp_path / f"{name}.h5")
    log = read_runlog(run)
    return log, run_estimates("ekf-robust", run)["ekf-robust"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    log, est = _run(tmp_path_factory.mktemp("clean"), "clean", [])
    dr, _, dth = state_errors(est, log)
    return log, est, rms3(dr[30:]), rms3(dth[30:])


def test_fault_free_run_has_no_false_exclusion_epochs_above_the_rate(clean):
    log, est, _, _ = clean
    det = detection_summary(log, est)
    assert det["pseudorange"]["false_epoch_fraction"] <= 0.01  # at most 3 of 300 epochs on this short run
    assert det["star"]["false"] == 0


def test_bad_ephemeris_broadcast_as_healthy_is_excluded(tmp_path, clean):
    """PRN 7's broadcast orbit 3 km off in-track and 500 m radially (the range error is its line-of-sight
    projection, hundreds of metres): every row more than 5 sigma off is excluded, the errors stay put."""
    _, _, pos_ref, _ = clean
    log, est = _run(tmp_path, "ephemeris", [{"type": "ephemeris", "start_s": 100.0, "end_s": 250.0, "prn": 7,
                                            "error_ric_m": [500.0, 3000.0, 0.0]}])
    det = detection_summary(log, est)["pseudorange"]
    assert det["n_faulty_significant"] > 100
    assert det["missed_significant"] == 0
    assert rms3(state_errors(est, log)[0][30:]) < 2.0 * pos_ref


def test_imu_spikes_are_absorbed(tmp_path, clean):
    """30 single-sample spikes of 1 deg/s and 0.5 m/s^2 (36 arcsec and 5 mm/s each if integrated): ekf-robust
    replaces them (``imu_despike_sigma``, :mod:`fgnav.imu_spikes`); position and attitude errors within 2x of
    the fault-free run (without the replacement the attitude RMS was 2.1x)."""
    _, _, pos_ref, att_ref = clean
    log, est = _run(tmp_path, "spikes", [{"type": "imu_spike", "start_s": 0.0, "end_s": 300.0, "rate": 0.001,
                                         "gyro_deg_per_s": 1.0, "accel_mps2": 0.5}])
    dr, _, dth = state_errors(est, log)
    assert rms3(dr[30:]) < 2.0 * pos_ref
    assert rms3(dth[30:]) < 2.0 * att_ref


def test_gyro_saturation_is_recovered_by_taking_the_star_tracker_back(tmp_path, clean):
    """The gyro clipped at 0.05 deg/s for 10 s while the body turns at the orbit rate (0.062 deg/s about y): the
    attitude drifts by 0.12 deg (450 arcsec) and the star gate (attitude sigma a few arcsec) refuses every later
    frame; without ``star_lockout_reset_s`` it would never take them back (430 arcsec of pitch error to the end
    of the run, measured). After 60 s of refused frames ekf-robust widens its attitude covariance and takes the
    tracker back: from then on the attitude is at the fault-free level, and the reset is in the attributes."""
    _, _, _, att_ref = clean
    log, est = _run(tmp_path, "saturation", [{"type": "imu_saturation", "start_s": 100.0, "end_s": 110.0,
                                             "gyro_range_deg_per_s": 0.05}])
    _, _, dth = state_errors(est, log)
    reset = np.atleast_1d(est.attrs["star_reset_t"])
    assert reset.size == 1 and 160.0 <= reset[0] <= 175.0
    late = est.t >= 200.0
    assert rms3(dth[late]) < 2.0 * att_ref
    star = est.monitor["meas_kind"] == MeasKind.STAR
    gated = est.monitor["meas_status"][star] == MeasStatus.GATED
    t_star = est.monitor["meas_t"][star]
    assert np.all(~gated[t_star > reset[0]])


def test_large_star_bias_is_gated_and_the_attitude_stays_on_the_gyros(tmp_path, clean):
    """A 300 arcsec star-tracker bias for 60 s: the frames are gated (the filter does not take the bias in),
    the attitude error stays at the fault-free level."""
    _, _, _, att_ref = clean
    log, est = _run(tmp_path, "bias", [{"type": "star_bias", "start_s": 120.0, "end_s": 180.0,
                                       "bias_arcsec": [300.0, 0.0, 0.0]}])
    det = detection_summary(log, est)["star"]
    assert det["n_faulty"] == 60 and det["missed"] == 0
    _, _, dth = state_errors(est, log)
    assert rms3(dth[30:]) < 2.0 * att_ref


def test_a_gnss_gap_is_a_gap(tmp_path, clean):
    _, _, pos_ref, _ = clean
    log, est = _run(tmp_path, "gap", [{"type": "gap", "start_s": 100.0, "end_s": 160.0, "sensors": ["gnss"]}])
    assert not np.any((log.gnss.t >= 100.0) & (log.gnss.t < 160.0))
    assert rms3(state_errors(est, log)[0][30:]) < 2.0 * pos_ref
