"""ITRF <-> J2000 chain against published worked examples; fast grid against the exact chain; orbit frames."""


import numpy as np
import pytest

from fgnav import frames
from fgnav import timescales as ts
from fgnav.errors import FgnavInputError

AS = np.pi / (180.0 * 3600.0)
PAPER_EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of a^T b for stacks of rotation matrices (small-angle safe)."""
    d = np.swapaxes(a, -1, -2) @ b
    vee = 0.5 * np.stack([d[..., 2, 1] - d[..., 1, 2], d[..., 0, 2] - d[..., 2, 0], d[..., 1, 0] - d[..., 0, 1]], -1)
    return np.linalg.norm(vee, axis=-1)


def _passive(axis: int, angle: float) -> np.ndarray:
    """Passive (frame) rotation R_axis(angle), the IERS/SOFA convention."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i] = m[j, j] = c
    m[i, j] = s
    m[j, i] = -s
    return m


def test_sofa_cookbook_gcrs_to_itrs_matrix_2007_04_05():
    # SOFA "Tools for Earth Attitude" (IERS Conventions 2010 ch. 5 companion), worked example:
    # 2007-04-05 12:00 UTC, TAI-UTC 33 s, UT1-UTC -0.072073685 s, xp 0.0349282", yp 0.4833163",
    # dX,dY (w.r.t. IAU 2006/2000A) = +0.1750, -0.2259 mas; published GCRS->ITRS matrix (X,Y series method)
    published = np.array(
        [
            [+0.973104317697536, +0.230363826239128, -0.000703163481769],
            [-0.230363800456036, +0.973104570632801, +0.000118545368117],
            [+0.000711560162594, +0.000046626402444, +0.999999745754024],
        ]
    )
    epoch = ts.gps_seconds_from_iso("2007-04-05T12:00:14")  # GPST = UTC + 14 s
    eop = ts.Eop(
        xp=0.0349282 * AS,
        yp=0.4833163 * AS,
        ut1_minus_tai_s=-0.072073685 - 33.0,
        dx=0.1750e-3 * AS,
        dy=-0.2259e-3 * AS,
        lod_s=0.0,
    )
    gcrs_to_itrs = np.swapaxes(frames.rot_itrf_to_gcrs(epoch, np.array([0.0]), eop), -1, -2)[0]
    err = np.abs(gcrs_to_itrs - published).max()
    assert err < 1e-12, f"max element error {err:.2e} > 1e-12"


# Vallado, Fundamentals of Astrodynamics and Applications, Example 3-15 (IAU 2006/2000 CIO reduction)
VALLADO_UTC = "2004-04-06T07:51:28.386009"
VALLADO_EOP = ts.Eop(
    xp=-0.140682 * AS,
    yp=0.333309 * AS,
    ut1_minus_tai_s=-0.4399619 - 32.0,
    dx=-0.000205 * AS,
    dy=-0.000136 * AS,
    lod_s=0.0015563,
)
VALLADO_R_ITRF = np.array([-1033.4793830, 7901.2952754, 6380.3565958]) * 1e3
VALLADO_V_ITRF = np.array([-3.225636520, -2.872451450, 5.531924446]) * 1e3
VALLADO_R_GCRF = np.array([5102.50895290, 6123.01139910, 6378.13693380]) * 1e3  # Table 3-6
VALLADO_V_GCRF = np.array([-4.7432201610, 0.7905364950, 5.5337557240]) * 1e3


def test_vallado_ex3_15_itrf_to_gcrf_position_velocity():
    # Vallado's published CIO-based values scatter by ~1 cm between his tables (XYs interpolation);
    # his velocity neglects the precession-nutation rate (~1e-11 rad/s x 1e7 m = 1e-4 m/s).
    epoch, frac = ts.gps_from_utc_iso(VALLADO_UTC)
    r_j, v_j = frames.itrf_to_j2000_exact(epoch, np.array([frac]), VALLADO_R_ITRF, VALLADO_V_ITRF, VALLADO_EOP)
    bias = frames.frame_bias_matrix()
    r_gcrs, v_gcrs = bias.T @ r_j[0], bias.T @ v_j[0]
    dr = np.linalg.norm(r_gcrs - VALLADO_R_GCRF)
    dv = np.linalg.norm(v_gcrs - VALLADO_V_GCRF)
    assert dr < 0.015, f"GCRF position off Vallado by {dr:.4f} m > 0.015 m"
    assert dv < 1e-4, f"GCRF velocity off Vallado by {dv:.2e} m/s > 1e-4 m/s"
    # and back: J2000 -> ITRF recovers the published ITRF state
    earth_r = frames.rot_itrf_to_j2000(epoch, np.array([frac]), VALLADO_EOP)[0]
    omega = frames.omega_earth_j2000(epoch, np.array([frac]), VALLADO_EOP)[0]
    r_back = earth_r.T @ r_j[0]
    v_back = earth_r.T @ (v_j[0] - np.cross(omega, r_j[0]))
    assert np.linalg.norm(r_back - VALLADO_R_ITRF) < 1e-6
    assert np.linalg.norm(v_back - VALLADO_V_ITRF) < 1e-9


def test_frame_bias_matches_iers2010_constants():
    # IERS Conventions 2010 eq. 5.21 and Table 5.1: xi0 = -16.6170 mas, eta0 = -6.8192 mas,
    # dalpha0 = -14.6 mas; B = R1(-eta0) R2(xi0) R3(dalpha0); total angle about 23 mas
    xi0, eta0, da0 = -0.0166170 * AS, -0.0068192 * AS, -0.0146 * AS
    expected = _passive(0, -eta0) @ _passive(1, xi0) @ _passive(2, da0)
    bias = frames.frame_bias_matrix()
    err = np.abs(bias - expected).max()
    assert err < 2e-12, f"frame bias differs from IERS constants by {err:.2e} > 2e-12"
    angle_mas = np.degrees(np.arccos((np.trace(bias) - 1.0) / 2.0)) * 3.6e6
    assert 22.5 < angle_mas < 23.5, f"frame bias angle {angle_mas:.3f} mas, expected about 23 mas"


def test_j2000_differs_from_gcrs_by_frame_bias_at_vallado_epoch():
    # the target frame is J2000 (EME2000), not GCRS: at 10,200 km the bias moves the point ~0.84 m
    epoch, frac = ts.gps_from_utc_iso(VALLADO_UTC)
    r_j = frames.rot_itrf_to_j2000(epoch, np.array([frac]), VALLADO_EOP)[0] @ VALLADO_R_ITRF
    r_g = frames.rot_itrf_to_gcrs(epoch, np.array([frac]), VALLADO_EOP)[0] @ VALLADO_R_ITRF
    xi0, eta0, da0 = -0.0166170 * AS, -0.0068192 * AS, -0.0146 * AS
    expected = _passive(0, -eta0) @ _passive(1, xi0) @ _passive(2, da0) @ r_g
    assert np.linalg.norm(r_j - expected) < 1e-4
    assert 0.5 < np.linalg.norm(r_j - r_g) < 1.2


def test_earth_orientation_grid_matches_exact_chain():
    t = np.linspace(0.0, 6000.0, 601) + 0.37  # off the grid nodes
    earth = frames.EarthOrientation(PAPER_EPOCH, 0.0, 6000.0)
    err = _rotation_angle(earth.r_itrf_to_j2000(t), frames.rot_itrf_to_j2000(PAPER_EPOCH, t)).max()
    assert err < 1e-10, f"grid vs exact {err:.2e} rad > 1e-10 rad"
    w_fast = earth.omega_itrf_in_j2000(t[::50])
    w_exact = frames.omega_earth_j2000(PAPER_EPOCH, t[::50])
    err_w = np.abs(w_fast - w_exact).max()
    assert err_w < 1e-14, f"grid vs exact Earth rate {err_w:.2e} rad/s > 1e-14 rad/s"


def test_velocity_is_time_derivative_of_rotated_position():
    # a point fixed in ITRF: d/dt (R r) by central differences (h = 0.5 s, error ~ (w h)^2/6 ~ 2e-10)
    r_itrf = np.array([4.0e6, -3.0e6, 5.0e6])
    t0, h = 1000.0, 0.5
    earth = frames.EarthOrientation(PAPER_EPOCH, 0.0, 6000.0)
    for rot_fn, vel_fn in (
        (lambda t: earth.r_itrf_to_j2000(t), lambda t: earth.itrf_to_j2000(t, r_itrf, np.zeros(3))[1]),
        (
            lambda t: frames.rot_itrf_to_j2000(PAPER_EPOCH, t),
            lambda t: frames.itrf_to_j2000_exact(PAPER_EPOCH, t, r_itrf, np.zeros(3))[1],
        ),
    ):
        rp, rm = rot_fn(np.array([t0 + h]))[0] @ r_itrf, rot_fn(np.array([t0 - h]))[0] @ r_itrf
        v_fd = (rp - rm) / (2 * h)
        v = vel_fn(np.array([t0]))[0]
        err = np.linalg.norm(v - v_fd)
        assert err < 2e-6, f"velocity vs finite difference {err:.2e} m/s > 2e-6 m/s"


def test_earth_rate_magnitude_and_pole_iers_nominal():
    # IERS/WGS84 nominal rate 7.292115e-5 rad/s; LOD (ms) changes it by ~1e-8 relative
    earth = frames.EarthOrientation(PAPER_EPOCH, 0.0, 100.0)
    w = earth.omega_itrf_in_j2000(np.array([0.0]))[0]
    assert abs(np.linalg.norm(w) / 7.292115e-5 - 1.0) < 5e-8
    # IAU 2006 precession: pole moved theta_A = 2004.19" per century since J2000, nutation < 10"
    pole = frames.pole_of_date_rotation(PAPER_EPOCH).T @ np.array([0.0, 0.0, 1.0])
    centuries = (2022.0 + 1.0 / 365.25 / 12 - 2000.0) / 100.0
    angle = np.arccos(pole[2]) / AS
    assert abs(angle - 2004.19 * centuries) < 10.0, f"pole angle {angle:.1f} arcsec"
    # omega leans off the CIP by the precession-nutation rate over the spin rate, ~1e-11/7e-5 = 1.4e-7 rad
    assert np.linalg.norm(np.cross(w / np.linalg.norm(w), pole)) < 1e-6


def test_itrf_j2000_round_trip():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 6000, 50))
    r = rng.normal(size=(50, 3)) * 7e6
    v = rng.normal(size=(50, 3)) * 7e3
    earth = frames.EarthOrientation(PAPER_EPOCH, 0.0, 6000.0)
    r_j, v_j = earth.itrf_to_j2000(t, r, v)
    r_b, v_b = earth.j2000_to_itrf(t, r_j, v_j)
    assert np.abs(r_b - r).max() < 1e-8 and np.abs(v_b - v).max() < 1e-11


def test_grid_rejects_times_outside_run():
    earth = frames.EarthOrientation(PAPER_EPOCH, 0.0, 600.0)
    with pytest.raises(FgnavInputError, match="outside the grid"):
        earth.r_itrf_to_j2000(np.array([1e5]))


def test_lvlh_axes_circular_orbit():
    r = np.array([[7.0e6, 0.0, 0.0]])
    v = np.array([[0.0, 7.5e3 * np.cos(0.3), 7.5e3 * np.sin(0.3)]])
    c = frames.rot_j2000_to_lvlh(r, v)[0]
    np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-15)
    assert np.isclose(np.linalg.det(c), 1.0)
    np.testing.assert_allclose(c @ (v[0] / np.linalg.norm(v)), [1, 0, 0], atol=1e-15)  # x along velocity
    np.testing.assert_allclose(c @ (r[0] / np.linalg.norm(r)), [0, 0, -1], atol=1e-15)  # z to nadir
    ric = frames.rot_j2000_to_ric(r, v)[0]
    np.testing.assert_allclose(ric @ r[0], [7.0e6, 0, 0], atol=1e-8)
    np.testing.assert_allclose(ric @ v[0], [0, 7.5e3, 0], atol=1e-11)
    np.testing.assert_allclose(ric, np.diag([-1, 1, -1]) @ c[[2, 0, 1]], atol=1e-15)
