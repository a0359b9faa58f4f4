"""Benchmark of the star-image star tracker: speed (frames/s) and accuracy along an orbit, as JSON.

Run standalone: `python tools/bench_star.py [--frames N]`; tools/bench.py calls bench_star_pipeline().

Trajectory: two-body orbit from the paper's initial state (r0 = (6938, -17.032, 119.9) km, v0 = (-132,
-1066, 7506.5) m/s, J2000), LVLH hold with roll = pitch = yaw = 1 deg offset, one frame every
`frame_interval_s` (default 10 s, so 200 frames cover a third of an orbit and many star fields). The
camera is the default StarCameraSpec (20 deg, 1024 x 1024, Hp <= 6.0, boresight along body -z = zenith).

Theory for the attitude error: each star direction has sigma_i = sigma_c,i / f. Cross-boresight,
sigma_cross ~ sigma / sqrt(N); roll about the boresight, sigma_roll ~ sigma / (rho_rms sqrt(N)) with
rho_rms the RMS angular distance of the stars from the boresight (rad). Both are also given exactly by
Shuster's covariance (sum_i (I - b_i b_i^T)/sigma_i^2)^-1, averaged over the frames.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from fgnav.attitude import euler_rpy_to_rotmat, quat_to_rotmat, rotmat_to_quat
from fgnav.constants import GM_WGS84
from fgnav.frames import rot_j2000_to_lvlh
from fgnav.starimage.centroids import detect_centroids
from fgnav.starimage.spec import StarCameraSpec
from fgnav.starimage.tracker import simulate_star_images, star_processor

EPOCH_GPS_S = 1325037600  # 2022-01-01T02:00:00 GPST
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])
V0 = np.array([-132.0, -1066.0, 7506.5])


def orbit_lvlh_attitude(t: np.ndarray, offset_rpy_deg: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Two-body r_eci (N,3) m and LVLH-hold q_ib (N,4) with a fixed roll/pitch/yaw offset (deg)."""
    sol = solve_ivp(
        lambda _, y: np.concatenate([y[3:], -GM_WGS84 * y[:3] / np.linalg.norm(y[:3]) ** 3]),
        (0.0, float(t[-1])), np.concatenate([R0, V0]), t_eval=t, rtol=1e-10, atol=1e-6, method="DOP853",
    )
    r, v = sol.y[:3].T, sol.y[3:].T
    c = rot_j2000_to_lvlh(r, v)
    r_ib = np.swapaxes(c, 1, 2) @ euler_rpy_to_rotmat(np.radians([offset_rpy_deg] * 3))
    return r, rotmat_to_quat(r_ib)


def _accuracy(frames: int, frame_interval_s: float, spec: StarCameraSpec, seed: int) -> dict:
    t = np.arange(frames) * frame_interval_s
    r_eci, q_ib = orbit_lvlh_attitude(t)
    out = simulate_star_images(t, q_ib, r_eci, spec, np.random.default_rng(seed), EPOCH_GPS_S)
    st = out["stats"]
    vec = out["star_vectors"]
    f = spec.focal_length_px
    # theory from the per-star sigmas and the star-field radius of each frame
    r_bs = quat_to_rotmat(np.asarray(spec.q_bs))
    bore_b = r_bs[:, 2]
    th_cross, th_roll = [], []
    for row in range(out["star"]["t"].size):
        sel = vec["frame"] == row
        sigma = vec["sigma"][sel]
        rho = np.arccos(np.clip(vec["body"][sel] @ bore_b, -1.0, 1.0))
        s_eff = 1.0 / math.sqrt(np.sum(1.0 / sigma**2))
        th_cross.append(s_eff)
        th_roll.append(s_eff / math.sqrt(np.sum(rho**2 / sigma**2) / np.sum(1.0 / sigma**2)))
    as_arcsec = 180.0 / math.pi * 3600.0
    return {
        "frames": st["frames"],
        "attempted": st["attempted"],
        "excluded_sun_moon_earth": [st["excluded_sun"], st["excluded_moon"], st["excluded_earth"]],
        "identification_rate": st["identification_rate"],
        "frames_with_misidentification": st["frames_with_misidentification"],
        "stars_per_frame_mean": st["stars_per_frame_mean"],
        "detections_per_frame_mean": st["detections_per_frame_mean"],
        "lost_in_space_runs": st["lost_in_space_runs"],
        "centroid_sigma_px_median": float(np.median(vec["sigma"]) * f) if vec["sigma"].size else float("nan"),
        "error_cross_rms_arcsec": st["error_cross_rms"] * as_arcsec,
        "error_roll_rms_arcsec": st["error_roll_rms"] * as_arcsec,
        "shuster_sigma_cross_rms_arcsec": st["sigma_cross_rms"] * as_arcsec,
        "shuster_sigma_roll_rms_arcsec": st["sigma_roll_rms"] * as_arcsec,
        "theory_cross_rms_arcsec": float(np.sqrt(np.mean(np.square(th_cross)))) * as_arcsec,
        "theory_roll_rms_arcsec": float(np.sqrt(np.mean(np.square(th_roll)))) * as_arcsec,
    }


def _speed(spec: StarCameraSpec, repeats: int, seed: int) -> dict:
    proc = star_processor(spec, EPOCH_GPS_S)
    cam = proc.camera
    rng = np.random.default_rng(seed)
    _, q_ib = orbit_lvlh_attitude((np.arange(repeats) + 1) * 10.0)
    frames_ok = 0
    timing = {"render": 0.0, "centroid": 0.0, "identify_prior": 0.0, "lost_in_space": 0.0}
    lis_ok = 0
    for k in range(repeats):
        t0 = time.perf_counter()
        frame = cam.render(q_ib[k], rng)
        t1 = time.perf_counter()
        cents = detect_centroids(frame.image, spec)
        t2 = time.perf_counter()
        sol = proc.solve_with_prior(cents, q_ib[k])
        t3 = time.perf_counter()
        lis = proc.solve_lost_in_space(cents)
        t4 = time.perf_counter()
        frames_ok += sol is not None
        lis_ok += lis is not None
        timing["render"] += t1 - t0
        timing["centroid"] += t2 - t1
        timing["identify_prior"] += t3 - t2
        timing["lost_in_space"] += t4 - t3
    ms = {key: 1e3 * val / repeats for key, val in timing.items()}
    tracking = ms["render"] + ms["centroid"] + ms["identify_prior"]
    return {
        "resolution_px": list(spec.resolution_px),
        "ms_per_frame": ms,
        "fps_tracking": 1e3 / tracking,
        "fps_lost_in_space": 1e3 / (ms["render"] + ms["centroid"] + ms["lost_in_space"]),
        "tracking_solved": frames_ok / repeats,
        "lost_in_space_solved": lis_ok / repeats,
    }


def bench_star_pipeline(frames: int = 200, frame_interval_s: float = 10.0, speed_repeats: int = 50,
                        seed: int = 7) -> dict:
    """Speed (render + process, 1024 x 1024) and accuracy (attitude error vs theory along an orbit)."""
    spec = StarCameraSpec()
    t0 = time.perf_counter()
    star_processor(spec, EPOCH_GPS_S).pairs  # noqa: B018  (catalog and pair table, built once)
    setup_s = time.perf_counter() - t0
    result = {"setup_s": setup_s, "speed": _speed(spec, speed_repeats, seed)}
    result["accuracy"] = _accuracy(frames, frame_interval_s, spec, seed + 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--interval", type=float, default=10.0)
    parser.add_argument("--speed-repeats", type=int, default=50)
    args = parser.parse_args()
    print(json.dumps(bench_star_pipeline(args.frames, args.interval, args.speed_repeats), indent=2))


if __name__ == "__main__":
    main()
