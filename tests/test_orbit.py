"""Truth orbit propagation: conservation laws, analytic secular rates, model and integrator consistency."""

import numpy as np
import pytest

from fgnav import frames
from fgnav.errors import FgnavInputError
from fgnav.gravity import GM_EGM2008, RADIUS_EGM2008, egm2008_zonal_j
from fgnav.orbit import ExponentialDrag, _EarthRotationInterpolator, propagate_truth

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
    v_rel = 7578.0 - 7.292115e-5 * 6939.137e3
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
        propagate_truth(EPOCH, R0, V0, T_RUN, gravity="egm2008", degree=30)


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
