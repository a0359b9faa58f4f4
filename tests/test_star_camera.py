"""Star-camera image model: configuration checks, optics, photometry, noise, saturation and exclusion."""

import math

import numpy as np
import pytest

from fgnav.attitude import quat_to_rotmat, rotmat_to_quat
from fgnav.ephemerides import moon_direction_j2000, sun_direction_j2000
from fgnav.errors import FgnavInputError
from fgnav.starimage.camera import StarCamera
from fgnav.starimage.spec import StarCameraSpec, quat_from_mount_rpy_deg

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("fov_deg", 0.0),
        ("fov_deg", -10.0),
        ("fov_deg", 180.0),
        ("fov_deg", 250.0),
        ("fov_deg", float("nan")),
        ("fov_deg", 179.0),  # half-diagonal beyond 89 deg
        ("resolution_px", (0, 1024)),
        ("resolution_px", (1024, 0.5)),
        ("resolution_px", (1024,)),
        ("psf_sigma_px", 0.0),
        ("exposure_s", -0.1),
        ("aperture_diameter_m", 0.0),
        ("read_noise_e", -1.0),
        ("gain_e_per_dn", 0.0),
        ("adc_bits", 0),
        ("quantum_efficiency", 1.5),
        ("resolution_px", 0),
        ("q_bs", (1.0, 1.0, 0.0, 0.0)),
        ("lis_stars", 2),
    ],
)
def test_impossible_camera_configuration_names_field_and_value(field, value):
    with pytest.raises(FgnavInputError, match=field) as info:
        StarCameraSpec(**{field: value})
    assert "star camera" in str(info.value)


def test_unknown_scenario_key_is_an_error():
    with pytest.raises(FgnavInputError, match="fov_degrees"):
        StarCameraSpec.from_mapping({"fov_degrees": 20.0})
    with pytest.raises(FgnavInputError, match="mount_rpy_deg"):
        StarCameraSpec.from_mapping({"q_bs": [1, 0, 0, 0], "mount_rpy_deg": [0, 0, 0]})


def test_mount_rpy_gives_zenith_boresight():
    """Roll 180 deg about body x: sensor +z (boresight) = body -z (zenith in LVLH hold)."""
    spec = StarCameraSpec.from_mapping({"mount_rpy_deg": [180.0, 0.0, 0.0], "resolution_px": [512, 256]})
    np.testing.assert_allclose(quat_to_rotmat(np.array(spec.q_bs))[:, 2], [0, 0, -1], atol=1e-15)
    assert spec.resolution_px == (512, 256)


def test_focal_length_from_fov():
    """f = (W/2)/tan(fov/2): a star at the edge of the field (10 deg off-axis) lands on the image edge."""
    spec = StarCameraSpec(fov_deg=20.0, resolution_px=(1024, 768))
    assert abs(spec.focal_length_px - 512.0 / math.tan(math.radians(10.0))) < 1e-9
    cam = StarCamera(spec, EPOCH)
    s = np.array([[math.sin(math.radians(10.0)), 0.0, math.cos(math.radians(10.0))]])
    uv = cam.project_sensor(s)
    np.testing.assert_allclose(uv[0], [1023.5, 383.5], atol=1e-9)


@pytest.mark.parametrize("k1", [0.0, -0.05, 0.08])
def test_unproject_inverts_project_with_distortion(k1):
    cam = StarCamera(StarCameraSpec(distortion_k1=k1), EPOCH)
    rng = np.random.default_rng(3)
    s = np.column_stack([rng.uniform(-0.17, 0.17, (200, 2)), np.ones(200)])
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    back = cam.unproject(cam.project_sensor(s))
    err = np.max(np.linalg.norm(back - s, axis=1))
    assert err < 1e-12, f"project/unproject round trip {err:.2e} rad, bound 1e-12"


def test_rendered_star_flux_conserved_noise_free():
    """The erf-integrated PSF puts all of a star's electrons in the image (to the 5-sigma stamp tails, 1e-6)."""
    spec = StarCameraSpec(resolution_px=(64, 64), gain_e_per_dn=1e-3, adc_bits=16, full_well_e=1e12,
                          background_e=0.0, read_noise_e=1.0)
    cam = StarCamera(spec, EPOCH)
    img = cam.render_points(np.array([[30.3, 31.8]]), np.array([50.0]), None).astype(float) * spec.gain_e_per_dn
    assert abs(img.sum() - 50.0) < 50.0 * 1e-4, f"rendered {img.sum():.5f} e-, expected 50"
    cy, cx = np.unravel_index(np.argmax(img), img.shape)
    assert (cx, cy) == (30, 32)


def test_photometry_zero_point():
    """N_e = F0 QE (pi D^2/4) t 10^(-0.4 m): magnitude 5 differs from 0 by exactly 100x."""
    spec = StarCameraSpec()
    e0, e5 = spec.electrons(np.array([0.0, 5.0]))
    assert abs(e0 - 1.7e10 * 0.6 * math.pi * 0.025**2 / 4 * 0.1) < 1e-6 * e0
    assert abs(e0 / e5 - 100.0) < 1e-9


def test_background_noise_statistics():
    """Dark frame: mean B/gain, std sqrt(B + sigma_read^2 + gain^2/12)/gain (1e6 pixels: 4-sigma sample bounds)."""
    spec = StarCameraSpec(background_e=200.0, read_noise_e=15.0, gain_e_per_dn=2.0)
    cam = StarCamera(spec, EPOCH)
    img = cam.render_points(np.zeros((0, 2)), np.zeros(0), np.random.default_rng(1)).astype(float)
    expected_std = math.sqrt(200.0 + 15.0**2 + 2.0**2 / 12) / 2.0
    n = img.size
    assert abs(img.mean() - 100.0) < 4 * expected_std / math.sqrt(n), f"mean {img.mean():.4f} DN, expected 100"
    assert abs(img.std() / expected_std - 1.0) < 4 / math.sqrt(2 * n), (
        f"std {img.std():.4f} DN, expected {expected_std:.4f}"
    )


def test_bright_star_saturates_adc():
    spec = StarCameraSpec(resolution_px=(64, 64))
    cam = StarCamera(spec, EPOCH)
    img = cam.render_points(np.array([[32.0, 32.0]]), spec.electrons(np.array([-1.5])), np.random.default_rng(0))
    assert img.max() == spec.adc_max_dn == 4095
    assert np.sum(img == 4095) > 4


def _q_pointing(cam: StarCamera, direction: np.ndarray) -> np.ndarray:
    """A q_ib whose sensor boresight points along `direction` (J2000)."""
    z = direction / np.linalg.norm(direction)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    r_is = np.column_stack([x, np.cross(z, x), z])
    return rotmat_to_quat(r_is @ cam.r_bs.T)


def test_exclusion_sun_moon_earth():
    """Boresight on the Sun -> 1, on the Moon (Sun exclusion off) -> 2, on nadir -> 3, zenith -> 0."""
    r_eci = np.array([[6938e3, -17.0e3, 119.9e3]])
    t = np.array([0.0])
    sun, moon = sun_direction_j2000(EPOCH, t), moon_direction_j2000(EPOCH, t, r_eci)
    cam = StarCamera(StarCameraSpec(), EPOCH)
    assert cam.exclusion(t, _q_pointing(cam, sun[0])[None], r_eci)[0] == 1
    cam_no_sun = StarCamera(StarCameraSpec(sun_exclusion_deg=0.0), EPOCH)
    assert cam_no_sun.exclusion(t, _q_pointing(cam, moon[0])[None], r_eci)[0] == 2
    assert cam.exclusion(t, _q_pointing(cam, -r_eci[0])[None], r_eci)[0] == 3
    # Earth's limb seen from 560 km is 66.8 deg from nadir: 80 deg from nadir is within 15 deg of it
    away = np.cross(r_eci[0], sun[0])
    tilt = math.radians(80.0)
    d = -math.cos(tilt) * r_eci[0] / np.linalg.norm(r_eci[0]) + math.sin(tilt) * away / np.linalg.norm(away)
    assert cam.exclusion(t, _q_pointing(cam, d)[None], r_eci)[0] == 3
    assert cam.exclusion(t, _q_pointing(cam, r_eci[0])[None], r_eci)[0] == 0  # zenith, 80 deg from the Sun


def test_render_places_stars_where_projected():
    """Rendered truth pixel coordinates come from the catalog, the attitude and the mount."""
    cam = StarCamera(StarCameraSpec(), EPOCH)
    q = quat_from_mount_rpy_deg((10.0, 20.0, 30.0))
    frame = cam.render(q, np.random.default_rng(0))
    assert frame.hip.size > 10
    s = frame.u_eci @ (quat_to_rotmat(q) @ cam.r_bs)
    np.testing.assert_allclose(cam.project_sensor(s), frame.uv_px)
    assert frame.image.shape == (1024, 1024) and frame.image.dtype == np.uint16


def test_from_config_section_converts_si_fields():
    """The parsed [star_camera] section (SI names) maps onto the spec: fov rad -> deg, aperture m, square image."""
    section = {"fov": math.radians(15.0), "resolution_px": 512, "aperture": 0.03, "sun_exclusion": math.radians(40.0),
               "earth_exclusion": math.radians(20.0), "quantum_efficiency": 0.5}
    spec = StarCameraSpec.from_config(section, (0.0, 1.0, 0.0, 0.0))
    assert spec.resolution_px == (512, 512) and abs(spec.fov_deg - 15.0) < 1e-12
    assert spec.aperture_diameter_m == 0.03 and abs(spec.sun_exclusion_deg - 40.0) < 1e-12
    assert abs(spec.earth_limb_exclusion_deg - 20.0) < 1e-12 and spec.quantum_efficiency == 0.5
    with pytest.raises(FgnavInputError, match="fov_deg"):
        StarCameraSpec.from_config({"fov": 0.0}, (1.0, 0.0, 0.0, 0.0))
