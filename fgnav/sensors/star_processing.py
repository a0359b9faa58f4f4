"""Star-image processing: centroids, star identification, attitude by Wahba's problem with its covariance.

Centroids: the background level and noise are estimated from a sub-sampled image (median, clipped
standard deviation); pixels above background + k sigma are grouped with cv2.connectedComponentsWithStats
(8-connectivity); each blob gets a (2h+1)^2 window centred on its background-subtracted first moment
(recentred once). centroid_method "moment": the intensity-weighted first moment over the window, 1-sigma
error from the linearised moment, sigma_u^2 = sum_i (u_i - u_c)^2 var_i / F^2 (var_i = signal_i +
sigma_bg^2 in e-, F the flux). "gaussian" (default): the fixed point of the Gaussian-weighted centroid,
sum_i w_i (u_i - u_c) I_i = 0 with w_i = exp(-|x_i - x_c|^2 / (2 sigma_psf^2)) (a matched filter: near the
Cramer-Rao bound when the background dominates, 1.24x it when photon noise dominates; the plain moment is
3-4x the bound for a magnitude-5.5 star over 81 background pixels); linearised variance
sigma_u^2 = sum_i w_i^2 (u_i - u_c)^2 var_i / S_u^2, S_u = sum_i w_i I_i (1 - (u_i - u_c)^2 / sigma_psf^2).

Identification: with an attitude prior, catalog stars are predicted in the image and matched to the
detections by mutual nearest neighbour inside a gate (pixels). Lost in space: the angular distances of a
triangle of bright detections are looked up in a sorted table of catalog pair distances (the k-vector
idea of Mortari (1997), here with binary search), triplets consistent on all three sides and in handedness
are solved for attitude and verified by the number of prior-based matches over the whole image.

Attitude: the SVD solution of Wahba's problem (Markley 1988): B = sum_i w_i u_i b_i^T = U S V^T,
R_ib = U diag(1, 1, det U det V) V^T, with w_i = 1/sigma_i^2. Covariance of the right perturbation
(R_true = R_est Exp(dtheta), body frame): P = (sum_i (I - b_i b_i^T)/sigma_i^2)^-1 (Shuster 1990,
"Kalman filtering of spacecraft attitude and the QUEST model", J. Astronaut. Sci. 38(3)).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from fgnav.attitude import quat_to_rotmat, rotmat_from_rotvec, rotmat_to_quat, rotmat_to_rotvec
from fgnav.errors import FgnavInputError
from fgnav.sensors.star_camera import StarCamera, StarCameraSpec
from fgnav.sensors.star_catalog import StarCatalog
from fgnav.sensors.star_vectors import star_vector_information


@dataclass
class Centroids:
    """Detected star centroids, brightest first.

    uv_px (n,2) pixel coordinates (column u, row v), flux_e (n,) background-subtracted photoelectrons,
    sigma_px (n,) 1-sigma centroid error per axis (pixels), npix (n,) blob areas above threshold.
    background_dn, noise_dn: the estimated background level and its noise (DN).
    """

    uv_px: np.ndarray
    flux_e: np.ndarray
    sigma_px: np.ndarray
    npix: np.ndarray
    background_dn: float
    noise_dn: float


@dataclass
class StarSolution:
    """Attitude of one frame from identified stars.

    q_ib (4,) body -> J2000; cov (3,3) rad^2 of dtheta (body frame, right perturbation); b_body, u_eci (n,3)
    the measured body-frame and catalog J2000 unit vectors; sigma (n,) rad per tangent axis; hip (n,),
    uv_px (n,2); method "prior" or "lost-in-space"; n_detected (all centroids).
    """

    q_ib: np.ndarray
    cov: np.ndarray
    b_body: np.ndarray
    u_eci: np.ndarray
    sigma: np.ndarray
    hip: np.ndarray
    uv_px: np.ndarray
    method: str
    n_detected: int


def _background(image: np.ndarray) -> tuple[float, float]:
    """Background level and noise (DN) of an image from a 1/16 sub-sample: mean and standard deviation
    within median +- (4 sigma + 1 DN), clipped three times (stars cover well under 1 % of a star field;
    the clipped mean, unlike the median of integer DN, is not quantised).

    Computed on the histogram of the integer DN values (cheap for a 16-bit ADC), identical to sorting.
    """
    sample = np.ascontiguousarray(image[::4, ::4]).ravel()
    if sample.dtype.kind not in "ui":
        sample = np.rint(sample).astype(np.int64)
    counts = np.bincount(sample.astype(np.int64, copy=False)).astype(np.float64)
    values = np.arange(counts.size, dtype=np.float64)
    lo, hi = 0, counts.size
    level, noise = 0.0, 0.0
    for _ in range(4):
        c = counts[lo:hi]
        x = values[lo:hi]
        cum = np.cumsum(c)
        level = float(x[np.searchsorted(cum, 0.5 * cum[-1])])
        mean = float(np.sum(c * x) / cum[-1])
        noise = float(np.sqrt(np.sum(c * (x - mean) ** 2) / cum[-1]))
        lo = max(int(math.ceil(level - 4.0 * noise - 1.0)), 0)
        hi = min(int(math.floor(level + 4.0 * noise + 1.0)) + 1, counts.size)
    return mean, max(noise, 0.5)


def _gaussian_weighted(win, var_pix, colf, rowf, u, v, sigma_w, iterations=10):
    """Fixed point of the Gaussian-weighted centroid and its linearised variance (see detect_centroids)."""
    k = 0.5 / sigma_w**2
    for _ in range(iterations):
        wu = np.exp(-k * (colf - u[:, None]) ** 2)
        wv = np.exp(-k * (rowf - v[:, None]) ** 2)
        wi = win * wv[:, :, None] * wu[:, None, :]
        tot = wi.sum(axis=(1, 2))
        u = np.einsum("nij,nj->n", wi, colf) / tot
        v = np.einsum("nij,ni->n", wi, rowf) / tot
    wu = np.exp(-k * (colf - u[:, None]) ** 2)
    wv = np.exp(-k * (rowf - v[:, None]) ** 2)
    w = wv[:, :, None] * wu[:, None, :]
    du = colf - u[:, None]
    dv = rowf - v[:, None]
    wi = w * win
    s_u = np.abs(np.einsum("nij,nj->n", wi, 1.0 - du**2 / sigma_w**2))
    s_v = np.abs(np.einsum("nij,ni->n", wi, 1.0 - dv**2 / sigma_w**2))
    tot = wi.sum(axis=(1, 2))
    s_u = np.maximum(s_u, 0.1 * tot)
    s_v = np.maximum(s_v, 0.1 * tot)
    w2v = w**2 * var_pix
    var_u = np.einsum("nij,nj->n", w2v, du**2) / s_u**2
    var_v = np.einsum("nij,ni->n", w2v, dv**2) / s_v**2
    return u, v, var_u, var_v


def detect_centroids(image: np.ndarray, spec: StarCameraSpec) -> Centroids:
    """Sub-pixel centroids of the stars in `image` (H,W) DN (module docstring for the method)."""
    level, noise = _background(image)
    threshold = level + spec.detection_sigma * noise
    mask = (image > threshold).astype(np.uint8)
    n, _, stats, cc_centroids = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = area >= spec.min_pixels
    seeds = cc_centroids[1:][keep]
    npix = area[keep]
    h = int(spec.centroid_half_width_px)
    height, width = image.shape
    empty = Centroids(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), level, noise)
    if seeds.shape[0] == 0:
        return empty
    gain = spec.gain_e_per_dn
    offs = np.arange(-h, h + 1)
    centre = np.rint(seeds).astype(np.int64)
    for _ in range(2):
        inside = ((centre[:, 0] >= h) & (centre[:, 0] < width - h) & (centre[:, 1] >= h)
                  & (centre[:, 1] < height - h))
        centre, npix = centre[inside], npix[inside]
        if centre.shape[0] == 0:
            return empty
        cols = centre[:, 0, None] + offs[None, :]
        rows = centre[:, 1, None] + offs[None, :]
        win = (image[rows[:, :, None], cols[:, None, :]].astype(np.float64) - level) * gain
        flux = win.sum(axis=(1, 2))
        good = flux > 0
        centre, npix, win, flux, cols, rows = centre[good], npix[good], win[good], flux[good], cols[good], rows[good]
        u = np.einsum("nij,nj->n", win, cols.astype(np.float64)) / flux
        v = np.einsum("nij,ni->n", win, rows.astype(np.float64)) / flux
        new_centre = np.stack([np.rint(u), np.rint(v)], axis=1).astype(np.int64)
        if np.array_equal(new_centre, centre):
            break
        centre = new_centre
    var_pix = np.maximum(win, 0.0) + (noise * gain) ** 2
    colf = cols.astype(np.float64)
    rowf = rows.astype(np.float64)
    if spec.centroid_method == "moment":
        du2 = (colf - u[:, None]) ** 2
        dv2 = (rowf - v[:, None]) ** 2
        var_u = np.einsum("nij,nj->n", var_pix, du2) / flux**2
        var_v = np.einsum("nij,ni->n", var_pix, dv2) / flux**2
    else:
        u, v, var_u, var_v = _gaussian_weighted(win, var_pix, colf, rowf, u, v, spec.psf_sigma_px)
    sigma_px = np.maximum(np.sqrt(0.5 * (var_u + var_v)), spec.centroid_sigma_floor_px)
    saturated = win.max(axis=(1, 2)) >= (spec.adc_max_dn - level) * gain
    sigma_px[saturated] = np.maximum(sigma_px[saturated], spec.saturated_sigma_px)
    order = np.argsort(-flux, kind="stable")
    return Centroids(
        uv_px=np.stack([u, v], axis=1)[order],
        flux_e=flux[order],
        sigma_px=sigma_px[order],
        npix=npix[order],
        background_dn=level,
        noise_dn=noise,
    )


def solve_wahba(b_body: np.ndarray, u_eci: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation R_ib (3,3) minimising sum_i w_i |u_i - R b_i|^2 (SVD method, Markley 1988).

    b_body (n,3) body-frame unit vectors, u_eci (n,3) the matching J2000 unit vectors, n >= 2 non-parallel.
    """
    b = np.asarray(b_body, dtype=np.float64)
    u = np.asarray(u_eci, dtype=np.float64)
    w = np.ones(b.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    bmat = np.einsum("n,ni,nj->ij", w, u, b)
    uu, _, vt = np.linalg.svd(bmat)
    d = np.linalg.det(uu) * np.linalg.det(vt)
    return uu @ np.diag([1.0, 1.0, d]) @ vt


def wahba_covariance(b_body: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Attitude covariance (3,3) rad^2 of dtheta (body frame): (sum_i (I - b_i b_i^T)/sigma_i^2)^-1."""
    return np.linalg.inv(star_vector_information(b_body, sigma))


@dataclass(frozen=True)
class PairTable:
    """Catalog star pairs sorted by angular separation: rows i < j of the catalog and their angle (rad)."""

    i: np.ndarray
    j: np.ndarray
    angle: np.ndarray
    n_stars: int


def pair_table(catalog: StarCatalog, max_angle_rad: float) -> PairTable:
    """Sorted table of all catalog pairs closer than max_angle_rad (about 0.15 s for 4,400 stars, 28 deg)."""
    u = catalog.u_eci
    chord = 2.0 * math.sin(max_angle_rad / 2.0)
    pairs = cKDTree(u).query_pairs(chord, output_type="ndarray")
    cosang = np.einsum("ni,ni->n", u[pairs[:, 0]], u[pairs[:, 1]])
    angle = np.arccos(np.clip(cosang, -1.0, 1.0))
    order = np.argsort(angle, kind="stable")
    return PairTable(i=pairs[order, 0].astype(np.int32), j=pairs[order, 1].astype(np.int32),
                     angle=angle[order], n_stars=len(catalog))


def isolated_stars(catalog: StarCatalog, neighbours: StarCatalog, radius_rad: float) -> StarCatalog:
    """Stars of `catalog` with no star of `neighbours` (other than themselves) within radius_rad.

    A companion inside the centroid window biases the centroid by about (flux ratio) x (separation),
    0.2 px for a companion 3 mag fainter at 3 px: such stars are left out of identification.
    """
    chord = 2.0 * math.sin(radius_rad / 2.0)
    counts = cKDTree(neighbours.u_eci).query_ball_point(catalog.u_eci, chord, return_length=True)
    keep = np.flatnonzero(counts <= 1)
    return StarCatalog(hip=catalog.hip[keep], u_eci=catalog.u_eci[keep], magnitude=catalog.magnitude[keep],
                       epoch_jd_tt=catalog.epoch_jd_tt)


class StarProcessor:
    """Image -> identified stars -> attitude, for one StarCamera."""

    def __init__(self, camera: StarCamera) -> None:
        self.camera = camera
        self.spec = camera.spec
        self.catalog = isolated_stars(camera.id_catalog, camera.render_catalog,
                                      (2 * self.spec.centroid_half_width_px + 2) / self.spec.focal_length_px)
        self._pairs: PairTable | None = None

    @property
    def pairs(self) -> PairTable:
        if self._pairs is None:
            self._pairs = pair_table(self.catalog, 2.0 * self.spec.half_diagonal_rad + 0.01)
        return self._pairs

    def body_vectors(self, uv_px: np.ndarray) -> np.ndarray:
        """Body-frame unit vectors (n,3) of pixel coordinates (n,2)."""
        return self.camera.unproject(uv_px) @ self.camera.r_bs.T

    def match_prior(self, cents: Centroids, q_prior: np.ndarray, gate_px: float) -> tuple[np.ndarray, np.ndarray]:
        """Mutual nearest-neighbour matches (detection index, catalog row) within gate_px of the prediction."""
        rows, uv_pred = self.camera.stars_in_view(q_prior, self.catalog.u_eci, margin_px=gate_px)
        if rows.size == 0 or cents.uv_px.shape[0] == 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        d2 = np.sum((cents.uv_px[:, None, :] - uv_pred[None, :, :]) ** 2, axis=2)
        best_pred = np.argmin(d2, axis=1)
        best_det = np.argmin(d2, axis=0)
        det = np.arange(cents.uv_px.shape[0])
        ok = (best_det[best_pred] == det) & (d2[det, best_pred] <= gate_px**2)
        return det[ok], rows[best_pred[ok]]

    def _solve(self, cents: Centroids, det: np.ndarray, rows: np.ndarray, method: str) -> StarSolution:
        f = self.spec.focal_length_px
        b = self.body_vectors(cents.uv_px[det])
        u = self.catalog.u_eci[rows]
        sigma = cents.sigma_px[det] / f
        r = solve_wahba(b, u, 1.0 / sigma**2)
        return StarSolution(q_ib=rotmat_to_quat(r), cov=wahba_covariance(b, sigma), b_body=b, u_eci=u,
                            sigma=sigma, hip=self.catalog.hip[rows], uv_px=cents.uv_px[det], method=method,
                            n_detected=cents.uv_px.shape[0])

    def _refine(self, cents: Centroids, q: np.ndarray, gate_px: float, method: str) -> StarSolution | None:
        det, rows = self.match_prior(cents, q, gate_px)
        if det.size < self.spec.min_matches:
            return None
        sol = self._solve(cents, det, rows, method)
        tight = max(1.0, 5.0 * float(np.median(cents.sigma_px[det])))
        det, rows = self.match_prior(cents, sol.q_ib, tight)
        if det.size < self.spec.min_matches:
            return None
        return self._solve(cents, det, rows, method)

    def solve_with_prior(self, cents: Centroids, q_prior: np.ndarray, gate_px: float | None = None):
        """Identify with an attitude prior and solve; None when fewer than min_matches stars match."""
        return self._refine(cents, q_prior, self.spec.match_gate_px if gate_px is None else gate_px, "prior")

    def _n_expected(self, q: np.ndarray) -> int:
        rows, _ = self.camera.stars_in_view(q, self.catalog.u_eci, margin_px=-2.0 * self.spec.centroid_half_width_px)
        return int(rows.size)

    def _side_candidates(self, angle: float, tol: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.pairs
        lo, hi = np.searchsorted(p.angle, [angle - tol, angle + tol])
        a, b = p.i[lo:hi], p.j[lo:hi]
        return np.concatenate([a, b]), np.concatenate([b, a])

    def solve_lost_in_space(self, cents: Centroids, max_triangles: int = 120) -> StarSolution | None:
        """Identify without a prior (triangles of bright stars against the pair table) and solve."""
        n = min(cents.uv_px.shape[0], int(self.spec.lis_stars))
        if n < 3:
            return None
        s = self.camera.unproject(cents.uv_px[:n])
        f = self.spec.focal_length_px
        sig = np.maximum(cents.sigma_px[:n], 0.05) / f
        u_cat = self.catalog.u_eci
        nstar = self.pairs.n_stars
        for count, (i, j, k) in enumerate(itertools.combinations(range(n), 3)):
            if count >= max_triangles:
                break
            tri = (i, j, k)
            ang = {}
            for a, b in ((i, j), (i, k), (j, k)):
                ang[a, b] = math.acos(min(1.0, float(s[a] @ s[b])))
            if min(ang.values()) < 10.0 / f:
                continue
            tol = {key: 5.0 * math.hypot(sig[key[0]], sig[key[1]]) + 0.5 / f for key in ang}
            ij_a, ij_b = self._side_candidates(ang[i, j], tol[i, j])
            ik_a, ik_c = self._side_candidates(ang[i, k], tol[i, k])
            jk_b, jk_c = self._side_candidates(ang[j, k], tol[j, k])
            if ij_a.size == 0 or ik_a.size == 0 or jk_b.size == 0:
                continue
            order = np.argsort(ik_a, kind="stable")
            ik_a, ik_c = ik_a[order], ik_c[order]
            lo = np.searchsorted(ik_a, ij_a, side="left")
            hi = np.searchsorted(ik_a, ij_a, side="right")
            cnt = hi - lo
            if cnt.sum() == 0:
                continue
            rep = np.repeat(np.arange(ij_a.size), cnt)
            pos = np.concatenate([np.arange(a0, a1) for a0, a1 in zip(lo[cnt > 0], hi[cnt > 0], strict=True)])
            ta, tb, tc = ij_a[rep], ij_b[rep], ik_c[pos]
            keep = (tb != tc) & np.isin(tb.astype(np.int64) * nstar + tc, jk_b.astype(np.int64) * nstar + jk_c)
            ta, tb, tc = ta[keep], tb[keep], tc[keep]
            if ta.size == 0:
                continue
            handed_det = np.sign(np.linalg.det(s[[i, j, k]]))
            handed_cat = np.sign(np.einsum("ni,ni->n", u_cat[ta], np.cross(u_cat[tb], u_cat[tc])))
            good = handed_cat == handed_det
            for a, b, c in zip(ta[good][:20], tb[good][:20], tc[good][:20], strict=True):
                b_body = s[list(tri)] @ self.camera.r_bs.T
                r = solve_wahba(b_body, u_cat[[a, b, c]])
                q = rotmat_to_quat(r)
                sol = self._refine(cents, q, self.spec.match_gate_px, "lost-in-space")
                if sol is None:
                    continue
                need = max(self.spec.min_matches, int(0.5 * self._n_expected(sol.q_ib)))
                if sol.hip.size >= need:
                    return sol
        return None

    def process(self, image: np.ndarray, q_prior: np.ndarray | None = None) -> StarSolution | None:
        """Centroids, identification (prior first, lost in space if it fails or without prior), attitude."""
        cents = detect_centroids(image, self.spec)
        sol = None
        if q_prior is not None:
            sol = self.solve_with_prior(cents, q_prior)
        if sol is None:
            sol = self.solve_lost_in_space(cents)
        return sol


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
