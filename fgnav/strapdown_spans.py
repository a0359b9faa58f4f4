"""The strapdown over consecutive short spans of one IMU record (the EKF's epoch spans), with everything that
depends on the samples alone made once for many spans in a few array operations.

The scheme is :func:`fgnav.ins.propagate_short`'s (the module docstring of :mod:`fgnav.ins`): the attitude by
the rotation increments phi_j = h (w_j + w_j+1) / 2 + h^2 (w_j x w_j+1) / 12, the velocity and position sums as
the weights W (3, n) of :func:`fgnav.ins.block_weights` applied to the inertial accelerations, gravity at the
constant-acceleration first guess (one Picard pass). What changes from span to span is the start state
(r0, v0, q0) and the bias estimates (b_g, b_a); the terms are made at reference biases (c_g, c_a) and the
estimates enter through their offsets d_g = b_g - c_g, d_a = b_a - c_a to first order:

- relative attitudes dR_k = Exp(phi_0) ... Exp(phi_k-1) of the reference-corrected rates; the offset moves each
  phi_j by -h d_g, which moves the attitude to q0 (x) dq_k (x) Exp(theta_k) with theta_k = -dR_k^T G_k d_g,
  G_k = h sum_j<k dR_j J_l(phi_j) (J_l(phi) = I + [phi x] / 2 + ..., the left Jacobian of SO(3)), taken as the
  trapezoid h sum_j<k (dR_j + dR_j+1) / 2, which differs from it by [phi_j x]^2 / 12;
- rotated specific force R0 (f_k + [f_k x] G_k d_g - dR_k d_a) with f_k = dR_k (a_k - c_a), so each weighted
  sum W_i is R0 (F_i + B_i d_g - A_i d_a) with F_i = sum_k W_ik f_k, B_i = sum_k W_ik [f_k x] G_k,
  A_i = sum_k W_ik dR_k.

Neglected: terms of second order in the gyro offset, |theta_k|^2 / 2 in the attitude; the product of the two
offsets in the velocity, R0 dR_k (Exp(theta_k) - I) d_a, at most |d_g| T |d_a| T (the accelerometer offset
enters exactly otherwise); the trapezoid's |phi|^2 / 12 of theta (1e-11 of it at the orbit rate, 1e-7 at
0.1 rad/s); the offset's change of the coning term, relative (h / 12) |w_j+1 - w_j| of it. :class:`SpanCache`
makes the terms again at the current estimates whenever |d_g| T exceeds :data:`GYRO_OFFSET_RAD` or
|d_g| T |d_a| T exceeds :data:`CROSS_OFFSET_MS`, so the neglected terms stay below 5e-11 rad and 1e-10 m/s per
span.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from fgnav import attitude as att
from fgnav.ins import BlockEnd, GravityModel, InsState, block_weights, cross_rows

#: Largest |b_g - c_g| T (rad) over a span before its terms are made again at the current estimate.
GYRO_OFFSET_RAD = 1e-5
#: Largest |b_g - c_g| T |b_a - c_a| T (m/s) over a span before its terms are made again at the current estimate.
CROSS_OFFSET_MS = 1e-10
#: Most spans whose terms are made at once (about 50 kB per span of 100 samples while they are made).
CHUNK_SPANS = 512


@dataclass(frozen=True)
class SpanTerms:
    """The sample-only terms of S spans of n samples each (the module docstring): ``dq_mid``, ``dq_end`` (S,4)
    relative attitudes at the middle sample (n-1) // 2 and the last; ``h_mid``, ``h_end`` (S,3,3) with
    theta = -h d_g; ``force`` (S,3,3) rows F_i (i: the velocity change, the middle and the last position
    sums); ``bias_maps`` (S,3,3,6) [B_i, -A_i], the sums' maps from (d_g, d_a); ``weight_sums`` (3,) sum_k W_ik;
    ``gyro_mean``, ``accel_mean`` (S,3) of the reference-corrected samples."""

    dq_mid: np.ndarray
    dq_end: np.ndarray
    h_mid: np.ndarray
    h_end: np.ndarray
    force: np.ndarray
    bias_maps: np.ndarray
    weight_sums: np.ndarray
    gyro_mean: np.ndarray
    accel_mean: np.ndarray

    @functools.cached_property
    def _lists(self) -> tuple[list, ...]:
        return (self.force.tolist(), self.bias_maps.tolist(), self.weight_sums.tolist(), self.h_end.tolist(),
                self.h_mid.tolist(), self.dq_end.tolist(), self.dq_mid.tolist())

    def rows(self, i: int) -> SpanRows:
        """Span i's terms as lists of floats (the whole chunk's converted once)."""
        force, bias_maps, weight_sums, h_end, h_mid, dq_end, dq_mid = self._lists
        return SpanRows(force[i], bias_maps[i], weight_sums, h_end[i], h_mid[i], dq_end[i], dq_mid[i])


class SpanRows(NamedTuple):
    """One span's terms of :class:`SpanTerms` as lists of floats (``weight_sums`` shared by the spans)."""

    force: list
    bias_maps: list
    weight_sums: list
    h_end: list
    h_mid: list
    dq_end: list
    dq_mid: list


def _increments(gyro: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation increments phi (S, n-1, 3) of the samples (S, n, 3) and their quaternions Exp(phi) (the series
    cos(a/2) = 1 - a^2/8 + a^4/384, sin(a/2)/a = 1/2 - a^2/48 below 1e-4 rad, to rounding there)."""
    w0, w1 = gyro[:, :-1], gyro[:, 1:]
    phi = 0.5 * dt * (w0 + w1) + (dt * dt / 12.0) * cross_rows(w0, w1)
    angle2 = np.einsum("...i,...i->...", phi, phi)
    dq = np.empty((*phi.shape[:-1], 4))
    dq[..., 0] = 1.0 - angle2 * (0.125 - angle2 / 384.0)
    dq[..., 1:] = (0.5 - angle2 / 48.0)[..., None] * phi
    large = angle2 >= 1e-8
    if large.any():
        angle = np.sqrt(angle2[large])
        dq[large, 0] = np.cos(0.5 * angle)
        dq[large, 1:] = (np.sin(0.5 * angle) / angle)[:, None] * phi[large]
    return phi, dq


def _relative_attitudes(dq: np.ndarray) -> np.ndarray:
    """dq_k (S, n, 4) = dq_0 (x) ... (x) dq_k-1 (dq_0 the identity), normalised: the Hamilton products sample
    after sample, all spans at once (components in separate rows)."""
    s, m = dq.shape[:2]
    bw, bx, by, bz = np.moveaxis(dq, -1, 0).transpose(0, 2, 1)  # (m, S) each
    out = np.empty((4, m + 1, s))
    out[:, 0] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    w, x, y, z = out
    for j in range(m):
        aw, ax, ay, az, cw, cx, cy, cz = w[j], x[j], y[j], z[j], bw[j], bx[j], by[j], bz[j]
        w[j + 1] = aw * cw - ax * cx - ay * cy - az * cz
        x[j + 1] = aw * cx + ax * cw + ay * cz - az * cy
        y[j + 1] = aw * cy - ax * cz + ay * cw + az * cx
        z[j + 1] = aw * cz + ax * cy - ay * cx + az * cw
    out = out.transpose(2, 1, 0)
    return out / np.sqrt(np.einsum("...i,...i->...", out, out))[..., None]


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def span_terms(gyro: np.ndarray, accel: np.ndarray, starts: np.ndarray, n: int, dt: float,
               gyro_ref: np.ndarray, accel_ref: np.ndarray) -> SpanTerms:
    """The terms of the spans of ``n`` samples beginning at the samples ``starts`` (S,) of ``gyro``, ``accel``
    (N,3), at the reference biases ``gyro_ref``, ``accel_ref`` (3,) (the module docstring). G_k's sum
    h dR_j J_l(phi_j) is the trapezoid h (dR_j + dR_j+1) / 2 (dR_j+1 = dR_j Exp(phi_j), equal to first order)."""
    count = len(starts)
    rows = np.asarray(starts, np.intp)[:, None] + np.arange(n)
    w = gyro[rows] - gyro_ref
    a = accel[rows] - accel_ref
    _, dq = _increments(w, dt)
    q_rel = _relative_attitudes(dq)
    rot = att.quat_to_rotmat(q_rel)  # (S, n, 3, 3)
    f = np.einsum("skij,skj->ski", rot, a)
    g = np.zeros_like(rot)
    np.cumsum((0.5 * dt) * (rot[:, :-1] + rot[:, 1:]), axis=1, out=g[:, 1:])
    _, weights = block_weights(n, dt)
    m = (n - 1) // 2
    # B_i[a, c] = sum_k W_ik eps_abd f_k[b] G_k[d, c]: the weighted sums of f_k[b] G_k[d, c] first.
    fg = (f[:, :, :, None] * g.reshape(count, n, 1, 9)).reshape(count, n, 27)
    fg_sums = np.einsum("ik,skp->sip", weights, fg).reshape(count, 3, 3, 3, 3)
    return SpanTerms(
        dq_mid=q_rel[:, m], dq_end=q_rel[:, -1],
        h_mid=np.swapaxes(rot[:, m], -1, -2) @ g[:, m], h_end=np.swapaxes(rot[:, -1], -1, -2) @ g[:, -1],
        force=np.einsum("ik,skj->sij", weights, f),
        bias_maps=np.concatenate((np.einsum("abd,sibdc->siac", _LEVI_CIVITA, fg_sums),
                                  -np.einsum("ik,skp->sip", weights, rot.reshape(count, n, 9)).reshape(count, 3, 3, 3)),
                                 axis=-1),
        weight_sums=np.add.reduce(weights, axis=1),
        gyro_mean=w.mean(axis=1), accel_mean=a.mean(axis=1))


#: Gravity nodes per span: Chebyshev-Lobatto points of the span, the sums W g(r_k) taken through the degree-4
#: polynomial interpolating gravity there. Along a 1 s arc g changes on the scale |v| / |r| ~ 1e-3 /s, so the
#: interpolation error (~ |g| (|v| T / |r|)^5 / 1920) is below 1e-17 m/s^2.
GRAVITY_NODES = 5


@functools.lru_cache(maxsize=8)
def _gravity_nodes(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """For spans of n samples (read only): the first-guess rows [1, t_j, t_j^2 / 2] (nodes, 3) at the nodes t_j
    and the maps (3, nodes) from gravity at the nodes to the weighted sums W g(r_k) (:func:`block_weights`)."""
    span = (n - 1) * dt
    t_nodes = 0.5 * span * (1.0 - np.cos(np.pi * np.arange(GRAVITY_NODES) / (GRAVITY_NODES - 1)))
    t_samples = dt * np.arange(n)
    lagrange = np.ones((n, GRAVITY_NODES))
    for j in range(GRAVITY_NODES):
        for m in range(GRAVITY_NODES):
            if m != j:
                lagrange[:, j] *= (t_samples - t_nodes[m]) / (t_nodes[j] - t_nodes[m])
    _, weights = block_weights(n, dt)
    guess = np.stack([np.ones(GRAVITY_NODES), t_nodes, 0.5 * t_nodes * t_nodes], axis=1)
    maps = weights @ lagrange
    guess.flags.writeable = maps.flags.writeable = False
    return guess, maps


@functools.lru_cache(maxsize=8)
def _gravity_node_lists(n: int, dt: float) -> tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]:
    """:func:`_gravity_nodes` as floats: the node times t_j and the maps' rows."""
    guess, maps = _gravity_nodes(n, dt)
    return tuple(guess[:, 1].tolist()), tuple(tuple(row) for row in maps.tolist())


def _turned(q0: list[float], dq: list[float], theta: list[float]) -> np.ndarray:
    """q0 (x) dq (x) Exp(theta), normalised."""
    aw, ax, ay, az = q0
    bw, bx, by, bz = dq
    return att.quat_times_exp_one((aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                                   aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw), theta)


def _rotation_rows(q: list[float]) -> tuple[tuple[float, float, float], ...]:
    """R(q) of a unit quaternion [w, x, y, z] as three rows of floats (normalised first)."""
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def propagate_span(terms: SpanTerms, i: int, state: InsState, gyro_offset: np.ndarray, accel_offset: np.ndarray,
                   n: int, dt: float, gravity: GravityModel, extra_accel_eci: np.ndarray | None = None) -> BlockEnd:
    """Span ``i`` of ``terms`` (n samples) from ``state`` with the bias offsets d_g, d_a from the terms'
    references: :func:`fgnav.ins.propagate_short` of the bias-corrected samples to first order in the offsets
    (the module docstring), gravity through :data:`GRAVITY_NODES` nodes (each by the model's one-point call).
    ``extra_accel_eci`` (m/s^2, J2000) is added to the rotated specific force. The few dozen products of a span
    are done in scalar arithmetic on the terms' rows as lists (a dozen small array calls cost more)."""
    t_nodes, maps = _gravity_node_lists(n, dt)
    rows = terms.rows(i)
    r0, v0, q0 = state.r_eci.tolist(), state.v_eci.tolist(), np.asarray(state.q_ib, float).tolist()
    o0, o1, o2, o3, o4, o5 = gyro_offset.tolist() + accel_offset.tolist()
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _rotation_rows(q0)
    g0 = np.asarray(gravity.accel(state.r_eci), float).reshape(3).tolist()
    # gravity at the nodes of the first guess r0 + v0 t + g0 t^2 / 2 (the first node is r0 itself)
    g_nodes = [g0] + [np.asarray(gravity.accel(np.array([r0[c] + t * (v0[c] + 0.5 * t * g0[c]) for c in range(3)])),
                                 float).reshape(3).tolist() for t in t_nodes[1:]]
    gx, gy, gz = zip(*g_nodes, strict=True)
    extra = (0.0, 0.0, 0.0) if extra_accel_eci is None else np.asarray(extra_accel_eci, float).tolist()
    sums = []
    for f_row, m_row, map_row, w_sum in zip(rows.force, rows.bias_maps, maps, rows.weight_sums, strict=True):
        # the body-frame sum F_i + [B_i, -A_i] (d_g, d_a), rotated into J2000 by R(q0), plus gravity and extra
        bx, by, bz = (f + c[0] * o0 + c[1] * o1 + c[2] * o2 + c[3] * o3 + c[4] * o4 + c[5] * o5
                      for f, c in zip(f_row, m_row, strict=True))
        m0, m1, m2, m3, m4 = map_row
        sums.append([a00 * bx + a01 * by + a02 * bz
                     + (m0 * gx[0] + m1 * gx[1] + m2 * gx[2] + m3 * gx[3] + m4 * gx[4]) + w_sum * extra[0],
                     a10 * bx + a11 * by + a12 * bz
                     + (m0 * gy[0] + m1 * gy[1] + m2 * gy[2] + m3 * gy[3] + m4 * gy[4]) + w_sum * extra[1],
                     a20 * bx + a21 * by + a22 * bz
                     + (m0 * gz[0] + m1 * gz[1] + m2 * gz[2] + m3 * gz[3] + m4 * gz[4]) + w_sum * extra[2]])
    dv, dr_mid, dr_end = sums
    m = (n - 1) // 2
    span_end, span_mid = (n - 1) * dt, m * dt
    theta_end = [-(h[0] * o0 + h[1] * o1 + h[2] * o2) for h in rows.h_end]
    theta_mid = [-(h[0] * o0 + h[1] * o1 + h[2] * o2) for h in rows.h_mid]
    end = InsState(np.array([r0[c] + v0[c] * span_end + dr_end[c] for c in range(3)]),
                   np.array([v0[c] + dv[c] for c in range(3)]), _turned(q0, rows.dq_end, theta_end))
    return BlockEnd(end, np.array([r0[c] + v0[c] * span_mid + dr_mid[c] for c in range(3)]),
                    _turned(q0, rows.dq_mid, theta_mid))


class SpanCache:
    """The terms of the spans between consecutive ``epochs`` (sample indices, sorted) of one IMU record, made a
    chunk of spans at a time at the bias estimates of the chunk's first span (spans grouped by length), and made
    again from a span on whenever the estimates have moved from the references by more than
    :data:`GYRO_OFFSET_RAD` / :data:`CROSS_OFFSET_MS` over it. A chunk is twice as long as the spans the
    previous one served (from 16 up to :data:`CHUNK_SPANS`), so estimates that move fast at first (a filter
    converging) are not followed by long chunks made for nothing."""

    def __init__(self, gyro: np.ndarray, accel: np.ndarray, dt: float, epochs: np.ndarray):
        self.gyro, self.accel, self.dt = gyro, accel, dt
        self.epochs = np.asarray(epochs, np.int64)
        self._epoch_list = self.epochs.tolist()
        self._next = 0
        self._first = self._stop = 0  # spans [first, stop) made
        self._refs = (np.zeros(3), np.zeros(3))
        self._where: list[tuple[SpanTerms, int]] = []
        self._chunk = 16
        self.builds = 0
        self.spans_made = 0

    def span(self, k0: int, k: int, gyro_bias: np.ndarray, accel_bias: np.ndarray
             ) -> tuple[SpanTerms, int, np.ndarray, np.ndarray] | None:
        """(terms, row, d_g, d_a) of the span from sample ``k0`` to ``k``; None when it is not a span between
        consecutive epochs."""
        epochs = self._epoch_list
        s = self._next  # the spans come in order: the one after the last asked for
        if not (s + 1 < len(epochs) and epochs[s] == k0):
            s = int(np.searchsorted(self.epochs, k0))
        if s + 1 >= len(epochs) or epochs[s] != k0 or epochs[s + 1] != k:
            return None
        self._next = s + 1
        span_s = (k - k0) * self.dt
        if self._first <= s < self._stop:
            d_g, d_a = gyro_bias - self._refs[0], accel_bias - self._refs[1]
            turn = math.sqrt(d_g @ d_g) * span_s
            if turn <= GYRO_OFFSET_RAD and turn * math.sqrt(d_a @ d_a) * span_s <= CROSS_OFFSET_MS:
                terms, row = self._where[s - self._first]
                return terms, row, d_g, d_a
            self._chunk = max(16, 2 * (s - self._first))
        elif self._stop > self._first:
            self._chunk = 2 * self._chunk
        self._build(s, np.array(gyro_bias, float), np.array(accel_bias, float))
        terms, row = self._where[0]
        return terms, row, np.zeros(3), np.zeros(3)

    def _build(self, s: int, gyro_ref: np.ndarray, accel_ref: np.ndarray) -> None:
        self._chunk = min(self._chunk, CHUNK_SPANS)
        stop = min(s + self._chunk, len(self.epochs) - 1)
        starts, ends = self.epochs[s:stop], self.epochs[s + 1:stop + 1]
        lengths = ends - starts + 1
        where: list[tuple[SpanTerms, int] | None] = [None] * (stop - s)
        for n in np.unique(lengths).tolist():
            members = np.flatnonzero(lengths == n)
            terms = span_terms(self.gyro, self.accel, starts[members], n, self.dt, gyro_ref, accel_ref)
            for row, j in enumerate(members.tolist()):
                where[j] = (terms, row)
        self._first, self._stop, self._refs, self._where = s, stop, (gyro_ref, accel_ref), where
        self.builds += 1
        self.spans_made += stop - s
