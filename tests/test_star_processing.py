"""Star-image processing: centroid accuracy, identification on rendered frames, simulator output."""

import math

import numpy as np
import pytest
from scipy.special import erf

from fgnav.attitude import quat_to_rotmat, rotmat_from_rotvec, rotmat_to_quat
from fgnav.ephemerides import sun_direction_j2000
from fgnav.errors import FgnavInputError
from fgnav.starimage.camera import StarCamera
from fgnav.starimage.centroids import detect_centroids
from fgnav.starimage.spec import StarCameraSpec
from fgnav.starimage.tracker import attitude_error_sensor, simulate_star_images, star_processor

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST
SPEC = StarCameraSpec()


def _random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _units(rng, n):
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def processor():
    return star_processor(SPEC, EPOCH)


# ---- centroids ----------------------------------------------------------------------------------------

def test_centroid_noise_free_bias_below_1e_3_px():
    """Noise-free star at sub-pixel offsets: the 9x9 moment of the erf-integrated PSF (sigma 1 px) is biased
    only by the truncated tails beyond 4 sigma, below 1e-3 px (measured 1.4e-4)."""
    spec = StarCameraSpec(resolution_px=(64, 64), gain_e_per_dn=0.01, adc_bits=16, full_well_e=1e9)
    cam = StarCamera(spec, EPOCH)
    worst = 0.0
    for du in np.linspace(-0.5, 0.5, 9):
        for dv in (-0.37, 0.0, 0.21, 0.5):
            truth = np.array([31.0 + du, 32.0 + dv])
            cents = detect_centroids(cam.render_points(truth[None], np.array([500.0]), None), spec)
            assert cents.uv_px.shape[0] == 1
            worst = max(worst, float(np.max(np.abs(cents.uv_px[0] - truth))))
    assert worst < 1e-3, f"noise-free centroid bias {worst:.2e} px, bound 1e-3 px"


def _cramer_rao_px(n_e, background_e, read_e, sigma_psf, uv):
    """CRLB of the star position per axis: I = sum_i (d mu_i / d u)^2 / var_i, mu_i pixel-integrated Gaussian."""
    k = np.arange(-10, 11)
    u, v = uv
    cu, cv = round(u), round(v)
    cols, rows = cu + k, cv + k
    s2 = math.sqrt(2) * sigma_psf
    px = 0.5 * (erf((cols + 0.5 - u) / s2) - erf((cols - 0.5 - u) / s2))
    py = 0.5 * (erf((rows + 0.5 - v) / s2) - erf((rows - 0.5 - v) / s2))
    two_s2 = 2 * sigma_psf**2
    dpx = np.exp(-((cols - 0.5 - u) ** 2) / two_s2) - np.exp(-((cols + 0.5 - u) ** 2) / two_s2)
    dpx /= sigma_psf * math.sqrt(2 * math.pi)
    mu = n_e * np.outer(py, px)
    dmu = n_e * np.outer(py, dpx)
    info = np.sum(dmu**2 / (mu + background_e + read_e**2))
    return 1.0 / math.sqrt(info)


def test_centroid_scatter_matches_predicted_sigma_and_respects_cramer_rao():
    """Monte Carlo, 300 noisy images of a magnitude-5.5 star at random sub-pixel positions:
    scatter / predicted sigma within 1 +- 0.15 (sampling 4 % at n = 600), mean error within 4 sigma/sqrt(n),
    and never below the Cramer-Rao bound (an estimator beating it would mean wrong noise or truth)."""
    spec = StarCameraSpec(resolution_px=(64, 64))
    cam = StarCamera(spec, EPOCH)
    rng = np.random.default_rng(11)
    n_e = float(spec.electrons(np.array([5.5]))[0])
    errors, predicted = [], []
    for _ in range(300):
        truth = np.array([32.0, 31.0]) + rng.uniform(-0.5, 0.5, 2)
        cents = detect_centroids(cam.render_points(truth[None], np.array([n_e]), rng), spec)
        assert cents.uv_px.shape[0] == 1
        errors.append(cents.uv_px[0] - truth)
        predicted.append(cents.sigma_px[0])
    errors = np.array(errors)
    scatter = float(np.sqrt(np.mean(errors**2)))
    sigma_pred = float(np.sqrt(np.mean(np.square(predicted))))
    crlb = _cramer_rao_px(n_e, spec.background_e, spec.read_noise_e, spec.psf_sigma_px, (32.0, 31.0))
    assert abs(scatter / sigma_pred - 1.0) < 0.15, f"scatter {scatter:.4f} px vs predicted {sigma_pred:.4f} px"
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * scatter / math.sqrt(300)), f"mean error {errors.mean(axis=0)}"
    assert scatter > 0.9 * crlb, f"scatter {scatter:.4f} px below the Cramer-Rao bound {crlb:.4f} px"
    assert scatter < 3.0 * crlb, f"scatter {scatter:.4f} px more than 3x the Cramer-Rao bound {crlb:.4f} px"


# ---- identification on rendered frames ----------------------------------------------------------------

def _check_identities(frame, sol, tol_px=1.0):
    truth = {int(h): uv for h, uv in zip(frame.hip, frame.uv_px, strict=True)}
    wrong = [int(h) for h, uv in zip(sol.hip, sol.uv_px, strict=True)
             if int(h) not in truth or np.hypot(*(uv - truth[int(h)])) > tol_px]
    assert not wrong, f"misidentified stars {wrong}"


def test_identification_with_prior_on_rendered_frames(processor):
    """Prior 0.03 deg off (about 1.5 px): every frame solved, every star correct, error within 5 sigma."""
    rng = np.random.default_rng(30)
    cam = processor.camera
    for q in _random_quats(rng, 12):
        frame = cam.render(q, rng)
        tilt = rotmat_from_rotvec(_units(rng, 1)[0] * math.radians(0.03))
        q_prior = rotmat_to_quat(quat_to_rotmat(q) @ tilt)
        sol = processor.solve_with_prior(detect_centroids(frame.image, SPEC), q_prior)
        assert sol is not None and sol.method == "prior"
        assert sol.hip.size >= SPEC.min_matches
        _check_identities(frame, sol)
        e = attitude_error_sensor(q, sol.q_ib, np.asarray(SPEC.q_bs))
        s = np.sqrt(np.diag(cam.r_bs.T @ sol.cov @ cam.r_bs))
        assert np.all(np.abs(e) < 5 * s), f"attitude error {e} rad vs sigma {s}"


def test_identification_lost_in_space_on_rendered_frames(processor):
    """No prior: at least 24 of 25 random attitudes identified (triangles + verification), none wrong."""
    rng = np.random.default_rng(31)
    cam = processor.camera
    solved = 0
    for q in _random_quats(rng, 25):
        frame = cam.render(q, rng)
        sol = processor.solve_lost_in_space(detect_centroids(frame.image, SPEC))
        if sol is None:
            continue
        solved += 1
        _check_identities(frame, sol)
        e = attitude_error_sensor(q, sol.q_ib, np.asarray(SPEC.q_bs))
        assert np.max(np.abs(e)) < math.radians(30.0 / 3600.0), f"lost-in-space attitude error {e} rad"
    assert solved >= 24, f"lost in space solved {solved}/25 frames, bound 24"


def test_wrong_prior_falls_back_to_lost_in_space(processor):
    rng = np.random.default_rng(32)
    q = _random_quats(rng, 1)[0]
    frame = processor.camera.render(q, rng)
    q_far = rotmat_to_quat(quat_to_rotmat(q) @ rotmat_from_rotvec(np.array([0.0, 0.05, 0.0])))
    sol = processor.process(frame.image, q_far)
    assert sol is not None and sol.method == "lost-in-space"
    _check_identities(frame, sol)


def test_attitude_error_consistent_with_shuster_covariance(processor):
    """NEES of the frame attitude over 60 frames: mean <= 3 + 3 sqrt(6/60) (covariance not optimistic)
    and >= 1.5 (not grossly pessimistic; the centroid sigma floor makes it slightly conservative)."""
    rng = np.random.default_rng(33)
    cam = processor.camera
    nees = []
    for q in _random_quats(rng, 60):
        frame = cam.render(q, rng)
        sol = processor.solve_with_prior(detect_centroids(frame.image, SPEC), q)
        e = attitude_error_sensor(q, sol.q_ib, np.array([1.0, 0, 0, 0]))
        nees.append(e @ np.linalg.solve(sol.cov, e))
    mean = float(np.mean(nees))
    assert 1.5 < mean < 3 + 3 * math.sqrt(6 / 60), f"mean NEES {mean:.2f}, bounds 1.5 .. {3 + 3 * math.sqrt(0.1):.2f}"


# ---- simulator entry point -----------------------------------------------------------------------------

def test_simulate_star_images_outputs_and_exclusion():
    rng = np.random.default_rng(40)
    t = np.arange(12, dtype=float)
    q0 = quat_to_rotmat(_random_quats(rng, 1)[0])
    rate = np.array([0.0, 0.0011, 0.0003])  # orbital-rate rotation, rad/s
    r_ib = q0 @ rotmat_from_rotvec(t[:, None] * rate)
    cam = StarCamera(SPEC, EPOCH)
    bore = (r_ib @ cam.r_bs)[:, :, 2]
    r_eci = 6938e3 * bore  # boresight at zenith
    sun = sun_direction_j2000(EPOCH, t)
    # frames 5 and 6 look at the Sun
    for k in (5, 6):
        z = sun[k]
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        r_ib[k] = np.column_stack([x, np.cross(z, x), z]) @ cam.r_bs.T
        r_eci[k] = 6938e3 * z
    q_true = rotmat_to_quat(r_ib)
    out = simulate_star_images(t, q_true, r_eci, SPEC, rng, EPOCH)
    st = out["stats"]
    assert st["excluded_sun"] == 2 and st["attempted"] == 10 and st["solved"] == 10
    assert st["identification_rate"] == 1.0 and st["frames_with_misidentification"] == 0
    assert st["lost_in_space_runs"] == 1, "only the first frame should need a lost-in-space search"
    np.testing.assert_array_equal(out["star"]["t"], np.delete(t, [5, 6]))
    vec = out["star_vectors"]
    k = vec["t"].size
    assert vec["body"].shape == (k, 3) and vec["catalog"].shape == (k, 3) and vec["sigma"].shape == (k,)
    assert k == int(np.sum(out["star"]["n_stars"]))
    # each body vector, rotated by the true attitude, is its catalog vector to within 6 sigma
    rows = np.searchsorted(t, vec["t"])
    resid = np.linalg.norm(np.einsum("nij,nj->ni", r_ib[rows], vec["body"]) - vec["catalog"], axis=1)
    assert np.all(resid < 6 * math.sqrt(2) * vec["sigma"] + 2e-5), f"worst {np.max(resid / vec['sigma']):.1f} sigma"
    assert np.array_equal(vec["t"], out["star"]["t"][vec["frame"]])
    assert 0 < out["attrs"]["sigma_cross"] < out["attrs"]["sigma_roll"]


def test_simulate_star_images_rejects_mismatched_shapes():
    with pytest.raises(FgnavInputError, match="q_ib_true"):
        simulate_star_images(np.arange(3.0), np.tile([1.0, 0, 0, 0], (2, 1)), None, SPEC,
                             np.random.default_rng(0), EPOCH)


@pytest.mark.slow
def test_orbit_attitude_error_matches_theory_200_frames():
    """200 frames, 10 s apart, zenith camera in LVLH hold on the paper's orbit (two-body circular):
    identification >= 99 %, none wrong, and the RMS error per sensor axis within 25 % of Shuster's
    predicted sigma (200-400 samples: sampling error of an RMS about 4-5 %)."""
    gm = 3.986004418e14
    r0 = np.array([6938.0e3, -17.032e3, 119.9e3])
    v0 = np.array([-132.0, -1066.0, 7506.5])
    n = math.sqrt(gm / np.linalg.norm(r0) ** 3)
    t = np.arange(200) * 10.0
    x_hat = r0 / np.linalg.norm(r0)
    h_hat = np.cross(r0, v0) / np.linalg.norm(np.cross(r0, v0))
    y_hat = np.cross(h_hat, x_hat)
    r_eci = np.linalg.norm(r0) * (np.cos(n * t)[:, None] * x_hat + np.sin(n * t)[:, None] * y_hat)
    v_dir = -np.sin(n * t)[:, None] * x_hat + np.cos(n * t)[:, None] * y_hat
    z = -r_eci / np.linalg.norm(r_eci, axis=1, keepdims=True)  # LVLH z nadir, y -h, x = y cross z
    y = np.broadcast_to(-h_hat, z.shape)
    x = np.cross(y, z)
    assert np.all(np.sum(x * v_dir, axis=1) > 0.99)
    q_ib = rotmat_to_quat(np.stack([x, y, z], axis=-1))
    out = simulate_star_images(t, q_ib, r_eci, SPEC, np.random.default_rng(50), EPOCH)
    st = out["stats"]
    assert st["identification_rate"] >= 0.99 and st["frames_with_misidentification"] == 0, st
    ratio_cross = st["error_cross_rms"] / st["sigma_cross_rms"]
    ratio_roll = st["error_roll_rms"] / st["sigma_roll_rms"]
    assert 0.75 < ratio_cross < 1.25, f"cross-boresight RMS / predicted {ratio_cross:.3f}"
    assert 0.75 < ratio_roll < 1.25, f"roll RMS / predicted {ratio_roll:.3f}"
