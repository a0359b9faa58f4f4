"""Phase wind-up against analytic cases (Wu et al. 1993)."""

import numpy as np

from fgnav.gnss.corrections import F_L1, F_L2, LAMBDA_L1, LAMBDA_L2, iono_free_coefficients
from fgnav.gnss.windup import IONO_FREE_WINDUP_M_PER_CYCLE, unwrap_along_arcs, windup_fraction


def _receiver_turned(theta: np.ndarray) -> np.ndarray:
    """Receiver axes looking down (-z) at a transmitter below it, turned by theta about its boresight."""
    x = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    b = np.broadcast_to([0.0, 0.0, -1.0], x.shape)
    return np.stack([x, np.cross(b, x), b], axis=2)


def test_turning_the_receiver_about_the_line_of_sight_winds_the_phase_by_the_angle():
    theta = np.radians(np.arange(-170.0, 171.0, 10.0))
    k = np.tile([0.0, 0.0, 1.0], (theta.size, 1))
    tx = np.tile(np.eye(3), (theta.size, 1, 1))
    np.testing.assert_allclose(windup_fraction(k, tx, _receiver_turned(theta)), theta / (2 * np.pi), atol=1e-12)


def test_turning_the_transmitter_the_same_way_as_seen_along_the_line_of_sight_cancels():
    # Both antennas turned by the same angle about the line of sight k: the receiver's dipole and the
    # transmitter's turn together, so the wind-up (their relative angle) stays zero.
    theta = np.radians(np.linspace(-150.0, 150.0, 13))
    k = np.tile([0.0, 0.0, 1.0], (theta.size, 1))
    c, s = np.cos(theta), np.sin(theta)
    rot = np.zeros((theta.size, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    tx = rot @ np.eye(3)
    rx = _receiver_turned(np.zeros_like(theta))
    w_tx = windup_fraction(k, tx, rx)
    w_rx = windup_fraction(k, np.tile(np.eye(3), (theta.size, 1, 1)), _receiver_turned(theta))
    np.testing.assert_allclose(w_tx, -w_rx, atol=1e-12)


def test_unwrapping_follows_several_turns_within_an_arc_and_restarts_per_arc():
    theta = np.radians(np.arange(0.0, 3 * 360.0, 25.0))
    k = np.tile([0.0, 0.0, 1.0], (theta.size, 1))
    frac = windup_fraction(k, np.tile(np.eye(3), (theta.size, 1, 1)), _receiver_turned(theta))
    t = np.arange(theta.size, dtype=float)
    arc = np.where(t < 20, 0, 1)
    w = unwrap_along_arcs(frac, arc, t)
    np.testing.assert_allclose(w[:20], theta[:20] / (2 * np.pi), atol=1e-12)
    # the second arc starts at its own fraction and follows the turns from there
    np.testing.assert_allclose(w[20:] - w[20], (theta[20:] - theta[20]) / (2 * np.pi), atol=1e-12)
    assert abs(w[20]) <= 0.5
    arc[5] = -1
    assert np.isnan(unwrap_along_arcs(frac, arc, t)[5])


def test_iono_free_windup_per_cycle_is_c_over_f1_plus_f2():
    a, b = iono_free_coefficients()
    assert np.isclose(a * LAMBDA_L1 + b * LAMBDA_L2, IONO_FREE_WINDUP_M_PER_CYCLE, rtol=1e-12)
    assert np.isclose(IONO_FREE_WINDUP_M_PER_CYCLE, 299792458.0 / (F_L1 + F_L2), rtol=1e-12)
    assert 0.1069 < IONO_FREE_WINDUP_M_PER_CYCLE < 0.1071
