"""The EKF fed with star directions (``use_star_vectors``) on a short star-image run log (fgnav.sim, image model).

Truths: the filter's attitude errors against the simulator's truth stay inside its own sigmas (3-sigma
fraction, time-averaged NEES against chi-square bounds from the effective sample size); the stars of a frame
carry the same information as the frame's Wahba solution with its covariance (Shuster 1981), so the vector
coupling matches the quaternion coupling with ``/star/cov`` and is at least as accurate as the quaternion
coupling with the attrs sigmas; a misidentified star (the catalog direction of another star) is gated alone.
"""

import shutil

import h5py
import numpy as np
import pytest
from scenario_cuts import state_errors
from scipy.stats import chi2

from fgnav import attitude as att
from fgnav.baselines.ekf import EkfOptions, run_ekf
from fgnav.estimate import MeasKind, MeasStatus
from fgnav.evaluate.consistency import effective_samples
from fgnav.runlog import read_runlog

SETTLED_S = 30.0  # the 0.1 deg initial attitude error is gone after the first frames; the gyro bias settles later


@pytest.fixture(scope="module")
def image_run(star_image_run):
    path = star_image_run
    log = read_runlog(path)
    assert log.star_vectors is not None and log.star.cov is not None
    vec = run_ekf(path, EkfOptions(use_star_vectors=True))["ekf"]
    quat_cov = run_ekf(path)["ekf"]
    quat_attrs = run_ekf(path, EkfOptions(use_star_cov=False))["ekf"]
    return path, log, vec, quat_cov, quat_attrs


def _attitude_nees(est, log) -> tuple[float, float, float, float]:
    """Time-averaged attitude NEES e^T P_att^-1 e (3 dof, the estimate's 3x3 block) once settled, and its
    two-sided 95 % chi-square interval chi2(0.025 / 0.975, 3 N_eff) / N_eff, N_eff from the autocorrelation
    of the NEES series: (nees, low, high, N_eff)."""
    sel = est.t >= SETTLED_S
    e = state_errors(est, log)[2][sel]
    series = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.cov_att[sel]), e)
    n_eff = effective_samples(series)
    return float(np.mean(series)), chi2.ppf(0.025, 3 * n_eff) / n_eff, chi2.ppf(0.975, 3 * n_eff) / n_eff, n_eff


def test_vector_coupled_attitude_errors_within_own_sigmas(image_run):
    """>= 97 % of attitude errors per axis inside 3 sigma, and the filter is not optimistic: the attitude NEES
    is below the upper end of its 95 % chi-square interval (the lower end: the next test)."""
    _, log, vec, _, _ = image_run
    assert vec.attrs["star_coupling"] == "star_vectors"
    sel = vec.t >= SETTLED_S
    x = state_errors(vec, log)[2][sel] / vec.sigma_att[sel]
    frac = np.mean(np.abs(x) < 3.0, axis=0)
    assert np.all(frac >= 0.97), f"fraction of attitude errors within 3 sigma per axis {frac}, bound 0.97"
    nees, _, hi, n_eff = _attitude_nees(vec, log)
    assert nees < hi, f"attitude NEES {nees:.2f} above {hi:.2f} (N_eff {n_eff:.1f}): the filter is optimistic"
    mon = vec.monitor
    kind = mon["meas_kind"]
    assert not np.any(kind == MeasKind.STAR), "quaternion updates ran in vector mode"
    n_vec = int(np.sum(kind == MeasKind.STAR_VECTOR))
    assert n_vec == len(log.star_vectors.t), f"{n_vec} star-vector monitor rows for {len(log.star_vectors.t)}"
    assert vec.attrs["n_star_vector_used"] + vec.attrs["n_star_vector_rejected"] == n_vec
    nis = mon["meas_nis"][kind == MeasKind.STAR_VECTOR]
    assert 1.5 < np.mean(nis) < 2.5, f"mean star-vector NIS {np.mean(nis):.2f}, expected about 2 (2 dof)"


@pytest.mark.xfail(strict=True, reason="the star-image cut's frame attitudes are better than their stated "
                   "covariance (NEES of /star against /star/cov 2.5 for 3), so the filter is conservative: "
                   "NEES 2.0 against the interval [2.54, 3.50]")
def test_vector_coupled_attitude_nees_not_conservative(image_run):
    """The attitude NEES is above the lower end of its 95 % chi-square interval: the filter's attitude
    covariance is not too large either (a 2x too large covariance fails here, not in the test above)."""
    _, log, vec, _, _ = image_run
    nees, lo, _, n_eff = _attitude_nees(vec, log)
    assert nees > lo, f"attitude NEES {nees:.2f} below {lo:.2f} (N_eff {n_eff:.1f}): the filter is conservative"


def test_vector_coupling_at_least_as_accurate_as_quaternion(image_run):
    """Attitude RMS per axis with vectors <= quaternion RMS plus two standard errors of an RMS
    (rms / sqrt(2 N_eff)); against the quaternion with its per-frame covariance the estimates agree to
    0.05 sigma once settled (same information, linearised at the same prior)."""
    _, log, vec, quat_cov, quat_attrs = image_run
    sel = vec.t >= SETTLED_S
    e_vec = state_errors(vec, log)[2][sel]
    for name, est in (("quaternion with /star/cov", quat_cov), ("quaternion with attrs sigmas", quat_attrs)):
        e_q = state_errors(est, log)[2][sel]
        rms_v = np.sqrt(np.mean(e_vec**2, axis=0))
        rms_q = np.sqrt(np.mean(e_q**2, axis=0))
        n_eff = np.array([effective_samples(e_q[:, i] / est.sigma_att[sel, i]) for i in range(3)])
        bound = rms_q * (1.0 + 2.0 / np.sqrt(2.0 * n_eff))
        assert np.all(rms_v <= bound), (f"attitude RMS with vectors {rms_v * 206264.8} arcsec vs {name} "
                                        f"{rms_q * 206264.8}, bound {bound * 206264.8}")
    diff = att.attitude_error_body(quat_cov.q_ib[sel], vec.q_ib[sel]) / quat_cov.sigma_att[sel]
    assert np.max(np.abs(diff)) < 0.05, f"vector vs quaternion+cov attitude differ by {np.max(np.abs(diff)):.3f} sigma"
    ratio = vec.sigma_att[sel] / quat_cov.sigma_att[sel]
    assert np.all(np.abs(ratio - 1.0) < 0.01), f"sigma ratio vector / quaternion+cov in [{ratio.min()}, {ratio.max()}]"


def test_misidentified_star_is_gated(tmp_path, image_run):
    """One star of the frame at t = 150 s given the catalog direction of another star of that frame (degrees
    away): its 2-dof NIS exceeds the gate and it alone is rejected, so the estimate is that of the log without
    this star (to 1e-12 rad). Without the gate (probability 1) the same star pulls the attitude by more than
    10 sigma."""
    path, log, vec, _, _ = image_run
    assert vec.attrs["n_star_vector_rejected"] == 0, "clean log already has rejected star vectors"
    sv = log.star_vectors
    rows = np.flatnonzero(sv.t == 150.0)
    assert rows.size >= 5, f"{rows.size} stars at t = 150 s"
    bad, other = int(rows[0]), int(rows[1])
    sep = np.degrees(np.arccos(np.clip(sv.catalog[bad] @ sv.catalog[other], -1, 1)))
    corrupt = tmp_path / "corrupt.h5"
    shutil.copyfile(path, corrupt)
    with h5py.File(corrupt, "r+") as h5:
        cat = h5["star_vectors/catalog"][()]
        cat[bad] = cat[other]
        h5["star_vectors/catalog"][...] = cat
    est = run_ekf(corrupt, EkfOptions(use_star_vectors=True))["ekf"]
    mon = est.monitor
    at = np.flatnonzero((mon["meas_t"] == 150.0) & (mon["meas_kind"] == MeasKind.STAR_VECTOR))
    j = at[mon["meas_prn"][at] == sv.hip[bad]]
    gated = j.size == 1 and mon["meas_status"][j[0]] == MeasStatus.GATED
    assert gated, f"misidentified star ({sep:.2f} deg off) not gated"
    assert est.attrs["n_star_vector_rejected"] == 1, f"{est.attrs['n_star_vector_rejected']} rejected, expected 1"
    good = mon["meas_status"][np.setdiff1d(at, j)]
    assert np.all(good == MeasStatus.USED), "good stars of the corrupted frame rejected"
    dropped = tmp_path / "dropped.h5"
    shutil.copyfile(path, dropped)
    with h5py.File(dropped, "r+") as h5:
        for name in list(h5["star_vectors"]):
            arr = np.delete(h5["star_vectors"][name][()], bad, axis=0)
            del h5["star_vectors"][name]
            h5["star_vectors"][name] = arr
    ref = run_ekf(dropped, EkfOptions(use_star_vectors=True))["ekf"]
    diff = np.max(np.abs(att.attitude_error_body(ref.q_ib, est.q_ib)))
    assert diff < 1e-12, f"gated star changed the attitude by {diff:.2e} rad against the log without it"
    ungated = run_ekf(corrupt, EkfOptions(use_star_vectors=True, gate_probability=1.0))["ekf"]
    k = int(np.flatnonzero(ungated.t == 150.0)[0])
    pull = np.max(np.abs(att.attitude_error_body(vec.q_ib[k], ungated.q_ib[k]) / vec.sigma_att[k]))
    assert pull > 10.0, f"ungated misidentified star pulled the attitude by only {pull:.1f} sigma"


def test_without_star_vectors_falls_back_to_quaternion(tmp_path, image_run):
    """``use_star_vectors`` on a log without ``/star_vectors`` is the quaternion filter, bit for bit."""
    path, _, _, quat_cov, _ = image_run
    bare = tmp_path / "bare.h5"
    shutil.copyfile(path, bare)
    with h5py.File(bare, "r+") as h5:
        del h5["star_vectors"]
    est = run_ekf(bare, EkfOptions(use_star_vectors=True))["ekf"]
    assert est.attrs["star_coupling"] == "quaternion_cov" and quat_cov.attrs["star_coupling"] == "quaternion_cov"
    np.testing.assert_array_equal(est.q_ib, quat_cov.q_ib)
    np.testing.assert_array_equal(est.r_eci, quat_cov.r_eci)


def test_quaternion_update_uses_per_frame_covariance(tmp_path, image_run):
    """With ``/star/cov`` scaled by 100 the quaternion filter's settled attitude sigma grows (by up to 10x,
    less where the gyro carries the attitude between frames); with ``use_star_cov=False`` it does not move."""
    path, _, _, quat_cov, quat_attrs = image_run
    scaled = tmp_path / "scaled.h5"
    shutil.copyfile(path, scaled)
    with h5py.File(scaled, "r+") as h5:
        h5["star/cov"][...] = 100.0 * h5["star/cov"][()]
    big = run_ekf(scaled)["ekf"]
    sel = big.t >= SETTLED_S
    growth = np.median(big.sigma_att[sel] / quat_cov.sigma_att[sel], axis=0)
    assert np.all(growth > 2.0), f"attitude sigma grew only {growth} with a 100x star covariance"
    same = run_ekf(scaled, EkfOptions(use_star_cov=False))["ekf"]
    np.testing.assert_array_equal(same.sigma_att, quat_attrs.sigma_att)
    assert quat_attrs.attrs["star_coupling"] == "quaternion"
