"""Star tracker: measured attitude q_ib with noise given in the sensor frame; mounting; exclusion angles.

Model. The sensor frame s has its z axis along the boresight; the mounting quaternion ``q_bs`` rotates
sensor vectors into body axes (v_b = R_bs v_s). The tracker measures its own attitude with a
right (sensor-frame) error and reports the body attitude through the known mounting:

    q_is,meas = q_ib (x) q_bs (x) Exp(e_s),   e_s ~ N(0, diag(sigma_cross^2, sigma_cross^2, sigma_roll^2))
    q_ib,meas = q_is,meas (x) q_bs^*  =  q_ib (x) Exp(R_bs e_s)

so the body-frame error R_true^T R_meas = Exp(e_b) has e_b = R_bs e_s, covariance R_bs diag(...) R_bs^T
(``star_tracker_covariance_body``, the noise model every estimator uses).
Roll about the boresight is several times noisier than cross-boresight (DESIGN.md).

Rate: measurements are taken at the input epochs nearest to multiples of 1/rate_hz (seconds since the
run epoch). Exclusion (optional; an angle of 0 or None switches it off): an epoch is dropped when the
boresight is within ``sun_exclusion`` (rad) of the Sun direction, or within ``earth_exclusion`` (rad) of the
Earth's limb (or points at the Earth), the limb being the edge of a sphere of radius
``earth_radius_m + limb_height_m`` seen from r_eci (``angle_above_earth_limb``, also used by the
star-image camera). The Sun direction is given, or computed from the run epoch
(``fgnav.ephemerides.sun_direction_j2000``). Rate limit (optional, ``max_rate`` rad/s; 0 or None: off): no
frame while the body rate |w_ib^b| exceeds it (star images smear and identification fails during slews).

Random numbers: one child stream of the given generator's seed sequence (child 0: attitude noise);
noise is drawn for every decimated epoch before exclusion, so exclusion settings never change the noise
of the epochs kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fgnav.attitude import quat_conjugate, quat_from_rotvec, quat_multiply, quat_normalize, quat_rotate, quat_to_rotmat
from fgnav.constants import RADIUS_WGS84
from fgnav.ephemerides import sun_direction_j2000
from fgnav.errors import FgnavInputError

ARCSEC = np.pi / (180.0 * 3600.0)


@dataclass(frozen=True)
class StarTrackerSpec:
    """Star tracker specification (SI). Defaults: the paper's 20 arcsec cross-boresight (1 sigma); roll
    120 arcsec (a typical 6:1 ratio for a ~20 deg field of view; the paper gives no roll figure);
    mounted with the boresight along body z; no exclusion."""

    rate_hz: float = 4.0
    sigma_cross: float = 20.0 * ARCSEC  # rad, about sensor x and y
    sigma_roll: float = 120.0 * ARCSEC  # rad, about sensor z (boresight)
    q_bs: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # sensor -> body
    sun_exclusion: float | None = None  # rad from the Sun direction; 0 or None: off
    earth_exclusion: float | None = None  # rad above the Earth's limb; 0 or None: off
    earth_radius_m: float = RADIUS_WGS84
    limb_height_m: float = 0.0  # e.g. 50e3 to keep the bright atmosphere out
    max_rate: float | None = None  # rad/s: no frame while |w_ib^b| exceeds it; 0 or None: off

    def __post_init__(self) -> None:
        for name in ("rate_hz",):
            if not getattr(self, name) > 0:
                raise FgnavInputError(f"StarTrackerSpec: field {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("sigma_cross", "sigma_roll", "earth_radius_m", "limb_height_m"):
            if not getattr(self, name) >= 0:
                raise FgnavInputError(f"StarTrackerSpec: field {name} must be >= 0, got {getattr(self, name)!r}")
        if self.max_rate is not None and not self.max_rate >= 0:
            raise FgnavInputError(f"StarTrackerSpec: field max_rate must be >= 0 rad/s, got {self.max_rate!r}")
        for name in ("sun_exclusion", "earth_exclusion"):
            value = getattr(self, name)
            if value is not None and not 0 <= value <= np.pi:
                raise FgnavInputError(f"StarTrackerSpec: field {name} must be in [0, pi] rad, got {value!r}")
        q = np.asarray(self.q_bs, dtype=np.float64)
        if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise FgnavInputError(f"StarTrackerSpec: field q_bs must be a unit quaternion [w,x,y,z], got {self.q_bs!r}")


def star_tracker_covariance_body(q_bs: ArrayLike, sigma_cross: float, sigma_roll: float) -> np.ndarray:
    """Covariance (3,3) rad^2 of the body-frame attitude error of a star tracker mounted by q_bs (sensor -> body).

    The error is diagonal in the sensor frame (sigma_cross about sensor x and y, sigma_roll about the
    boresight z), e_b = R_bs e_s (module docstring): Sigma_b = R_bs diag(sigma_cross^2, sigma_cross^2,
    sigma_roll^2) R_bs^T.
    """
    r_bs = quat_to_rotmat(np.asarray(q_bs, dtype=np.float64))
    return r_bs @ np.diag([sigma_cross**2, sigma_cross**2, sigma_roll**2]) @ r_bs.T


def angle_from_boresight(boresight: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Angles (N,) rad between boresight unit vectors (N,3) and unit directions (N,3) or (3,)."""
    return np.arccos(np.clip(np.sum(boresight * direction, axis=-1), -1.0, 1.0))


def angle_above_earth_limb(boresight: np.ndarray, r_eci: np.ndarray, limb_radius_m: float) -> np.ndarray:
    """Angle (N,) rad of the boresight above the limb of a sphere of radius limb_radius_m seen from r_eci (m).

    angle = acos(-b . r / |r|) - asin(R / |r|): the boresight's angle from nadir minus the sphere's angular
    radius; negative when the boresight points at the Earth's disc. Inputs (N,3) in the same frame.
    """
    r_norm = np.linalg.norm(r_eci, axis=-1)
    half_angle = np.arcsin(np.clip(limb_radius_m / r_norm, 0.0, 1.0))
    nadir_angle = np.arccos(np.clip(-np.sum(boresight * r_eci, axis=-1) / r_norm, -1.0, 1.0))
    return nadir_angle - half_angle


def decimate_to_rate(t: ArrayLike, rate_hz: float) -> np.ndarray:
    """Indices of the epochs of ``t`` nearest to multiples of 1/rate_hz (one per multiple present)."""
    t = np.asarray(t, dtype=np.float64)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    slot = np.round(t * rate_hz)
    offset = np.abs(t - slot / rate_hz)
    order = np.lexsort((offset, slot))
    first = np.ones(order.size, dtype=bool)
    first[1:] = slot[order][1:] != slot[order][:-1]
    keep = np.sort(order[first])
    # a slot only counts if an input epoch lies within half an input step of it
    step = np.median(np.diff(t)) if t.size > 1 else np.inf
    return keep[offset[keep] <= 0.5 * min(step, 1.0 / rate_hz) * (1 + 1e-9)]


def boresight_eci(q_ib: ArrayLike, q_bs: ArrayLike) -> np.ndarray:
    """Boresight unit vectors (N,3) in J2000: R(q_ib) R(q_bs) e_z."""
    return quat_rotate(quat_multiply(q_ib, q_bs), np.array([0.0, 0.0, 1.0]))


def exclusion_mask(
    boresight: np.ndarray, spec: StarTrackerSpec, r_eci: ArrayLike | None, sun_dir_eci: ArrayLike | None
) -> np.ndarray:
    """True where the measurement is kept (boresight clear of the Sun and Earth exclusion cones)."""
    keep = np.ones(boresight.shape[0], dtype=bool)
    if spec.sun_exclusion:
        if sun_dir_eci is None:
            raise FgnavInputError("startracker: sun_exclusion is set but neither sun_dir_eci nor epoch_gps_s given")
        sun = np.asarray(sun_dir_eci, dtype=np.float64)
        sun = np.broadcast_to(sun / np.linalg.norm(sun, axis=-1, keepdims=True), boresight.shape)
        keep &= angle_from_boresight(boresight, sun) >= spec.sun_exclusion
    if spec.earth_exclusion:
        if r_eci is None:
            raise FgnavInputError("startracker: earth_exclusion is set but no r_eci was given")
        r = np.broadcast_to(np.asarray(r_eci, dtype=np.float64), boresight.shape)
        limb_radius = spec.earth_radius_m + spec.limb_height_m
        keep &= angle_above_earth_limb(boresight, r, limb_radius) >= spec.earth_exclusion
    return keep


def simulate_star_tracker(
    t_star: ArrayLike,
    q_ib_true: ArrayLike,
    spec: StarTrackerSpec,
    rng: np.random.Generator | np.random.SeedSequence,
    r_eci: ArrayLike | None = None,
    sun_dir_eci: ArrayLike | None = None,
    epoch_gps_s: int | None = None,
    w_ib_b: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Measured body attitudes at the tracker rate: returns (t_kept (S,), q_ib_meas (S,4)).

    ``t_star`` (N,) and ``q_ib_true`` (N,4) give the truth (e.g. at the IMU rate); ``r_eci`` (N,3) m and
    ``sun_dir_eci`` (N,3) or (3,) are needed only for the exclusion tests; without ``sun_dir_eci`` the Sun
    direction is computed from ``epoch_gps_s`` (run epoch, GPS s); ``w_ib_b`` (N,3) rad/s the true body rate,
    needed only for the rate limit. Model in the module docstring.
    """
    t = np.asarray(t_star, dtype=np.float64)
    q = np.asarray(q_ib_true, dtype=np.float64)
    if t.ndim != 1 or q.shape != (t.size, 4):
        raise FgnavInputError(f"startracker: need t_star (N,) and q_ib_true (N,4), got {t.shape}, {q.shape}")
    idx = decimate_to_rate(t, spec.rate_hz)
    if isinstance(rng, np.random.SeedSequence):
        seed = rng.spawn(1)[0]
    elif isinstance(rng, np.random.Generator):
        seed = rng.bit_generator.seed_seq.spawn(1)[0]
    else:
        raise FgnavInputError(f"startracker: rng must be a numpy Generator or SeedSequence, got {type(rng)}")
    noise = np.random.default_rng(seed).standard_normal((idx.size, 3))
    e_s = noise * np.array([spec.sigma_cross, spec.sigma_cross, spec.sigma_roll])
    q_bs = np.asarray(spec.q_bs, dtype=np.float64)
    q_true = q[idx]
    q_meas = quat_multiply(quat_multiply(quat_multiply(q_true, q_bs), quat_from_rotvec(e_s)), quat_conjugate(q_bs))
    q_meas = quat_normalize(q_meas)
    sun = None if sun_dir_eci is None else np.asarray(sun_dir_eci, dtype=np.float64)
    if sun is not None and sun.ndim == 2:
        sun = sun[idx]
    if sun is None and spec.sun_exclusion and epoch_gps_s is not None:
        sun = sun_direction_j2000(epoch_gps_s, t[idx])
    r_sel = None if r_eci is None else np.asarray(r_eci, dtype=np.float64)[idx]
    keep = exclusion_mask(boresight_eci(q_true, q_bs), spec, r_sel, sun)
    if spec.max_rate:
        if w_ib_b is None:
            raise FgnavInputError("startracker: max_rate is set but no body rate w_ib_b was given")
        keep &= np.linalg.norm(np.asarray(w_ib_b, dtype=np.float64)[idx], axis=-1) <= spec.max_rate
    return t[idx][keep], q_meas[keep]

