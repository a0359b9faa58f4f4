"""The strapdown over many spans with their sample terms made ahead (fgnav.strapdown_spans) against the span's own
mechanization (fgnav.ins.propagate_short) of the bias-corrected samples."""

import numpy as np
import pytest

from fgnav import attitude as att
from fgnav import ins
from fgnav import strapdown_spans as spans

GM = 3.986004418e14
RE = 6378137.0
J2 = 1.08262668e-3
DT = 0.01
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])
V0 = np.array([-132.0, -1066.0, 7506.5])
Q0 = np.array([0.9, 0.1, -0.3, 0.3]) / np.linalg.norm([0.9, 0.1, -0.3, 0.3])
EXTRA = np.array([2e-6, -1e-6, 3e-6])


class PointMassJ2:
    """Point mass plus J2 about the z axis, written here independently of fgnav.gravity."""

    def accel(self, r):
        r = np.atleast_2d(r)
        x, y, z = r.T
        rn2 = np.sum(r * r, axis=1)
        k = 1.5 * J2 * (RE * RE / rn2)
        zz = 5 * z * z / rn2
        f = -GM / rn2**1.5
        return np.stack([f * x * (1 + k * (1 - zz)), f * y * (1 + k * (1 - zz)), f * z * (1 + k * (3 - zz))], axis=1)


def _samples(n_samples: int, rate_scale: float, thrust: float, seed: int = 3):
    """A coning body rate (rate_scale times 2e-3 rad/s, with 30 mHz terms) and a specific force of ``thrust``
    m/s^2 plus 1e-3 m/s^2 of noise."""
    rng = np.random.default_rng(seed)
    t = DT * np.arange(n_samples)
    gyro = rate_scale * (np.array([1e-3, -4e-4, 2e-3]) + 1e-3 * np.sin(2 * np.pi * 0.03 * t[:, None] + [0, 1, 2]))
    gyro += 1e-5 * rng.standard_normal((n_samples, 3))
    accel = thrust * np.array([0.6, -0.2, 0.77]) + 1e-3 * rng.standard_normal((n_samples, 3))
    return gyro, accel


def _angle(q_a, q_b):
    return float(np.linalg.norm(att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(q_a), q_b))))


def _differences(exact: ins.BlockEnd, fast: ins.BlockEnd) -> dict[str, float]:
    return {"r_end": float(np.linalg.norm(exact.end.r_eci - fast.end.r_eci)),
            "v_end": float(np.linalg.norm(exact.end.v_eci - fast.end.v_eci)),
            "r_mid": float(np.linalg.norm(exact.r_mid - fast.r_mid)),
            "q_end": _angle(exact.end.q_ib, fast.end.q_ib), "q_mid": _angle(exact.q_mid, fast.q_mid)}


def _both(gyro, accel, k0, k, gyro_ref, accel_ref, bg, ba, state):
    n = k - k0 + 1
    terms = spans.span_terms(gyro, accel, np.array([k0]), n, DT, gyro_ref, accel_ref)
    grav = PointMassJ2()
    exact = ins.propagate_short(state, gyro[k0:k + 1] - bg, accel[k0:k + 1] - ba, DT, grav, EXTRA)
    fast = spans.propagate_span(terms, 0, state, bg - gyro_ref, ba - accel_ref, n, DT, grav, EXTRA)
    return exact, fast


@pytest.mark.parametrize(("rate_scale", "thrust", "n"), [(1.0, 0.0, 101), (50.0, 1.0, 101), (1.0, 0.5, 37),
                                                         (50.0, 0.0, 2)])
def test_span_at_its_reference_biases_is_the_span_mechanization(rate_scale, thrust, n):
    """At the reference biases the made-ahead terms give propagate_short's end and middle states to rounding
    (gravity through the interpolation nodes instead of at every sample), for slow and fast rotation (increments
    above the series threshold), with thrust, for long, odd and two-sample spans."""
    gyro, accel = _samples(400, rate_scale, thrust)
    bg, ba = np.array([2e-6, -1e-6, 3e-6]), np.array([1e-4, -2e-4, 5e-5])
    exact, fast = _both(gyro, accel, 150, 150 + n - 1, bg, ba, bg, ba, ins.InsState(R0, V0, Q0))
    d = _differences(exact, fast)
    assert d["r_end"] < 1e-8 and d["r_mid"] < 1e-8, d  # m (positions of 7e6 m)
    assert d["v_end"] < 1e-11, d  # m/s
    assert d["q_end"] < 1e-14 and d["q_mid"] < 1e-14, d  # rad


@pytest.mark.parametrize(("rate_scale", "thrust"), [(0.0, 0.0), (1.0, 1.0), (50.0, 1.0)])
def test_bias_offsets_enter_to_first_order(rate_scale, thrust):
    """Away from the references, the velocity's error against the exact mechanization falls as the square of the
    offsets (halving both quarters it: the gyro x accelerometer offset term), and at the cache's largest
    offsets the errors stay within the bounds the module states (5e-11 rad, 1e-10 m/s); without the offsets'
    terms the attitude would be off by the gyro offset over the span itself (1e-5 rad)."""
    gyro, accel = _samples(200, rate_scale, thrust)
    gyro_ref, accel_ref = np.array([1e-6, 2e-6, -1e-6]), np.array([1e-4, 0.0, 2e-4])
    direction_g = np.array([0.6, -0.48, 0.64])
    direction_a = np.array([0.0, 0.8, -0.6])
    state = ins.InsState(R0, V0, Q0)
    span_s = 100 * DT
    errors = []
    for scale in (1.0, 0.5):
        d_g = scale * spans.GYRO_OFFSET_RAD / span_s * direction_g
        d_a = scale * spans.CROSS_OFFSET_MS / spans.GYRO_OFFSET_RAD / span_s * direction_a
        exact, fast = _both(gyro, accel, 40, 140, gyro_ref, accel_ref, gyro_ref + d_g, accel_ref + d_a, state)
        errors.append(_differences(exact, fast))
        if scale == 1.0:
            terms = spans.span_terms(gyro, accel, np.array([40]), 101, DT, gyro_ref, accel_ref)
            unshifted = spans.propagate_span(terms, 0, state, np.zeros(3), np.zeros(3), 101, DT, PointMassJ2(), EXTRA)
            assert _angle(unshifted.end.q_ib, exact.end.q_ib) > 0.5 * spans.GYRO_OFFSET_RAD
    at_limit, half = errors
    assert at_limit["q_end"] < 5e-11 and at_limit["q_mid"] < 5e-11, at_limit
    assert at_limit["v_end"] < 1e-10, at_limit
    assert 3.0 < at_limit["v_end"] / half["v_end"] < 5.0, (at_limit["v_end"], half["v_end"])


def test_cache_groups_lengths_and_remakes_terms_when_the_biases_move():
    """Spans of several lengths between consecutive epochs come from one cache; a span that is not between
    consecutive epochs is refused; a large accelerometer offset alone is taken as it is (it enters exactly), and
    estimates moved beyond the gyro bound or the bound on the two offsets' product remake the terms from that
    span, at the new estimates (offsets zero); every span still equals its own mechanization."""
    gyro, accel = _samples(1200, 1.0, 0.2)
    epochs = np.array([0, 100, 137, 237, 300, 400, 401, 500, 1100])
    cache = spans.SpanCache(gyro, accel, DT, epochs)
    assert cache.span(100, 237, np.zeros(3), np.zeros(3)) is None
    assert cache.span(5, 100, np.zeros(3), np.zeros(3)) is None
    grav = PointMassJ2()
    bg, ba = np.array([1e-6, 0.0, -2e-6]), np.zeros(3)
    state = ins.InsState(R0, V0, Q0)
    for j, (k0, k) in enumerate(zip(epochs[:-1].tolist(), epochs[1:].tolist(), strict=True)):
        if j == 2:
            ba = ba + np.array([2e-3, 0.0, -1e-3])  # 2.2e-3 m/s over a 1 s span, no gyro offset
        if j == 4:
            bg = bg + np.array([0.0, 2.0 * spans.GYRO_OFFSET_RAD, 0.0])  # 2e-5 rad over a 1 s span
        if j == 6:
            bg = bg + np.array([1e-6, 0.0, 0.0])  # 1e-6 rad over the 0.99 s span, no accelerometer offset
        if j == 7:
            ba = ba + np.array([0.0, 1e-4, 0.0])  # over the 6 s span: 6e-6 rad times 6e-4 m/s
        builds = cache.builds
        terms, row, d_g, d_a = cache.span(k0, k, bg, ba)
        if j in (0, 4, 7):
            assert cache.builds == builds + 1 and not d_g.any() and not d_a.any()
        else:
            assert cache.builds == builds
        fast = spans.propagate_span(terms, row, state, d_g, d_a, k - k0 + 1, DT, grav, EXTRA)
        exact = ins.propagate_short(state, gyro[k0:k + 1] - bg, accel[k0:k + 1] - ba, DT, grav, EXTRA)
        d = _differences(exact, fast)
        assert d["q_end"] < 1e-12 and d["v_end"] < 1e-10 and d["r_end"] < 1e-8, (k0, k, d)
        state = exact.end
