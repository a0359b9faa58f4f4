"""Star centroids in an image: background, detection, sub-pixel position and its 1-sigma error.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fgnav.starimage.spec import StarCameraSpec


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
