"""Pseudorange geometry in J2000: light time against an exact root, Sagnac equivalence, rates and Jacobians."""

import time

import numpy as np
import pytest
from scipy.optimize import brentq

from fgnav.frames import EarthOrientation
from fgnav.gnss.constellation import builtin_constellation
from fgnav.gnss.geometry import (
    SPEED_OF_LIGHT,
    light_time_from_starts,
    predict_pseudorange,
    pseudorange_rate_velocity_jacobian,
    satellite_starts,
    transmit_states_eci,
)

EPOCH = 1325037600
C = SPEED_OF_LIGHT
OMEGA_E = 7.2921151467e-5


@pytest.fixture(scope="module")
def setup():
    earth = EarthOrientation(EPOCH, 0.0, 6000.0)
    source = builtin_constellation(EPOCH)
    rng = np.random.default_rng(5)
    # Receivers on a ~560 km shell at random times; every satellite above the receiver's horizon plane.
    n_epochs = 40
    t_ep = np.sort(rng.uniform(10.0, 5990.0, n_epochs))
    dirs = rng.normal(size=(n_epochs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r_ep = 6938e3 * dirs
    rows_t, rows_prn, rows_r = [], [], []
    for t, r in zip(t_ep, r_ep, strict=True):
        pos = source.sat_state_ecef(source.prns, EPOCH, np.full(source.prns.size, t))[0]
        sat_eci = np.einsum("nij,nj->ni", earth.r_itrf_to_j2000(np.full(source.prns.size, t)), pos)
        up = (sat_eci - r) @ r > 0
        rows_t += [t] * int(up.sum())
        rows_prn += list(source.prns[up])
        rows_r += [r] * int(up.sum())
    return earth, source, np.array(rows_t), np.array(rows_prn), np.array(rows_r)


def _exact_light_time(source, earth, t_rx, prn, r_rx):
    """Root of c tau - |R(t_rx - tau) r_itrf(t_rx - tau) - r_rx| = 0 by brentq, one row at a time."""
    index = source.record_index(prn, EPOCH, t_rx - 0.075)

    def residual(tau):
        pos = source.sat_state_ecef([prn], EPOCH, [t_rx - tau], index=[index])[0]
        r_sat = earth.r_itrf_to_j2000([t_rx - tau])[0] @ pos[0]
        return C * tau - np.linalg.norm(r_sat - r_rx)

    tau = brentq(residual, 0.03, 0.2, xtol=1e-16, rtol=1e-15, maxiter=200)
    pos = source.sat_state_ecef([prn], EPOCH, [t_rx - tau], index=[index])[0]
    return tau, earth.r_itrf_to_j2000([t_rx - tau])[0] @ pos[0]


@pytest.mark.parametrize("method", ["taylor", "iterate"])
def test_light_time_matches_exact_root(setup, method):
    earth, source, t, prn, r = setup
    pick = np.arange(0, t.size, max(t.size // 60, 1))
    sats = transmit_states_eci(source, earth, EPOCH, t[pick], prn[pick], r[pick], method=method)
    worst_range, worst_tau = 0.0, 0.0
    for k, row in enumerate(pick):
        tau, r_sat = _exact_light_time(source, earth, t[row], prn[row], r[row])
        worst_range = max(worst_range, abs(np.linalg.norm(sats.sat_pos_eci[k] - r[row]) - C * tau))
        worst_tau = max(worst_tau, abs(sats.tau_s[k] - tau))
        assert np.linalg.norm(sats.sat_pos_eci[k] - r_sat) < 1e-3
    print(f"{method}: light-time range error max {worst_range * 1e3:.2e} mm, tau error {worst_tau:.1e} s "
          f"over {pick.size} rows")
    assert worst_range < 1e-3, f"range vs exact light-time root {worst_range:.2e} m, bound 1 mm"
    assert worst_tau < 1e-11


def test_light_time_from_starts_of_all_rows_serves_any_receiver(setup):
    """The satellites at t_rx - 75 ms evaluated once for every row, then a block of rows seen from receivers
    moved by 2 km: the exact light-time roots of the moved receivers, as the estimators use them."""
    earth, source, t, prn, r = setup
    starts = satellite_starts(source, earth, EPOCH, t, prn)
    block = slice(t.size // 3, t.size // 3 + 25)
    moved = r[block] + np.array([1500.0, -1200.0, 600.0])
    sats = light_time_from_starts(starts.subset(block), moved)
    for k, row in enumerate(range(block.start, block.stop)):
        tau, r_sat = _exact_light_time(source, earth, t[row], prn[row], moved[k])
        assert abs(sats.tau_s[k] - tau) < 1e-11
        assert np.linalg.norm(sats.sat_pos_eci[k] - r_sat) < 1e-3
    assert np.array_equal(sats.t_tx, t[block] - sats.tau_s)


def test_ecef_range_with_sagnac_equals_the_inertial_range(setup):
    """In ITRF at t_rx the same range needs the Earth-rotation (Sagnac) correction; the J2000 model has none.

    ECEF form: rho = |Rz(-w tau) r_sat_itrf(t_tx) - r_rx_itrf(t_rx)|, or to first order
    |r_sat_itrf(t_tx) - r_rx_itrf| + w (x_s y_r - y_s x_r) / c."""
    earth, source, t, prn, r = setup
    sats = transmit_states_eci(source, earth, EPOCH, t, prn, r)
    rho_inertial = np.linalg.norm(sats.sat_pos_eci - r, axis=1)
    rot_rx = earth.r_itrf_to_j2000(t)
    r_rx_ecef = np.einsum("nji,nj->ni", rot_rx, r)
    p = sats.sat_pos_ecef_tx
    angle = OMEGA_E * sats.tau_s
    c, s = np.cos(angle), np.sin(angle)
    rotated = np.stack([c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1], p[:, 2]], 1)
    rho_ecef_exact = np.linalg.norm(rotated - r_rx_ecef, axis=1)
    rho_ecef_plain = np.linalg.norm(p - r_rx_ecef, axis=1)
    sagnac = OMEGA_E * (p[:, 0] * r_rx_ecef[:, 1] - p[:, 1] * r_rx_ecef[:, 0]) / C
    d_exact = np.max(np.abs(rho_ecef_exact - rho_inertial))
    d_first = np.max(np.abs(rho_ecef_plain + sagnac - rho_inertial))
    d_plain = np.max(np.abs(rho_ecef_plain - rho_inertial))
    print(f"ECEF vs J2000 range: rotated {d_exact * 1e3:.3f} mm, first-order Sagnac {d_first * 1e3:.2f} mm, "
          f"no correction {d_plain:.1f} m")
    assert d_exact < 1e-3, f"ECEF with Earth-rotation correction differs by {d_exact:.2e} m, bound 1 mm"
    assert d_first < 5e-3, f"ECEF with first-order Sagnac differs by {d_first:.2e} m, bound 5 mm"
    assert d_plain > 10.0, "without the correction the ECEF range must be tens of metres off"


def test_pseudorange_rate_is_the_derivative_of_the_pseudorange(setup):
    """rho_dot against a central difference of rho over the receive time, receiver on a two-body arc,
    clock bias b(t) = b0 + d t."""
    earth, source, t, prn, r = setup
    gm = 3.986004418e14
    v0 = np.cross(r, [0.0, 0.0, 1.0])
    v0 = 7560.0 * v0 / np.linalg.norm(v0, axis=1, keepdims=True)
    b0, d0 = 1234.5, -3.25
    h = 0.05

    def receiver(dt):
        a = -gm * r / np.linalg.norm(r, axis=1, keepdims=True) ** 3
        return r + v0 * dt + 0.5 * a * dt**2, v0 + a * dt

    def rho_at(dt):
        rr, vv = receiver(dt)
        sats = transmit_states_eci(source, earth, EPOCH, t + dt, prn, rr)
        return predict_pseudorange(rr, vv, b0 + d0 * dt, d0, sats)

    rho_p = rho_at(h)[0]
    rho_m = rho_at(-h)[0]
    _, rate, _ = rho_at(0.0)
    err = np.max(np.abs((rho_p - rho_m) / (2 * h) - rate))
    assert err < 1e-4, f"pseudorange rate vs finite difference: {err:.2e} m/s, bound 1e-4"


def test_line_of_sight_is_minus_the_position_jacobian(setup):
    earth, source, t, prn, r = setup
    sel = slice(0, 20)
    sats = transmit_states_eci(source, earth, EPOCH, t[sel], prn[sel], r[sel])
    _, _, los = predict_pseudorange(r[sel], np.zeros(3), 0.0, 0.0, sats)
    jac = np.empty_like(los)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = 10.0
        plus = predict_pseudorange(r[sel] + step, np.zeros(3), 0.0, 0.0,
                                   transmit_states_eci(source, earth, EPOCH, t[sel], prn[sel], r[sel] + step))[0]
        minus = predict_pseudorange(r[sel] - step, np.zeros(3), 0.0, 0.0,
                                    transmit_states_eci(source, earth, EPOCH, t[sel], prn[sel], r[sel] - step))[0]
        jac[:, axis] = (plus - minus) / 20.0
    err = np.max(np.abs(jac + los))
    assert err < 3e-5, f"d rho/d r_rx differs from -los by {err:.1e} (light-time factor ~1e-5), bound 3e-5"
    np.testing.assert_allclose(np.linalg.norm(los, axis=1), 1.0, rtol=1e-12)


def test_rate_velocity_jacobian_is_the_slope_of_the_rate(setup):
    """The rate is linear in the receiver velocity for fixed transmit states: steps of 100 m/s along each axis from
    an orbital velocity give the analytic d rate / d v to round-off, and its light-time and satellite-clock factor
    (1e-5 from -u) is resolved."""
    earth, source, t, prn, r = setup
    sel = slice(0, 40)
    sats = transmit_states_eci(source, earth, EPOCH, t[sel], prn[sel], r[sel])
    v = np.cross([0.0, 0.0, 1.0], r[sel]) / np.linalg.norm(r[sel], axis=1, keepdims=True) * 7.6e3
    _, rate, los = predict_pseudorange(r[sel], v, 0.0, 0.0, sats)
    h_v = pseudorange_rate_velocity_jacobian(los, sats)
    slope = np.empty_like(h_v)
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = 100.0
        slope[:, axis] = (predict_pseudorange(r[sel], v + step, 0.0, 0.0, sats)[1] - rate) / 100.0
    np.testing.assert_allclose(h_v, slope, rtol=0, atol=1e-10)
    assert np.max(np.abs(h_v + los)) > 1e-6  # the factor is there: -u alone is off by more than the tolerance


def test_ekf_sized_calls_are_fast(setup):
    """Report the cost of one estimator update (10 satellites): light time plus prediction."""
    earth, source, _, _, _ = setup
    r = np.array([6938e3, -17.032e3, 119.9e3])
    v = np.array([-132.0, -1066.0, 7506.5])
    prn = np.arange(1, 11)
    n_calls = 300
    start = time.perf_counter()
    for k in range(n_calls):
        sats = transmit_states_eci(source, earth, EPOCH, np.full(10, 10.0 + k), prn, r)
        predict_pseudorange(r, v, 0.0, 0.0, sats)
    per_call = (time.perf_counter() - start) / n_calls
    print(f"transmit_states_eci + predict_pseudorange, 10 satellites: {per_call * 1e3:.2f} ms per call "
          f"({per_call * 6000:.1f} s for 6000 updates)")
    assert per_call < 0.02, f"{per_call * 1e3:.1f} ms per 10-satellite call, bound 20 ms"
