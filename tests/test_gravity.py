"""Gravity models: gradients against finite differences, fields against published values and
independent formulas."""

import math

import numpy as np
import pytest
from scipy.special import lpmv

from fgnav import frames
from fgnav.errors import FgnavInputError
from fgnav.gravity import (
    GM_EGM2008,
    GM_WGS84,
    RADIUS_EGM2008,
    RADIUS_WGS84,
    EstimatorGravity,
    SphericalHarmonicGravity,
    ZonalGravity,
    egm2008_coefficients,
    egm2008_zonal_j,
)

# Points from LEO to GPS altitude, including near-polar and southern latitudes.
POINTS = np.array(
    [
        [6938.0e3, -17.032e3, 119.9e3],
        [-1200.0e3, 3100.0e3, 6100.0e3],
        [2000.0e3, -1500.0e3, -6500.0e3],
        [10.0e3, -20.0e3, 6900.0e3],
        [15000.0e3, 21000.0e3, 4000.0e3],
    ]
)

# WGS84 published constants (NIMA TR8350.2, 3rd ed., Table 3.1/3.4).
WGS84_OMEGA = 7.292115e-5
WGS84_B = 6356752.3142
WGS84_GAMMA_EQUATOR = 9.7803253359
WGS84_GAMMA_POLE = 9.8321849378


def _central_difference_jacobian(func, r, h):
    cols = [(func(r + h * e) - func(r - h * e)) / (2.0 * h) for e in np.eye(3)]
    return np.stack(cols, axis=-1)


def _random_rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_egm2008_file_values_and_j2():
    c, s = egm2008_coefficients(20)
    assert c.shape == (21, 21) and s.shape == (21, 21)
    # Published EGM2008 tide-free values (NGA EGM2008_to2190_TideFree, first lines).
    assert c[2, 0] == -0.484165143790815e-03
    assert c[2, 2] == 0.243938357328313e-05 and s[2, 2] == -0.140027370385934e-05
    assert c[20, 20] == 0.373507214738094e-08 and s[20, 20] == -0.126949126479726e-07
    j = egm2008_zonal_j(6)
    assert j[2] == pytest.approx(1.0826261738522e-3, rel=1e-12), f"J2 = {j[2]}"
    assert j[3] == pytest.approx(-2.5324105e-6, rel=1e-7), f"J3 = {j[3]}"


@pytest.mark.parametrize("degree", [0, 2, 4, 6])
def test_zonal_gradient_matches_central_differences(degree):
    model = ZonalGravity(degree)
    for r in POINTS:
        grad = model.gradient(r)
        fd = _central_difference_jacobian(model.accel, r, h=50.0)
        err = np.abs(grad - fd).max() / np.abs(grad).max()
        assert err < 1e-8, f"degree {degree} at {r}: gradient vs central differences rel err {err:.2e} > 1e-8"


@pytest.mark.parametrize("degree", [2, 6])
def test_zonal_accel_is_gradient_of_potential(degree):
    model = ZonalGravity(degree)
    for r in POINTS:
        accel = model.accel(r)
        fd = np.array([(model.potential(r + 50.0 * e) - model.potential(r - 50.0 * e)) / 100.0 for e in np.eye(3)])
        err = np.abs(accel - fd).max() / np.linalg.norm(accel)
        assert err < 1e-9, f"degree {degree} at {r}: accel vs grad V rel err {err:.2e} > 1e-9"


@pytest.mark.parametrize("degree", [2, 6])
def test_zonal_gradient_symmetric_and_traceless(degree):
    _, grad = ZonalGravity(degree).accel_and_gradient(POINTS)
    scale = np.abs(grad).max(axis=(1, 2))
    asym = np.abs(grad - grad.transpose(0, 2, 1)).max(axis=(1, 2)) / scale
    trace = np.abs(np.trace(grad, axis1=1, axis2=2)) / scale
    assert asym.max() < 1e-14, f"asymmetry {asym.max():.1e} > 1e-14"
    assert trace.max() < 1e-13, f"Laplace: |trace| / |G| = {trace.max():.1e} > 1e-13"


def test_j2_matches_textbook_formula():
    # Vallado (2013) eq. 8-28 form: a = -mu r/r^3 [1 + 1.5 J2 (R/r)^2 (1 - 5 u^2)] (+2 for z).
    model = ZonalGravity(2)
    j2 = model.j[2]
    for x, y, z in POINTS:
        r = np.sqrt(x * x + y * y + z * z)
        k = 1.5 * j2 * (RADIUS_WGS84 / r) ** 2
        u2 = (z / r) ** 2
        ref = -GM_WGS84 / r**3 * np.array([x * (1 + k * (1 - 5 * u2)), y * (1 + k * (1 - 5 * u2)),
                                            z * (1 + k * (3 - 5 * u2))])
        got = model.accel(np.array([x, y, z]))
        err = np.abs(got - ref).max() / np.linalg.norm(ref)
        assert err < 1e-14, f"J2 accel vs textbook formula rel err {err:.1e} > 1e-14"


def test_zonal_rescaled_radius_gives_same_field():
    # J_n R^n is invariant: the EGM2008 zonal field must not depend on the radius we refer it to.
    a = ZonalGravity(6, GM_EGM2008, RADIUS_EGM2008).accel(POINTS)
    b = ZonalGravity(6, GM_EGM2008, RADIUS_WGS84).accel(POINTS)
    err = np.abs(a - b).max() / np.abs(a).max()
    assert err < 1e-15, f"field changed with reference radius: rel {err:.1e}"


def test_zonal_single_and_batch_paths_agree():
    for degree in (0, 2, 3, 6):
        model = ZonalGravity(degree)
        a_many, g_many = model.accel_and_gradient(POINTS)
        for i, r in enumerate(POINTS):
            a_one, g_one = model.accel_and_gradient(r)
            assert a_one.shape == (3,) and g_one.shape == (3, 3)
            assert np.allclose(a_one, a_many[i], rtol=1e-14, atol=0.0)
            assert np.allclose(g_one, g_many[i], rtol=1e-13, atol=1e-22)
            assert np.allclose(model.accel(list(r)), a_many[i], rtol=1e-14, atol=0.0)


# WGS84 normal-field fully normalised even zonals (TR8350.2): the field of the level ellipsoid.
WGS84_NORMAL_CBAR = {2: -0.484166774985e-3, 4: 0.790303733511e-6, 6: -0.168724961151e-8}


def test_normal_field_reproduces_wgs84_normal_gravity():
    # The zonal evaluator with the ellipsoid's own J2, J4, J6 must give the published Somigliana values
    # at the equator and the pole (gravitation + centrifugal); the omitted J8 term is ~1e-9 m/s^2.
    j = [0.0, 0.0] + [-np.sqrt(2 * n + 1) * WGS84_NORMAL_CBAR.get(n, 0.0) for n in range(2, 7)]
    model = ZonalGravity(6, GM_WGS84, RADIUS_WGS84, zonal_j=j)
    g_eq = -model.accel(np.array([RADIUS_WGS84, 0.0, 0.0]))[0] - WGS84_OMEGA**2 * RADIUS_WGS84
    g_pole = -model.accel(np.array([0.0, 0.0, WGS84_B]))[2]
    assert abs(g_eq - WGS84_GAMMA_EQUATOR) < 1e-8, f"equator: {g_eq:.10f} vs {WGS84_GAMMA_EQUATOR}"
    assert abs(g_pole - WGS84_GAMMA_POLE) < 1e-8, f"pole: {g_pole:.10f} vs {WGS84_GAMMA_POLE}"


def test_egm2008_zonal_surface_gravity_near_normal_gravity():
    # EGM2008's zonals differ from the normal field's by J3 (absent from the ellipsoid: ~1.1e-4 m/s^2 at
    # the pole, zero at the equator since P3(0) = 0) and small J4..J6 differences (~2e-5 m/s^2).
    model = ZonalGravity(6)
    g_eq = -model.accel(np.array([RADIUS_WGS84, 0.0, 0.0]))[0] - WGS84_OMEGA**2 * RADIUS_WGS84
    g_pole = -model.accel(np.array([0.0, 0.0, WGS84_B]))[2]
    assert abs(g_eq - WGS84_GAMMA_EQUATOR) < 3e-5, f"equator: {g_eq:.7f} vs {WGS84_GAMMA_EQUATOR}"
    assert abs(g_pole - WGS84_GAMMA_POLE) < 2e-4, f"pole: {g_pole:.7f} vs {WGS84_GAMMA_POLE}"


def test_estimator_gravity_equals_rotate_evaluate_rotate_back():
    rot = _random_rotation(7)
    model = EstimatorGravity(1325037600, degree=4, rotation=rot)
    zonal = ZonalGravity(4, GM_EGM2008, RADIUS_EGM2008)
    for r_eci in POINTS:
        a_ref, g_ref = zonal.accel_and_gradient(rot @ r_eci)
        a, g = model.accel_and_gradient(r_eci)
        assert np.allclose(a, rot.T @ a_ref, rtol=0, atol=1e-14 * np.linalg.norm(a_ref))
        assert np.allclose(g, rot.T @ g_ref @ rot, rtol=0, atol=1e-14 * np.abs(g_ref).max())
        assert np.allclose(model.gradient(r_eci), g, rtol=0, atol=0)
        assert np.allclose(model.accel(r_eci), a, rtol=0, atol=0)
    a_many = model.accel(POINTS)
    assert a_many.shape == (len(POINTS), 3)


def test_estimator_gravity_uses_pole_of_date():
    epoch = 1325037600
    rot = frames.pole_of_date_rotation(epoch)
    r = POINTS[0]
    got = EstimatorGravity(epoch).accel(r)
    ref = rot.T @ ZonalGravity(2, GM_EGM2008, RADIUS_EGM2008).accel(rot @ r)
    assert np.allclose(got, ref, rtol=0, atol=1e-13)


def test_bad_inputs_raise():
    with pytest.raises(FgnavInputError, match="degree"):
        ZonalGravity(1)
    with pytest.raises(FgnavInputError, match="shape"):
        ZonalGravity(2).accel(np.zeros((4, 2)))
    with pytest.raises(FgnavInputError, match="rotation"):
        EstimatorGravity(0, rotation=np.ones((3, 3)))


# ----------------------------------------------------------------------------- spherical harmonics


@pytest.fixture(scope="module")
def egm20():
    return SphericalHarmonicGravity(20, 20)


def _independent_potential(r_ecef, degree, order):
    """EGM2008 potential summed term by term in spherical coordinates with scipy's Legendre functions
    (lpmv carries the Condon-Shortley phase (-1)^m, removed here), an implementation independent of
    the Cartesian recursion under test."""
    cbar, sbar = egm2008_coefficients(degree, order)
    x, y, z = r_ecef
    r = math.sqrt(x * x + y * y + z * z)
    sin_phi, lam = z / r, math.atan2(y, x)
    total = 0.0
    for n in range(degree + 1):
        for m in range(min(n, order) + 1):
            norm = math.sqrt((2 - (m == 0)) * (2 * n + 1) * math.factorial(n - m) / math.factorial(n + m))
            pbar = norm * (-1) ** m * lpmv(m, n, sin_phi)
            harmonic = cbar[n, m] * math.cos(m * lam) + sbar[n, m] * math.sin(m * lam)
            total += (RADIUS_EGM2008 / r) ** n * pbar * harmonic
    return GM_EGM2008 / r * total


def test_sh_degree2_zonal_equals_zonal_j2():
    c, s = egm2008_coefficients(2, 0)
    sh = SphericalHarmonicGravity(2, 0, coefficients=(c, s))
    zonal = ZonalGravity(2, GM_EGM2008, RADIUS_EGM2008)
    a_sh, g_sh = sh.accel_and_gradient(POINTS)
    a_z, g_z = zonal.accel_and_gradient(POINTS)
    err_a = (np.abs(a_sh - a_z).max(axis=1) / np.linalg.norm(a_z, axis=1)).max()
    err_g = (np.abs(g_sh - g_z).max(axis=(1, 2)) / np.abs(g_z).max(axis=(1, 2))).max()
    assert err_a < 1e-12, f"SH (2,0) vs ZonalGravity J2: accel rel err {err_a:.1e} > 1e-12"
    assert err_g < 1e-12, f"SH (2,0) vs ZonalGravity J2: gradient rel err {err_g:.1e} > 1e-12"


def test_sh_zonal_part_equals_zonal_j2_to_j6():
    c, s = egm2008_coefficients(6, 0)
    a_sh = SphericalHarmonicGravity(6, 0, coefficients=(c, s)).accel(POINTS)
    a_z = ZonalGravity(6, GM_EGM2008, RADIUS_EGM2008).accel(POINTS)
    err = (np.abs(a_sh - a_z).max(axis=1) / np.linalg.norm(a_z, axis=1)).max()
    assert err < 1e-12, f"SH (6,0) vs ZonalGravity(6): rel err {err:.1e} > 1e-12"


def test_sh_potential_matches_independent_legendre_sum(egm20):
    for r in POINTS[:4]:
        ref = _independent_potential(r, 20, 20)
        got = egm20.potential(r)
        # Compare the non-central part (about 1e-3 of V) so that the bound tests the harmonics.
        central = GM_EGM2008 / np.linalg.norm(r)
        err = abs((got - central) - (ref - central)) / abs(ref - central)
        assert err < 1e-10, f"at {r}: non-central potential rel err {err:.1e} > 1e-10"


def test_sh_accel_matches_gradient_of_independent_potential(egm20):
    h = 20.0
    for r in POINTS[:3]:
        fd = np.array(
            [(_independent_potential(r + h * e, 20, 20) - _independent_potential(r - h * e, 20, 20)) / (2 * h)
             for e in np.eye(3)]
        )
        got = egm20.accel(r)
        err = np.abs(got - fd).max() / np.linalg.norm(got)
        assert err < 1e-9, f"at {r}: accel vs grad of independent V rel err {err:.1e} > 1e-9"


def test_sh_accel_is_gradient_of_potential(egm20):
    h = 50.0
    for r in POINTS:
        fd = np.array([(egm20.potential(r + h * e) - egm20.potential(r - h * e)) / (2 * h) for e in np.eye(3)])
        got = egm20.accel(r)
        err = np.abs(got - fd).max() / np.linalg.norm(got)
        assert err < 1e-9, f"at {r}: accel vs grad V rel err {err:.1e} > 1e-9"


def test_sh_gradient_matches_central_differences(egm20):
    for r in POINTS:
        grad = egm20.gradient(r)
        fd = _central_difference_jacobian(egm20.accel, r, h=50.0)
        err = np.abs(grad - fd).max() / np.abs(grad).max()
        assert err < 1e-8, f"at {r}: SH gradient vs central differences rel err {err:.1e} > 1e-8"
    # The tesseral part alone, so that the bound is not met by the central term only.
    zonal = ZonalGravity(6, GM_EGM2008, RADIUS_EGM2008)
    r = POINTS[0]
    tess = egm20.gradient(r) - zonal.gradient(r)
    fd = _central_difference_jacobian(lambda p: egm20.accel(p) - zonal.accel(p), r, h=200.0)
    err = np.abs(tess - fd).max() / np.abs(tess).max()
    assert err < 1e-5, f"tesseral gradient vs central differences rel err {err:.1e} > 1e-5"


def test_sh_gradient_symmetric_and_traceless(egm20):
    _, grad = egm20.accel_and_gradient(POINTS)
    scale = np.abs(grad).max(axis=(1, 2))
    asym = np.abs(grad - grad.transpose(0, 2, 1)).max(axis=(1, 2)) / scale
    trace = np.abs(np.trace(grad, axis1=1, axis2=2)) / scale
    assert asym.max() < 1e-14, f"asymmetry {asym.max():.1e}"
    assert trace.max() < 1e-13, f"Laplace: |trace| / |G| = {trace.max():.1e} > 1e-13"


def test_sh_single_and_batch_paths_agree(egm20):
    a_many, g_many = egm20.accel_and_gradient(POINTS)
    a_only = egm20.accel(POINTS)
    assert np.allclose(a_only, a_many, rtol=1e-14, atol=0)
    for i, r in enumerate(POINTS):
        a_one, g_one = egm20.accel_and_gradient(r)
        assert a_one.shape == (3,) and g_one.shape == (3, 3)
        assert np.allclose(a_one, a_many[i], rtol=1e-14, atol=0)
        assert np.allclose(g_one, g_many[i], rtol=1e-13, atol=0)


def test_sh_equator_surface_gravity_near_normal_gravity(egm20):
    # Along the equator on the ellipsoid: |gravitation + centrifugal| vs WGS84 normal gravity. Degree-20
    # gravity disturbances on the ellipsoid (anomaly plus the geoid-height term, 0.31 mGal per metre)
    # stay within about +-100 mGal; their longitude mean leaves only the zonal difference (~2e-5 m/s^2).
    lam = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    pts = RADIUS_WGS84 * np.stack([np.cos(lam), np.sin(lam), np.zeros_like(lam)], axis=1)
    g = egm20.accel(pts) + WGS84_OMEGA**2 * pts * np.array([1.0, 1.0, 0.0])
    anomaly = np.linalg.norm(g, axis=1) - WGS84_GAMMA_EQUATOR
    assert np.abs(anomaly).max() < 1e-3, f"max |g| - gamma_e = {np.abs(anomaly).max():.2e} m/s^2 > 1e-3"
    assert np.abs(anomaly).max() > 1e-5, "tesseral field missing: no gravity anomaly along the equator"
    assert abs(anomaly.mean()) < 3e-5, f"longitude mean of |g| - gamma_e = {anomaly.mean():.2e} > 3e-5"


def test_estimator_gravity_matches_itrf_zonal_field_within_polar_motion():
    # The estimators' zonal field about the pole of date against the same zonal field evaluated in ITRF
    # and rotated to J2000: they differ only by the CIP-to-ITRF-pole tilt (polar motion, < 1e-6 rad),
    # which moves the J2 acceleration (1.5e-2 m/s^2) by < 1e-7 m/s^2.
    epoch = 1325037600
    rot = frames.rot_itrf_to_j2000(epoch, np.zeros(1))[0]
    c, s = egm2008_coefficients(6, 0)
    sh_zonal = SphericalHarmonicGravity(6, 0, coefficients=(c, s))
    est = EstimatorGravity(epoch, degree=6)
    for r_eci in POINTS[:3]:
        ref = rot @ sh_zonal.accel(rot.T @ r_eci)
        err = np.linalg.norm(est.accel(r_eci) - ref)
        assert err < 2e-7, f"estimator vs ITRF zonal field: {err:.1e} m/s^2 > 2e-7"
        # and the difference is not zero: the two poles are distinct
        assert err > 1e-12
