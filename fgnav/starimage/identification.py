"""Star identification (with an attitude prior, or lost in space) and the attitude of one frame.

Identification: with an attitude prior, catalog stars are predicted in the image and matched to the
detections by mutual nearest neighbour inside a gate (pixels). Lost in space: the angular distances of a
triangle of bright detections are looked up in a sorted table of catalog pair distances (the k-vector
idea of Mortari (1997), here with binary search), triplets consistent on all three sides and in handedness
are solved for attitude and verified by the number of prior-based matches over the whole image.

Attitude of an identified frame: Wahba's problem and its covariance (:mod:`fgnav.attitude_determination`),
weights 1/sigma_i^2 with sigma_i the centroid sigma over the focal length (rad).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fgnav.attitude import rotmat_to_quat
from fgnav.attitude_determination import solve_wahba, wahba_covariance
from fgnav.starimage.camera import StarCamera
from fgnav.starimage.catalog import StarCatalog
from fgnav.starimage.centroids import Centroids, detect_centroids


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
