"""Evaluation against a reference trajectory: readers, frame conversion, Hermite interpolation, RTN errors,
NEES, and ``fgnav evaluate`` / ``fgnav compare`` with ``--reference`` on a receiver log without an IMU."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from fgnav.cli import main
from fgnav.constants import GM_EGM2008
from fgnav.errors import FgnavInputError
from fgnav.estimate import Estimate, MeasKind, MeasStatus, write_estimate
from fgnav.evaluate.compare import ReferenceSpec
from fgnav.evaluate.reference import ReferenceTrajectory, read_reference, read_reference_csv
from fgnav.evaluate.reference_metrics import evaluate_against_reference, hour_windows, parse_window
from fgnav.evaluate.residuals import residual_std_by_elevation, screened_arcs
from fgnav.frames import EarthOrientation, rot_j2000_to_ric
from fgnav.gnss.sp3 import read_sp3_satellite
from fgnav.pipeline import run_compare
from fgnav.runlog import InitialState, ObsLog, ObsSpec, RunLog, Truth, write_runlog
from fgnav.timescales import eop_at

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GRACE_CSV = DATA / "leo" / "grace_b_2010-07-27" / "grcb_truth_0000_1200.csv"
#: 2010-07-27 00:00:00 GPS = GPS week 1594, day 2: 1594 * 604800 + 2 * 86400.
EPOCH_2010_07_27 = 964224000

needs_grace = pytest.mark.skipif(not GRACE_CSV.is_file(), reason=f"shared data not found at {GRACE_CSV}")


def kepler_orbit(t: np.ndarray, a=6.84e6, e=0.004, inc=1.56, raan=0.3, argp=0.7, m0=0.2):
    """Two-body position and velocity (J2000, m, m/s) at ``t`` s: Kepler's equation by Newton iteration."""
    n = np.sqrt(GM_EGM2008 / a**3)
    m = m0 + n * t
    ecc = m.copy()
    for _ in range(30):
        ecc = ecc - (ecc - e * np.sin(ecc) - m) / (1 - e * np.cos(ecc))
    cos_e, sin_e = np.cos(ecc), np.sin(ecc)
    b = a * np.sqrt(1 - e * e)
    x, y = a * (cos_e - e), b * sin_e
    de = n / (1 - e * cos_e)
    vx, vy = -a * sin_e * de, b * cos_e * de

    def rot(angle, axis):
        c, s = np.cos(angle), np.sin(angle)
        if axis == "z":
            return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

    q = rot(raan, "z") @ rot(inc, "x") @ rot(argp, "z")
    z = np.zeros_like(x)
    return np.stack([x, y, z], 1) @ q.T, np.stack([vx, vy, z], 1) @ q.T


# ----------------------------------------------------------------------------------------------- readers
@needs_grace
def test_csv_row_matches_the_text_of_the_file():
    gps_s, r, v = read_reference_csv(GRACE_CSV)
    assert gps_s.size == 4320, "SOURCES.md: 4,320 rows"
    line = GRACE_CSV.read_text().splitlines()[100].split(",")
    assert line[0] == "27/7/2010" and line[1] == "00:16:40", line
    assert gps_s[100] == EPOCH_2010_07_27 + 1000
    np.testing.assert_allclose(r[100], [float(x) * 1e3 for x in line[2:5]], rtol=0, atol=1e-9)
    np.testing.assert_allclose(v[100], [float(x) * 0.1 for x in line[5:8]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r[0], [1828856.677, 255622.214, 6578281.838], atol=1e-6)
    np.testing.assert_allclose(v[0], [-7312.129371, -669.3183586, 2067.191873], atol=1e-9)


@pytest.mark.parametrize(("text", "what"), [
    ("27/7/2010,00:00:00,1,2,3,4,5\n", "expected 8 fields"),
    ("27/7/2010,00:00:00,1,2,3,4,5,6\n27/13/2010,00:00:10,1,2,3,4,5,6\n", "line 2: field date/time"),
    ("27/7/2010,00:00:00,1,2,3,4,5,6\n27/7/2010,00:00:10,1,2,x,4,5,6\n", "line 2: field X..VZ"),
    ("27/7/2010,00:00:10,1,2,3,4,5,6\n27/7/2010,00:00:00,1,2,3,4,5,6\n", "line 2: field time"),
    ("27/7/2010,00:00:00,1,2,3,4,5,nan\n27/7/2010,00:00:10,1,2,3,4,5,6\n", "line 1: field X..VZ: non-finite"),
])
def test_bad_csv_rows_are_refused_naming_file_and_line(tmp_path, text, what):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FgnavInputError, match=what) as info:
        read_reference(path)
    assert str(path) in str(info.value)


@needs_grace
def test_j2000_conversion_keeps_invariants_and_velocity_is_the_derivative_of_position():
    ref = read_reference(GRACE_CSV, epoch_gps_s=EPOCH_2010_07_27)
    gps_s, r_ecef, v_ecef = read_reference_csv(GRACE_CSV)
    np.testing.assert_allclose(ref.t, gps_s - EPOCH_2010_07_27)
    np.testing.assert_allclose(np.linalg.norm(ref.r_eci, axis=1), np.linalg.norm(r_ecef, axis=1), rtol=0, atol=1e-6,
                               err_msg="|r| is frame invariant")
    # Inertial speed |v_ecef + omega x r_ecef|: omega along the CIP, which lies at (xp, -yp, 1) in ITRF (IERS
    # Conventions 2010, ch. 5; 0.3" of polar motion is 0.7 mm/s here), at the stellar rate of the ERA
    # (1.00273781191135448 turns per UT1 day) less the excess length of day. Neglected: the precession-nutation
    # rate of the CIP (~2e-12 rad/s, 1e-5 m/s).
    eop = eop_at(EPOCH_2010_07_27, ref.t)
    rate = 2 * np.pi * 1.00273781191135448 / 86400.0 * (1 - eop.lod_s / 86400.0)
    omega = rate[:, None] * np.stack([eop.xp, -eop.yp, np.ones_like(eop.xp)], axis=1)
    v_in = v_ecef + np.cross(omega, r_ecef)
    np.testing.assert_allclose(np.linalg.norm(ref.v_eci, axis=1), np.linalg.norm(v_in, axis=1), rtol=0, atol=1e-4)
    # Five-point central difference of the J2000 positions (truncation ~4e-6 m/s at 10 s)
    r, h = ref.r_eci, 10.0
    d = (r[:-4] - 8 * r[1:-3] + 8 * r[3:-1] - r[4:]) / (12 * h)
    worst = np.max(np.linalg.norm(d - ref.v_eci[2:-2], axis=1))
    assert worst < 1e-3, f"d(r_J2000)/dt differs from v_J2000 by {worst:.2e} m/s (bound 1e-3)"


@needs_grace
def test_hermite_between_samples_of_the_grace_orbit_is_within_a_millimetre():
    ref = read_reference(GRACE_CSV)
    # every other sample (20 s spacing) predicts the samples in between; the error scales as h^4 (16x at 10 s)
    sparse = ReferenceTrajectory(ref.epoch_gps_s, ref.t[::2], ref.r_eci[::2], ref.v_eci[::2], "every other row")
    r, _ = sparse.at(ref.t[1:-1:2])
    err20 = np.max(np.linalg.norm(r - ref.r_eci[1:-1:2], axis=1))
    assert err20 / 16 < 1e-3, f"Hermite error {err20:.4f} m at 20 s spacing: {err20 / 16:.5f} m expected at 10 s"


def test_hermite_at_midpoints_of_a_kepler_orbit():
    t = np.arange(0.0, 6000.0 + 1e-9, 10.0)
    r, v = kepler_orbit(t)
    ref = ReferenceTrajectory(0, t, r, v, "kepler")
    tm = t[:-1] + 5.0
    r_true, v_true = kepler_orbit(tm)
    ri, vi = ref.at(tm)
    dr = np.max(np.linalg.norm(ri - r_true, axis=1))
    dv = np.max(np.linalg.norm(vi - v_true, axis=1))
    assert dr < 1e-3, f"Hermite position error at mid-points {dr:.2e} m (bound 1 mm)"
    assert dv < 1e-3, f"Hermite velocity error at mid-points {dv:.2e} m/s (bound 1 mm/s)"
    np.testing.assert_allclose(ref.at(t)[0], r, atol=1e-6, err_msg="the samples themselves")


def test_times_outside_the_span_or_in_a_gap_are_refused():
    t = np.concatenate([np.arange(0.0, 100.0, 10.0), np.arange(200.0, 300.0, 10.0)])
    r, v = kepler_orbit(t)
    ref = ReferenceTrajectory(0, t, r, v, "with a gap")
    assert ref.gaps == [(90.0, 200.0)]
    q = np.array([-1.0, 0.0, 45.0, 95.0, 150.0, 205.0, 290.0, 291.0])
    np.testing.assert_array_equal(ref.covers(q), [False, True, True, False, False, True, True, False])
    rq, vq = ref.at(q)
    assert np.count_nonzero(np.isnan(rq[:, 0])) == 4 and np.count_nonzero(np.isnan(vq[:, 0])) == 4


def _sp3_text(epochs_gps: np.ndarray, r_ecef: np.ndarray, v_ecef: np.ndarray | None) -> str:
    """An SP3-c file of LEO L51 (and a GPS satellite at a fixed point), positions km, velocities dm/s."""
    import datetime as dt

    flag = "V" if v_ecef is not None else "P"
    lines = [f"#c{flag}2010  7 27  0  0  0.00000000 {epochs_gps.size:7d} ORBIT IGS05 FIT  TST",
             "## 1594 172800.00000000    10.00000000 55404 0.0000000000000",
             "+    2   L51G05  0  0  0  0  0  0  0  0  0  0  0  0  0  0  0",
             "%c L  cc GPS ccc cccc cccc cccc cccc ccccc ccccc ccccc ccccc"]
    origin = dt.datetime(1980, 1, 6)
    for k, g in enumerate(epochs_gps):
        s = origin + dt.timedelta(seconds=int(g))
        lines.append(f"*  {s.year:4d} {s.month:2d} {s.day:2d} {s.hour:2d} {s.minute:2d} {s.second:11.8f}")
        x, y, z = r_ecef[k] / 1e3
        lines.append(f"PL51{x:14.6f}{y:14.6f}{z:14.6f}{999999.999999:14.6f}")
        if v_ecef is not None:
            vx, vy, vz = v_ecef[k] * 10.0
            lines.append(f"VL51{vx:14.6f}{vy:14.6f}{vz:14.6f}{999999.999999:14.6f}")
        lines.append(f"PG05{-15150.741571:14.6f}{-6077.840786:14.6f}{-20979.961470:14.6f}{12.5:14.6f}")
    lines.append("EOF")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("with_velocity", [True, False])
def test_sp3_leo_orbit_read_into_j2000(tmp_path, with_velocity):
    epoch = EPOCH_2010_07_27
    t = np.arange(0.0, 3600.0 + 1e-9, 30.0)
    r_j, v_j = kepler_orbit(t)
    eo = EarthOrientation(epoch, 0.0, 3600.0)
    r_ecef, v_ecef = eo.j2000_to_itrf(t, r_j, v_j)
    path = tmp_path / "leo.sp3"
    path.write_text(_sp3_text(epoch + t.astype(np.int64), r_ecef, v_ecef if with_velocity else None))
    orbit = read_sp3_satellite(path, "PL51")
    assert orbit.satellite == "L51" and orbit.time_gps_s[0] == epoch
    np.testing.assert_allclose(orbit.pos_ecef, r_ecef, atol=1e-3)
    assert (orbit.vel_ecef is not None) == with_velocity
    with pytest.raises(FgnavInputError, match="several satellites"):
        read_sp3_satellite(path)
    with pytest.raises(FgnavInputError, match="no position record of satellite 'L52'"):
        read_sp3_satellite(path, "L52")
    ref = read_reference(path, epoch_gps_s=epoch, satellite="L51")
    assert "L51" in ref.source
    np.testing.assert_allclose(ref.r_eci, r_j, rtol=0, atol=2e-3, err_msg="J2000 back from the SP3's ITRF")
    dv = np.linalg.norm(ref.v_eci - v_j, axis=1)
    # 1 mm position quantisation: 0.05 mm/s inside the table by the Lagrange derivative; its one-sided windows at
    # the first and last samples amplify it to about 2 mm/s (V records carry 1e-4 dm/s)
    inner = np.max(dv[2:-2])
    assert inner < 1e-4, f"J2000 velocity from the SP3 ({'V' if with_velocity else 'Lagrange'}) off by {inner:.2e}"
    assert np.max(dv) < (1e-4 if with_velocity else 5e-3), f"edge velocity off by {np.max(dv):.2e} m/s"
    gps = read_sp3_satellite(path, "G05")
    np.testing.assert_allclose(gps.pos_ecef[0], [-15150741.571, -6077840.786, -20979961.470], atol=1e-6)


# ----------------------------------------------------------------------------------------------- metrics
def _estimate(t, r, v, cov_r, cov_v=None, method="ekf", epoch=0, monitor=None, clock=None) -> Estimate:
    n = t.size
    cov_v = np.tile(np.eye(3) * 1e-4, (n, 1, 1)) if cov_v is None else cov_v
    sig = lambda c: np.sqrt(np.einsum("nii->ni", c))  # noqa: E731
    return Estimate(method=method, epoch_gps_s=epoch, t=t, r_eci=r, v_eci=v, q_ib=np.tile([1.0, 0, 0, 0], (n, 1)),
                    gyro_bias=np.zeros((n, 3)), accel_bias=np.zeros((n, 3)),
                    clock_bias=np.zeros(n) if clock is None else clock, clock_drift=np.zeros(n),
                    sigma_r=sig(cov_r), sigma_v=sig(cov_v), sigma_att=np.full((n, 3), np.nan), cov_r=cov_r,
                    cov_v=cov_v, cov_att=np.full((n, 3, 3), np.nan), monitor=monitor, wall_time_s=2.0)


def test_known_rtn_offsets_are_recovered():
    t = np.arange(0.0, 6000.0 + 1e-9, 10.0)
    r, v = kepler_orbit(t)
    ref = ReferenceTrajectory(0, t, r, v, "kepler")
    offset = np.array([1.0, 2.0, -3.0])

    def offset_estimate(te):
        r_ref, v_ref = kepler_orbit(te)
        rot = rot_j2000_to_ric(r_ref, v_ref)
        return _estimate(te, r_ref + np.einsum("nji,j->ni", rot, offset),
                         v_ref + np.einsum("nji,j->ni", rot, [0, 0.01, 0]), np.tile(np.eye(3), (te.size, 1, 1)))

    # between the reference samples the interpolation adds its own error (< 1 mm)
    off_grid, _ = evaluate_against_reference(offset_estimate(np.arange(3.0, 5990.0, 7.0)), ref, "kepler.csv")
    np.testing.assert_allclose(off_grid["all"]["pos_ric_mean_m"], offset, atol=1e-3)
    te = t[5:-5]
    m, err = evaluate_against_reference(offset_estimate(te), ref, "kepler.csv", windows={"first": (0.0, 3000.0)})
    a = m["all"]
    assert m["against"] == "reference: kepler.csv"
    np.testing.assert_allclose(a["pos_ric_mean_m"], offset, atol=1e-5)
    np.testing.assert_allclose(a["pos_ric_rms_m"], [1, 2, 3, np.sqrt(14)], atol=1e-5)
    np.testing.assert_allclose(a["pos_ric_max_m"], [1, 2, 3, np.sqrt(14)], atol=1e-5)
    np.testing.assert_allclose(a["pos_rms_m"][3], np.sqrt(14), atol=1e-5)
    np.testing.assert_allclose(a["vel_ric_mean_mps"], [0, 0.01, 0], atol=1e-6)
    np.testing.assert_allclose(a["nees_pos"], 14.0, rtol=1e-5, err_msg="unit covariance: NEES = |offset|^2")
    assert m["windows"]["first"]["n_samples"] == np.count_nonzero(te < 3000.0)
    assert m["n_outside_reference"] == 0 and a["n_samples"] == te.size
    np.testing.assert_allclose(err.cov_r_rtn[0], np.eye(3), atol=1e-12)


def test_nees_of_an_estimate_drawn_with_its_own_covariance_is_three():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 6000.0 + 1e-9, 10.0)
    r, v = kepler_orbit(t)
    ref = ReferenceTrajectory(0, t, r, v, "kepler")
    n = t.size
    a = rng.normal(size=(n, 3, 3))
    cov = np.einsum("nij,nkj->nik", a, a) + 0.1 * np.eye(3)
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    ev = np.einsum("nij,nj->ni", np.linalg.cholesky(cov * 1e-4), rng.normal(size=(n, 3)))
    est = _estimate(t, r + e, v + ev, cov, cov * 1e-4)
    m, _ = evaluate_against_reference(est, ref, "kepler")
    lo, hi = chi2.ppf([0.001, 0.999], 3 * n) / n
    for key in ("pos", "vel"):
        nees = m["nees"][key]["mean"]
        assert lo < nees < hi, f"NEES {key} {nees:.3f} outside the 99.8 % bounds [{lo:.3f}, {hi:.3f}] for {n} samples"
    est_nan = _estimate(t, r + e, v, np.full((n, 3, 3), np.nan))
    m, _ = evaluate_against_reference(est_nan, ref, "kepler")
    assert m["all"]["nees_pos"] is None and m["nees"]["pos"]["mean"] is None


def test_windows_in_seconds_or_hours_of_the_day():
    epoch = EPOCH_2010_07_27 + 1800  # the log starts at 00:30
    assert parse_window("00:00-12:00", epoch) == (-1800.0, 41400.0)
    assert parse_window("100,250.5", epoch) == (100.0, 250.5)
    with pytest.raises(FgnavInputError, match="--window '12:00-01:00'"):
        parse_window("12:00-01:00", epoch)
    with pytest.raises(FgnavInputError, match="expected"):
        parse_window("noon", epoch)
    assert list(hour_windows((0.0, 5400.0), epoch)) == ["00:00-01:00", "01:00-02:00"]
    assert hour_windows((0.0, 5400.0), epoch)["00:00-01:00"] == (0.0, 1800.0)


def test_screened_arcs_group_by_prn_and_contiguous_time_and_residuals_bin_by_elevation():
    t = np.repeat(np.arange(0.0, 600.0, 10.0), 2)
    prn = np.tile([5, 32], 60)
    status = np.zeros(t.size, dtype=np.int8)
    arc = (prn == 32) & (t >= 200.0) & (t <= 350.0)
    status[arc] = MeasStatus.GATED
    status[(prn == 5) & (t == 500.0)] = MeasStatus.UNUSED
    residual = np.where(arc, 15.0, np.where(prn == 5, 0.5, -0.5))
    elevation = np.radians(np.where(prn == 5, 15.0, 65.0))
    mon = {"meas_t": t, "meas_prn": prn, "meas_kind": np.full(t.size, int(MeasKind.PSEUDORANGE)),
           "meas_status": status, "meas_residual": residual, "meas_elevation": elevation}
    arcs = screened_arcs(mon)  # the UNUSED row (never processed) is not a screened arc
    assert arcs == [{"prn": 32, "start_s": 200.0, "end_s": 350.0, "count": 16, "median_residual_m": 15.0}]
    bins = residual_std_by_elevation(mon)
    assert [(b["elev_lo_deg"], b["n"], b["mean_m"]) for b in bins] == [(10.0, 59, 0.5), (60.0, 44, -0.5)]


# ----------------------------------------------------------------------------------------------- end to end
def _receiver_log(path: Path, ref: ReferenceTrajectory, t_end: float, with_false_truth: bool) -> RunLog:
    t = np.arange(0.0, t_end + 1e-9, 10.0)
    rows = np.repeat(t, 3)
    n = rows.size
    z3 = np.zeros(3)
    r0, v0 = ref.at(0.0)
    log = RunLog(
        epoch_gps_s=ref.epoch_gps_s,
        initial=InitialState(r0[0], v0[0], np.array([1.0, 0, 0, 0]), z3, z3, 0.0, 0.0, np.full(3, 10.0),
                             np.full(3, 0.1), np.full(3, 0.1), np.full(3, 1e-6), np.full(3, 1e-4), 1e3, 1.0),
        obs=ObsLog(t=rows, t_tag=rows, system=np.full(n, ord("G"), dtype=np.uint8), prn=np.tile([5, 12, 32], t.size),
                   values={"P1": np.full(n, 2.2e7), "P2": np.full(n, 2.2e7)},
                   spec=ObsSpec(antenna_offset_b=np.array([0.0, 0.0, -0.45]), attitude_model="nominal-leading",
                                time_tags="gps", interval_s=10.0)),
        attrs={"duration_s": t_end})
    if with_false_truth:
        r, v = ref.at(t)
        m = t.size
        log.truth = Truth(t=t, r_eci=r + 100.0, v_eci=v, q_ib=np.tile([1.0, 0, 0, 0], (m, 1)), w_ib_b=np.zeros((m, 3)),
                          gyro_bias=np.zeros((m, 3)), accel_bias=np.zeros((m, 3)), clock_bias=np.zeros(m),
                          clock_drift=np.zeros(m))
    write_runlog(path, log)
    return log


def _estimate_from_reference(path: Path, ref: ReferenceTrajectory, t_end: float, method: str = "ekf") -> Path:
    """Reference + 0.5 m radial, sigma 0.5 m, with a monitor holding a screened PRN 32 arc."""
    t = np.arange(0.0, t_end + 1e-9, 10.0)
    r, v = ref.at(t)
    r = r + 0.5 * r / np.linalg.norm(r, axis=1, keepdims=True)
    rows_t = np.repeat(t, 3)
    prn = np.tile([5, 12, 32], t.size)
    status = np.where((prn == 32) & (rows_t >= 600.0) & (rows_t <= 900.0), int(MeasStatus.GATED), 0)
    mon = {"meas_t": rows_t, "meas_prn": prn, "meas_kind": np.zeros(rows_t.size, dtype=np.int8),
           "meas_status": status.astype(np.int8), "meas_residual": np.where(status > 0, 15.0, 0.3 * np.sin(rows_t)),
           "meas_weight": np.ones(rows_t.size), "meas_elevation": np.radians(np.tile([12.0, 45.0, 70.0], t.size))}
    est = _estimate(t, r, v, np.tile(np.eye(3) * 0.25, (t.size, 1, 1)), method=method, epoch=ref.epoch_gps_s,
                    monitor=mon, clock=0.05 * np.ones(t.size))
    write_estimate(path, est)
    return path


@needs_grace
def test_fgnav_evaluate_with_a_reference_on_a_receiver_log(tmp_path, capsys):
    ref = read_reference(GRACE_CSV, epoch_gps_s=EPOCH_2010_07_27)
    run = tmp_path / "run.h5"
    _receiver_log(run, ref, 7200.0, with_false_truth=True)
    est = _estimate_from_reference(tmp_path / "est.h5", ref, 7200.0)
    out = tmp_path / "out"
    assert main(["evaluate", str(run), str(est), "--reference", str(GRACE_CSV), "--window", "00:00-01:00",
                 "-o", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["methods"]["ekf"]
    assert doc["reference"] == str(GRACE_CSV) and m["against"] == f"reference: {GRACE_CSV}"
    assert m["all"]["n_samples"] == 361, "00:00-01:00 at 10 s, both ends"
    np.testing.assert_allclose(m["all"]["pos_ric_mean_m"], [0.5, 0, 0], atol=1e-6,
                               err_msg="the reference wins over the (100 m off) /truth")
    np.testing.assert_allclose(m["nees"]["pos"]["mean"], 1.0, rtol=1e-6, err_msg="(0.5 m)^2 / 0.25 m^2")
    assert list(m["windows"]) == ["00:00-01:00"]
    page = (out / "report.html").read_text()
    assert "the reference wins" in page and "screened-arcs" in page and "reference-table" in page
    assert "<td>32</td><td>600</td><td>900</td><td>31</td><td>15</td>" in page
    assert main(["evaluate", str(run), str(est), "--window", "00:00-01:00", "-o", str(tmp_path / "m.json")]) == 2
    assert "--window and --reference-satellite need --reference" in capsys.readouterr().err


def _fake_runner(run: str, runlog_path: str, out_paths: dict, config) -> dict:
    """Writes an estimate made from the reference in place of an estimator run."""
    from fgnav.runlog import read_runlog

    log = read_runlog(runlog_path)
    ref = read_reference(GRACE_CSV, epoch_gps_s=log.epoch_gps_s)
    done = {m: {"path": str(_estimate_from_reference(Path(p), ref, 3600.0, method=m)), "wall_time_s": 2.0}
            for m, p in out_paths.items()}
    done["_elapsed_s"] = 0.1
    return done


@needs_grace
def test_compare_with_a_reference_judges_every_method_against_it(tmp_path):
    ref = read_reference(GRACE_CSV, epoch_gps_s=EPOCH_2010_07_27)
    run = tmp_path / "run.h5"
    _receiver_log(run, ref, 3600.0, with_false_truth=False)
    doc = run_compare(run, ["ekf"], tmp_path / "out", jobs=1, progress=False, runner=_fake_runner,
                      write_rrd=False, reference=ReferenceSpec(str(GRACE_CSV)))
    m = doc["methods"]["ekf"]
    assert doc["evaluation_window_s"] == [0.0, 43190.0], "default window: the reference's span"
    assert m["all"]["n_samples"] == 361 and m["n_outside_reference"] == 0
    np.testing.assert_allclose(m["all"]["pos_ric_rms_m"][:3], [0.5, 0, 0], atol=1e-6)
    assert "reference-table" in (tmp_path / "out" / "report.html").read_text()


def test_phase_arcs_summarise_residuals_per_arc_and_mark_breaks_inside_passes():
    from fgnav.estimate import MeasKind, MeasStatus
    from fgnav.evaluate.residuals import phase_arcs

    t = np.r_[np.arange(0.0, 100.0, 10.0), np.arange(110.0, 200.0, 10.0), np.arange(1000.0, 1100.0, 10.0)]
    n = t.size
    arc = np.r_[np.zeros(10, int), np.ones(9, int), np.full(10, 2)]
    prn = np.r_[np.full(19, 7), np.full(10, 9)]
    res = np.r_[np.full(10, 0.01), np.full(9, -0.03), np.full(10, 0.02)]
    status = np.full(n, int(MeasStatus.USED))
    status[3] = int(MeasStatus.GATED)
    code = {"meas_t": np.zeros(4), "meas_prn": np.ones(4, int), "meas_kind": np.zeros(4, int),
            "meas_status": np.zeros(4, int), "meas_residual": np.ones(4), "meas_arc": np.full(4, -1)}
    monitor = {k: np.r_[v, {"meas_t": t, "meas_prn": prn, "meas_kind": np.full(n, int(MeasKind.CARRIER_PHASE)),
                            "meas_status": status, "meas_residual": res, "meas_arc": arc}[k]]
               for k, v in code.items()}
    arcs = phase_arcs(monitor)
    assert [a["arc"] for a in arcs] == [0, 1, 2]
    assert arcs[0]["rows"] == 10 and arcs[0]["used"] == 9 and np.isclose(arcs[0]["rms_m"], 0.01)
    assert np.isclose(arcs[1]["mean_m"], -0.03) and arcs[1]["start_s"] == 110.0
    assert [a["after_slip"] for a in arcs] == [False, True, False]
    assert phase_arcs({"meas_kind": np.zeros(3)}) == []
