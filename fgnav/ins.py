"""Strapdown inertial navigation in J2000 at the IMU rate (shared by the EKF and the smoother's initial guess).

State: position ``r_eci`` (m) and velocity ``v_eci`` (m/s) in J2000, attitude ``q_ib`` ([w, x, y, z], Hamilton,
body -> J2000). IMU samples are point samples of the body angular rate ``gyro`` (rad/s) and specific force
``accel`` (m/s^2, body frame) at times ``t_k = t_0 + k dt``; bias estimates are subtracted before use.

Over each interval [t_k, t_k+1] (h = dt) the rates are taken as varying linearly between the samples:

- attitude: q_k+1 = q_k (x) Exp(phi_k), with the rotation vector of a linearly varying rate, second order
  in the rate change (Bortz equation): phi_k = h (w_k + w_k+1) / 2 + h^2 (w_k x w_k+1) / 12 (the coning term);
- velocity: v_k+1 = v_k + h (a_k + a_k+1) / 2, with a_k = R(q_k) f_k + g(r_k) (trapezoid on the inertial
  acceleration: the specific force is rotated at each sample, which is the sculling-consistent form for
  point-sampled data);
- position: r_k+1 = r_k + h v_k + h^2 (2 a_k + a_k+1) / 6 (exact for linearly varying acceleration).

The scheme is implicit in g(r_k+1); :func:`propagate` solves it by fixed-point (Picard) iteration over
blocks of samples with all gravity evaluations vectorised: the first guess is a constant-acceleration arc,
whose error over a 2 s block is about (1/6) |dg/dt| h^3 ~ 1e-2 m, and each pass multiplies the error by
about |dg/dr| T^2 / 2 ~ 5e-6, so two passes reach the implicit solution to far below a micrometre.

:func:`propagate_short` is the same scheme for one short block (the EKF's epoch span, about a hundred
samples, one Picard pass) written with few array operations: the quaternion and cross products as
contractions of stacked rows, the velocity and position sums as one product with precomputed weights,
and only the states the filter needs (last and middle sample). It equals :func:`propagate` to rounding
(the same terms summed in another order).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fgnav.attitude import quat_from_rotvec, quat_multiply, quat_multiply_one, quat_to_rotmat


class GravityModel(Protocol):
    """Anything with ``accel(r_eci) -> (N,3)`` gravitational acceleration in J2000 (m/s^2)."""

    def accel(self, r_eci: np.ndarray) -> np.ndarray: ...


@dataclass
class InsState:
    """One strapdown state: J2000 position (m), velocity (m/s), attitude q_ib [w, x, y, z]."""

    r_eci: np.ndarray
    v_eci: np.ndarray
    q_ib: np.ndarray


@dataclass
class InsTrajectory:
    """States at consecutive IMU samples: r_eci (n,3), v_eci (n,3), q_ib (n,4)."""

    r_eci: np.ndarray
    v_eci: np.ndarray
    q_ib: np.ndarray

    def __len__(self) -> int:
        return len(self.r_eci)

    def state(self, i: int) -> InsState:
        """The state at row ``i`` (copies)."""
        return InsState(self.r_eci[i].copy(), self.v_eci[i].copy(), self.q_ib[i].copy())


# -- attitude integration -------------------------------------------------------------------------------

def _scan_in_place(q: np.ndarray) -> np.ndarray:
    """Inclusive scan of quaternion products along axis -2 of q (..., n, 4), in place (Hillis-Steele: log2(n)
    vectorised passes)."""
    shift = 1
    n = q.shape[-2]
    while shift < n:
        q[..., shift:, :] = quat_multiply(q[..., :-shift, :], q[..., shift:, :])
        shift *= 2
    return q


SCAN_WIDTH = 32  # samples per block of the two-level scan (measured on 600,000 samples: 0.20 s, against 0.54 s)


def _prefix_products(dq: np.ndarray) -> np.ndarray:
    """Inclusive scan P_k = dq_0 (x) ... (x) dq_k in two levels: every block of ``SCAN_WIDTH`` increments scanned
    at once (log2(SCAN_WIDTH) passes over all of them), the block products scanned, then each block multiplied
    by the product of the blocks before it. n (5 + 1 + 1) products instead of the one-level scan's n log2(n);
    the same product up to the association of the factors (1e-13 over 600,000 samples)."""
    n = len(dq)
    if n <= SCAN_WIDTH:
        return _scan_in_place(dq.copy())
    m = -(-n // SCAN_WIDTH)
    blocks = np.zeros((m * SCAN_WIDTH, 4))
    blocks[:, 0] = 1.0  # identity padding after the last increment
    blocks[:n] = dq
    blocks = _scan_in_place(blocks.reshape(m, SCAN_WIDTH, 4))
    before = np.empty((m, 4))
    before[0] = (1.0, 0.0, 0.0, 0.0)
    before[1:] = _prefix_products(blocks[:-1, -1])
    return quat_multiply(before[:, None, :], blocks).reshape(-1, 4)[:n]


def rotation_increments(gyro: np.ndarray, dt: float) -> np.ndarray:
    """Rotation vectors phi_k (n-1, 3) over [t_k, t_k+1] from point-sampled body rates gyro (n,3) rad/s.

    phi_k = dt (w_k + w_k+1)/2 + dt^2 (w_k x w_k+1)/12: the solution of the Bortz equation for a rate that
    varies linearly over the interval, to second order (the cross term is the coning correction).
    """
    w0 = gyro[:-1]
    w1 = gyro[1:]
    return 0.5 * dt * (w0 + w1) + (dt * dt / 12.0) * np.cross(w0, w1)


def integrate_attitude(q0: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """Attitudes q_ib (n,4) at the n samples of ``gyro`` (bias-corrected rates, rad/s), starting at q0."""
    n = len(gyro)
    out = np.empty((n, 4))
    out[0] = q0
    if n > 1:
        dq = _prefix_products(quat_from_rotvec(rotation_increments(gyro, dt)))
        out[1:] = quat_multiply(np.asarray(q0, float), dq)
        out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


# -- mechanization ---------------------------------------------------------------------------------------

def strapdown_step(state: InsState, gyro01: np.ndarray, accel01: np.ndarray, dt: float,
                   gravity: GravityModel, n_iter: int = 2) -> InsState:
    """One IMU interval: the state at t_k+1 from the state at t_k and the samples k, k+1 (each (2,3)).

    Same equations as :func:`propagate` (module docstring), scalar form; ``gyro01``/``accel01`` are
    bias-corrected. Reference implementation and building block for per-sample use.
    """
    gyro01 = np.asarray(gyro01, float)
    accel01 = np.asarray(accel01, float)
    phi = rotation_increments(gyro01, dt)[0]
    q1 = quat_multiply(state.q_ib, quat_from_rotvec(phi))
    q1 = q1 / np.linalg.norm(q1)
    rot = quat_to_rotmat(np.stack([state.q_ib, q1]))
    f_i = np.einsum("nij,nj->ni", rot, accel01)
    a0 = f_i[0] + np.asarray(gravity.accel(state.r_eci)).reshape(3)
    r1 = state.r_eci + dt * state.v_eci + 0.5 * dt * dt * a0
    for _ in range(n_iter):
        a1 = f_i[1] + np.asarray(gravity.accel(r1)).reshape(3)
        r1 = state.r_eci + dt * state.v_eci + dt * dt * (2 * a0 + a1) / 6.0
    a1 = f_i[1] + np.asarray(gravity.accel(r1)).reshape(3)
    v1 = state.v_eci + 0.5 * dt * (a0 + a1)
    return InsState(r1, v1, q1)


def _rotate_rows(q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R(q_k) x_k for unit quaternions (n,4) and vectors (n,3): x + 2w (v x x) + 2 v x (v x x) (Rodrigues)."""
    w = q[:, :1]
    vec = q[:, 1:]
    t = 2.0 * np.cross(vec, x)
    return x + w * t + np.cross(vec, t)


def _translate_block(r0, v0, f_i, dt, gravity, n_iter):
    """Positions/velocities (n,3) over one block given the inertial specific force f_i (n,3)."""
    n = len(f_i)
    tk = dt * np.arange(n)[:, None]
    g0 = np.asarray(gravity.accel(r0)).reshape(3)
    r = r0 + v0 * tk + 0.5 * g0 * tk * tk  # first guess for the gravity evaluation points only
    for _ in range(n_iter):
        a = f_i + np.asarray(gravity.accel(r)).reshape(n, 3)
        dv = np.cumsum(0.5 * dt * (a[:-1] + a[1:]), axis=0)
        v = np.concatenate([v0[None], v0 + dv])
        dr = np.cumsum(dt * v[:-1] + dt * dt * (2 * a[:-1] + a[1:]) / 6.0, axis=0)
        r = np.concatenate([r0[None], r0 + dr])
    return r, v


# -- one short block with few array operations ------------------------------------------------------------

def _hamilton_structure() -> np.ndarray:
    """C (16, 4) with (p (x) q)_i = sum_jk p_j q_k C[4 j + k, i]: the Hamilton product as one contraction."""
    C = np.zeros((4, 4, 4))
    for i, row in enumerate((((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, -1)),
                             ((0, 1, 1), (1, 0, 1), (2, 3, 1), (3, 2, -1)),
                             ((0, 2, 1), (1, 3, -1), (2, 0, 1), (3, 1, 1)),
                             ((0, 3, 1), (1, 2, 1), (2, 1, -1), (3, 0, 1)))):
        for j, k, sign in row:
            C[j, k, i] = sign
    return C.reshape(16, 4)


_HAMILTON = _hamilton_structure()
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])


def _products(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products p_k (x) q_k of quaternion rows (n,4) (p may be one quaternion (4,))."""
    return (p[..., :, None] * q[..., None, :]).reshape(-1, 16) @ _HAMILTON


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products a_k x b_k of rows (n,3) (either may be one vector (3,))."""
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


def _unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows of x divided by their norms."""
    return x / np.sqrt(np.einsum("ij,ij->i", x, x))[:, None]


def _increment_quaternions(gyro: np.ndarray, dt: float) -> np.ndarray:
    """Exp(phi_k) (n-1, 4) of the rotation increments of :func:`rotation_increments`:
    [cos(|phi|/2), sin(|phi|/2) phi / |phi|], with sin(a/2)/a = 1/2 - a^2/48 below 1e-4 rad."""
    w0, w1 = gyro[:-1], gyro[1:]
    phi = 0.5 * dt * (w0 + w1) + (dt * dt / 12.0) * cross_rows(w0, w1)
    angle2 = np.einsum("ij,ij->i", phi, phi)
    angle = np.sqrt(angle2)
    small = angle < 1e-4
    scale = 0.5 - angle2 / 48.0  # every increment of a slow rotation (1e-4 rad per sample is 0.6 rad/s at 100 Hz)
    if not small.all():
        scale = np.where(small, scale, np.sin(0.5 * angle) / np.where(small, 1.0, angle))
    dq = np.empty((len(phi), 4))
    dq[:, 0] = np.cos(0.5 * angle)
    dq[:, 1:] = scale[:, None] * phi
    return dq


def _attitudes_short(q0: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
    """q_ib (n,4) at the samples of ``gyro`` from q0: q_k = q0 (x) dq_0 (x) ... (x) dq_k-1, normalised; the
    products by an inclusive scan (log2(n) passes) seeded with q0 (x) dq_0."""
    scan = _increment_quaternions(gyro, dt)
    scan[0] = quat_multiply_one(q0, scan[0])
    shift = 1
    while shift < len(scan):
        scan[shift:] = _products(scan[:-shift], scan[shift:])
        shift *= 2
    q = np.empty((len(gyro), 4))
    q[0] = q0
    q[1:] = scan
    return _unit_rows(q)


def _rotated(q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R(q_k) x_k for unit quaternion rows (n,4), vectors (n,3): x + w t + v x t, t = 2 v x x."""
    vec = q[:, 1:]
    t = 2.0 * cross_rows(vec, x)
    return x + q[:, :1] * t + cross_rows(vec, t)


@functools.lru_cache(maxsize=8)
def block_weights(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear maps of one block of n samples (read only): T (n,3) with rows [1, t_k, t_k^2 / 2] (the
    constant-acceleration first guess r_k = r_0 + v_0 t_k + g_0 t_k^2 / 2), and W (3, n) with
    [v_n-1 - v_0, r_m - r_0 - v_0 t_m, r_n-1 - r_0 - v_0 t_n-1] = W a for the accelerations a_k (n,3) at the
    samples, m = (n-1) // 2: the trapezoid v_k+1 = v_k + h (a_k + a_k+1) / 2 and r_k+1 = r_k + h v_k +
    h^2 (2 a_k + a_k+1) / 6 of the module docstring summed in closed form."""
    tk = dt * np.arange(n)
    first_guess = np.stack([np.ones(n), tk, 0.5 * tk * tk], axis=1)
    impulses = np.eye(n)  # column j: the response to a unit acceleration at sample j
    dv = np.cumsum(0.5 * dt * (impulses[:-1] + impulses[1:]), axis=0)
    v = np.vstack([np.zeros(n), dv])
    r = np.vstack([np.zeros(n), np.cumsum(dt * v[:-1] + dt * dt * (2 * impulses[:-1] + impulses[1:]) / 6.0, axis=0)])
    weights = np.stack([v[-1], r[(n - 1) // 2], r[-1]])
    first_guess.flags.writeable = weights.flags.writeable = False
    return first_guess, weights


@dataclass
class BlockEnd:
    """What one short block gives (:func:`propagate_short`): the state at its last sample (``end``), the
    position ``r_mid`` and attitude ``q_mid`` at its middle sample (n-1) // 2."""

    end: InsState
    r_mid: np.ndarray
    q_mid: np.ndarray


def propagate_short(state: InsState, gyro: np.ndarray, accel: np.ndarray, dt: float, gravity: GravityModel,
                    extra_accel_eci: np.ndarray | None = None) -> BlockEnd:
    """The strapdown over one short block of bias-corrected samples ``gyro``/``accel`` (n,3), n >= 2, from
    ``state`` at the first: the equations of the module docstring with one Picard pass on gravity (as
    :func:`propagate` with ``n_iter=1`` and one block, to rounding), the position and velocity sums in
    closed form (:func:`block_weights`). ``extra_accel_eci`` (m/s^2, J2000) is added to the rotated
    specific force. Returns the last and middle states (:class:`BlockEnd`)."""
    n = len(gyro)
    q = _attitudes_short(np.asarray(state.q_ib, float), gyro, dt)
    first_guess, weights = block_weights(n, dt)
    r0, v0 = state.r_eci, state.v_eci
    g0 = np.asarray(gravity.accel(r0)).reshape(3)
    a = _rotated(q, accel) + np.asarray(gravity.accel(first_guess @ np.stack([r0, v0, g0]))).reshape(n, 3)
    if extra_accel_eci is not None:
        a += extra_accel_eci
    dv, dr_mid, dr_end = weights @ a
    m = (n - 1) // 2
    end = InsState(r0 + v0 * ((n - 1) * dt) + dr_end, v0 + dv, q[-1])
    return BlockEnd(end, r0 + v0 * (m * dt) + dr_mid, q[m])


#: Samples per block of the long free strapdown runs: the smoothers' initial guess and the free-inertial
#: subsystem (10 s at 100 Hz). With two Picard passes a 10 s
#: block is converged on gravity to rounding at the block's scale; over the 6000 s paper run the guess moves by
#: 9e-5 m against 2 s blocks, while it drifts 5 km from the truth (what the outer iterations correct), and the
#: guess takes 0.86 s instead of 1.41 s.
GUESS_BLOCK = 1000


def propagate(state: InsState, gyro: np.ndarray, accel: np.ndarray, dt: float,
              gravity: GravityModel | None = None, *, gyro_bias: np.ndarray | None = None,
              accel_bias: np.ndarray | None = None, extra_accel_eci: np.ndarray | None = None,
              epoch_gps_s: int | None = None, n_iter: int = 2, block: int = 200) -> InsTrajectory:
    """Strapdown states at every sample of ``gyro``/``accel`` (n,3), the first being ``state``.

    ``state`` holds at the time of sample 0; row i of the result at sample i (n rows, n-1 intervals of
    ``dt`` s). The bias estimates ``gyro_bias`` (rad/s) and ``accel_bias`` (m/s^2), constant over the call,
    are subtracted from the samples; ``extra_accel_eci`` (m/s^2, J2000, constant over the call), e.g. an
    estimated empirical acceleration, is added to the rotated specific force. ``gravity`` is any object
    with ``accel(r_eci)`` in J2000; by default ``fgnav.gravity.EstimatorGravity(epoch_gps_s, degree=2)``
    (J2, the estimators' model). Equations in the module docstring; vectorised per block of ``block``
    samples, ``n_iter`` Picard passes on gravity (one suffices for blocks of 1 s: the constant-gravity
    first guess is 1.5 mm off after 1 s, which changes gravity by 4e-9 m/s^2).
    """
    if gravity is None:
        if epoch_gps_s is None:
            raise ValueError("propagate: give a gravity model or epoch_gps_s for the default J2 model")
        from fgnav.gravity import EstimatorGravity

        gravity = EstimatorGravity(epoch_gps_s, degree=2)
    gyro = np.asarray(gyro, float)
    accel = np.asarray(accel, float)
    if gyro_bias is not None:
        gyro = gyro - gyro_bias
    if accel_bias is not None:
        accel = accel - accel_bias
    n = len(gyro)
    q = integrate_attitude(np.asarray(state.q_ib, float), gyro, dt)
    f_i = _rotate_rows(q, accel)
    if extra_accel_eci is not None:
        f_i = f_i + np.asarray(extra_accel_eci, float)
    r = np.empty((n, 3))
    v = np.empty((n, 3))
    r[0] = state.r_eci
    v[0] = state.v_eci
    start = 0
    while start < n - 1:
        stop = min(start + block, n - 1)
        rb, vb = _translate_block(r[start].copy(), v[start].copy(), f_i[start:stop + 1], dt, gravity, n_iter)
        r[start + 1:stop + 1] = rb[1:]
        v[start + 1:stop + 1] = vb[1:]
        start = stop
    return InsTrajectory(r, v, q)
