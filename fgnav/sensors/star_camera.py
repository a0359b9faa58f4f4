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
of the boresight. Sun: erfa.epv00 (VSOP87-based analytic Earth ephemeris, about 5e-7 rad); Moon:
erfa.moon98 (Meeus' truncated ELP2000-82B, about 10 arcsec); both rotated to J2000 by the frame bias.
The Moon direction is taken from the spacecraft (parallax up to 1 deg in LEO); the Sun's is geocentric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import erfa
import numpy as np
from scipy.special import erf

from fgnav import frames, timescales
from fgnav.attitude import quat_to_rotmat, rotmat_to_quat
from fgnav.errors import FgnavInputError
from fgnav.sensors.star_catalog import StarCatalog, star_catalog

_AU_M = 149597870700.0
_EARTH_RADIUS_M = 6378137.0


def quat_from_mount_rpy_deg(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """q_bs [w,x,y,z] of the sensor mount from roll, pitch, yaw (deg): R_bs = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rotmat_to_quat(rz @ ry @ rx)


@dataclass(frozen=True)
class StarCameraSpec:
    """Star camera and processing parameters (SI unless the name says otherwise).

    Optics and detector: fov_deg (full field across the width), resolution_px (width, height),
    distortion_k1 (radial, in normalised coordinates), psf_sigma_px, aperture_diameter_m, exposure_s,
    zero_point_photons_per_s_m2, quantum_efficiency, background_e (per pixel per exposure), read_noise_e, full_well_e,
    gain_e_per_dn, adc_bits. Mount: q_bs (sensor -> body, [w,x,y,z]). Catalogs: magnitude_limit (stars
    used for identification), render_magnitude_limit (stars drawn; default magnitude_limit + 0.5).
    Exclusion half-angles: sun_exclusion_deg, moon_exclusion_deg, earth_limb_exclusion_deg (from the
    limb of a sphere of radius earth_radius_m + earth_atmosphere_m). Processing: detection_sigma
    (threshold in background noise sigmas), min_pixels (per blob), centroid_half_width_px (moment
    window (2h+1)^2), match_gate_px (prior-based identification), lis_stars (brightest detections
    tried by the lost-in-space search), min_matches (to accept a solution).
    """

    fov_deg: float = 20.0
    resolution_px: tuple[int, int] = (1024, 1024)
    distortion_k1: float = 0.0
    psf_sigma_px: float = 1.0
    aperture_diameter_m: float = 0.025
    exposure_s: float = 0.1
    zero_point_photons_per_s_m2: float = 1.7e10
    quantum_efficiency: float = 0.6
    background_e: float = 50.0
    read_noise_e: float = 20.0
    full_well_e: float = 100000.0
    gain_e_per_dn: float = 10.0
    adc_bits: int = 12
    q_bs: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.0)
    magnitude_limit: float = 6.0
    render_magnitude_limit: float | None = None
    sun_exclusion_deg: float = 30.0
    moon_exclusion_deg: float = 10.0
    earth_limb_exclusion_deg: float = 15.0
    earth_radius_m: float = _EARTH_RADIUS_M
    earth_atmosphere_m: float = 100000.0
    detection_sigma: float = 5.0
    min_pixels: int = 3
    centroid_half_width_px: int = 4
    centroid_method: str = "gaussian"
    centroid_sigma_floor_px: float = 0.01
    saturated_sigma_px: float = 0.1
    match_gate_px: float = 4.0
    lis_stars: int = 8
    min_matches: int = 4

    def __post_init__(self) -> None:
        def bad(name: str, value, why: str) -> None:
            raise FgnavInputError(f"star camera: field {name}, value {value!r}: {why}")

        if not (np.isfinite(self.fov_deg) and 0.0 < self.fov_deg < 180.0):
            bad("fov_deg", self.fov_deg, "field of view must be in (0, 180) deg")
        res = self.resolution_px
        res = (res, res) if np.ndim(res) == 0 else tuple(res)
        if len(res) != 2 or any((not float(n).is_integer()) or n < 1 for n in res):
            bad("resolution_px", self.resolution_px, "must be an integer >= 1 or two (width, height)")
        object.__setattr__(self, "resolution_px", (int(res[0]), int(res[1])))
        diag_half = math.degrees(math.atan(math.tan(math.radians(self.fov_deg) / 2) * math.hypot(*res) / res[0]))
        if diag_half >= 89.0:
            bad("fov_deg", self.fov_deg, f"half-diagonal field {diag_half:.1f} deg must stay below 89 deg")
        positive = {
            "psf_sigma_px": self.psf_sigma_px, "aperture_diameter_m": self.aperture_diameter_m,
            "exposure_s": self.exposure_s, "zero_point_photons_per_s_m2": self.zero_point_photons_per_s_m2,
            "quantum_efficiency": self.quantum_efficiency,
            "full_well_e": self.full_well_e, "gain_e_per_dn": self.gain_e_per_dn,
            "detection_sigma": self.detection_sigma, "match_gate_px": self.match_gate_px,
            "centroid_sigma_floor_px": self.centroid_sigma_floor_px, "saturated_sigma_px": self.saturated_sigma_px,
        }
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                bad(name, value, "must be > 0")
        for name in ("background_e", "read_noise_e", "sun_exclusion_deg", "moon_exclusion_deg",
                     "earth_limb_exclusion_deg", "earth_atmosphere_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                bad(name, value, "must be >= 0")
        if self.background_e + self.read_noise_e**2 <= 0:
            bad("background_e", self.background_e, "background and read noise cannot both be zero")
        if self.quantum_efficiency > 1.0:
            bad("quantum_efficiency", self.quantum_efficiency, "must be in (0, 1]")
        if not (1 <= int(self.adc_bits) <= 16):
            bad("adc_bits", self.adc_bits, "must be in 1..16")
        if not np.isfinite(self.distortion_k1) or abs(self.distortion_k1) > 1.0:
            bad("distortion_k1", self.distortion_k1, "must be finite with |k1| <= 1")
        if int(self.centroid_half_width_px) < 1:
            bad("centroid_half_width_px", self.centroid_half_width_px, "must be >= 1")
        if self.centroid_method not in ("gaussian", "moment"):
            bad("centroid_method", self.centroid_method, "must be 'gaussian' or 'moment'")
        if int(self.min_pixels) < 1:
            bad("min_pixels", self.min_pixels, "must be >= 1")
        if int(self.lis_stars) < 3:
            bad("lis_stars", self.lis_stars, "must be >= 3")
        if int(self.min_matches) < 3:
            bad("min_matches", self.min_matches, "must be >= 3")
        q = np.asarray(self.q_bs, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-6:
            bad("q_bs", self.q_bs, "must be a unit quaternion [w, x, y, z]")
        if not np.isfinite(self.magnitude_limit):
            bad("magnitude_limit", self.magnitude_limit, "must be finite")
        if self.render_magnitude_limit is not None and not (self.render_magnitude_limit >= self.magnitude_limit):
            bad("render_magnitude_limit", self.render_magnitude_limit, "must be >= magnitude_limit")

    @property
    def width(self) -> int:
        return self.resolution_px[0]

    @property
    def height(self) -> int:
        return self.resolution_px[1]

    @property
    def focal_length_px(self) -> float:
        """Focal length in pixels, f = (W/2) / tan(fov/2)."""
        return 0.5 * self.width / math.tan(math.radians(self.fov_deg) / 2.0)

    @property
    def half_diagonal_rad(self) -> float:
        """Angle from the boresight to an image corner (rad), distortion neglected."""
        return math.atan(math.hypot(self.width, self.height) / 2.0 / self.focal_length_px)

    @property
    def render_limit(self) -> float:
        return self.magnitude_limit + 0.5 if self.render_magnitude_limit is None else self.render_magnitude_limit

    @property
    def adc_max_dn(self) -> int:
        return 2 ** int(self.adc_bits) - 1

    def electrons(self, magnitude: np.ndarray) -> np.ndarray:
        """Photoelectrons N_e = F0 QE (pi D^2 / 4) t_exp 10^(-0.4 m) of stars of the given magnitudes."""
        area = math.pi * self.aperture_diameter_m**2 / 4.0
        rate = self.zero_point_photons_per_s_m2 * self.quantum_efficiency * area
        return rate * self.exposure_s * 10.0 ** (-0.4 * np.asarray(magnitude))

    @classmethod
    def from_mapping(cls, cfg: dict) -> StarCameraSpec:
        """Build from scenario keys (unknown keys are errors). `mount_rpy_deg` may replace `q_bs`."""
        cfg = dict(cfg)
        if "mount_rpy_deg" in cfg:
            if "q_bs" in cfg:
                raise FgnavInputError("star camera: fields q_bs and mount_rpy_deg: give only one")
            cfg["q_bs"] = tuple(quat_from_mount_rpy_deg(cfg.pop("mount_rpy_deg")))
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise FgnavInputError(f"star camera: field {unknown[0]}, value {cfg[unknown[0]]!r}: unknown key")
        if "resolution_px" in cfg and np.ndim(cfg["resolution_px"]) > 0:
            cfg["resolution_px"] = tuple(cfg["resolution_px"])
        if "q_bs" in cfg:
            cfg["q_bs"] = tuple(float(x) for x in cfg["q_bs"])
        return cls(**cfg)


    @classmethod
    def from_config(cls, section, q_bs, **overrides) -> StarCameraSpec:
        """Build from a parsed [star_camera] scenario section (SI field names, fgnav.config) and a mount.

        Reads, where present: fov (rad), resolution_px, magnitude_limit, exposure_s, psf_sigma_px,
        read_noise_e, aperture (m), background_e, full_well_e, quantum_efficiency, sun_exclusion,
        earth_exclusion (from the limb), moon_exclusion (rad); `overrides` are StarCameraSpec fields.
        """
        def get(name):
            return section.get(name) if isinstance(section, dict) else getattr(section, name, None)

        cfg = {}
        for src, dst, scale in (
            ("fov", "fov_deg", 180.0 / math.pi), ("resolution_px", "resolution_px", None),
            ("magnitude_limit", "magnitude_limit", None), ("exposure_s", "exposure_s", None),
            ("psf_sigma_px", "psf_sigma_px", None), ("read_noise_e", "read_noise_e", None),
            ("aperture", "aperture_diameter_m", None), ("background_e", "background_e", None),
            ("full_well_e", "full_well_e", None), ("quantum_efficiency", "quantum_efficiency", None),
            ("sun_exclusion", "sun_exclusion_deg", 180.0 / math.pi),
            ("earth_exclusion", "earth_limb_exclusion_deg", 180.0 / math.pi),
            ("moon_exclusion", "moon_exclusion_deg", 180.0 / math.pi),
        ):
            value = get(src)
            if value is not None:
                cfg[dst] = value * scale if scale is not None else value
        cfg["q_bs"] = tuple(float(x) for x in np.asarray(q_bs, dtype=float).reshape(4))
        cfg.update(overrides)
        return cls.from_mapping(cfg)


def simulate_star_images(*args, **kwargs) -> dict:
    """The star-image star tracker along a trajectory: see fgnav.sensors.star_processing.simulate_star_images."""
    from fgnav.sensors.star_processing import simulate_star_images as run

    return run(*args, **kwargs)


def sun_moon_directions_j2000(
    epoch_gps_s: int, t: np.ndarray, r_eci: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (N,3) in J2000 of the Sun (geocentric) and the Moon (from r_eci if given, m).

    Sun: -(heliocentric Earth position) of erfa.epv00; Moon: erfa.moon98 (GCRS); TT ~ TDB (< 2 ms).
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    jd1, jd2 = timescales.gps_to_jd_tt(epoch_gps_s, t)
    pvh, _ = erfa.epv00(jd1, jd2)
    bias = frames.frame_bias_matrix()
    sun = -np.asarray(pvh["p"]).reshape(-1, 3) @ bias.T
    moon = np.asarray(erfa.moon98(jd1, jd2)["p"]).reshape(-1, 3) * _AU_M @ bias.T
    if r_eci is not None:
        moon = moon - np.asarray(r_eci, dtype=np.float64).reshape(-1, 3)
    sun /= np.linalg.norm(sun, axis=1, keepdims=True)
    moon /= np.linalg.norm(moon, axis=1, keepdims=True)
    return sun, moon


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
        sun, moon = sun_moon_directions_j2000(self.epoch_gps_s, t, r_eci)
        code = np.zeros(t.shape, dtype=np.int8)
        ang_sun = np.arccos(np.clip(np.sum(bore * sun, axis=1), -1, 1))
        ang_moon = np.arccos(np.clip(np.sum(bore * moon, axis=1), -1, 1))
        if r_eci is not None:
            r = np.asarray(r_eci, dtype=np.float64).reshape(-1, 3)
            rn = np.linalg.norm(r, axis=1)
            earth_ang_radius = np.arcsin(np.clip((sp.earth_radius_m + sp.earth_atmosphere_m) / rn, 0, 1))
            ang_earth = np.arccos(np.clip(-np.sum(bore * r, axis=1) / rn, -1, 1)) - earth_ang_radius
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
