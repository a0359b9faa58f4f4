"""Robust smoothers on short simulated runs with injected faults: graduated non-convexity (truncated least
squares) and Huber on pseudoranges, robust star factors against misidentified frames, receiver clock jumps,
and a cold start (10 km, 10 m/s, 10 deg, no star tracker for the first 300 s).

Faults are injected into the read run log's arrays, so truth knows exactly which rows are bad."""

from __future__ import annotations

import numpy as np
import pytest
from scenario_cuts import SCENARIOS, add_pseudorange_outliers, cut_scenario, rms3, state_errors

from fgnav.attitude import attitude_error_body, quat_to_rotmat, rotmat_to_quat
from fgnav.config import scenario_text_with
from fgnav.errors import FgnavInputError
from fgnav.estimate import REJECT_WEIGHT, MeasKind, MeasStatus
from fgnav.runlog import read_runlog
from fgnav.smoother.batch import run_batch
from fgnav.smoother.incremental import run_fixedlag, run_isam2
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.preintegration import rotvec_to_rotmat

C_MS = 299_792.458  # one millisecond of receiver clock, m


@pytest.fixture(scope="module")
def run_path(tmp_path_factory):
    """A 300 s cut of the continuous paper scenario (8-12 satellites, star tracker at 1 Hz)."""
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("smoother_robust")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_continuous", 300.0), tmp / "run.h5")
    return path


@pytest.fixture(scope="module")
def clean(run_path):
    log = read_runlog(run_path)
    return log, run_batch(log)["batch"]


def _pseudorange_rows(est) -> tuple[np.ndarray, np.ndarray]:
    m = est.monitor
    rho = m["meas_kind"] == MeasKind.PSEUDORANGE
    return m["meas_status"][rho], m["meas_weight"][rho]


def _misidentified_frames(log, fraction: float, angle_deg: float, seed: int = 1) -> np.ndarray:
    """Rotate a random ``fraction`` of the star frames by ``angle_deg`` about random body axes; the bad frames."""
    rng = np.random.default_rng(seed)
    s = log.star
    bad = rng.random(len(s.t)) < fraction
    axes = rng.normal(size=(int(bad.sum()), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = np.array(s.q_ib, dtype=float)
    rot = quat_to_rotmat(q[bad]) @ rotvec_to_rotmat(np.radians(angle_deg) * axes)
    q[bad] = rotmat_to_quat(rot)
    s.q_ib = q
    return bad


def test_gnc_and_huber_on_a_clean_run_match_plain(clean):
    """Outlier-free run. GNC with a 5-sigma threshold finds no outlier (P(|e| > 5) = 6e-7 a row, ~2400 rows),
    so every weight is 1 and the solve is plain least squares: equal to < 1 mm. With 3 sigma, truncated least
    squares drops the Gaussian tail (expected 0.27 % of the rows, measured 0.3 %): the solution moves by a
    fraction of its sigma (< 0.5). Huber at 3 sigma only reweights the same tail: < 0.2 sigma, and no row
    below REJECT_WEIGHT (that takes a residual of 30 sigma)."""
    log, plain = clean
    gnc5 = run_batch(log, SmootherOptions(robust="gnc", robust_k=5.0))["batch"]
    status, weight = _pseudorange_rows(gnc5)
    assert np.all(weight[status != MeasStatus.UNUSED] == 1.0)
    assert np.max(np.abs(gnc5.r_eci - plain.r_eci)) < 1e-3
    gnc3 = run_batch(log, SmootherOptions(robust="gnc"))["batch"]
    status, _ = _pseudorange_rows(gnc3)
    false_rate = np.mean(status[status != MeasStatus.UNUSED] == MeasStatus.DOWNWEIGHTED)
    assert 0.0005 < false_rate < 0.01, f"3-sigma TLS dropped {false_rate:.4f} of clean rows (expected 0.0027)"
    assert np.max(np.abs(gnc3.r_eci - plain.r_eci) / plain.sigma_r) < 0.5
    huber = run_batch(log, SmootherOptions(robust="huber"))["batch"]
    status, _ = _pseudorange_rows(huber)
    assert not np.any(status == MeasStatus.DOWNWEIGHTED)
    assert np.max(np.abs(huber.r_eci - plain.r_eci) / plain.sigma_r) < 0.2


def test_gnc_rejects_pseudorange_outliers(run_path, clean):
    """5 % of the pseudoranges 10 sigma (150 m) off: GNC gives every faulty row weight 0 (DOWNWEIGHTED), drops
    under 1 % of the clean rows, and its position error stays within 1.5x the fault-free plain run (measured
    1.05x) while plain least squares degrades (measured 1.6x)."""
    log_clean, ref = clean
    e_ref = rms3(state_errors(ref, log_clean)[0])
    log = read_runlog(run_path)
    bad = add_pseudorange_outliers(log, 0.05, 10.0)
    gnc = run_batch(log, SmootherOptions(robust="gnc"))["batch"]
    plain = run_batch(log)["batch"]
    status, weight = _pseudorange_rows(gnc)
    assert np.all(status[bad] == MeasStatus.DOWNWEIGHTED) and np.all(weight[bad] < 1e-3)
    assert np.mean(status[~bad] == MeasStatus.DOWNWEIGHTED) < 0.01
    assert gnc.monitor["n_gnss_rejected"].sum() == np.sum(status == MeasStatus.DOWNWEIGHTED)
    e_gnc = rms3(state_errors(gnc, log)[0])
    e_plain = rms3(state_errors(plain, log)[0])
    assert e_gnc < 1.5 * e_ref, f"GNC position RMS {e_gnc:.2f} m against {e_ref:.2f} m fault-free"
    assert e_plain > 1.3 * e_ref, f"plain {e_plain:.2f} m: the faults should matter ({e_ref:.2f} m fault-free)"


def _misidentified_window(log, first: int, n: int, angle_deg: float) -> np.ndarray:
    """Frames first..first+n-1 all rotated by the same ``angle_deg`` about body x (one wrong star pattern)."""
    s = log.star
    bad = np.zeros(len(s.t), dtype=bool)
    bad[first : first + n] = True
    q = np.array(s.q_ib, dtype=float)
    q[bad] = rotmat_to_quat(quat_to_rotmat(q[bad]) @ rotvec_to_rotmat(np.radians([angle_deg, 0.0, 0.0])))
    s.q_ib = q
    return bad


def test_neighbour_screening_gates_isolated_misidentified_frames(run_path, clean):
    """Default options: each isolated 5-deg frame disagrees, through the gyro, with both neighbours and is
    GATED alone (no good frame lost); the attitude error stays at its fault-free level. Without the
    screening plain least squares is pulled by arcminutes."""
    log_clean, ref = clean
    a_ref = rms3(state_errors(ref, log_clean)[2])
    log = read_runlog(run_path)
    bad = _misidentified_frames(log, 0.02, 5.0)
    est = run_batch(log)["batch"]
    m = est.monitor
    star = m["meas_kind"] == MeasKind.STAR
    np.testing.assert_array_equal(m["meas_status"][star] == MeasStatus.GATED, bad)
    assert rms3(state_errors(est, log)[2]) < 1.1 * a_ref
    a_plain = rms3(state_errors(run_batch(log, SmootherOptions(star_screen=False))["batch"], log)[2])
    assert a_plain > 5 * a_ref, f"unscreened attitude RMS {a_plain * 206265:.1f} as: the faults should pull it"


@pytest.mark.parametrize("how", ["gnc", "huber"])
def test_misidentified_star_frames_are_downweighted(run_path, clean, how):
    """Without the neighbour screening: 2 % of the star frames rotated by 5 deg (900 star sigmas), plus a
    window of 4 consecutive frames with the same 5-deg error (which agree with each other, so a neighbour
    test would keep the inner ones): GNC and a Huber star loss mark every one DOWNWEIGHTED and keep the
    attitude error at its fault-free level (RMS within 1.25x)."""
    log_clean, ref = clean
    a_ref = rms3(state_errors(ref, log_clean)[2])
    log = read_runlog(run_path)
    bad = _misidentified_frames(log, 0.02, 5.0) | _misidentified_window(log, 200, 4, 5.0)
    assert bad.sum() >= 7
    opts = (SmootherOptions(robust="gnc", star_screen=False) if how == "gnc"
            else SmootherOptions(star_robust="huber", star_screen=False))
    est = run_batch(log, opts)["batch"]
    m = est.monitor
    star = m["meas_kind"] == MeasKind.STAR
    assert np.all(m["meas_status"][star][bad] == MeasStatus.DOWNWEIGHTED)
    assert np.all(m["meas_weight"][star][bad] < REJECT_WEIGHT)
    assert np.mean(m["meas_status"][star][~bad] == MeasStatus.DOWNWEIGHTED) < 0.01
    assert m["n_star_rejected"].sum() == np.sum(m["meas_status"][star] == MeasStatus.DOWNWEIGHTED)
    a_est = rms3(state_errors(est, log)[2])
    assert a_est < 1.25 * a_ref, f"{how}: attitude RMS {a_est * 206265:.1f} as, fault-free {a_ref * 206265:.1f} as"


def test_clock_jump_detection_changes_nothing_without_jumps(clean):
    """A log without jumps: nothing detected, and the solution is bit-identical with detection off."""
    log, on = clean
    off = run_batch(log, SmootherOptions(clock_jumps=False))["batch"]
    assert len(on.attrs["clock_jump_t"]) == 0 and "clock_jump_t" not in off.attrs
    np.testing.assert_array_equal(on.r_eci, off.r_eci)
    np.testing.assert_array_equal(on.clock_bias, off.clock_bias)


@pytest.mark.parametrize("method", ["batch", "isam2", "fixedlag"])
def test_receiver_clock_jump_of_one_millisecond(run_path, clean, method):
    """Every pseudorange from t = 150 s on grows by 1 ms of clock (299,792 m): the jump is found at 150 s with
    its size, no pseudorange is down-weighted for it (Huber, GNC for batch: the same rows as on the jump-free
    run, i.e. none for Huber and the 3-sigma Gaussian tail for GNC), the output clock steps by the jump (plus
    under 10 m of drift and noise) and the position stays at the jump-free run's (within 0.3 m)."""
    log_clean, _ = clean
    log = read_runlog(run_path)
    log.gnss.pseudorange = log.gnss.pseudorange + np.where(log.gnss.t >= 150.0, C_MS, 0.0)
    robust = "gnc" if method == "batch" else "huber"
    runner = {"batch": run_batch, "isam2": run_isam2, "fixedlag": run_fixedlag}[method]
    est = runner(log, SmootherOptions(robust=robust))[method]
    ref = runner(log_clean, SmootherOptions(robust=robust))[method]
    np.testing.assert_allclose(est.attrs["clock_jump_t"], [150.0])
    np.testing.assert_allclose(est.attrs["clock_jump_m"], [C_MS], atol=10.0)
    status, _ = _pseudorange_rows(est)
    np.testing.assert_array_equal(status, _pseudorange_rows(ref)[0])
    if method != "batch":
        assert not np.any(status == MeasStatus.DOWNWEIGHTED)
    before, after = est.t < 150.0, est.t >= 150.0
    step = est.clock_bias[after][0] - est.clock_bias[before][-1]
    assert abs(step - C_MS) < 10.0, f"clock step {step:.1f} m"
    np.testing.assert_allclose(est.clock_bias[after] - ref.clock_bias[after], C_MS, atol=1.0)
    assert np.max(np.linalg.norm(est.r_eci - ref.r_eci, axis=1)) < 0.3


def test_incremental_smoothers_refuse_gnc(clean):
    log, _ = clean
    for runner in (run_isam2, run_fixedlag):
        with pytest.raises(FgnavInputError, match="robust='gnc' is for the batch smoother only"):
            runner(log, SmootherOptions(robust="gnc"))


@pytest.mark.parametrize("method", ["isam2", "fixedlag"])
def test_incremental_huber_star_loss_rejects_misidentified_frames(run_path, method):
    """iSAM2 and fixed lag with Huber on the pseudoranges and the star factors (relinearising; neighbour
    screening off): the 5-deg frames are DOWNWEIGHTED and the attitude error stays within 1.25x the same
    smoother's on the fault-free run."""
    runner = run_isam2 if method == "isam2" else run_fixedlag
    opts = SmootherOptions(robust="huber", star_robust="huber", star_screen=False)
    log_clean = read_runlog(run_path)
    a_ref = rms3(state_errors(runner(log_clean, opts)[method], log_clean)[2])
    log = read_runlog(run_path)
    bad = _misidentified_frames(log, 0.02, 5.0)
    est = runner(log, opts)[method]
    m = est.monitor
    star = m["meas_kind"] == MeasKind.STAR
    assert np.all(m["meas_status"][star][bad] == MeasStatus.DOWNWEIGHTED)
    a_est = rms3(state_errors(est, log)[2])
    assert a_est < 1.25 * a_ref, f"attitude RMS {a_est * 206265:.1f} as, fault-free {a_ref * 206265:.1f} as"


@pytest.fixture(scope="module")
def warm_and_cold(tmp_path_factory):
    """The same 600 s run (same noise: the initial error has its own random stream) with the star tracker from
    300 s on, started warm (the paper's 5 m, 0.1 m/s, 0.1 deg) and cold (10 km, 10 m/s, 10 deg per axis)."""
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("cold_start")
    base = {"run.duration_s": 600.0, "outage": [{"start_s": 0.0, "end_s": 300.0, "sensors": ["star_tracker"]}]}
    cold = dict(base, **{"initial_error.position_sigma_m": 1e4, "initial_error.velocity_sigma_mps": 10.0,
                         "initial_error.attitude_sigma_deg": 10.0})
    logs = []
    for name, overrides in (("warm", base), ("cold", cold)):
        toml = tmp / f"{name}.toml"
        toml.write_text(scenario_text_with(SCENARIOS / "lu2011_continuous.toml", overrides, drop_tables=("outage",)))
        path, _ = simulate_to_file(toml, tmp / f"{name}.h5")
        logs.append(read_runlog(path))
    return logs


def test_star_screening_keeps_every_frame_of_a_cold_start(warm_and_cold):
    """The neighbour screening compares frames with each other through the gyro, never with the initial
    attitude: with 10 deg of initial error it gates nothing, like the warm start."""
    from fgnav.smoother.graph import Problem

    for log in warm_and_cold:
        star = Problem(log, SmootherOptions()).star
        assert star.gated.sum() == 0 and star.used.sum() == np.sum(log.star.t >= 300.0)


@pytest.mark.parametrize("method", ["batch", "isam2"])
def test_cold_start_converges_to_the_warm_solution(warm_and_cold, method):
    """Cold start (initial position ~30 km off here): batch and iSAM2 converge to the warm start's solution
    within its sigmas at every keyframe (the two differ only in the keyframe-0 prior; measured 0.6 sigma)."""
    warm, cold = warm_and_cold
    assert np.linalg.norm(cold.initial.r_eci - cold.truth.r_eci[0]) > 5e3
    assert np.degrees(np.linalg.norm(attitude_error_body(cold.truth.q_ib[:1], cold.initial.q_ib[None]))) > 5.0
    runner = run_batch if method == "batch" else run_isam2
    w = runner(warm)[method]
    c = runner(cold)[method]
    assert np.max(np.abs(c.r_eci - w.r_eci) / w.sigma_r) < 1.0
    assert np.max(np.abs(c.v_eci - w.v_eci) / w.sigma_v) < 1.0
    assert np.max(np.abs(attitude_error_body(w.q_ib, c.q_ib)) / w.sigma_att) < 1.0


def test_gnc_leaves_out_the_rates_of_a_failing_satellite_clock(tmp_path, clean):
    """A satellite clock failure (100 m, then 1 m/s: 5 rate sigmas) on PRN 7 over 100-250 s, injected by the
    simulator (same seed, so the same noise as the clean run): GNC rejects its pseudoranges and, with them, its
    rates (GATED), so the ramp does not pull the velocity; the position error stays within 1.5x of the
    fault-free plain run."""
    from fgnav.sim import simulate_to_file

    log_clean, ref = clean
    path = cut_scenario(tmp_path, "lu2011_continuous", 300.0)
    text = scenario_text_with(path, {"fault": [{"type": "satellite_clock", "start_s": 100.0, "end_s": 250.0,
                                                "prn": 7, "jump_m": 100.0, "ramp_mps": 1.0}]})
    path.write_text(text)
    run, _ = simulate_to_file(path, tmp_path / "clock.h5")
    log = read_runlog(run)
    est = run_batch(log, SmootherOptions(robust="gnc"))["batch"]
    m = est.monitor
    window = (m["meas_prn"] == 7) & (m["meas_t"] >= 100.0) & (m["meas_t"] < 250.0)
    rate = m["meas_kind"] == MeasKind.PSEUDORANGE_RATE
    rho = m["meas_kind"] == MeasKind.PSEUDORANGE
    assert np.all(m["meas_status"][window & rho] == MeasStatus.DOWNWEIGHTED)
    assert np.all(m["meas_status"][window & rate] == MeasStatus.GATED)
    assert est.attrs["gnc_rates_excluded"] >= 150
    # outside the failure only GNC's own tail rejections take rates out (under 1 % of them)
    assert np.mean(m["meas_status"][rate & ~window] == MeasStatus.GATED) < 0.01
    e_ref = rms3(state_errors(ref, log_clean)[0])
    e = rms3(state_errors(est, log)[0])
    assert e < 1.5 * e_ref, f"position RMS {e:.2f} m against {e_ref:.2f} m fault-free"
