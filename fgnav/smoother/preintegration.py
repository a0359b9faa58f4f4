"""IMU preintegration in orbit: GTSAM preintegration with gravity evaluated along the estimated path.

GTSAM's preintegration (Forster et al. 2017) assumes one constant navigation-frame gravity vector per
factor. In a 560 km orbit gravity turns at about 1.1e-3 rad/s and changes by ~9e-3 m/s^2 over a 1 s
keyframe interval, so a constant vector is wrong by metres per minute. Here each keyframe interval
[t_k, t_k+1] gets its own ``PreintegrationParams`` with

    n_gravity_k = g(r(t_mid))                                       (J2000, m/s^2)

evaluated on the current estimate of the path, and the remaining small variation of gravity along the
path is fed into the accelerometer input, rotated into the body frame with the estimated attitude:

    a_in(t_i) = f_b(t_i) + R_ib(t_i)^T [g(r(t_i + dt_i/2)) - n_gravity_k]        (body, m/s^2)

so that R_ib a_in + n_gravity_k = R_ib f_b + g(r) exactly along that path. Feeding the *full* gravity
through a_in would couple attitude errors into velocity with a 8 m/s^2 lever; the variation is only
~5e-3 m/s^2, so an attitude error of 1e-4 rad maps to 5e-7 m/s^2 there. Within an interval the path is
the cubic Hermite interpolant of the keyframe positions and velocities (error ~dt^4 w^4 r / 384 = 3e-8 m
at w = 1.1e-3 rad/s) and the attitude the geodesic between the keyframe rotations.

With params' n_gravity, gravity is a constant of each factor and its dependence on position (the
gradient dg/dr) is not in the Jacobians: outer iterations re-evaluate it on the new estimate, and the
covariance misses the coupling (1.8 % of the position sigma after 800 s unaided, measured in
``tests/test_smoother_imu.py``). The smoother's default instead makes n_gravity a variable per interval
(``ImuFactorWithGravityVector``; the params' value is then unused) tied to the model with the gradient
(``fgnav.smoother.factors.gravity_tie_factor``); the variation fed through the accelerometer input stays
as described above.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gtsam
import numpy as np

__all__ = [
    "ImuNoise",
    "KeyframePath",
    "ImuSegments",
    "segment_imu",
    "gravity_inputs",
    "preintegrate",
    "hermite_midpoints",
    "hermite_positions",
    "rotvec_to_rotmat",
    "rotmat_to_rotvec",
]


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time IMU white-noise densities for GTSAM's preintegration covariance.

    gyro_psd: (rad/s)^2/Hz, accel_psd: (m/s^2)^2/Hz, integration_psd: m^2/s^2 per s (position random walk
    standing for the interpolation/integration error). A per-sample sigma s at rate f gives psd = s^2 / f.
    """

    gyro_psd: float
    accel_psd: float
    integration_psd: float = 1e-12

    @classmethod
    def from_sample_sigmas(
        cls,
        gyro_noise_sigma: float,
        accel_noise_sigma: float,
        rate_hz: float,
        accel_resolution: float = 0.0,
        accel_extra_psd: float = 0.0,
    ) -> ImuNoise:
        """From per-sample white-noise sigmas (rad/s, m/s^2) at ``rate_hz``, plus quantisation res^2/12
        and an extra accelerometer-level white noise density (e.g. for gravity-model error)."""
        accel_var = accel_noise_sigma**2 + accel_resolution**2 / 12.0
        return cls(gyro_psd=gyro_noise_sigma**2 / rate_hz, accel_psd=accel_var / rate_hz + accel_extra_psd)


@dataclass
class KeyframePath:
    """Estimated states at the keyframes (J2000): t (K,), r (K,3) m, v (K,3) m/s, rot (K,3,3) body->J2000,
    gyro_bias, accel_bias (K,3)."""

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    rot: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


@dataclass
class ImuSegments:
    """IMU samples cut at the keyframe times.

    Segment j covers [t_start[j], t_start[j] + dt[j]] inside keyframe interval ``interval[j]`` and uses
    IMU sample ``sample[j]`` (the last sample at or before t_start[j], held constant: zero-order hold).
    ``first[k]:first[k+1]`` are the segments of interval k.
    """

    t_start: np.ndarray
    dt: np.ndarray
    sample: np.ndarray
    interval: np.ndarray
    first: np.ndarray


def segment_imu(t_imu: np.ndarray, t_key: np.ndarray) -> ImuSegments:
    """Cut the IMU timeline at the keyframe times (keyframes need not coincide with IMU samples)."""
    t_imu = np.asarray(t_imu, dtype=float)
    t_key = np.asarray(t_key, dtype=float)
    inside = (t_imu > t_key[0]) & (t_imu < t_key[-1])
    bounds = np.unique(np.concatenate([t_key, t_imu[inside]]))
    t_start = bounds[:-1]
    dt = np.diff(bounds)
    sample = np.clip(np.searchsorted(t_imu, t_start + 1e-9, side="right") - 1, 0, len(t_imu) - 1)
    interval = np.clip(np.searchsorted(t_key, t_start + 1e-9, side="right") - 1, 0, len(t_key) - 2)
    first = np.searchsorted(interval, np.arange(len(t_key)), side="left")
    keep = dt > 1e-12
    if not keep.all():
        t_start, dt, sample, interval = t_start[keep], dt[keep], sample[keep], interval[keep]
        first = np.searchsorted(interval, np.arange(len(t_key)), side="left")
    return ImuSegments(t_start=t_start, dt=dt, sample=sample, interval=interval, first=first)


def hermite_positions(path: KeyframePath, interval: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of position between keyframes interval and interval+1 at times t."""
    t0 = path.t[interval]
    h = path.t[interval + 1] - t0
    s = ((t - t0) / h)[:, None]
    h = h[:, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    r0, r1 = path.r[interval], path.r[interval + 1]
    v0, v1 = path.v[interval], path.v[interval + 1]
    return h00 * r0 + h10 * h * v0 + h01 * r1 + h11 * h * v1


def hermite_midpoints(path: KeyframePath, interval) -> np.ndarray:
    """:func:`hermite_positions` at the midpoints of the intervals (an int: one interval, (3,)): the cubic Hermite
    basis at s = 1/2 is (1/2, 1/8, 1/2, -1/8), so r_mid = (r0 + r1) / 2 + h (v0 - v1) / 8."""
    if isinstance(interval, int):  # one interval (the incremental smoothers, per keyframe): scalar arithmetic
        h = float(path.t[interval + 1] - path.t[interval])
        return 0.5 * (path.r[interval] + path.r[interval + 1]) + (0.125 * h) * (path.v[interval]
                                                                              - path.v[interval + 1])
    h = np.asarray(path.t[interval + 1] - path.t[interval])
    return 0.5 * (path.r[interval] + path.r[interval + 1]) + (0.125 * h)[..., None] * (path.v[interval]
                                                                                       - path.v[interval + 1])


def rotvec_to_rotmat(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (N,3) rad -> rotation matrices (N,3,3)."""
    w = np.atleast_2d(w)
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-8
    th_safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(th) / th_safe)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(th)) / th_safe**2)
    k = np.zeros((len(w), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def rotmat_to_rotvec(rot: np.ndarray) -> np.ndarray:
    """Logarithm of rotation matrices (N,3,3) -> rotation vectors (N,3) rad (angles below ~3 rad)."""
    rot = np.asarray(rot).reshape(-1, 3, 3)
    cos_th = np.clip((np.trace(rot, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(cos_th)
    vee = np.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], axis=1)
    small = th < 1e-6
    scale = np.where(small, 0.5 + th**2 / 12.0, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    return scale[:, None] * vee


def gravity_inputs(
    path: KeyframePath,
    seg: ImuSegments,
    gravity,
    mode: str = "variation",
) -> tuple[np.ndarray, np.ndarray]:
    """Per-interval navigation gravity (K-1,3) and per-segment body-frame input correction (S,3).

    ``gravity`` has ``.accel(r_eci (N,3)) -> (N,3)`` in J2000 (``fgnav.gravity.EstimatorGravity``).
    Modes: ``variation`` (midpoint gravity + variation through the accelerometer input, the method of
    this module), ``midpoint`` (one constant gravity per interval, at its midpoint), ``start`` (one
    constant gravity per interval at its start keyframe: the naive use of GTSAM's params),
    ``zero`` (no gravity at all).
    """
    n_int = len(path.t) - 1
    intervals = np.arange(n_int)
    t_mid = 0.5 * (path.t[:-1] + path.t[1:])
    if mode == "zero":
        return np.zeros((n_int, 3)), np.zeros((len(seg.dt), 3))
    if mode == "start":
        return np.asarray(gravity.accel(path.r[:-1]), dtype=float), np.zeros((len(seg.dt), 3))
    if mode == "midpoint":
        r_mid = hermite_positions(path, intervals, t_mid)
        return np.asarray(gravity.accel(r_mid), dtype=float).reshape(-1, 3), np.zeros((len(seg.dt), 3))
    if mode != "variation":
        raise ValueError(f"unknown gravity mode {mode!r}")
    t_eval = seg.t_start + 0.5 * seg.dt
    # midpoints and segment points in one interpolation and one model call (for one interval, as in the
    # incremental smoothers, the per-call overhead is most of the cost)
    r_all = hermite_positions(path, np.concatenate([intervals, seg.interval]), np.concatenate([t_mid, t_eval]))
    g_all = np.asarray(gravity.accel(r_all), dtype=float).reshape(-1, 3)
    g_mid = g_all[:n_int]
    dg = g_all[n_int:] - g_mid[seg.interval]
    # attitude along the interval: geodesic R(t) = R_k Exp(f w_k), w_k = Log(R_k^T R_k+1), so
    # R(t)^T dg = Exp(-f w_k) R_k^T dg = u - (f w_k) x u to first order (|f w_k| < 1.2e-3 rad here:
    # the second-order term is < 4e-9 m/s^2)
    rel = np.einsum("kji,kjl->kil", path.rot[:-1], path.rot[1:])
    w_rel = rotmat_to_rotvec(rel)
    frac = (t_eval - path.t[seg.interval]) / (path.t[seg.interval + 1] - path.t[seg.interval])
    u = np.einsum("sji,sj->si", path.rot[seg.interval], dg)
    a = w_rel[seg.interval] * frac[:, None]
    dg_body = u - np.stack([a[:, 1] * u[:, 2] - a[:, 2] * u[:, 1], a[:, 2] * u[:, 0] - a[:, 0] * u[:, 2],
                            a[:, 0] * u[:, 1] - a[:, 1] * u[:, 0]], axis=1)  # u - a x u
    return g_mid, dg_body


def make_params(n_gravity: np.ndarray, noise: ImuNoise) -> gtsam.PreintegrationParams:
    """Preintegration parameters for one interval (shared by reference inside GTSAM: one per interval)."""
    params = gtsam.PreintegrationParams(np.asarray(n_gravity, dtype=float))
    gyro, accel, integration = _noise_covariances(noise.gyro_psd, noise.accel_psd, noise.integration_psd)
    params.setGyroscopeCovariance(gyro)
    params.setAccelerometerCovariance(accel)
    params.setIntegrationCovariance(integration)
    return params


@functools.lru_cache(maxsize=16)
def _noise_covariances(gyro_psd: float, accel_psd: float, integration_psd: float) -> tuple[np.ndarray, ...]:
    """The three isotropic covariances of :func:`make_params` (read only; GTSAM copies them)."""
    out = tuple(psd * np.eye(3) for psd in (gyro_psd, accel_psd, integration_psd))
    for arr in out:
        arr.flags.writeable = False
    return out


def preintegrate(
    gyro: np.ndarray,
    accel: np.ndarray,
    seg: ImuSegments,
    g_nav: np.ndarray,
    dg_body: np.ndarray,
    noise: ImuNoise,
    bias_hat: np.ndarray,
    intervals: range | np.ndarray | None = None,
) -> list[gtsam.PreintegratedImuMeasurements]:
    """Preintegrate each keyframe interval with its own gravity (see module docstring).

    gyro (N,3) rad/s and accel (N,3) m/s^2 are the raw body-frame samples; bias_hat (K,6) the current
    bias estimate [accel, gyro] per keyframe (GTSAM's ConstantBias vector order), the linearisation
    point of the factors' bias correction. Returns one ``PreintegratedImuMeasurements`` per interval.
    """
    if intervals is None:
        intervals = range(len(g_nav))
    acc_in = list(accel[seg.sample] + dg_body)
    gyr_in = list(gyro[seg.sample])
    dts = seg.dt.tolist()
    out = []
    for k in intervals:
        params = make_params(g_nav[k], noise)
        bias = gtsam.imuBias.ConstantBias(bias_hat[k, :3], bias_hat[k, 3:])
        pim = gtsam.PreintegratedImuMeasurements(params, bias)
        integrate = pim.integrateMeasurement
        for j in range(seg.first[k], seg.first[k + 1]):
            integrate(acc_in[j], gyr_in[j], dts[j])
        out.append(pim)
    return out


def interval_view(path: KeyframePath, seg: ImuSegments, k: int) -> tuple[KeyframePath, ImuSegments]:
    """The two-keyframe path and the IMU segments of interval k alone (for one-interval work)."""
    return block_view(path, seg, k, k + 1)


def block_view(path: KeyframePath, seg: ImuSegments, k0: int, k1: int) -> tuple[KeyframePath, ImuSegments]:
    """Keyframes k0..k1 of ``path`` and the IMU segments of intervals k0..k1-1 as a path and segments of their own
    (intervals renumbered from 0; sample indices kept, so the same gyro/accel arrays serve)."""
    js = slice(int(seg.first[k0]), int(seg.first[k1]))
    local = KeyframePath(path.t[k0 : k1 + 1], path.r[k0 : k1 + 1], path.v[k0 : k1 + 1], path.rot[k0 : k1 + 1],
                         path.gyro_bias[k0 : k1 + 1], path.accel_bias[k0 : k1 + 1])
    first = np.asarray(seg.first[k0 : k1 + 1]) - int(seg.first[k0])
    local_seg = ImuSegments(t_start=seg.t_start[js], dt=seg.dt[js], sample=seg.sample[js],
                            interval=np.asarray(seg.interval[js]) - k0, first=first)
    return local, local_seg


def preintegrate_interval(
    gyro: np.ndarray,
    accel: np.ndarray,
    seg: ImuSegments,
    path: KeyframePath,
    k: int,
    gravity,
    noise: ImuNoise,
    bias_hat: np.ndarray,
    mode: str = "variation",
) -> gtsam.PreintegratedImuMeasurements:
    """Preintegration of interval k alone, with gravity along keyframes k and k+1 of ``path``."""
    local, local_seg = interval_view(path, seg, k)
    g_nav, dg_body = gravity_inputs(local, local_seg, gravity, mode)
    return preintegrate(gyro, accel, local_seg, g_nav, dg_body, noise, np.atleast_2d(bias_hat))[0]


def propagate(
    gyro: np.ndarray,
    accel: np.ndarray,
    seg: ImuSegments,
    t_key: np.ndarray,
    r0: np.ndarray,
    v0: np.ndarray,
    rot0: np.ndarray,
    bias: np.ndarray,
    gravity,
    noise: ImuNoise,
    mode: str = "variation",
    start: int = 0,
    path: KeyframePath | None = None,
    stop: int | None = None,
    pims: list | None = None,
) -> KeyframePath:
    """Strapdown propagation keyframe to keyframe with the same preintegration as the factors.

    Starts from (r0, v0, rot0) at keyframe ``start`` with the bias estimates ``bias`` (K,6) [accel, gyro].
    For each interval the path used for gravity is the free-fall guess r_k + v_k tau + g(r_k) tau^2/2
    (error ~1e-3 m over 1 s, 4e-9 m/s^2 in gravity). Fills ``path`` (or a new one) in place from
    ``start`` to ``stop`` (default: the last keyframe) and returns it; the preintegrations are appended
    to ``pims`` if given (for factors: their path differs from the final one by < 1e-3 m).
    """
    n_key = len(t_key)
    stop = n_key - 1 if stop is None else stop
    if path is None:
        path = KeyframePath(
            t=np.asarray(t_key, dtype=float).copy(),
            r=np.zeros((n_key, 3)),
            v=np.zeros((n_key, 3)),
            rot=np.tile(np.eye(3), (n_key, 1, 1)),
            gyro_bias=bias[:, 3:].copy(),
            accel_bias=bias[:, :3].copy(),
        )
    path.r[start], path.v[start], path.rot[start] = r0, v0, rot0
    for k in range(start, stop):
        h = t_key[k + 1] - t_key[k]
        g0 = np.asarray(gravity.accel(path.r[k]), dtype=float).reshape(3)  # single-point call: ~1 us
        js = slice(seg.first[k], seg.first[k + 1])
        w = (gyro[seg.sample[js]] - bias[k, 3:]) * seg.dt[js, None]
        path.r[k + 1] = path.r[k] + path.v[k] * h + 0.5 * g0 * h * h
        path.v[k + 1] = path.v[k] + g0 * h
        path.rot[k + 1] = path.rot[k] @ rotvec_to_rotmat(w.sum(axis=0))[0]
        pim = preintegrate_interval(gyro, accel, seg, path, k, gravity, noise, bias[k], mode)
        if pims is not None:
            pims.append(pim)
        state = gtsam.NavState(gtsam.Rot3(path.rot[k]), path.r[k], path.v[k])
        nxt = pim.predict(state, gtsam.imuBias.ConstantBias(bias[k, :3], bias[k, 3:]))
        path.r[k + 1] = nxt.position()
        path.v[k + 1] = nxt.velocity()
        path.rot[k + 1] = nxt.attitude().matrix()
    return path
