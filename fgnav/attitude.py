"""Quaternion helpers and truth attitude profiles (LVLH hold with offset, eigen-axis slews).

Conventions (DESIGN.md): quaternions are ``[w, x, y, z]``, Hamilton product, unit norm; ``q_ib`` rotates
body vectors into J2000, v_J2000 = R(q_ib) v_body. Attitude errors are right (body-frame) perturbations,
R_true = R_est Exp(dtheta). All helpers are vectorised over leading axes: quaternions (..., 4),
rotation vectors (..., 3), matrices (..., 3, 3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fgnav.errors import FgnavInputError
from fgnav.frames import rot_j2000_to_lvlh

_SMALL_ANGLE = 1e-4  # below this (rad), series expansions replace sin(x)/x


def quat_normalize(q: ArrayLike) -> np.ndarray:
    """Unit quaternion(s) q / |q|."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_conjugate(q: ArrayLike) -> np.ndarray:
    """Conjugate [w, -x, -y, -z] (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(p: ArrayLike, q: ArrayLike) -> np.ndarray:
    """Hamilton product p (x) q; R(p (x) q) = R(p) R(q)."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_multiply_one(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p (x) q of two quaternions (4,): :func:`quat_multiply` in scalar arithmetic (the same
    result, without the overhead of array operations on four numbers)."""
    pw, px, py, pz = p.tolist()
    qw, qx, qy, qz = q.tolist()
    return np.array((pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw))


def quat_to_rotmat_one(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) of one quaternion (4,), normalised first: :func:`quat_to_rotmat` in scalar
    arithmetic (equal to rounding)."""
    w, x, y, z = q.tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.array(((1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)),
                     (2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)),
                     (2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy))))


def quat_from_rotvec_one(phi: np.ndarray) -> np.ndarray:
    """Exp map of one rotation vector (3,): :func:`quat_from_rotvec` in scalar arithmetic (equal to rounding)."""
    x, y, z = phi.tolist()
    angle = math.sqrt(x * x + y * y + z * z)
    half = 0.5 * angle
    scale = 0.5 - angle * angle / 48.0 if angle < _SMALL_ANGLE else math.sin(half) / angle
    return np.array((math.cos(half), scale * x, scale * y, scale * z))


def quat_times_exp_one(q, phi) -> np.ndarray:
    """q (x) Exp(phi), normalised, for one quaternion (4,) and rotation vector (3,) (arrays or sequences of floats):
    :func:`quat_multiply_one` of :func:`quat_from_rotvec_one` in one pass of scalar arithmetic (equal to rounding)."""
    aw, ax, ay, az = q.tolist() if isinstance(q, np.ndarray) else q
    x, y, z = phi.tolist() if isinstance(phi, np.ndarray) else phi
    angle = math.sqrt(x * x + y * y + z * z)
    half = 0.5 * angle
    scale = 0.5 - angle * angle / 48.0 if angle < _SMALL_ANGLE else math.sin(half) / angle
    bw, bx, by, bz = math.cos(half), scale * x, scale * y, scale * z
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array((w / norm, x / norm, y / norm, z / norm))


def quat_to_rotmat(q: ArrayLike) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s): v' = R v = q (x) [0, v] (x) q*."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    out = np.empty((*np.shape(w), 3, 3))
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    out[..., 0, 0] = 1 - 2 * (yy + zz)
    out[..., 0, 1] = 2 * (xy - wz)
    out[..., 0, 2] = 2 * (xz + wy)
    out[..., 1, 0] = 2 * (xy + wz)
    out[..., 1, 1] = 1 - 2 * (xx + zz)
    out[..., 1, 2] = 2 * (yz - wx)
    out[..., 2, 0] = 2 * (xz - wy)
    out[..., 2, 1] = 2 * (yz + wx)
    out[..., 2, 2] = 1 - 2 * (xx + yy)
    return out


def rotmat_to_quat(r: ArrayLike) -> np.ndarray:
    """Unit quaternion(s) (..., 4) with w >= 0 of rotation matrices (Shepperd's method, well conditioned).

    Of 4w^2, 4x^2, 4y^2, 4z^2 (1 + trace, 1 + 2 r_ii - trace) the largest fixes the division-free form.
    """
    r = np.asarray(r, dtype=np.float64)
    r00, r01, r02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    r10, r11, r12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    r20, r21, r22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    trace = r00 + r11 + r22
    cand = np.stack([1 + trace, 1 + 2 * r00 - trace, 1 + 2 * r11 - trace, 1 + 2 * r22 - trace], axis=-1)
    best = np.argmax(cand, axis=-1)
    s32, s13, s21 = r21 - r12, r02 - r20, r10 - r01
    a12, a13, a23 = r01 + r10, r02 + r20, r12 + r21
    b0, b1, b2 = best == 0, best == 1, best == 2

    def pick(f0, f1, f2, f3):
        return np.where(b0, f0, np.where(b1, f1, np.where(b2, f2, f3)))

    out = np.stack(
        [
            pick(cand[..., 0], s32, s13, s21),
            pick(s32, cand[..., 1], a12, a13),
            pick(s13, a12, cand[..., 2], a23),
            pick(s21, a13, a23, cand[..., 3]),
        ],
        axis=-1,
    )
    out = quat_normalize(out)
    return np.where(out[..., :1] < 0, -out, out)


def quat_from_rotvec(phi: ArrayLike) -> np.ndarray:
    """Exp map: unit quaternion of rotation vector(s) phi (rad), [cos(|phi|/2), sin(|phi|/2) phi/|phi|]."""
    phi = np.asarray(phi, dtype=np.float64)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    small = angle < _SMALL_ANGLE
    # sin(a/2)/a with its Taylor series near 0
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half), scale * phi], axis=-1)


def quat_to_rotvec(q: ArrayLike) -> np.ndarray:
    """Log map: rotation vector(s) (rad, |phi| <= pi) of unit quaternion(s); q and -q give the same."""
    q = quat_normalize(q)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., :1], -1.0, 1.0)
    v = q[..., 1:]
    vnorm = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vnorm, w)
    small = vnorm < 0.5 * _SMALL_ANGLE
    scale = np.where(small, 2.0 / w * (1.0 - vnorm**2 / (3.0 * w * w)), angle / np.where(small, 1.0, vnorm))
    return scale * v


def quat_to_rotvec_one(q: np.ndarray) -> np.ndarray:
    """Log map of one quaternion (4,): :func:`quat_to_rotvec` in scalar arithmetic (equal to rounding; NaN
    for a zero or non-finite quaternion)."""
    w, x, y, z = q.tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if not 0.0 < norm < math.inf:
        return np.full(3, np.nan)
    w, x, y, z = (w / norm, x / norm, y / norm, z / norm) if w >= 0 else (-w / norm, -x / norm, -y / norm, -z / norm)
    w = min(w, 1.0)
    vnorm = math.sqrt(x * x + y * y + z * z)
    if vnorm < 0.5 * _SMALL_ANGLE:
        scale = 2.0 / w * (1.0 - vnorm**2 / (3.0 * w * w))
    else:
        scale = 2.0 * math.atan2(vnorm, w) / vnorm
    return np.array((scale * x, scale * y, scale * z))


def rotmat_from_rotvec(phi: ArrayLike) -> np.ndarray:
    """Rotation matrix Exp([phi]x) (..., 3, 3)."""
    return quat_to_rotmat(quat_from_rotvec(phi))


def rotmat_to_rotvec(r: ArrayLike) -> np.ndarray:
    """Rotation vector Log(R) (..., 3)."""
    return quat_to_rotvec(rotmat_to_quat(r))


def quat_rotate(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """R(q) v for vectors (..., 3)."""
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q), np.asarray(v, dtype=np.float64))


def euler_rpy_to_rotmat(rpy: ArrayLike) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (active rotations) from ``rpy = [roll, pitch, yaw]`` (rad), (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
            np.stack([-sp, cp * sr, cp * cr], axis=-1),
        ],
        axis=-2,
    )


def attitude_error_body(q_true: ArrayLike, q_est: ArrayLike) -> np.ndarray:
    """Body-frame attitude error dtheta (..., 3) rad with R_true = R_est Exp(dtheta): Log(q_est* (x) q_true).

    Components are roll/pitch/yaw errors about body x/y/z.
    """
    return quat_to_rotvec(quat_multiply(quat_conjugate(q_est), q_true))


def quat_sign_continuous(q: ArrayLike) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions have a positive dot product (same rotations)."""
    q = np.array(q, dtype=np.float64)
    if q.shape[0] > 1:
        flips = np.sum(q[1:] * q[:-1], axis=-1) < 0
        sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
        q *= sign[:, None]
    return q


@dataclass(frozen=True)
class Slew:
    """Eigen-axis slew of the body relative to its LVLH offset.

    Starting at ``t_start`` (s) and lasting ``duration_s``, the body turns about a body-fixed axis by the
    rotation ``euler_rpy_to_rotmat(delta_rpy_rad)`` (applied on the body side: R_lb <- R_lb R(delta)).
    The angle follows s(tau) = tau - sin(2 pi tau) / (2 pi), tau = (t - t_start) / duration: rate
    (1 - cos 2 pi tau) / duration, zero with zero angular acceleration at both ends.
    """

    t_start: float
    duration_s: float
    delta_rpy_rad: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.t_start) and self.duration_s > 0):
            raise FgnavInputError(
                f"attitude.Slew: need finite t_start and duration_s > 0, got {self.t_start}, {self.duration_s}"
            )
        if np.shape(self.delta_rpy_rad) != (3,):
            raise FgnavInputError(f"attitude.Slew: delta_rpy_rad must have 3 values, got {self.delta_rpy_rad!r}")

    def progress(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fraction of the slew angle done, s(t) in [0, 1], and its rate ds/dt (1/s)."""
        tau = np.clip((t - self.t_start) / self.duration_s, 0.0, 1.0)
        s = tau - np.sin(2 * np.pi * tau) / (2 * np.pi)
        s_dot = (1.0 - np.cos(2 * np.pi * tau)) / self.duration_s
        return s, s_dot


def lvlh_rate(r_eci: ArrayLike, v_eci: ArrayLike, a_eci: ArrayLike) -> np.ndarray:
    """Angular velocity (N,3) rad/s of the LVLH frame w.r.t. J2000, in LVLH axes.

    With h = r x v, a_h = a . h/|h| the out-of-plane acceleration: omega = (|h|/r^2) h_hat + (r a_h/|h|) r_hat
    (the second term turns the orbit plane; exact for any trajectory with r'' = a). In LVLH axes
    (x = y x z, y = -h_hat, z = -r_hat): omega_l = [0, -|h|/r^2, -r a_h/|h|].
    """
    r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v_eci, dtype=np.float64))
    a = np.atleast_2d(np.asarray(a_eci, dtype=np.float64))
    h = np.cross(r, v)
    h_norm = np.linalg.norm(h, axis=-1)
    r_norm = np.linalg.norm(r, axis=-1)
    a_h = np.sum(a * h, axis=-1) / h_norm
    zeros = np.zeros_like(r_norm)
    return np.stack([zeros, -h_norm / r_norm**2, -r_norm * a_h / h_norm], axis=-1)


def lvlh_hold(
    r_eci: ArrayLike,
    v_eci: ArrayLike,
    a_eci: ArrayLike,
    offset_rpy_rad: ArrayLike,
    t: ArrayLike | None = None,
    slews: Sequence[Slew] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude q_ib (N,4) and body rate w_ib^b (N,3) rad/s for an LVLH (nadir) hold with an offset.

    Body = LVLH rotated by the fixed offset R_lb = euler_rpy_to_rotmat(offset_rpy_rad) (v_LVLH = R_lb v_b),
    then by the slews (if any, in list order): R_lb(t) = R_lb0 Exp(phi_1 s_1(t)) ... Exp(phi_n s_n(t)) with
    phi_k = Log(euler_rpy_to_rotmat(delta_k)). R_ib = C^T R_lb with C = frames.rot_j2000_to_lvlh(r, v).
    Body rate (analytic): w_ib^b = R_lb^T omega_l + sum_k (E_{k+1}..E_n)^T phi_k s_k'(t), omega_l from
    ``lvlh_rate`` (r, v, a of the same trajectory; a is the total acceleration r'').
    The quaternion history is made sign-continuous.
    """
    r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v_eci, dtype=np.float64))
    a = np.atleast_2d(np.asarray(a_eci, dtype=np.float64))
    n = r.shape[0]
    if v.shape != r.shape or a.shape != r.shape or r.shape[-1] != 3:
        raise FgnavInputError(f"attitude.lvlh_hold: r, v, a must all be (N,3); got {r.shape}, {v.shape}, {a.shape}")
    r_lb0 = euler_rpy_to_rotmat(offset_rpy_rad)
    if r_lb0.shape != (3, 3):
        raise FgnavInputError(f"attitude.lvlh_hold: offset_rpy_rad must have 3 values, got {offset_rpy_rad!r}")
    omega_l = lvlh_rate(r, v, a)
    c_li = rot_j2000_to_lvlh(r, v)
    if not slews:
        # constant offset: R_ib = C^T R_lb and w_b = R_lb^T omega_l, written out column by column (fast)
        r_ib = np.empty((n, 3, 3))
        for k in range(3):
            r_ib[:, :, k] = c_li[:, 0] * r_lb0[0, k] + c_li[:, 1] * r_lb0[1, k] + c_li[:, 2] * r_lb0[2, k]
        w_ib_b = omega_l[:, 1:2] * r_lb0[1] + omega_l[:, 2:3] * r_lb0[2]  # omega_l[:, 0] is zero
        return quat_sign_continuous(rotmat_to_quat(r_ib)), w_ib_b
    r_lb = np.broadcast_to(r_lb0, (n, 3, 3))
    w_slew = np.zeros((n, 3))
    if slews:
        if t is None:
            raise FgnavInputError("attitude.lvlh_hold: slews need the times t")
        t = np.asarray(t, dtype=np.float64)
        if t.shape != (n,):
            raise FgnavInputError(f"attitude.lvlh_hold: t must be ({n},), got {t.shape}")
        exps, rates = [], []
        for slew in slews:
            phi = rotmat_to_rotvec(euler_rpy_to_rotmat(slew.delta_rpy_rad))
            s, s_dot = slew.progress(t)
            exps.append(rotmat_from_rotvec(s[:, None] * phi))
            rates.append(s_dot[:, None] * phi)
        # body rate of the product: accumulate from the last factor backwards
        after = np.broadcast_to(np.eye(3), (n, 3, 3))
        for e_k, rate_k in zip(reversed(exps), reversed(rates), strict=True):
            w_slew += np.einsum("nji,nj->ni", after, rate_k)
            after = e_k @ after
        r_lb = r_lb @ after
    r_ib = np.swapaxes(c_li, -1, -2) @ r_lb
    w_ib_b = np.einsum("nji,nj->ni", r_lb, omega_l) + w_slew
    return quat_sign_continuous(rotmat_to_quat(r_ib)), w_ib_b


def cross_one(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two vectors (3,): ``np.cross`` in scalar arithmetic (the same result)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def skew_one(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix (3,3) of one vector (3,): :func:`skew` in scalar arithmetic."""
    x, y, z = v.tolist()
    return np.array(((0.0, -z, y), (z, 0.0, -x), (-y, x, 0.0)))


def skew(v: ArrayLike) -> np.ndarray:
    """Cross-product matrices (..., 3, 3): skew(a) @ b = a x b."""
    v = np.asarray(v, dtype=np.float64)
    s = np.zeros(v.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -v[..., 2], v[..., 1]
    s[..., 1, 0], s[..., 1, 2] = v[..., 2], -v[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -v[..., 1], v[..., 0]
    return s


#: Nominal attitude models of a satellite flying its orbit frame (no attitude file): body axes from r, v.
ORBIT_FRAME_ATTITUDES = ("lvlh", "nominal-trailing", "nominal-leading")


def orbit_frame_attitude(model: str, r_eci: ArrayLike, v_eci: ArrayLike) -> np.ndarray:
    """Body-to-J2000 rotations R_ib (N,3,3) of a nominal orbit-frame attitude.

    ``lvlh`` and ``nominal-trailing``: body x along the velocity side of the local horizontal, z to nadir,
    y = -h (``fgnav.frames.rot_j2000_to_lvlh``); ``nominal-leading``: the same turned 180 deg about z (x
    backward along track, y along the orbit normal), the leading satellite of a pair facing its follower,
    as GRACE flies (its K-band horn, +x, points at the other satellite; the small pitch of that line of sight
    off the horizontal, about 1 deg at 220 km separation, is neglected).
    """
    c_li = rot_j2000_to_lvlh(r_eci, v_eci)
    r_ib = np.swapaxes(c_li, -1, -2)
    if model in ("lvlh", "nominal-trailing"):
        return r_ib
    if model == "nominal-leading":
        return r_ib * np.array([-1.0, -1.0, 1.0])
    raise FgnavInputError(f"attitude model {model!r} is not one of {', '.join(ORBIT_FRAME_ATTITUDES)}")
