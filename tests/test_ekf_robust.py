"""The robust EKF (methods ekf-robust, ekf-robust-rts): epoch RAIM/FDE, receiver clock jumps, iterated and Huber
updates, on synthetic algebra and on short cuts of the paper's continuous scenario with injected faults."""

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
from scenario_cuts import cut_scenario, state_errors
from scipy.optimize import minimize
from scipy.stats import chi2

from fgnav import attitude as att
from fgnav.baselines.ekf import EkfOptions, EkfRobustOptions, run_ekf
from fgnav.baselines.ekf.engine import gated_joseph_update, iterated_update
from fgnav.baselines.ekf.fde import fde_statistics, raim_fde
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.runlog import read_runlog

C = 299792458.0
ARCSEC = np.pi / 180 / 3600
SETTLED_S = 60.0


# ---- engine level: the block update and the screening, against independent algebra ----

def _random_problem(rng, n=6, m=4):
    A = rng.standard_normal((n, n))
    P = A @ A.T + n * np.eye(n)
    H = rng.standard_normal((m, n))
    R = rng.uniform(0.5, 2.0, m)
    dx0 = rng.standard_normal(n) * 0.3
    return P, H, R, dx0


def test_iterated_update_equals_the_ekf_on_a_linear_measurement():
    """On y = H x + v every iteration relinearises to the same line: 1 and 5 iterations give the EKF, which is
    also the sequence of scalar Joseph updates."""
    rng = np.random.default_rng(3)
    P, H, R, dx0 = _random_problem(rng)
    y = rng.standard_normal(len(R))

    def linear(eta):
        return (y, H) if eta is None else (y - H @ eta, H)

    one = iterated_update(P, dx0, linear, R, iterations=1)
    five = iterated_update(P, dx0, linear, R, iterations=5)
    dx, P_seq = dx0.copy(), P
    for j in range(len(R)):
        _, P_seq = gated_joseph_update(P_seq, dx, y[j], H[j], R[j], np.inf, slice(None), np.eye(len(dx0)))
    np.testing.assert_allclose(one.dx, dx, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(one.P, P_seq, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(five.dx, one.dx, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(five.P, one.P, rtol=1e-12, atol=1e-13)


def test_iterated_update_reaches_the_map_estimate_of_a_range_measurement():
    """A range from a nearby beacon (strongly nonlinear): the iterated update converges to the minimiser of the
    MAP cost (dx - dx0)^T P^-1 (dx - dx0) + sum (z - |x + dx - s|)^2 / R (Gauss-Newton), the EKF does not."""
    rng = np.random.default_rng(5)
    P = np.diag([400.0, 400.0])
    x_nom = np.zeros(2)
    beacons = np.array([[30.0, 5.0], [-10.0, 25.0]])
    truth = np.array([12.0, -9.0])
    R = np.array([0.25, 0.25])
    z = np.linalg.norm(truth - beacons, axis=1) + rng.standard_normal(2) * 0.5
    dx0 = np.zeros(2)

    def linearise(eta):
        x = x_nom + (np.zeros(2) if eta is None else eta)
        d = x - beacons
        rng_ = np.linalg.norm(d, axis=1)
        return z - rng_, d / rng_[:, None]

    def cost(dx):
        return dx @ np.linalg.solve(P, dx) + np.sum((z - np.linalg.norm(x_nom + dx - beacons, axis=1)) ** 2 / R)

    best = minimize(cost, truth - x_nom, method="BFGS", tol=1e-14).x
    ekf = iterated_update(P, dx0, linearise, R, iterations=1)
    iekf = iterated_update(P, dx0, linearise, R, iterations=30)
    assert np.linalg.norm(iekf.dx - best) < 1e-6
    assert np.linalg.norm(ekf.dx - best) > 100 * np.linalg.norm(iekf.dx - best)


def test_huber_without_outliers_is_the_plain_update_and_bounds_an_outlier():
    rng = np.random.default_rng(7)
    P, H, R, dx0 = _random_problem(rng)
    S = H @ P @ H.T + np.diag(R)
    # innovations within 1.5 sigma of S_ii: no weight below 1 at k = 2
    nu = np.sqrt(np.diag(S)) * np.array([1.5, -0.7, 0.2, -1.1])
    y = nu + H @ dx0

    def linear(eta):
        return (y, H) if eta is None else (y - H @ eta, H)

    plain = iterated_update(P, dx0, linear, R)
    huber = iterated_update(P, dx0, linear, R, huber_k=2.0)
    np.testing.assert_array_equal(huber.weight, np.ones(4))
    np.testing.assert_allclose(huber.dx, plain.dx, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(huber.P, plain.P, rtol=1e-14, atol=1e-15)
    # an 8-sigma row gets w = k / 8 = 0.25, i.e. the plain update with that row's variance R / w
    y_out = y.copy()
    y_out[2] += (8.0 - 0.2) * np.sqrt(S[2, 2])
    out = iterated_update(P, dx0, lambda eta: (y_out, H) if eta is None else (y_out - H @ eta, H), R, huber_k=2.0)
    assert out.weight[2] == pytest.approx(0.25, rel=1e-12) and np.all(out.weight[[0, 1, 3]] == 1.0)
    R_inflated = R.copy()
    R_inflated[2] /= 0.25
    ref = iterated_update(P, dx0, lambda eta: (y_out, H), R_inflated)
    np.testing.assert_allclose(out.dx, ref.dx, rtol=1e-12)


def test_w_test_is_the_drop_of_the_epoch_statistic_when_a_row_is_removed():
    rng = np.random.default_rng(11)
    A = rng.standard_normal((7, 7))
    S = A @ A.T + np.eye(7)
    nu = rng.standard_normal(7)
    T, w2 = fde_statistics(nu, S)
    for i in range(7):
        keep = np.arange(7) != i
        T_minus = nu[keep] @ np.linalg.solve(S[np.ix_(keep, keep)], nu[keep])
        assert T - w2[i] == pytest.approx(T_minus, rel=1e-10)


def test_raim_false_alarm_rate_and_exclusion_of_a_single_outlier():
    """Monte Carlo over fault-free epochs: with the local test off the exclusion rate is the global test's
    false-alarm probability; one 20-sigma row among ten is the one excluded, and only it."""
    rng = np.random.default_rng(13)
    m, n_epochs, pfa = 10, 20000, 0.01
    A = rng.standard_normal((m, m)) * 0.3
    S = A @ A.T + np.eye(m)
    L = np.linalg.cholesky(S)
    excluded = 0
    for _ in range(n_epochs):
        excluded += int(not raim_fde(L @ rng.standard_normal(m), S, pfa, np.inf, 4).keep.all())
    sigma = np.sqrt(pfa * (1 - pfa) / n_epochs)
    assert abs(excluded / n_epochs - pfa) < 4 * sigma
    for _ in range(50):
        nu = L @ rng.standard_normal(m)
        nu[6] += 20.0 * np.sqrt(S[6, 6])
        screening = raim_fde(nu, S, 1e-5, float(chi2.ppf(0.99999, 1)), 4)
        assert screening.passed and np.flatnonzero(~screening.keep).tolist() == [6]


# ---- the filter on short simulated runs with faults injected into the read log ----

@pytest.fixture(scope="module")
def run450(tmp_path_factory):
    from fgnav.sim import simulate_to_file

    tmp = tmp_path_factory.mktemp("ekf_robust")
    path, _ = simulate_to_file(cut_scenario(tmp, "lu2011_continuous", 450.0, file_name="c450.toml"), tmp / "c450.h5")
    return path


def _errors(est, log):
    dr, dv, _ = state_errors(est, log)
    s = est.t >= SETTLED_S
    pos, vel = np.linalg.norm(dr[s], axis=1), np.linalg.norm(dv[s], axis=1)
    return {"pos_rms": float(np.sqrt(np.mean(pos**2))), "pos_max": float(pos.max()),
            "vel_rms": float(np.sqrt(np.mean(vel**2))), "vel_max": float(vel.max())}


@pytest.fixture(scope="module")
def fault_free(run450):
    log = read_runlog(run450)
    ests = run_ekf(log, EkfRobustOptions(), rts=True, method="ekf-robust")
    return log, ests, {k: _errors(v, log) for k, v in ests.items()}


def _busiest_prn(log) -> int:
    prns, counts = np.unique(log.gnss.prn, return_counts=True)
    return int(prns[np.argmax(counts)])


def _gated(est, kind):
    m = est.monitor
    rows = (m["meas_kind"] == kind) & (m["meas_status"] == MeasStatus.GATED)
    return m["meas_t"][rows], m["meas_prn"][rows]


def test_a_2_km_pseudorange_error_is_excluded_exactly(run450, fault_free):
    log = read_runlog(run450)
    g, prn = log.gnss, _busiest_prn(log)
    bad = (g.prn == prn) & (g.t >= 150.0) & (g.t < 210.0)
    g.pseudorange[bad] += 2000.0
    ests = run_ekf(log, EkfRobustOptions(), rts=True, method="ekf-robust")
    est = ests["ekf-robust"]
    t, p = _gated(est, MeasKind.PSEUDORANGE)
    assert np.all(p == prn) and np.array_equal(np.sort(t), g.t[bad])
    t_rate, p_rate = _gated(est, MeasKind.PSEUDORANGE_RATE)  # its rate goes with it
    assert np.all(p_rate == prn) and np.array_equal(np.sort(t_rate), g.t[bad])
    for name in ("ekf-robust", "ekf-robust-rts"):
        err, ref = _errors(ests[name], log), fault_free[2][name]
        assert err["pos_rms"] < 2 * ref["pos_rms"] and err["pos_max"] < 2 * ref["pos_max"], (name, err, ref)
        assert err["vel_rms"] < 2 * ref["vel_rms"], (name, err, ref)
    # the smoother keeps the filter's monitor rows: what the filter excluded stays out
    np.testing.assert_array_equal(ests["ekf-robust-rts"].monitor["meas_status"], est.monitor["meas_status"])


def test_a_satellite_clock_failure_is_excluded_from_its_start_to_its_end(run450, fault_free):
    """100 m + 1 m/s from 150 s to 330 s on one satellite: its pseudoranges (6.5 sigma at once) and rates
    (5 sigma) are GATED over exactly that window and nothing else; the plain filter, whose one-row gate throws
    out the pseudoranges but takes most of the biased rates, ends far worse."""
    log = read_runlog(run450)
    g, prn = log.gnss, _busiest_prn(log)
    bad = (g.prn == prn) & (g.t >= 150.0) & (g.t < 330.0)
    g.pseudorange[bad] += 100.0 + 1.0 * (g.t[bad] - 150.0)
    g.pseudorange_rate[bad] += 1.0
    ests = run_ekf(log, EkfRobustOptions(), rts=True, method="ekf-robust")
    for kind in (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE):
        t, p = _gated(ests["ekf-robust"], kind)
        assert np.all(p == prn) and np.array_equal(np.sort(t), g.t[bad]), kind
    robust = _errors(ests["ekf-robust"], log)
    ref = fault_free[2]["ekf-robust"]
    assert robust["pos_rms"] < 2 * ref["pos_rms"] and robust["vel_rms"] < 2 * ref["vel_rms"]
    rts, ref_rts = _errors(ests["ekf-robust-rts"], log), fault_free[2]["ekf-robust-rts"]
    assert rts["pos_rms"] < 2 * ref_rts["pos_rms"] and rts["vel_rms"] < 2 * ref_rts["vel_rms"]
    plain = _errors(run_ekf(log, EkfOptions())["ekf"], log)
    assert plain["pos_max"] > 2 * robust["pos_max"] and plain["vel_rms"] > 2 * robust["vel_rms"]


def test_a_satellite_clock_ramp_is_excluded_by_its_rate_before_its_range_is_large(run450, fault_free):
    """1 m/s from 150 s without a step: the rate (5 sigmas) fails the test within seconds and takes the
    satellite's pseudorange out with it, long before the range error (1 m per second) would fail its own test
    (about 65 m, 4.4 sigmas of S); most epochs of the window are excluded (a 5-sigma rate passes the 4.4-sigma
    w-test now and then), none outside it."""
    log = read_runlog(run450)
    g, prn = log.gnss, _busiest_prn(log)
    bad = (g.prn == prn) & (g.t >= 150.0) & (g.t < 330.0)
    g.pseudorange[bad] += g.t[bad] - 150.0
    g.pseudorange_rate[bad] += 1.0
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    for kind in (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE):
        t, p = _gated(est, kind)
        assert np.all(p == prn) and np.all((t >= 150.0) & (t < 330.0)), kind
        assert t.min() < 155.0 and len(t) > 0.7 * bad.sum(), (kind, t.min(), len(t))
    err, ref = _errors(est, log), fault_free[2]["ekf-robust"]
    assert err["pos_max"] < 2 * ref["pos_max"] and err["vel_rms"] < 2 * ref["vel_rms"], (err, ref)


def _clock_jump_log(run450, t_jump=250.0, seconds=1e-3):
    log = read_runlog(run450)
    g = log.gnss
    g.pseudorange[g.t >= t_jump] += seconds * C
    return log


def test_a_1_ms_receiver_clock_jump_rejects_no_satellite_and_the_clock_follows(run450, fault_free):
    log = _clock_jump_log(run450)
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    assert np.allclose(est.attrs["clock_jump_t"], [250.0]) and abs(est.attrs["clock_jump_m"][0] - 1e-3 * C) < 50.0
    assert not np.any(est.monitor["meas_status"] == MeasStatus.GATED)
    # the estimate follows the truth clock plus the step
    tr = log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    step = np.where(est.t >= 250.0, 1e-3 * C, 0.0)
    cb_err = est.clock_bias - tr.clock_bias[k] - step
    s = est.t >= SETTLED_S
    assert np.max(np.abs(cb_err[s])) < 15.0
    err, ref = _errors(est, log), fault_free[2]["ekf-robust"]
    assert err["pos_rms"] < 1.2 * ref["pos_rms"] and err["vel_rms"] < 1.2 * ref["vel_rms"]
    # without the jump handling every later pseudorange is refused
    plain = run_ekf(log, EkfOptions())["ekf"]
    t, _ = _gated(plain, MeasKind.PSEUDORANGE)
    assert np.array_equal(np.sort(t), np.sort(log.gnss.t[log.gnss.t >= 250.0]))


def test_clock_jumps_given_by_hand_are_applied_by_the_plain_filter(run450):
    log = _clock_jump_log(run450, 200.0, 2e-3)
    jumps = SimpleNamespace(t=np.array([200.0]), size_m=np.array([2e-3 * C]))
    est = run_ekf(log, EkfOptions(), clock_jumps=jumps)["ekf"]
    assert not np.any(est.monitor["meas_status"] == MeasStatus.GATED)
    np.testing.assert_array_equal(est.attrs["clock_jump_m"], [2e-3 * C])


def test_a_clock_jump_inside_an_outage_is_found_in_the_first_innovations_after_it(tmp_path):
    """The log's detector compares no epochs across a 100 s GNSS and star outage; the filter's prediction does:
    a 1 ms jump at 250 s inside the outage 200-300 s is added at the first epoch after it, nothing is rejected
    and the errors after it are those of the same run without the jump."""
    from fgnav.sim import simulate_to_file

    path, _ = simulate_to_file(cut_scenario(tmp_path, "lu2011_continuous", 400.0, outages=[(200.0, 300.0)]),
                               tmp_path / "outage.h5")
    ref = run_ekf(read_runlog(path), EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    log = _clock_jump_log(path, 250.0, 1e-3)
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    first_after = log.gnss.t[log.gnss.t >= 250.0].min()
    assert first_after >= 300.0 and np.allclose(est.attrs["clock_jump_t"], [first_after])
    # the size holds the clock's prediction error over the outage too (181 m here); the update takes that out
    assert abs(est.attrs["clock_jump_m"][0] - 1e-3 * C) < 500.0
    assert not np.any(est.monitor["meas_status"] == MeasStatus.GATED)
    assert len(ref.attrs["clock_jump_t"]) == 0
    tr = log.truth
    after = est.t >= first_after + 10.0
    k = np.searchsorted(tr.t, est.t[after] - 1e-9)
    assert np.max(np.abs(est.clock_bias[after] - tr.clock_bias[k] - 1e-3 * C)) < 15.0
    err, err_ref = _errors(est, log), _errors(ref, log)
    assert err["pos_rms"] < 1.1 * err_ref["pos_rms"] and err["vel_rms"] < 1.1 * err_ref["vel_rms"]


def test_fault_free_runs_exclude_under_a_thousandth_of_the_epochs(tmp_path):
    from fgnav.sim import simulate_to_file

    path, _ = simulate_to_file(cut_scenario(tmp_path, "lu2011_continuous", 1800.0, seed=7), tmp_path / "c1800.h5")
    log = read_runlog(path)
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    m = est.monitor
    gnss = np.isin(m["meas_kind"], (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE))
    bad_epochs = np.unique(m["meas_t"][gnss & (m["meas_status"] == MeasStatus.GATED)])
    assert len(bad_epochs) < 1e-3 * len(np.unique(log.gnss.t)), bad_epochs
    assert len(est.attrs["clock_jump_t"]) == 0


# ---- star frames through the 3-dof gate ----

def test_a_misidentified_star_frame_is_gated(run450, fault_free):
    log = read_runlog(run450)
    st = log.star
    i = int(np.searchsorted(st.t, 250.0))
    st.q_ib[i] = att.quat_multiply(st.q_ib[i], att.quat_from_rotvec(np.radians([2.0, 0.0, 0.0])))
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    t, _ = _gated(est, MeasKind.STAR)
    assert t.tolist() == [st.t[i]]
    _, _, dth = state_errors(est, log)
    _, _, dth_ref = state_errors(fault_free[1]["ekf-robust"], log)
    s = est.t >= SETTLED_S
    # the run without that one frame (about the boresight a frame carries 100 arcsec), not a pull of 2 deg
    assert np.max(np.abs(dth[s] - dth_ref[s])) < 10.0 * ARCSEC


@pytest.mark.parametrize("jump_arcsec", [300.0, 100.0])
def test_a_star_tracker_bias_jump_is_flagged_not_silently_absorbed(run450, jump_arcsec):
    """A bias step of the star tracker about body x (cross-boresight, 20 arcsec noise) at 250 s. 300 arcsec:
    every frame is GATED for ``star_lockout_reset_s`` (60 s) while the attitude stays on the gyro (within 10
    arcsec), then the filter widens its attitude covariance, takes the tracker back (one reset in the
    attributes) and ends on the biased attitude: a permanent step is a new attitude reference. 100 arcsec:
    the first frames are GATED (the step is seen), then, as the attitude variance grows on the gyro alone, the
    biased frames pass the gate and the filter takes the bias: the monitors show the gated frames at the step,
    but the estimate ends on the biased attitude (no state can tell a constant star bias from the attitude)."""
    log = read_runlog(run450)
    st = log.star
    after = st.t >= 250.0
    st.q_ib[after] = att.quat_multiply(st.q_ib[after], att.quat_from_rotvec(np.array([jump_arcsec * ARCSEC, 0, 0])))
    est = run_ekf(log, EkfRobustOptions(), method="ekf-robust")["ekf-robust"]
    t, _ = _gated(est, MeasKind.STAR)
    _, _, dth = state_errors(est, log)
    late = est.t >= 350.0
    assert len(t) and t.min() <= 252.0 and np.all(t >= 250.0)
    if jump_arcsec >= 300.0:
        reset = np.atleast_1d(est.attrs["star_reset_t"])
        assert reset.size == 1 and 309.0 <= reset[0] <= 311.0
        assert np.array_equal(t, st.t[after & (st.t < reset[0])])
        held = (est.t >= 250.0) & (est.t < reset[0])
        assert np.max(np.abs(dth[held, 0])) < 10 * ARCSEC
        assert np.abs(np.mean(dth[est.t >= 400.0, 0]) / ARCSEC + jump_arcsec) < 0.2 * jump_arcsec
    else:
        assert len(t) < 60 and t.max() < 310.0
        assert np.abs(np.mean(dth[late, 0]) / ARCSEC + jump_arcsec) < 0.2 * jump_arcsec


def test_iterating_the_filter_changes_nothing_measurable_on_the_paper_orbit(run450, fault_free):
    """Three relinearisations of every GNSS and star update against one: the pseudorange's curvature over a
    metre-level state error (|dr|^2 / 2 rho ~ 1e-7 m) and the Log map over arcseconds leave the solution where it
    was, and every row keeps its status."""
    log = read_runlog(run450)
    one = fault_free[1]["ekf-robust"]
    three = run_ekf(log, dataclasses.replace(EkfRobustOptions(), iterations=3), method="ekf-robust")["ekf-robust"]
    np.testing.assert_array_equal(three.monitor["meas_status"], one.monitor["meas_status"])
    assert np.max(np.abs(three.r_eci - one.r_eci)) < 1e-3
    assert np.max(np.abs(three.v_eci - one.v_eci)) < 1e-5
    assert np.max(np.abs(att.attitude_error_body(one.q_ib, three.q_ib))) < 0.01 * ARCSEC


# ---- the methods ----

def test_the_robust_methods_run_from_one_section_and_say_their_options(run450, tmp_path):
    from fgnav.methods import plan_runs, run_estimates

    assert plan_runs(["ekf", "ekf-robust", "ekf-robust-rts"]) == {"ekf-robust-rts": ["ekf-robust", "ekf-robust-rts"],
                                                                   "ekf": ["ekf"]}
    config = tmp_path / "nav.toml"
    config.write_text("[ekf_robust]\nraim_false_alarm = 1e-4\n")
    ests = run_estimates("ekf-robust-rts", run450, config)
    assert set(ests) == {"ekf-robust", "ekf-robust-rts"}
    for est in ests.values():
        used = json.loads(est.attrs["options"])["ekf_robust"]
        assert used["raim"] and used["clock_jumps"] and used["robust"] == "huber"
        assert used["raim_false_alarm"] == 1e-4 and est.attrs["raim_false_alarm"] == 1e-4
    assert dataclasses.asdict(EkfOptions()) != dataclasses.asdict(EkfRobustOptions())
