"""Truth orbit propagation: conservation laws, analytic secular rates, model and integrator consistency;
Sun and Moon ephemerides against ERFA and published examples; third-body and radiation-pressure forces."""

import math

import erfa
import numpy as np
import pytest

from fgnav import ephemerides, frames, timescales
from fgnav.errors import FgnavInputError
from fgnav.gravity import GM_EGM2008, RADIUS_EGM2008, SphericalHarmonicGravity, egm2008_zonal_j
from fgnav.orbit import ExponentialDrag, _EarthRotationInterpolator, _field_accel_eci, propagate_truth

EPOCH = 1325037600  # 2022-01-01T02:00:00 GPST
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])  # the paper's Table 3, J2000
V0 = np.array([-132.0, -1066.0, 7506.5])
T_RUN = np.linspace(0.0, 6000.0, 6001)


@pytest.fixture(scope="module")
def earth():
    return frames.EarthOrientation(EPOCH, 0.0, 6000.0)


@pytest.fixture(scope="module")
def truth_j2():
    return propagate_truth(EPOCH, R0, V0, T_RUN, gravity="j2")


@pytest.fixture(scope="module")
def truth_egm(earth):
    return propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm2008", degree=20, earth=earth)


def test_energy_and_angular_momentum_conserved_point_mass():
    truth = propagate_truth(EPOCH, R0, V0, T_RUN, gravity="point_mass")
    energy = 0.5 * np.sum(truth.v_eci**2, axis=1) - GM_EGM2008 / np.linalg.norm(truth.r_eci, axis=1)
    h = np.cross(truth.r_eci, truth.v_eci)
    de = np.abs(energy / energy[0] - 1.0).max()
    dh = np.linalg.norm(h - h[0], axis=1).max() / np.linalg.norm(h[0])
    assert de < 1e-9, f"point mass: energy relative drift {de:.1e} over 6000 s > 1e-9"
    assert dh < 1e-9, f"point mass: angular momentum relative drift {dh:.1e} over 6000 s > 1e-9"


def test_j2_nodal_drift_matches_analytic_rate():
    # Secular node rate of J2 (e.g. Vallado 2013 eq. 9-41): dOmega/dt = -3/2 n J2 (R/p)^2 cos i, with the
    # elements averaged over the arc; the node is measured on the true equator of date, the model's.
    days = 10.0
    t = np.arange(0.0, days * 86400.0 + 1.0, 120.0)
    truth = propagate_truth(EPOCH, R0, V0, t, gravity="j2", rtol=1e-11)
    rot = frames.pole_of_date_rotation(EPOCH)
    r = truth.r_eci @ rot.T
    v = truth.v_eci @ rot.T
    h = np.cross(r, v)
    node = np.unwrap(np.arctan2(h[:, 0], -h[:, 1]))
    slope_fit = np.polyfit(t, node, 1)[0]

    rn = np.linalg.norm(r, axis=1)
    energy = 0.5 * np.sum(v**2, axis=1) - GM_EGM2008 / rn
    a = -GM_EGM2008 / (2.0 * energy)
    hn = np.linalg.norm(h, axis=1)
    p = hn**2 / GM_EGM2008
    inc = np.arccos(h[:, 2] / hn)
    a_m, p_m, i_m = a.mean(), p.mean(), inc.mean()
    n = np.sqrt(GM_EGM2008 / a_m**3)
    j2 = egm2008_zonal_j(2)[2]
    slope_theory = -1.5 * n * j2 * (RADIUS_EGM2008 / p_m) ** 2 * np.cos(i_m)
    rel = abs(slope_fit / slope_theory - 1.0)
    assert rel < 0.02, (
        f"nodal rate {np.degrees(slope_fit) * 86400:.5f} deg/day vs analytic "
        f"{np.degrees(slope_theory) * 86400:.5f} deg/day: rel diff {rel:.2%} > 2%"
    )


def test_egm2008_differs_from_j2_by_a_plausible_amount(truth_j2, truth_egm):
    # J3..J20 and the tesserals move a 560 km orbit by hundreds of metres in one revolution and a bit.
    diff = np.linalg.norm(truth_egm.r_eci - truth_j2.r_eci, axis=1)
    assert 50.0 < diff.max() < 2000.0, f"max |r_egm2008 - r_j2| = {diff.max():.1f} m, expected 50..2000 m"
    assert diff[0] == 0.0


def test_egm2008_halved_tolerance_agrees_to_a_millimetre(truth_egm, earth):
    half = propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm2008", degree=20, earth=earth, rtol=5e-13)
    err = np.linalg.norm(half.r_eci - truth_egm.r_eci, axis=1).max()
    assert err < 1e-3, f"rtol 1e-12 vs 5e-13: max position difference {err:.2e} m > 1 mm"


def test_dense_output_matches_integration_to_each_time(earth):
    # The 100 Hz dense output between steps against tighter runs that end exactly at each sample time.
    t_dense = np.linspace(0.0, 1500.0, 150001)
    dense = propagate_truth(EPOCH, R0, V0, t_dense, gravity="egm2008", earth=earth)
    for k in (3730, 61234, 123457, 149999):
        direct = propagate_truth(EPOCH, R0, V0, t_dense[[0, k]], gravity="egm2008", earth=earth, rtol=1e-13)
        err = np.linalg.norm(direct.r_eci[-1] - dense.r_eci[k])
        assert err < 1e-3, f"dense output at t = {t_dense[k]} s off by {err:.2e} m > 1 mm"


def test_accel_is_derivative_of_velocity(truth_egm):
    # Central difference of v at 1 s spacing: truncation error dt^2/6 |a''| ~ 1e-6 m/s^2.
    t, v, a = truth_egm.t, truth_egm.v_eci, truth_egm.a_eci
    dv = (v[2:] - v[:-2]) / (t[2:] - t[:-2])[:, None]
    err = np.abs(dv - a[1:-1]).max()
    assert err < 3e-6, f"|dv/dt - a_eci| max {err:.1e} m/s^2 > 3e-6"
    assert np.all(truth_egm.a_nongrav_eci == 0.0)


def test_rotation_interpolator_matches_earth_orientation(earth):
    interp = _EarthRotationInterpolator(earth, 6000.0)
    t = np.random.default_rng(3).uniform(0.0, 6000.0, 400)
    ref = earth.r_itrf_to_j2000(t)
    err_many = np.abs(interp.many(t) - ref).max()
    err_one = max(np.abs(interp.one(ti) - ref[i]).max() for i, ti in enumerate(t[:50]))
    assert err_many < 1e-13, f"interpolated R(t) vs EarthOrientation: {err_many:.1e} > 1e-13"
    assert err_one < 1e-13, f"single-time R(t) vs EarthOrientation: {err_one:.1e} > 1e-13"


def test_drag_work_equals_energy_loss():
    # Work-energy theorem: with point-mass gravity and drag, E(t) - E(0) = integral of a_drag . v dt.
    drag = ExponentialDrag(ballistic_coefficient=0.05, rho0=1e-10)  # exaggerated to rise above rounding
    t = np.linspace(0.0, 6000.0, 60001)
    truth = propagate_truth(EPOCH, R0, V0, t, gravity="point_mass", drag=drag)
    energy = 0.5 * np.sum(truth.v_eci**2, axis=1) - GM_EGM2008 / np.linalg.norm(truth.r_eci, axis=1)
    power = np.sum(truth.a_nongrav_eci * truth.v_eci, axis=1)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
    loss = energy - energy[0]
    rel = np.abs(loss[-1] - work[-1]) / abs(work[-1])
    assert loss[-1] < 0.0
    assert rel < 1e-6, f"energy change {loss[-1]:.6e} vs drag work {work[-1]:.6e} J/kg: rel {rel:.1e} > 1e-6"
    assert np.all(np.sum(truth.a_nongrav_eci * truth.v_eci, axis=1) < 0.0), "drag must oppose the motion"
    assert np.allclose(truth.a_eci - truth.a_nongrav_eci,
                       -GM_EGM2008 * truth.r_eci / np.linalg.norm(truth.r_eci, axis=1)[:, None] ** 3,
                       rtol=1e-12, atol=0.0)


def test_default_drag_magnitude_at_560_km():
    # rho(561 km) = 6.967e-13 exp(-61/63.822) ~ 2.7e-13 kg/m^3; with B = 0.02 m^2/kg and v_rel ~ 7.1 km/s
    # the drag is ~1.4e-7 m/s^2.
    drag = ExponentialDrag(ballistic_coefficient=0.02)
    pole = np.array([0.0, 0.0, 1.0])
    a = drag.accel(np.array([[6939.137e3, 0.0, 0.0]]), np.array([[0.0, 7578.0, 0.0]]), pole)[0]
    # the atmosphere turns with the Earth rotation angle (IERS Conventions 2010 eq. 5.15)
    v_rel = 7578.0 - 2.0 * np.pi * 1.00273781191135448 / 86400.0 * 6939.137e3
    rho = 6.967e-13 * np.exp(-(6939.137e3 - 6378137.0 - 500e3) / 63.822e3)
    expected = 0.5 * 0.02 * rho * v_rel**2
    assert a[1] < 0.0 and abs(a[0]) == 0.0
    assert abs(-a[1] / expected - 1.0) < 1e-12, f"drag {-a[1]:.4e} vs {expected:.4e} m/s^2"


def test_bad_inputs_raise():
    with pytest.raises(FgnavInputError, match="gravity"):
        propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm96")
    with pytest.raises(FgnavInputError, match="t_out"):
        propagate_truth(EPOCH, R0, V0, np.array([10.0, 5.0]))
    with pytest.raises(FgnavInputError, match="r0_eci"):
        propagate_truth(EPOCH, [1.0, 2.0], V0, T_RUN)
    with pytest.raises(FgnavInputError, match="ballistic_coefficient"):
        ExponentialDrag(ballistic_coefficient=-1.0)
    with pytest.raises(FgnavInputError, match="drag keys"):
        propagate_truth(EPOCH, R0, V0, T_RUN, gravity="point_mass", drag={"ballistic": 0.02})
    with pytest.raises(FgnavInputError, match="degree"):
        propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm2008", degree=91)


def test_drag_given_as_mapping_equals_dataclass():
    t = np.linspace(0.0, 600.0, 61)
    a = propagate_truth(EPOCH, R0, V0, t, gravity="j2", drag={"ballistic_coefficient": 0.02})
    b = propagate_truth(EPOCH, R0, V0, t, gravity="j2", drag=ExponentialDrag(0.02))
    assert np.array_equal(a.r_eci, b.r_eci) and np.all(np.linalg.norm(a.a_nongrav_eci, axis=1) > 1e-8)


def test_zonal_degree_two_is_the_j2_model(truth_j2):
    zonal = propagate_truth(EPOCH, R0, V0, T_RUN, gravity="zonal", degree=2)
    assert np.array_equal(zonal.r_eci, truth_j2.r_eci)
    six = propagate_truth(EPOCH, R0, V0, T_RUN, gravity="zonal", degree=6)
    diff = np.linalg.norm(six.r_eci - truth_j2.r_eci, axis=1).max()
    # J3..J6 (~1e-6 of the central field) move the orbit by tens to hundreds of metres in 6000 s.
    assert 5.0 < diff < 1000.0, f"J2..J6 vs J2 orbit: max difference {diff:.1f} m, expected 5..1000 m"


# --- Sun and Moon ephemerides -------------------------------------------------------------------------

def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _tt_epoch(iso_tt: str) -> tuple[int, float]:
    """(epoch_gps_s, t) of a TT calendar instant: GPST = TT - 51.184 s."""
    return timescales.gps_seconds_from_iso(iso_tt), -timescales.TT_MINUS_GPS_S


EPOCH_2000 = timescales.gps_seconds_from_iso("2000-01-01T12:00:00")
T_30_YEARS = np.linspace(0.0, 30.0 * 365.25 * 86400.0, 20000)


def test_sun_direction_against_almanac_low_precision_formula():
    """Sun vs the Astronomical Almanac's low-precision formula (0.01 deg, section C), precessed to J2000."""
    t = np.array([0.0, 86400.0 * 100.0, 86400.0 * 200.0])
    sun = ephemerides.sun_direction_j2000(EPOCH, t)
    for k, tk in enumerate(t):
        jd1, jd2 = timescales.gps_to_jd_tt(EPOCH, tk)
        n = float(jd1) + float(jd2) - 2451545.0
        g = math.radians(357.528 + 0.9856003 * n)
        lam = 280.460 + 0.9856474 * n + 1.915 * math.sin(g) + 0.020 * math.sin(2 * g)
        lam = math.radians(lam - 50.29 / 3600.0 * n / 365.25)  # general precession back to J2000
        eps = math.radians(23.4393)
        expected = np.array([math.cos(lam), math.cos(eps) * math.sin(lam), math.sin(eps) * math.sin(lam)])
        err = math.degrees(math.acos(min(1.0, float(sun[k] @ expected))))
        assert err < 0.03, f"Sun direction at t={tk:.0f} s off the almanac formula by {err:.4f} deg, bound 0.03"


def _declination_of_date(epoch, t):
    s = ephemerides.sun_direction_j2000(epoch, np.array([t]))[0]
    return np.degrees(np.arcsin((frames.pole_of_date_rotation(epoch) @ s)[2]))


def test_sun_direction_equinox_and_solstice_2022():
    # USNO: March equinox 2022-03-20 15:33 UTC (declination of date 0); June solstice 2022-06-21 09:14 UTC
    # (declination = obliquity of date, 23.4364 deg incl. nutation, +-3"). Aberration shifts the geometric
    # Sun by < 20" (8" in declination at the equinox).
    epoch, _ = timescales.gps_from_utc_iso("2022-03-20T15:33:00")
    dec = _declination_of_date(epoch, 0.0) * 3600.0
    assert abs(dec) < 15.0, f"declination at equinox {dec:.1f} arcsec"
    epoch, _ = timescales.gps_from_utc_iso("2022-06-21T09:14:00")
    dec = _declination_of_date(epoch, 0.0)
    assert abs(dec - 23.4364) * 3600.0 < 20.0, f"declination at solstice {dec:.5f} deg"


def test_analytic_sun_direction_matches_erfa_epv00():
    # Montenbruck & Gill's Kepler series (with the perihelion motion) against ERFA's DE405 fit, 2000-2030.
    exact = ephemerides.sun_position_j2000(EPOCH_2000, T_30_YEARS, model="epv00")
    series = ephemerides.sun_position_j2000(EPOCH_2000, T_30_YEARS, model="analytic")
    ang = _angle_deg(series, exact)
    rel = np.abs(np.linalg.norm(series, axis=1) / np.linalg.norm(exact, axis=1) - 1.0)
    assert ang.max() < 0.01, f"analytic Sun direction vs epv00: max {ang.max():.4f} deg > 0.01 deg (2000-2030)"
    assert rel.max() < 2e-4, f"analytic Sun distance vs epv00: max rel error {rel.max():.1e} > 2e-4"


def test_sun_distance_matches_meeus_example_25b():
    # Meeus, Astronomical Algorithms (2nd ed.), Example 25.b: 1992 October 13.0 TD, R = 0.99760775 au (VSOP87).
    epoch, t = _tt_epoch("1992-10-13T00:00:00")
    r = np.linalg.norm(ephemerides.sun_position_j2000(epoch, [t])[0]) / ephemerides.AU_M
    assert abs(r - 0.99760775) < 5e-6, f"Sun distance {r:.8f} au vs Meeus 0.99760775 au: off by > 5e-6 au"


def _meeus_47a_moon_j2000() -> tuple[int, float, np.ndarray]:
    # Meeus Example 47.a, 1992 April 12 0h TD: lambda = 133.162655 deg, beta = -3.229126 deg (geocentric,
    # mean ecliptic and equinox of date; nutation, +0.0046 deg, not included), distance 368409.7 km.
    # Ecliptic of date -> ICRS with IAU 2006 (erfa.ecm06), then the frame bias to J2000.
    epoch, t = _tt_epoch("1992-04-12T00:00:00")
    lam, beta, dist = np.radians(133.162655), np.radians(-3.229126), 368409.7e3
    r_ecl = dist * np.array([np.cos(lam) * np.cos(beta), np.sin(lam) * np.cos(beta), np.sin(beta)])
    jd1, jd2 = timescales.gps_to_jd_tt(epoch, np.array([t]))
    r_icrs = erfa.ecm06(jd1[0], jd2[0]).T @ r_ecl
    return epoch, t, frames.frame_bias_matrix() @ r_icrs


def test_moon_matches_meeus_example_47a():
    epoch, t, expected = _meeus_47a_moon_j2000()
    moon = ephemerides.moon_position_j2000(epoch, [t])[0]
    ang = _angle_deg(moon, expected)
    d_km = (np.linalg.norm(moon) - np.linalg.norm(expected)) / 1e3
    # Tolerances from the series' accuracy against Meeus' full series over 30 years (max 0.08 deg,
    # rms 0.02 deg; distance rms 170 km): 0.05 deg and 400 km. Reading the example as J2000 coordinates
    # (no precession from 1992.3 to 2000) would be 0.10 deg off.
    assert ang < 0.05, f"Moon direction vs Meeus 47.a: {ang:.4f} deg > 0.05 deg"
    assert abs(d_km) < 400.0, f"Moon distance vs Meeus 47.a: {d_km:+.1f} km, bound 400 km"
    obl = ephemerides.OBLIQUITY_J2000_MG
    lam, beta = np.radians(133.162655), np.radians(-3.229126)
    as_j2000 = np.array([np.cos(lam) * np.cos(beta),
                         np.cos(obl) * np.sin(lam) * np.cos(beta) - np.sin(obl) * np.sin(beta),
                         np.sin(obl) * np.sin(lam) * np.cos(beta) + np.cos(obl) * np.sin(beta)])
    assert _angle_deg(as_j2000, expected) > 0.09, "the precession check must be able to tell the equinoxes apart"


def test_moon_series_matches_erfa_moon98_over_three_decades():
    # erfa.moon98: Meeus' full lunar series (RMS 2.9 arcsec against ELP/MPP02), GCRS -> J2000 by the frame bias.
    moon = ephemerides.moon_position_j2000(EPOCH_2000, T_30_YEARS)
    jd1, jd2 = timescales.gps_to_jd_tt(EPOCH_2000, T_30_YEARS)
    pv = erfa.moon98(jd1, jd2)
    ref = (pv["p"] if pv.dtype.names else pv[..., 0, :]) * ephemerides.AU_M @ frames.frame_bias_matrix().T
    ang = _angle_deg(moon, ref)
    dist = np.linalg.norm(moon, axis=1)
    d_err = dist - np.linalg.norm(ref, axis=1)
    assert ang.max() < 0.1, f"Moon direction vs moon98: max {ang.max():.3f} deg > 0.1 deg"
    assert np.sqrt(np.mean(ang**2)) < 0.03, f"Moon direction vs moon98: rms {np.sqrt(np.mean(ang**2)):.3f} deg > 0.03"
    assert np.abs(d_err).max() < 600e3, f"Moon distance vs moon98: max {np.abs(d_err).max() / 1e3:.0f} km > 600 km"
    assert 356.0e6 < dist.min() and dist.max() < 407.0e6, (
        f"Moon distance range {dist.min() / 1e3:.0f}..{dist.max() / 1e3:.0f} km outside 356,000..407,000 km")


def test_sun_moon_table_interpolates_the_series():
    table = ephemerides.SunMoonTable(EPOCH, 0.0, 86400.0)
    t = np.random.default_rng(7).uniform(0.0, 86400.0, 300)
    sun, moon = table.many(t)
    err_sun = np.linalg.norm(sun - ephemerides.sun_position_j2000(EPOCH, t), axis=1).max()
    err_moon = np.linalg.norm(moon - ephemerides.moon_position_j2000(EPOCH, t), axis=1).max()
    one_sun, one_moon = table.one(float(t[0]))
    assert err_sun < 0.05 and err_moon < 0.01, f"table: Sun {err_sun:.2e} m (bound 5 cm), Moon {err_moon:.2e} m (1 cm)"
    assert np.allclose(one_sun, sun[0], rtol=0, atol=1e-3) and np.allclose(one_moon, moon[0], rtol=0, atol=1e-6)


# --- third body and radiation pressure ------------------------------------------------------------------

def test_third_body_accel_matches_tidal_approximation_at_leo(truth_egm):
    # First-order tidal expansion: a ~ GM/d^3 (3 (r.u) u - r), u = s/|s|; relative error ~ 3 |r|/d
    # (Moon 6 %, Sun 1e-4).
    r = truth_egm.r_eci[::100]
    sun, moon = ephemerides.SunMoonTable(EPOCH, 0.0, 6000.0).many(truth_egm.t[::100])
    totals = np.zeros(len(r))
    for s, gm, rel_tol in ((sun, ephemerides.GM_SUN, 1e-3), (moon, ephemerides.GM_MOON, 0.08)):
        exact = ephemerides.third_body_accel(r, s, gm)
        dn = np.linalg.norm(s, axis=1, keepdims=True)
        u = s / dn
        tidal = gm / dn**3 * (3.0 * np.sum(r * u, axis=1, keepdims=True) * u - r)
        err = (np.linalg.norm(exact - tidal, axis=1) / np.linalg.norm(tidal, axis=1)).max()
        assert err < rel_tol, f"third body vs tidal approximation: rel diff {err:.1e} > {rel_tol}"
        totals += np.linalg.norm(exact, axis=1)
    assert 3e-7 < totals.min() and totals.max() < 2e-6, (
        f"|a_Sun| + |a_Moon| at 560 km: {totals.min():.2e}..{totals.max():.2e} m/s^2, expected 3e-7..2e-6")
    assert np.all(ephemerides.third_body_accel(np.zeros(3), sun[0], ephemerides.GM_SUN) == 0.0)


@pytest.fixture(scope="module")
def truth_egm_third_body(earth):
    return propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm2008", degree=20, earth=earth, third_body=True)


def test_third_body_moves_the_paper_orbit_by_metres(truth_egm, truth_egm_third_body):
    # Sun + Moon ~1e-6 m/s^2 over 6000 s: 1/2 a t^2 bounds the effect at ~20 m; measured ~9 m (2022-01-01).
    diff = np.linalg.norm(truth_egm_third_body.r_eci - truth_egm.r_eci, axis=1)
    assert 2.0 < diff.max() < 20.0, f"third-body effect on the paper orbit {diff.max():.2f} m, expected 2..20 m"
    assert truth_egm_third_body.info["third_body"] and np.all(truth_egm_third_body.a_nongrav_eci == 0.0)


def test_third_body_accel_output_is_the_force_model(truth_egm_third_body, earth):
    # a_eci at the outputs against a direct evaluation of 20x20 field + Sun + Moon at the same states.
    idx = np.array([0, 1234, 3001, 5999, 6000])
    t, r = truth_egm_third_body.t[idx], truth_egm_third_body.r_eci[idx]
    rotation = _EarthRotationInterpolator(earth, 6000.0)
    sun, moon = ephemerides.SunMoonTable(EPOCH, 0.0, 6000.0).many(t)
    direct = (_field_accel_eci(SphericalHarmonicGravity(20, 20), rotation, t, r)
              + ephemerides.third_body_accel(r, sun, ephemerides.GM_SUN)
              + ephemerides.third_body_accel(r, moon, ephemerides.GM_MOON))
    err = np.abs(truth_egm_third_body.a_eci[idx] - direct).max()
    assert err < 1e-11, f"a_eci vs direct force model: {err:.1e} m/s^2 > 1e-11"


def test_cylindrical_shadow_and_srp_magnitude():
    sun = np.array([[ephemerides.AU_M, 0.0, 0.0]] * 4)
    r = np.array([[-7.0e6, 0.0, 0.0], [-7.0e6, 6.4e6, 0.0], [7.0e6, 0.0, 0.0], [0.0, 0.0, 7.0e6]])
    assert ephemerides.in_cylindrical_shadow(r, sun).tolist() == [True, False, False, False]
    srp = ephemerides.CannonballSrp(0.02)
    a = srp.accel(r, sun)
    # Lit at ~1 AU: |a| = P C_R A/m (AU/d)^2, directed away from the Sun.
    d = np.linalg.norm(sun - r, axis=1)
    expected = ephemerides.SOLAR_PRESSURE_1AU * 0.02 * (ephemerides.AU_M / d) ** 2
    assert np.all(a[0] == 0.0)
    assert np.allclose(np.linalg.norm(a[1:], axis=1), expected[1:], rtol=1e-12, atol=0.0)
    assert np.all(np.sum(a[1:] * (sun[1:] - r[1:]), axis=1) < 0.0)
    with pytest.raises(FgnavInputError, match="cr_area_over_mass"):
        ephemerides.CannonballSrp(-1.0)


def test_srp_is_a_specific_force_in_a_nongrav():
    t = np.linspace(0.0, 600.0, 61)
    truth = propagate_truth(EPOCH, R0, V0, t, gravity="j2", srp={"cr_area_over_mass": 0.02})
    sun = ephemerides.sun_position_j2000(EPOCH, t)
    expected = ephemerides.CannonballSrp(0.02).accel(truth.r_eci, sun)
    assert np.allclose(truth.a_nongrav_eci, expected, rtol=1e-9, atol=1e-15)
    with pytest.raises(FgnavInputError, match="srp keys"):
        propagate_truth(EPOCH, R0, V0, t, gravity="j2", srp={"cr": 1.0})


def test_sun_moon_table_must_cover_the_run():
    table = ephemerides.SunMoonTable(EPOCH, 0.0, 600.0)
    with pytest.raises(FgnavInputError, match="sun_moon table"):
        propagate_truth(EPOCH, R0, V0, T_RUN, gravity="j2", third_body=True, sun_moon=table)
    with pytest.raises(FgnavInputError, match="Sun model"):
        ephemerides.sun_position_j2000(EPOCH, [0.0], model="de440")
