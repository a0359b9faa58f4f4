"""The batch smoother with one direction factor per star (``use_star_vectors``) on a short star-image run log.

Truths: the smoothed attitude errors against the simulator's truth stay inside the smoother's own sigmas
(3-sigma fraction, time-averaged NEES against chi-square bounds from the effective sample size); the stars
of a frame carry the information of the frame's Wahba solution with its covariance (Shuster 1981), so the
direction factors are at least as accurate as the rotation priors; a misidentified star (the catalog
direction of another star) fails the frame's own chi-square screening and is dropped alone.
"""

import shutil

import h5py
import numpy as np
import pytest
from scenario_cuts import state_errors
from scipy.stats import chi2

from fgnav import attitude as att
from fgnav.attitude_determination import screen_star_frame, star_vector_information
from fgnav.evaluate.consistency import effective_samples
from fgnav.runlog import read_runlog
from fgnav.smoother.batch import run_batch
from fgnav.smoother.options import SmootherOptions


@pytest.fixture(scope="module")
def image_run(star_image_run):
    path = star_image_run
    log = read_runlog(path)
    assert log.star_vectors is not None and log.star.cov is not None
    return path, log, run_batch(path, SmootherOptions(use_star_vectors=True))["batch"], run_batch(path)["batch"]


def test_vector_factors_attitude_errors_within_own_sigmas(image_run):
    """>= 97 % of attitude errors per axis inside 3 sigma; mean NEES (3 dof) inside the 99.8 % chi-square
    interval for the effective number of independent samples."""
    _, log, vec, _ = image_run
    assert vec.attrs["star_coupling"] == "star_vectors"
    x = state_errors(vec, log)[2] / vec.sigma_att
    frac = np.mean(np.abs(x) < 3.0, axis=0)
    assert np.all(frac >= 0.97), f"fraction of attitude errors within 3 sigma per axis {frac}, bound 0.97"
    dof = sum(effective_samples(x[:, i]) for i in range(3))
    nees = float(np.mean(np.sum(x**2, axis=1)))
    lo, hi = 3.0 * chi2.ppf(0.001, dof) / dof, 3.0 * chi2.ppf(0.999, dof) / dof
    assert lo < nees < hi, f"attitude NEES {nees:.2f} outside [{lo:.2f}, {hi:.2f}] ({dof:.0f} effective dof)"
    kind = vec.monitor["meas_kind"]
    assert not np.any(kind == 2), "rotation priors in the graph in vector mode"
    assert np.sum(kind == 3) == len(log.star_vectors.t)
    assert vec.attrs["n_star_vector_used"] == len(log.star_vectors.t), "stars screened out of a clean log"


def test_vector_factors_at_least_as_accurate_as_rotation_priors(image_run):
    """Attitude RMS per axis with direction factors <= rotation-prior RMS plus two standard errors of an RMS
    (rms / sqrt(2 N_eff)); with the per-frame covariance in the rotation priors the two smoothed trajectories
    agree to 1e-3 sigma and their sigmas to 1e-4 (the same information; this also fails if a correlated
    covariance loses its off-diagonal terms, 0.45 sigma here)."""
    _, log, vec, quat = image_run
    assert quat.attrs["star_coupling"] == "quaternion_cov"
    e_v, e_q = state_errors(vec, log)[2], state_errors(quat, log)[2]
    rms_v, rms_q = np.sqrt(np.mean(e_v**2, axis=0)), np.sqrt(np.mean(e_q**2, axis=0))
    n_eff = np.array([effective_samples(e_q[:, i] / quat.sigma_att[:, i]) for i in range(3)])
    bound = rms_q * (1.0 + 2.0 / np.sqrt(2.0 * n_eff))
    assert np.all(rms_v <= bound), (f"attitude RMS with direction factors {rms_v * 206264.8} arcsec vs rotation "
                                    f"priors {rms_q * 206264.8}, bound {bound * 206264.8}")
    diff = np.max(np.abs(att.attitude_error_body(quat.q_ib, vec.q_ib) / quat.sigma_att))
    assert diff < 1e-3, f"direction factors vs rotation priors differ by {diff:.2e} sigma, bound 1e-3"
    ratio = vec.sigma_att / quat.sigma_att
    assert np.all(np.abs(ratio - 1.0) < 1e-4), f"sigma ratio in [{ratio.min():.6f}, {ratio.max():.6f}]"


def test_misidentified_star_is_screened_out(tmp_path, image_run):
    """One star of the frame at t = 60 s given the catalog direction of another star of that frame: the frame
    screening drops it alone (monitor status 1) and the solution equals that of the log without it; with the
    screening off (probability 1) the same star pulls the attitude by more than 10 sigma."""
    path, log, vec, _ = image_run
    sv = log.star_vectors
    rows = np.flatnonzero(sv.t == 60.0)
    assert rows.size >= 5, f"{rows.size} stars at t = 60 s"
    bad, other = int(rows[0]), int(rows[1])
    corrupt = tmp_path / "corrupt.h5"
    shutil.copyfile(path, corrupt)
    with h5py.File(corrupt, "r+") as h5:
        cat = h5["star_vectors/catalog"][()]
        cat[bad] = cat[other]
        h5["star_vectors/catalog"][...] = cat
    est = run_batch(corrupt, SmootherOptions(use_star_vectors=True))["batch"]
    assert est.attrs["n_star_vector_rejected"] == 1, f"{est.attrs['n_star_vector_rejected']} stars screened out"
    mon = est.monitor
    s3 = np.flatnonzero(mon["meas_kind"] == 3)
    assert np.array_equal(s3[mon["meas_status"][s3] == 1] - s3[0], [bad]), "wrong star screened out"
    dropped = tmp_path / "dropped.h5"
    shutil.copyfile(path, dropped)
    with h5py.File(dropped, "r+") as h5:
        for name in list(h5["star_vectors"]):
            arr = np.delete(h5["star_vectors"][name][()], bad, axis=0)
            del h5["star_vectors"][name]
            h5["star_vectors"][name] = arr
    ref = run_batch(dropped, SmootherOptions(use_star_vectors=True))["batch"]
    diff = np.max(np.abs(att.attitude_error_body(ref.q_ib, est.q_ib) / ref.sigma_att))
    assert diff < 1e-3, f"screened star changed the solution by {diff:.2e} sigma against the log without it"
    unscreened = run_batch(corrupt, SmootherOptions(use_star_vectors=True, star_gate_probability=1.0))["batch"]
    k = int(np.flatnonzero(unscreened.t == 60.0)[0])
    pull = np.max(np.abs(att.attitude_error_body(vec.q_ib[k], unscreened.q_ib[k]) / vec.sigma_att[k]))
    assert pull > 10.0, f"unscreened misidentified star pulled the attitude by only {pull:.1f} sigma"


def test_frame_screening_statistic_is_chi_square_2():
    """Synthetic frames of 20 stars with 2 arcsec noise: with a p = 0.99 gate per star the screening keeps a
    noise-only frame whole at the rate the gate promises (0.99^20 = 0.82; bound 0.70 for 200 frames, std
    0.027); with the default p = 0.99999 it removes a star displaced by 0.1 deg, and only that star, in every
    frame."""
    rng = np.random.default_rng(3)
    sigma = np.full(20, 1e-5)
    gate = float(chi2.ppf(0.99, 2))
    gate_default = float(chi2.ppf(SmootherOptions().star_gate_probability, 2))
    kept_whole, caught = 0, 0
    for _ in range(200):
        u = rng.normal(size=(20, 3)) * [0.1, 0.1, 1.0]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        q = att.quat_normalize(rng.normal(size=4))
        b = np.einsum("ji,nj->ni", att.quat_to_rotmat(q), u)
        b += rng.normal(size=b.shape) * sigma[:, None]
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        kept_whole += bool(screen_star_frame(b, u, sigma, gate).all())
        b_bad = b.copy()
        axis = np.cross(b[0], rng.normal(size=3))
        b_bad[0] = att.quat_to_rotmat(att.quat_from_rotvec(1.7e-3 * axis / np.linalg.norm(axis))) @ b[0]
        keep = screen_star_frame(b_bad, u, sigma, gate_default)
        caught += bool(not keep[0] and keep[1:].all())
    assert kept_whole / 200 > 0.70, f"{kept_whole} of 200 noise-only frames kept whole, expected ~164"
    assert caught == 200, f"displaced star removed in {caught} of 200 frames"
    assert np.linalg.cond(star_vector_information(b, sigma)) < 1e3, "synthetic frame geometry degenerate"
