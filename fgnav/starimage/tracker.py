"""The star-image star tracker along a trajectory: render, centroid, identify and solve every frame.

Each frame is rendered at the true attitude (:mod:`fgnav.starimage.camera`), its centroids detected
(:mod:`fgnav.starimage.centroids`), its stars identified and its attitude solved
(:mod:`fgnav.starimage.identification`); frames inside an exclusion angle are not taken. The output
feeds the run log's /star and /star_vectors groups.
"""

from __future__ import annotations

import functools

import numpy as np

from fgnav.attitude import quat_to_rotmat, rotmat_from_rotvec, rotmat_to_quat, rotmat_to_rotvec
from fgnav.errors import FgnavInputError
from fgnav.starimage.camera import StarCamera
from fgnav.starimage.centroids import detect_centroids
from fgnav.starimage.identification import StarProcessor
from fgnav.starimage.spec import StarCameraSpec


def attitude_error_sensor(q_true: np.ndarray, q_est: np.ndarray, q_bs: np.ndarray) -> np.ndarray:
    """Attitude error (N,3) rad about the sensor axes: dtheta_s = R_bs^T dtheta_b, R_true = R_est Exp(dtheta_b).

    Components 0, 1 are cross-boresight, 2 is roll about the boresight.
    """
    r_err = np.swapaxes(quat_to_rotmat(q_est), -1, -2) @ quat_to_rotmat(q_true)
    return rotmat_to_rotvec(r_err) @ quat_to_rotmat(np.asarray(q_bs))


@functools.lru_cache(maxsize=4)
def star_processor(spec: StarCameraSpec, epoch_gps_s: int) -> StarProcessor:
    """A StarProcessor (camera, catalogs, pair table) for a spec and epoch, built once per process."""
    return StarProcessor(StarCamera(spec, epoch_gps_s))


def _extrapolate_prior(q_prev: np.ndarray, t_prev: float, q_last: np.ndarray, t_last: float, t: float) -> np.ndarray:
    """Attitude at t from the last two solutions at constant body rate (right perturbation)."""
    r_prev, r_last = quat_to_rotmat(q_prev), quat_to_rotmat(q_last)
    rate = rotmat_to_rotvec(r_prev.T @ r_last) / (t_last - t_prev)
    return rotmat_to_quat(r_last @ rotmat_from_rotvec(rate * (t - t_last)))


def simulate_star_images(
    t_frames: np.ndarray,
    q_ib_true: np.ndarray,
    r_eci: np.ndarray | None,
    camera: StarCameraSpec,
    rng: np.random.Generator,
    epoch_gps_s: int,
    *,
    max_prior_gap_s: float = 30.0,
) -> dict:
    """Star-image star tracker along a trajectory: render, centroid, identify and solve every frame.

    Inputs: t_frames (S,) s since epoch_gps_s, q_ib_true (S,4) true attitude at those times, r_eci (S,3) m
    (Earth-limb exclusion and Moon parallax; None skips the Earth check), the camera spec, the star
    tracker's own random stream. Frames with the Sun, the Moon or the Earth's limb inside the exclusion
    angles are not taken. Identification uses the previous solutions as a prior (constant-rate
    extrapolation of the last two, or the last one) when the last solution is less than max_prior_gap_s
    old, else lost in space; a frame with fewer than min_matches identified stars gives no output.

    Returns a dict of arrays for the run log and statistics:
      "star": t (S',), q_ib (S',4), cov (S',3,3) rad^2 (body-frame dtheta), n_stars (S',),
              lost_in_space (S',) bool;
      "star_vectors": t (K,), frame (K,) row in "star", body (K,3) measured body-frame unit vectors,
              catalog (K,3) J2000 catalog unit vectors, sigma (K,) rad per tangent axis, hip (K,);
      "attrs": sigma_cross, sigma_roll (rad, median 1-sigma over solved frames, sensor axes), q_bs (4,);
      "stats": frames, excluded_sun, excluded_moon, excluded_earth, attempted, solved,
              identification_rate (solved / attempted), frames_with_misidentification, misidentified_stars,
              stars_per_frame_mean, detections_per_frame_mean, lost_in_space_runs, error_cross_rms,
              error_roll_rms (rad, solution against truth, sensor axes), sigma_cross_rms, sigma_roll_rms
              (rad, from the covariances).
    """
    t_frames = np.asarray(t_frames, dtype=np.float64).reshape(-1)
    q_true = np.asarray(q_ib_true, dtype=np.float64).reshape(-1, 4)
    if q_true.shape[0] != t_frames.size:
        raise FgnavInputError(
            f"simulate_star_images: field q_ib_true, value shape {q_true.shape}: needs one row per frame "
            f"({t_frames.size})"
        )
    proc = star_processor(camera, int(epoch_gps_s))
    cam = proc.camera
    excl = cam.exclusion(t_frames, q_true, r_eci) if t_frames.size else np.zeros(0, dtype=np.int8)
    r_bs = cam.r_bs
    out_t, out_q, out_cov, out_n, out_lis = [], [], [], [], []
    vec_t, vec_frame, vec_b, vec_u, vec_sigma, vec_hip = [], [], [], [], [], []
    err, sig = [], []
    history: list[tuple[float, np.ndarray]] = []
    mis_frames = mis_stars = lis_runs = 0
    detections = []
    gate_px = 1.0
    for k in np.flatnonzero(excl == 0):
        t = float(t_frames[k])
        frame = cam.render(q_true[k], rng)
        cents = detect_centroids(frame.image, camera)
        detections.append(cents.uv_px.shape[0])
        sol = None
        if history and t - history[-1][0] <= max_prior_gap_s:
            if len(history) >= 2 and history[-1][0] > history[-2][0]:
                q_prior = _extrapolate_prior(history[-2][1], history[-2][0], history[-1][1], history[-1][0], t)
            else:
                q_prior = history[-1][1]
            sol = proc.solve_with_prior(cents, q_prior)
        if sol is None:
            lis_runs += 1
            sol = proc.solve_lost_in_space(cents)
        if sol is None:
            history.clear()
            continue
        history = history[-1:] + [(t, sol.q_ib)]
        # identification truth: the identified star must be the one drawn at the centroid
        truth_uv = {int(h): uv for h, uv in zip(frame.hip, frame.uv_px, strict=True)}
        wrong = sum(
            1 for h, uv in zip(sol.hip, sol.uv_px, strict=True)
            if int(h) not in truth_uv or np.hypot(*(uv - truth_uv[int(h)])) > gate_px
        )
        mis_stars += wrong
        mis_frames += wrong > 0
        row = len(out_t)
        out_t.append(t)
        out_q.append(sol.q_ib)
        out_cov.append(sol.cov)
        out_n.append(sol.hip.size)
        out_lis.append(sol.method == "lost-in-space")
        n = sol.hip.size
        vec_t.append(np.full(n, t))
        vec_frame.append(np.full(n, row, dtype=np.int64))
        vec_b.append(sol.b_body)
        vec_u.append(sol.u_eci)
        vec_sigma.append(sol.sigma)
        vec_hip.append(sol.hip)
        err.append(attitude_error_sensor(q_true[k], sol.q_ib, camera.q_bs))
        sig.append(np.sqrt(np.diag(r_bs.T @ sol.cov @ r_bs)))

    def cat(parts, shape, dtype=np.float64):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype=dtype)

    err_a = np.array(err).reshape(-1, 3)
    sig_a = np.array(sig).reshape(-1, 3)
    attempted = int(np.sum(excl == 0))
    solved = len(out_t)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    return {
        "star": {
            "t": np.array(out_t, dtype=np.float64),
            "q_ib": np.array(out_q, dtype=np.float64).reshape(-1, 4),
            "cov": np.array(out_cov, dtype=np.float64).reshape(-1, 3, 3),
            "n_stars": np.array(out_n, dtype=np.int64),
            "lost_in_space": np.array(out_lis, dtype=bool),
        },
        "star_vectors": {
            "t": cat(vec_t, (0,)),
            "frame": cat(vec_frame, (0,), np.int64),
            "body": cat(vec_b, (0, 3)),
            "catalog": cat(vec_u, (0, 3)),
            "sigma": cat(vec_sigma, (0,)),
            "hip": cat(vec_hip, (0,), np.int64),
        },
        "attrs": {
            "sigma_cross": float(np.median(sig_a[:, :2])) if solved else float("nan"),
            "sigma_roll": float(np.median(sig_a[:, 2])) if solved else float("nan"),
            "q_bs": np.asarray(camera.q_bs, dtype=np.float64),
        },
        "stats": {
            "frames": int(t_frames.size),
            "excluded_sun": int(np.sum(excl == 1)),
            "excluded_moon": int(np.sum(excl == 2)),
            "excluded_earth": int(np.sum(excl == 3)),
            "attempted": attempted,
            "solved": solved,
            "identification_rate": solved / attempted if attempted else float("nan"),
            "frames_with_misidentification": int(mis_frames),
            "misidentified_stars": int(mis_stars),
            "stars_per_frame_mean": float(np.mean(out_n)) if solved else 0.0,
            "detections_per_frame_mean": float(np.mean(detections)) if detections else 0.0,
            "lost_in_space_runs": int(lis_runs),
            "error_cross_rms": rms(err_a[:, :2]),
            "error_roll_rms": rms(err_a[:, 2]),
            "sigma_cross_rms": rms(sig_a[:, :2]),
            "sigma_roll_rms": rms(sig_a[:, 2]),
        },
    }
