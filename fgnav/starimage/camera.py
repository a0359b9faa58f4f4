"""Star-camera image model: pinhole optics, Gaussian PSF, photometry, noise, ADC and exclusion angles.

Frames. Sensor frame: +z is the boresight, +x along image columns (increasing u), +y along image rows
(increasing v). q_bs rotates sensor vectors into the body frame, q_ib body vectors into J2000, so a star
of J2000 unit vector u appears in the sensor frame as s = R_bs^T R_ib^T u.

Optics (pinhole with optional radial distortion): normalised coordinates (x, y) = (s_x / s_z, s_y / s_z),
distorted (x, y)(1 + k1 r^2), r^2 = x^2 + y^2; pixel (u, v) = (c_u + f x_d, c_v + f y_d) with pixel
centres at integer coordinates, c_u = (W - 1)/2, c_v = (H - 1)/2 and focal length in pixels
f = (W/2) / tan(fov/2) (fov across the image width, square pixels).

Signal: N_e = F0 QE A t_exp 10^(-0.4 m) photoelectrons for a star of magnitude m, A = pi D^2 / 4 (F0:
photons per second per m^2 of aperture reaching the detector from a star of m = 0; default 1.7e10: the
Johnson V zero point of Bessell (1998), about 1000 photons s^-1 cm^-2 A^-1, is 8.8e9 over the 88 nm V
band, about doubled for a 400-800 nm silicon band with optics losses; QE default 0.6, so 1e10 e- s^-1
m^-2). The Hipparcos Hp magnitude stands for the instrument magnitude. Spread by a circular Gaussian PSF
integrated exactly over each pixel (product of erf differences), so the centroid truth is sub-pixel exact.

Noise: the star signal in each pixel is Poisson; the background (stray light, dark current; per pixel per
exposure) and the read noise are added as one Gaussian of variance B + sigma_read^2 (exact Poisson of
B ~ 50 e- over 10^6 pixels costs 65 ms a frame; the Gaussian approximation of a Poisson of mean >= 10
is good to its skewness 1/sqrt(B)). Electrons are capped at the full well, converted to DN with the
gain, rounded, clipped to the ADC range (saturation).

Exclusion: a frame is refused when the Sun, the Moon or the Earth's limb is within its exclusion angle
of the boresight. The Sun (geocentric) and the Moon (from the spacecraft: parallax up to 1 deg in LEO)
come from :mod:`fgnav.ephemerides`, the angle above the Earth's limb from
:func:`fgnav.sensors.startracker.angle_above_earth_limb`, the models the quaternion star tracker uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from fgnav.attitude import quat_to_rotmat
from fgnav.ephemerides import moon_direction_j2000, sun_direction_j2000
from fgnav.sensors.startracker import angle_above_earth_limb, angle_from_boresight
from fgnav.starimage.catalog import StarCatalog, star_catalog
from fgnav.starimage.spec import StarCameraSpec


@dataclass
class RenderedFrame:
    """One rendered image and its truth: the stars drawn (brightest first).

    image: (H, W) uint16 DN. hip, u_eci (J2000), magnitude, electrons, uv_px (pixel coordinates of the
    PSF centres, column u and row v) of the stars drawn.
    """

    image: np.ndarray
    hip: np.ndarray
    u_eci: np.ndarray
    magnitude: np.ndarray
    electrons: np.ndarray
    uv_px: np.ndarray


class StarCamera:
    """A star camera of a given spec with its catalogs at the run epoch.

    Holds the render catalog (Hp <= render_limit) and the identification catalog (Hp <= magnitude_limit),
    both J2000 with proper motion applied at epoch_gps_s.
    """

    def __init__(self, spec: StarCameraSpec, epoch_gps_s: int, catalog_path: str | None = None) -> None:
        self.spec = spec
        self.epoch_gps_s = int(epoch_gps_s)
        self.render_catalog: StarCatalog = star_catalog(spec.render_limit, epoch_gps_s, catalog_path)
        self.id_catalog: StarCatalog = star_catalog(spec.magnitude_limit, epoch_gps_s, catalog_path)
        self.r_bs = quat_to_rotmat(np.asarray(spec.q_bs))
        self._render_electrons = spec.electrons(self.render_catalog.magnitude)

    # ---- geometry -------------------------------------------------------------------------------
    def r_is(self, q_ib: np.ndarray) -> np.ndarray:
        """Rotation sensor -> J2000 (3,3): R_ib R_bs."""
        return quat_to_rotmat(q_ib) @ self.r_bs

    def boresight_eci(self, q_ib: np.ndarray) -> np.ndarray:
        """Boresight unit vectors in J2000 ((N,3) for q_ib (N,4), (3,) for (4,))."""
        return (quat_to_rotmat(q_ib) @ self.r_bs)[..., :, 2]

    def project_sensor(self, s: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N,2) (u column, v row) of sensor-frame directions s (N,3) with s_z > 0."""
        sp = self.spec
        x = s[:, 0] / s[:, 2]
        y = s[:, 1] / s[:, 2]
        d = 1.0 + sp.distortion_k1 * (x * x + y * y)
        f = sp.focal_length_px
        return np.stack([(sp.width - 1) / 2.0 + f * x * d, (sp.height - 1) / 2.0 + f * y * d], axis=1)

    def unproject(self, uv_px: np.ndarray) -> np.ndarray:
        """Sensor-frame unit vectors (N,3) of pixel coordinates (N,2) (inverse distortion by iteration)."""
        sp = self.spec
        f = sp.focal_length_px
        xd = (uv_px[:, 0] - (sp.width - 1) / 2.0) / f
        yd = (uv_px[:, 1] - (sp.height - 1) / 2.0) / f
        x, y = xd.copy(), yd.copy()
        if sp.distortion_k1 != 0.0:
            for _ in range(20):
                d = 1.0 + sp.distortion_k1 * (x * x + y * y)
                x, y = xd / d, yd / d
        s = np.stack([x, y, np.ones_like(x)], axis=1)
        return s / np.linalg.norm(s, axis=1, keepdims=True)

    def stars_in_view(self, q_ib: np.ndarray, u_eci: np.ndarray, margin_px: float = 0.0):
        """Rows of u_eci inside the image (extended by margin_px) and their pixel coordinates."""
        s = u_eci @ self.r_is(q_ib)
        cand = np.flatnonzero(s[:, 2] > math.cos(min(self.spec.half_diagonal_rad * 1.2 + 0.02, 1.55)))
        uv = self.project_sensor(s[cand])
        sp = self.spec
        ok = ((uv[:, 0] >= -0.5 - margin_px) & (uv[:, 0] <= sp.width - 0.5 + margin_px)
              & (uv[:, 1] >= -0.5 - margin_px) & (uv[:, 1] <= sp.height - 0.5 + margin_px))
        return cand[ok], uv[ok]

    def exclusion(self, t: np.ndarray, q_ib: np.ndarray, r_eci: np.ndarray | None) -> np.ndarray:
        """Per frame: 0 usable, 1 Sun, 2 Moon, 3 Earth limb inside its exclusion angle (first that applies).

        t (N,) s since epoch_gps_s, q_ib (N,4), r_eci (N,3) m or None (no Earth/Moon parallax check).
        """
        sp = self.spec
        t = np.atleast_1d(t)
        bore = self.boresight_eci(np.asarray(q_ib).reshape(-1, 4))
        code = np.zeros(t.shape, dtype=np.int8)
        ang_sun = angle_from_boresight(bore, sun_direction_j2000(self.epoch_gps_s, t))
        ang_moon = angle_from_boresight(bore, moon_direction_j2000(self.epoch_gps_s, t, r_eci))
        if r_eci is not None:
            r = np.asarray(r_eci, dtype=np.float64).reshape(-1, 3)
            ang_earth = angle_above_earth_limb(bore, r, sp.earth_radius_m + sp.earth_atmosphere_m)
            code[ang_earth < math.radians(sp.earth_limb_exclusion_deg)] = 3
        code[ang_moon < math.radians(sp.moon_exclusion_deg)] = 2
        code[ang_sun < math.radians(sp.sun_exclusion_deg)] = 1
        return code

    # ---- image ----------------------------------------------------------------------------------
    def render_points(
        self, uv_px: np.ndarray, electrons: np.ndarray, rng: np.random.Generator | None
    ) -> np.ndarray:
        """Image (H,W) uint16 DN of point sources at pixel coordinates uv_px (N,2) with `electrons` each.

        rng None renders the noise-free expectation (background included, no Poisson/read noise).
        """
        sp = self.spec
        w, h = sp.width, sp.height
        half = max(int(math.ceil(5.0 * sp.psf_sigma_px)), 1)
        offs = np.arange(-half, half + 1)
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        cu = np.rint(uv[:, 0]).astype(np.int64)
        cv = np.rint(uv[:, 1]).astype(np.int64)
        cols = cu[:, None] + offs[None, :]
        rows = cv[:, None] + offs[None, :]
        k = 1.0 / (math.sqrt(2.0) * sp.psf_sigma_px)
        ex = 0.5 * np.diff(erf((np.concatenate([cols - 0.5, cols[:, -1:] + 0.5], axis=1) - uv[:, :1]) * k), axis=1)
        ey = 0.5 * np.diff(erf((np.concatenate([rows - 0.5, rows[:, -1:] + 0.5], axis=1) - uv[:, 1:]) * k), axis=1)
        mean = np.asarray(electrons, dtype=np.float64)[:, None, None] * ey[:, :, None] * ex[:, None, :]
        rr = np.broadcast_to(rows[:, :, None], mean.shape)
        cc = np.broadcast_to(cols[:, None, :], mean.shape)
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        flat = (rr[inside] * w + cc[inside])
        signal = mean[inside]
        if rng is not None:
            signal = rng.poisson(signal).astype(np.float64)
        img = np.empty((h, w), dtype=np.float32)
        if rng is not None:
            rng.standard_normal(dtype=np.float32, out=img)
            img *= np.float32(math.sqrt(sp.background_e + sp.read_noise_e**2))
            img += np.float32(sp.background_e)
        else:
            img.fill(sp.background_e)
        np.add.at(img.reshape(-1), flat, signal.astype(np.float32))
        np.minimum(img, np.float32(sp.full_well_e), out=img)
        img *= np.float32(1.0 / sp.gain_e_per_dn)
        np.rint(img, out=img)
        np.clip(img, 0, sp.adc_max_dn, out=img)
        return img.astype(np.uint16)

    def render(self, q_ib: np.ndarray, rng: np.random.Generator | None) -> RenderedFrame:
        """Render the star field for the true attitude q_ib (4,): stars with Hp <= render_limit."""
        margin = 5.0 * self.spec.psf_sigma_px
        rows, uv = self.stars_in_view(q_ib, self.render_catalog.u_eci, margin_px=margin)
        e = self._render_electrons[rows]
        image = self.render_points(uv, e, rng)
        cat = self.render_catalog
        return RenderedFrame(image=image, hip=cat.hip[rows], u_eci=cat.u_eci[rows],
                             magnitude=cat.magnitude[rows], electrons=e, uv_px=uv)
