"""Star camera and processing parameters: optics, detector, mount, catalogs, exclusion angles, processing.

Frames and models are those of :mod:`fgnav.starimage.camera` (optics, signal, noise, exclusion),
:mod:`fgnav.starimage.centroids` and :mod:`fgnav.starimage.identification` (processing). A spec is
checked once when it is built; every error names the field and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgnav.attitude import euler_rpy_to_rotmat, rotmat_to_quat
from fgnav.constants import RADIUS_WGS84
from fgnav.errors import FgnavInputError


def quat_from_mount_rpy_deg(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """q_bs [w,x,y,z] of the sensor mount from roll, pitch, yaw (deg): R_bs = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rotmat_to_quat(euler_rpy_to_rotmat(np.radians(np.asarray(rpy_deg, dtype=float))))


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
    earth_radius_m: float = RADIUS_WGS84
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
