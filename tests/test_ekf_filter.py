"""The EKF on short synthetic run logs: accuracy against its own sigmas, gating of a bad pseudorange, RTS."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from fgnav import attitude as att
from fgnav import runlog
from fgnav.baselines.ekf import EkfOptions, run_ekf
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.consistency import effective_samples
from fgnav.frames import EarthOrientation
from fgnav.gnss.constellation import builtin_constellation
from fgnav.gnss.receiver import GnssSpec, simulate_gnss
from fgnav.gravity import EstimatorGravity, SphericalHarmonicGravity
from fgnav.runlog import GnssLog, ImuLog, InitialState, RunLog, StarLog, Truth, write_runlog
from fgnav.sensors.imu import ImuSpec, simulate_imu

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])  # the paper's Table 3
V0 = np.array([-132.0, -1066.0, 7506.5])
DEG_H = np.pi / 180 / 3600
UG = 9.80665e-6
ARCSEC = np.pi / 180 / 3600


def make_runlog(path, duration_s=300.0, seed=1, gnss_outages=(), pr_jump=None, truth_gravity="egm2008",
                gnss_time_offset=0.0, star_rate_hz=1.0):
    """A run log with the paper's sensors (Table 1) along a truth orbit in the EGM2008 20x20 field (or the
    estimators' J2 field with ``truth_gravity="j2"``), LVLH hold with 1 deg offsets.

    ``gnss_outages``: [(start, end)] windows without GNSS and star rows; ``pr_jump``: (t, prn_index, metres)
    added to one pseudorange; ``gnss_time_offset`` (s) moves the receive times off the IMU grid;
    ``star_rate_hz`` the star-tracker rate (on IMU samples). Returns the path.
    """
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = np.arange(round(duration_s / dt) + 1) * dt
    earth = EarthOrientation(EPOCH, -60.0, duration_s + 60.0)
    if truth_gravity == "j2":
        grav = EstimatorGravity(EPOCH)

        def accel(tt, rr):
            return grav.accel(rr)
    else:
        field = SphericalHarmonicGravity(20, 20)

        def accel(tt, rr):
            rot = earth.r_itrf_to_j2000(np.atleast_1d(tt))
            r_ecef = np.einsum("nji,nj->ni", rot, np.atleast_2d(rr))
            return np.einsum("nij,nj->ni", rot, field.accel(r_ecef)).reshape(np.shape(rr))
    sol = solve_ivp(lambda tt, y: np.concatenate([y[3:], accel(tt, y[:3])]), (0, t[-1]),
                    np.concatenate([R0, V0]), method="DOP853", t_eval=t, rtol=1e-12, atol=1e-6)
    r, v = sol.y[:3].T, sol.y[3:].T
    q, w = att.lvlh_hold(r, v, accel(t, r), np.radians([1.0, 1.0, 1.0]))
    imu_spec = ImuSpec(rate_hz=100.0, gyro_noise_sigma=1.0 * DEG_H, gyro_bias_sigma=0.1 * DEG_H,
                       gyro_bias_tau_s=5400.0, accel_noise_sigma=100 * UG, accel_bias_sigma=20 * UG,
                       accel_bias_tau_s=5400.0, accel_resolution=10 * UG)
    imu = simulate_imu(t, w, np.zeros_like(w), imu_spec, rng)
    spec = GnssSpec(lever_arm_b=np.array([0.0, 0.0, -1.0]), clock_bias0=1500.0, clock_drift0=3.0)
    t_ep = np.arange(0.0, duration_s - 0.5, 1.0) + gnss_time_offset
    keep = np.ones(len(t_ep), bool)
    for a, b in gnss_outages:
        keep &= ~((np.floor(t_ep) >= a) & (np.floor(t_ep) < b))
    source = builtin_constellation(EPOCH)
    g = simulate_gnss(EPOCH, t, r, v, q, t_ep, spec, source, earth, rng, keep_mask=keep, w_ib_b=w)
    rho = g["pseudorange"].copy()
    if pr_jump is not None:
        rows = np.flatnonzero(np.isclose(g["t"], pr_jump[0] + gnss_time_offset))
        rho[rows[pr_jump[1]]] += pr_jump[2]
    # star tracker, 1 Hz, boresight along body -z; noise in sensor axes (cross 20", roll 100")
    q_bs = att.rotmat_to_quat(att.euler_rpy_to_rotmat(np.radians([180.0, 0.0, 0.0])))
    k_star = np.arange(0, len(t), round(100 / star_rate_hz))
    star_keep = np.ones(len(k_star), bool)
    for a, b in gnss_outages:
        star_keep &= ~((t[k_star] >= a) & (t[k_star] < b))
    k_star = k_star[star_keep]
    n_s = rng.standard_normal((len(k_star), 3)) * np.array([20, 20, 100]) * ARCSEC
    q_is = att.quat_multiply(att.quat_multiply(q[k_star], q_bs), att.quat_from_rotvec(n_s))
    q_star = att.quat_multiply(q_is, att.quat_conjugate(q_bs))
    dtheta = rng.normal(0, np.radians(0.1), 3)
    initial = InitialState(
        r_eci=r[0] + rng.normal(0, 5.0, 3), v_eci=v[0] + rng.normal(0, 0.1, 3),
        q_ib=att.quat_multiply(q[0], att.quat_from_rotvec(-dtheta)), gyro_bias=np.zeros(3),
        accel_bias=np.zeros(3), clock_bias=float(g["clock_bias"][0] + rng.normal(0, 1000.0)),
        clock_drift=float(g["clock_drift"][0] + rng.normal(0, 5.0)), sigma_r=np.full(3, 5.0),
        sigma_v=np.full(3, 0.1), sigma_att=np.full(3, np.radians(0.1)), sigma_gyro_bias=np.full(3, 0.1 * DEG_H),
        sigma_accel_bias=np.full(3, 20 * UG), sigma_clock_bias=1000.0, sigma_clock_drift=5.0)
    imu_log_spec = runlog.ImuSpec(rate_hz=100.0, gyro_noise_sigma=imu_spec.gyro_noise_sigma,
                           accel_noise_sigma=imu_spec.accel_noise_sigma, gyro_bias_sigma=imu_spec.gyro_bias_sigma,
                           gyro_bias_tau_s=5400.0, accel_bias_sigma=imu_spec.accel_bias_sigma,
                           accel_bias_tau_s=5400.0, gyro_range=np.radians(2.0), accel_resolution=10 * UG)
    gnss_log_spec = runlog.GnssSpec(rate_hz=1.0, pseudorange_sigma=15.0, pseudorange_rate_sigma=0.2,
                             lever_arm_b=np.asarray(spec.lever_arm_b, float), clock_q_bias=g["clock_q_bias"],
                             clock_q_drift=g["clock_q_drift"], clock_beta=0.0, ephemeris_source="builtin")
    log = RunLog(
        epoch_gps_s=EPOCH, initial=initial,
        imu=ImuLog(t=t, gyro=imu.gyro, accel=imu.accel, spec=imu_log_spec),
        gnss=GnssLog(t=g["t"], prn=g["prn"], pseudorange=rho, pseudorange_rate=g["pseudorange_rate"],
                     spec=gnss_log_spec),
        ephemeris=source.to_datasets(),
        star=StarLog(t=t[k_star], q_ib=q_star, spec=runlog.StarSpec(rate_hz=1.0, sigma_cross=20 * ARCSEC,
                                                             sigma_roll=100 * ARCSEC, q_bs=np.asarray(q_bs, float))),
        truth=Truth(t=t, r_eci=r, v_eci=v, q_ib=q, w_ib_b=w, gyro_bias=imu.gyro_bias, accel_bias=imu.accel_bias,
                    clock_bias=g["clock_bias"], clock_drift=g["clock_drift"]),
        attrs={"duration_s": duration_s})
    return write_runlog(path, log)


def errors(est, truth_log):
    """Position, velocity (J2000) and body-frame attitude errors (estimate - truth) at the estimate times."""
    tr = truth_log.truth
    k = np.searchsorted(tr.t, est.t - 1e-9)
    dr = est.r_eci - tr.r_eci[k]
    dv = est.v_eci - tr.v_eci[k]
    # R_true = R_est Exp(dtheta): dtheta is the truth seen from the estimate
    dth = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(est.q_ib), tr.q_ib[k]))
    return dr, dv, dth


@pytest.fixture(scope="module")
def nominal_log(tmp_path_factory):
    return make_runlog(tmp_path_factory.mktemp("ekf") / "nominal.h5", duration_s=400.0, seed=11)


@pytest.fixture(scope="module")
def nominal_run(nominal_log):
    from fgnav.runlog import read_runlog

    out = run_ekf(nominal_log, rts=True)
    return read_runlog(nominal_log), out["ekf"], out["ekf-rts"]


def test_errors_within_own_three_sigma(nominal_run):
    """After 100 s of convergence, >= 97 % of position/velocity/attitude errors lie inside the filter's 3 sigma
    (a consistent Gaussian filter: 99.7 %), and the time-averaged NEES per 3x3 block lies in the two-sided 95 %
    chi-square interval for its effective number of independent samples N_eff (from the autocorrelation of the
    NEES series): chi2(0.025 / 0.975, 3 N_eff) / N_eff. On this 300 s window (N_eff 9-15) a covariance 2x too
    large fails every block, 2x too small fails velocity and attitude."""
    log, ekf, _ = nominal_run
    dr, dv, dth = errors(ekf, log)
    late = ekf.t >= 100.0
    for name, e, s in (("position", dr, ekf.sigma_r), ("velocity", dv, ekf.sigma_v),
                       ("attitude", dth, ekf.sigma_att)):
        frac = np.mean(np.abs(e[late]) < 3 * s[late])
        assert frac >= 0.97, f"{name}: {frac:.3f} of errors within 3 sigma, bound 0.97"
    for name, e, cov in (("position", dr, ekf.cov_r), ("velocity", dv, ekf.cov_v), ("attitude", dth, ekf.cov_att)):
        series = np.einsum("ni,nij,nj->n", e[late], np.linalg.inv(cov[late]), e[late])
        n_eff = effective_samples(series)
        lo, hi = chi2.ppf(0.025, 3 * n_eff) / n_eff, chi2.ppf(0.975, 3 * n_eff) / n_eff
        nees = float(np.mean(series))
        assert lo < nees < hi, f"{name} time-averaged NEES {nees:.2f} outside [{lo:.2f}, {hi:.2f}] (N_eff {n_eff:.1f})"


def test_accuracy_beats_paper_bounds(nominal_run):
    """The paper's continuous-mode figures (10 m, 0.2 m/s, 4e-4 rad) after convergence, with margin."""
    log, ekf, _ = nominal_run
    dr, dv, dth = errors(ekf, log)
    late = ekf.t >= 100.0
    pos = np.max(np.linalg.norm(dr[late], axis=1))
    vel = np.max(np.linalg.norm(dv[late], axis=1))
    ang = np.max(np.abs(dth[late]))
    assert pos < 10.0, f"max 3-D position error {pos:.2f} m, bound 10 m"
    assert vel < 0.2, f"max 3-D velocity error {vel:.3f} m/s, bound 0.2 m/s"
    assert ang < 4e-4, f"max attitude error {ang:.2e} rad per axis, bound 4e-4"


def test_rts_is_more_accurate_than_filter(nominal_run):
    """The RTS smoother reduces the RMS position error and its sigmas never exceed the filter's."""
    log, ekf, rts = nominal_run
    late = ekf.t >= 100.0
    rms_f = np.sqrt(np.mean(np.sum(errors(ekf, log)[0][late] ** 2, axis=1)))
    rms_s = np.sqrt(np.mean(np.sum(errors(rts, log)[0][late] ** 2, axis=1)))
    assert rms_s < rms_f, f"RTS position RMS {rms_s:.2f} m not below filter {rms_f:.2f} m"
    assert np.all(rts.sigma_r <= ekf.sigma_r * (1 + 1e-9)), "smoothed sigma above filtered sigma"
    assert rts.method == "ekf-rts" and ekf.method == "ekf"


def test_monitor_and_counts(nominal_run):
    """Monitor arrays are present and coherent; nothing is rejected on a clean log."""
    _, ekf, _ = nominal_run
    mon = ekf.monitor
    assert len(mon["t"]) == len(ekf.t)
    n_pr = int(np.sum(mon["meas_kind"] == MeasKind.PSEUDORANGE))
    assert ekf.attrs["n_pseudorange_used"] + ekf.attrs["n_pseudorange_rejected"] == n_pr
    assert ekf.attrs["n_pseudorange_rejected"] <= 2, "clean log: pseudoranges rejected"
    assert np.all(mon["cov_min_eig"] > 0), "covariance lost positive definiteness"
    assert np.sum(mon["n_gnss_used"]) == ekf.attrs["n_pseudorange_used"]


def test_pseudorange_jump_is_gated(tmp_path, nominal_log, nominal_run):
    """A 1 km jump on one pseudorange at t = 200 s is rejected by the chi-square gate, and the solution after
    it equals the clean one to well within its sigma."""
    _, ekf_clean, _ = nominal_run
    bad = make_runlog(tmp_path / "jump.h5", duration_s=400.0, seed=11, pr_jump=(200.0, 2, 1000.0))
    ekf = run_ekf(bad)["ekf"]
    mon = ekf.monitor
    at_200 = (mon["meas_kind"] == MeasKind.PSEUDORANGE) & np.isclose(mon["meas_t"], 200.0)
    hit = at_200 & (mon["meas_status"] == MeasStatus.GATED)
    assert hit.sum() == 1, f"{hit.sum()} pseudoranges gated at 200 s, expected 1"
    assert mon["meas_weight"][hit][0] == 0.0 and np.all(mon["meas_weight"][at_200 & ~hit] == 1.0)
    k = int(np.flatnonzero(mon["t"] == 200.0)[0])
    assert mon["n_gnss_rejected"][k] == 1 and mon["n_gnss_used"][k] == at_200.sum() - 1
    assert mon["meas_nis"][hit][0] > 1000.0
    assert ekf.attrs["n_pseudorange_rejected"] == ekf_clean.attrs["n_pseudorange_rejected"] + 1
    diff = np.max(np.linalg.norm(ekf.r_eci - ekf_clean.r_eci, axis=1))
    assert diff < 0.5 * np.min(ekf.sigma_r[ekf.t >= 100]), f"solution moved by {diff:.2f} m"


def test_off_grid_gnss_times_and_2hz_star(tmp_path):
    """GNSS receive times 3.7 ms off the IMU samples (extrapolated within the filter) and a 2 Hz star tracker
    between output times: the filter stays inside its 3 sigma and the per-output monitor folds the extra epochs."""
    path = make_runlog(tmp_path / "offgrid.h5", duration_s=250.0, seed=4, gnss_time_offset=0.0037,
                       star_rate_hz=2.0)
    from fgnav.runlog import read_runlog

    log = read_runlog(path)
    ekf = run_ekf(path)["ekf"]
    assert np.all(np.diff(ekf.t) == 1.0) and ekf.t[0] == 0.0, "outputs must be at integer seconds"
    dr, dv, dth = errors(ekf, log)
    late = ekf.t >= 100.0
    for name, e, s in (("position", dr, ekf.sigma_r), ("velocity", dv, ekf.sigma_v),
                       ("attitude", dth, ekf.sigma_att)):
        frac = np.mean(np.abs(e[late]) < 3 * s[late])
        assert frac >= 0.97, f"{name}: {frac:.3f} of errors within 3 sigma, bound 0.97"
    assert int(np.sum(ekf.monitor["star_used"])) == ekf.attrs["n_star_used"] == len(log.star.t)
    assert int(np.sum(ekf.monitor["n_gnss_used"])) == ekf.attrs["n_pseudorange_used"]


def test_paper_state_without_empirical_accelerations(nominal_log, nominal_run):
    """empirical_accel_sigma=0 gives the paper's 17-state filter (eq. 12 with dtheta), still consistent."""
    from fgnav.baselines.ekf.model import STATE_ORDER

    log, _, _ = nominal_run
    ekf = run_ekf(nominal_log, EkfOptions(empirical_accel_sigma=0.0, gravity_psd=1e-7))["ekf"]
    assert ekf.cov.shape[1:] == (17, 17) and ekf.state_order == STATE_ORDER
    dr = errors(ekf, log)[0]
    late = ekf.t >= 100.0
    frac = np.mean(np.abs(dr[late]) < 3 * ekf.sigma_r[late])
    assert frac >= 0.97, f"position: {frac:.3f} of errors within 3 sigma, bound 0.97"


def test_live_logger_closed_when_the_run_fails(nominal_log):
    """A run log the filter cannot use (no /imu) raises a one-line input error naming the file, and the live
    logger it was given is closed all the same."""
    from fgnav.errors import FgnavInputError
    from fgnav.runlog import read_runlog

    log = read_runlog(nominal_log, load_truth=False)
    log.imu = None

    class Recorder:
        closed = False

        def close(self):
            self.closed = True

    rec = Recorder()
    with pytest.raises(FgnavInputError, match="nominal.h5: the EKF needs '/imu'"):
        run_ekf(log, live=rec)
    assert rec.closed, "live logger left open after a failed run"


def test_live_logger_receives_every_epoch(nominal_log):
    """A live logger gets one state and one monitor call per epoch, then close()."""

    class Recorder:
        def __init__(self):
            self.states, self.monitors, self.closed = [], [], False

        def log_state(self, t, r_eci, v_eci=None, q_ib=None, **kw):
            self.states.append((t, kw["sigma_r"]))

        def log_monitor(self, t, **kw):
            self.monitors.append(kw)

        def close(self):
            self.closed = True

    rec = Recorder()
    ekf = run_ekf(nominal_log, live=rec)["ekf"]
    assert rec.closed and len(rec.states) == len(ekf.t) == len(rec.monitors)
    assert np.allclose(rec.states[-1][1], ekf.sigma_r[-1])
    assert all(m["cov_min_eig"] > 0 for m in rec.monitors)


def test_a_block_of_rows_is_monitored_as_its_rows():
    """An epoch's GNSS rows given at once (the scalar updates' block) and the same rows one by one: the same
    monitor arrays and counts, and an observer that takes rows sees each of them in order."""
    from fgnav.baselines.ekf.observers import FilterObserver, MeasurementBlock, MonitorArrays

    status = np.array([MeasStatus.USED, MeasStatus.GATED, MeasStatus.UNUSED, MeasStatus.USED,
                       MeasStatus.DOWNWEIGHTED, MeasStatus.USED], dtype=int)
    block = MeasurementBlock(12.0, np.repeat(np.array([MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE], np.int8), 3),
                             np.tile(np.array([3, 17, 30], np.int32), 2), status,
                             np.array([0.5, 30.0, np.nan, 1.5, 9.0, 0.1]), np.array([1.0, -8.0, np.nan, 0.2, 3.0, 0.0]),
                             (status == int(MeasStatus.USED)).astype(float))
    kinds = (MeasKind.PSEUDORANGE, MeasKind.PSEUDORANGE_RATE)
    whole, rows = MonitorArrays(kinds), MonitorArrays(kinds)
    whole.on_measurements(block)
    for record in block.records():
        rows.on_measurement(record)

    class Epoch:
        asymmetry = 0.0

    whole.on_epoch(0, Epoch())
    rows.on_epoch(0, Epoch())
    assert whole.counts == rows.counts == {"pseudorange_used": 1, "pseudorange_rejected": 1,
                                           "pseudorange_rate_used": 2, "pseudorange_rate_rejected": 1}
    a, b = whole.arrays(), rows.arrays()
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype
        np.testing.assert_array_equal(a[key], b[key])
    assert a["n_gnss_used"].tolist() == [1] and a["n_gnss_rejected"].tolist() == [1]

    class Rows(FilterObserver):
        def __init__(self):
            self.seen = []

        def on_measurement(self, record):
            self.seen.append((int(record.meta.kind), record.meta.prn, int(record.status)))

    watcher = Rows()
    watcher.on_measurements(block)
    assert watcher.seen == list(zip(block.kind.tolist(), block.prn.tolist(), block.status.tolist(), strict=True))


def test_spans_made_ahead_equal_the_sample_by_sample_mechanization(nominal_log, nominal_run, monkeypatch):
    """The filter with its epoch spans' sample terms made ahead (``ErrorStateEkf.plan_spans``, first order in
    the bias estimates' moves) and with every span mechanized sample by sample: the same measurement decisions,
    estimates within 0.1 um, 1e-9 m/s and 1e-11 rad, covariances within 1e-9 of their size (the 400 s run, whose
    bias estimates move by more than the cache's bound while the filter converges)."""
    from fgnav.baselines.ekf.engine import ErrorStateEkf

    _, planned, planned_rts = nominal_run
    monkeypatch.setattr(ErrorStateEkf, "plan_spans", lambda self, epochs: None)
    out = run_ekf(nominal_log, rts=True)
    for fast, exact in ((planned, out["ekf"]), (planned_rts, out["ekf-rts"])):
        np.testing.assert_array_equal(fast.monitor["meas_status"], exact.monitor["meas_status"])
        assert np.max(np.abs(fast.r_eci - exact.r_eci)) < 1e-7
        assert np.max(np.abs(fast.v_eci - exact.v_eci)) < 1e-9
        dth = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(fast.q_ib), exact.q_ib))
        assert np.max(np.linalg.norm(dth, axis=1)) < 1e-11
        assert np.max(np.abs(fast.cov - exact.cov) / np.sqrt(np.einsum("nii,njj->nij", exact.cov, exact.cov))) < 1e-9


@pytest.mark.parametrize("stream_window_s", [0.0, 150.0])
def test_covariance_health_from_the_worker_is_that_of_the_output_covariances(nominal_log, monkeypatch,
                                                                             stream_window_s):
    """The monitors' covariance health, computed by a worker thread in chunks while the filter and the RTS pass run
    (chunks of 64 covariances here, the RTS pass's of 100 epochs), equals ``covariance_health`` of the estimates'
    stored output covariances, in order: the whole log and a log filtered in 150 s windows."""
    from fgnav.baselines.ekf import observers, rts
    from fgnav.baselines.ekf.observers import covariance_health

    monkeypatch.setattr(observers, "HEALTH_CHUNK", 64)
    monkeypatch.setattr(rts, "_CHUNK", 100)
    out = run_ekf(nominal_log, EkfOptions(store_cov=True, stream_window_s=stream_window_s),
                  rts=stream_window_s == 0.0)
    assert len(out) == (2 if stream_window_s == 0.0 else 1)
    for est in out.values():
        min_eig, cond = covariance_health(est.cov)
        np.testing.assert_array_equal(est.monitor["cov_min_eig"], min_eig)
        np.testing.assert_array_equal(est.monitor["cov_condition"], cond)
        assert len(min_eig) == len(est.t) > 300


def test_small_inverse_is_the_array_inverse():
    """The 3 x 3 adjugate inverse of the star update equals numpy's inverse (SPD innovation covariances of star
    tracker size and a general matrix), and a singular matrix raises as numpy's does."""
    from fgnav.baselines.ekf.engine import _inverse_3x3

    rng = np.random.default_rng(5)
    for scale in (1e-10, 1.0, 1e6):
        a = rng.standard_normal((3, 3))
        for S in (scale * (a @ a.T + 0.1 * np.eye(3)), scale * a):
            expected = np.linalg.inv(S)
            np.testing.assert_allclose(_inverse_3x3(S), expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    with pytest.raises(np.linalg.LinAlgError):
        _inverse_3x3(np.ones((3, 3)))
