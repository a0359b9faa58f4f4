"""Online rejection of GNSS rows in the incremental smoothers (``reject_sigma``): each keyframe's pseudoranges
and rates are tested against the prediction before they enter the graph, the receiver clock taken out as the
epoch's median, and the rows beyond the gate are left out (GATED), pseudorange and rate together.

Faults are injected into the read run log's arrays (or by the simulator's ``[[fault]]`` table), so truth knows
exactly which rows are bad."""

from __future__ import annotations

import numpy as np
import pytest
from scenario_cuts import add_pseudorange_outliers, cut_scenario, rms3, state_errors

from fgnav.config import scenario_text_with
from fgnav.errors import FgnavInputError
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.runlog import read_runlog
from fgnav.smoother.incremental import run_fixedlag, run_isam2, screen_gnss_rows
from fgnav.smoother.options import FixedLagOptions, Isam2Options, SmootherOptions

C_MS = 299_792.458  # one millisecond of receiver clock, m
REJECT = Isam2Options(reject_sigma=4.5)


@pytest.fixture(scope="module")
def run_path(tmp_path_factory):
    """A 300 s cut of the continuous paper scenario (8-12 satellites, star tracker at 1 Hz)."""
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("isam2_reject")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_continuous", 300.0), tmp / "run.h5")
    return path


@pytest.fixture(scope="module")
def clean(run_path):
    log = read_runlog(run_path)
    return log, run_isam2(log)["isam2"]


def _rows(est, kind: MeasKind) -> np.ndarray:
    m = est.monitor
    return m["meas_status"][m["meas_kind"] == kind]


def test_gate_takes_the_clock_out_and_finds_one_faulty_row():
    """Analytic epoch: six rows sharing a 1 km clock error and 1 m/s of drift, one pseudorange 100 m off and
    another rate 1.5 m/s off; sigma 15 m and 0.2 m/s, P_r = 1 m^2 I. The common clock rejects nothing; the
    two faulty rows (and only they) go."""
    los = np.eye(3)[[0, 1, 2, 0, 1, 2]]
    rho = np.array([1000.0, 1003.0, 997.0, 1100.0, 1001.0, 999.0])
    rate = np.array([1.0, 1.1, 0.9, 1.0, 2.5, 1.05])
    rej, z_rho, z_rate = screen_gnss_rows(rho, rate, los, np.eye(3), np.zeros((3, 3)), 15.0, 0.2, 4.5)
    np.testing.assert_array_equal(rej, [False, False, False, True, True, False])
    assert z_rho[3] == pytest.approx((1100.0 - 1000.5) / np.sqrt(226.0))
    # the same epoch without the faulty rows rejects nothing whatever the clock
    ok = np.array([0, 1, 2, 5])
    assert not screen_gnss_rows(rho[ok] + 5e5, rate[ok] - 30.0, los[ok], np.eye(3), np.zeros((3, 3)), 15.0,
                                0.2, 4.5)[0].any()
    # a prediction 100 m off along one axis with P_r honest about it (60 m sigma) rejects nothing either
    off = rho + 100.0 * los[:, 0]
    assert not screen_gnss_rows(off[ok], rate[ok], los[ok], 3600.0 * np.eye(3), np.zeros((3, 3)), 15.0, 0.2,
                                4.5)[0].any()


def test_off_by_default_is_bit_identical(run_path, clean):
    """reject_sigma = 0 (the default) is today's iSAM2: the same estimates to the bit, nothing GATED."""
    _, ref = clean
    est = run_isam2(read_runlog(run_path), None, Isam2Options(reject_sigma=0.0))["isam2"]
    np.testing.assert_array_equal(est.r_eci, ref.r_eci)
    np.testing.assert_array_equal(est.v_eci, ref.v_eci)
    assert "gnss_rows_gated" not in est.attrs
    assert not np.any(_rows(est, MeasKind.PSEUDORANGE) == MeasStatus.GATED)


def test_online_rejection_of_pseudorange_outliers(run_path, clean):
    """5 % of the pseudoranges 10 sigma (150 m) off: every faulty row is GATED (with its rate), under 1 % of the
    clean rows are, and the position error stays within 1.5x the fault-free run, final and online."""
    log_clean, ref = clean
    log = read_runlog(run_path)
    bad = add_pseudorange_outliers(log, 0.05, 10.0)
    out = run_isam2(log, SmootherOptions(robust="huber"), REJECT)
    est = out["isam2"]
    status = _rows(est, MeasKind.PSEUDORANGE)
    rate = _rows(est, MeasKind.PSEUDORANGE_RATE)
    assert np.all(status[bad] == MeasStatus.GATED) and np.all(rate[bad] == MeasStatus.GATED)
    assert np.mean(status[~bad] == MeasStatus.GATED) < 0.01
    assert est.attrs["gnss_rows_gated"] == np.sum(status == MeasStatus.GATED)
    e_ref = rms3(state_errors(ref, log_clean)[0])
    e = rms3(state_errors(est, log)[0])
    assert e < 1.5 * e_ref, f"position RMS {e:.2f} m against {e_ref:.2f} m fault-free"
    online_ref = run_isam2(log_clean)["isam2-online"]
    e_on = rms3(state_errors(out["isam2-online"], log)[0])
    assert e_on < 1.5 * rms3(state_errors(online_ref, log_clean)[0])


def test_online_rejection_of_a_failing_satellite_clock(tmp_path, clean):
    """A satellite clock failure (100 m, then 1 m/s) on PRN 7 over 100-250 s, injected by the simulator (same
    seed, so the same noise as the clean run): every pseudorange and rate of PRN 7 in the window is GATED, and
    the position error stays within 1.5x the fault-free run."""
    from fgnav.sim import simulate_to_file

    log_clean, ref = clean
    path = cut_scenario(tmp_path, "lu2011_continuous", 300.0)
    text = scenario_text_with(path, {"fault": [{"type": "satellite_clock", "start_s": 100.0, "end_s": 250.0,
                                                "prn": 7, "jump_m": 100.0, "ramp_mps": 1.0}]})
    path.write_text(text)
    run, _ = simulate_to_file(path, tmp_path / "clock.h5")
    log = read_runlog(run)
    est = run_isam2(log, None, REJECT)["isam2"]
    m = est.monitor
    window = (m["meas_prn"] == 7) & (m["meas_t"] >= 100.0) & (m["meas_t"] < 250.0)
    rate = m["meas_kind"] == MeasKind.PSEUDORANGE_RATE
    rho = m["meas_kind"] == MeasKind.PSEUDORANGE
    assert np.sum(window & rho) >= 100
    assert np.all(m["meas_status"][window & rho] == MeasStatus.GATED)
    assert np.all(m["meas_status"][window & rate] == MeasStatus.GATED)
    assert np.mean(m["meas_status"][rho & ~window] == MeasStatus.GATED) < 0.01
    e_ref = rms3(state_errors(ref, log_clean)[0])
    e = rms3(state_errors(est, log)[0])
    assert e < 1.5 * e_ref, f"position RMS {e:.2f} m against {e_ref:.2f} m fault-free"


@pytest.mark.parametrize("method", ["isam2", "fixedlag"])
def test_receiver_clock_jump_gates_nothing(run_path, method):
    """Every pseudorange from t = 150 s on grows by 1 ms of clock (299,792 m): the jump is found (default
    clock-jump handling) and, common to every row, is no row's fault: nothing GATED. (The gate's own median
    takes any common clock error out: see the analytic case above.)"""
    log = read_runlog(run_path)
    log.gnss.pseudorange = log.gnss.pseudorange + np.where(log.gnss.t >= 150.0, C_MS, 0.0)
    if method == "isam2":
        est = run_isam2(log, None, REJECT)["isam2"]
    else:
        est = run_fixedlag(log, None, FixedLagOptions(reject_sigma=4.5))["fixedlag"]
    np.testing.assert_allclose(est.attrs["clock_jump_t"], [150.0])
    assert est.attrs["gnss_rows_gated"] == 0
    assert not np.any(_rows(est, MeasKind.PSEUDORANGE) == MeasStatus.GATED)
    assert not np.any(_rows(est, MeasKind.PSEUDORANGE_RATE) == MeasStatus.GATED)


def test_reject_sigma_must_not_be_negative():
    with pytest.raises(FgnavInputError, match="reject_sigma"):
        Isam2Options(reject_sigma=-1.0)
    with pytest.raises(FgnavInputError, match=r"\[fixedlag\] reject_sigma"):
        FixedLagOptions(reject_sigma=float("nan"))
