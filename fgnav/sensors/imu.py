"""Strapdown IMU error model (gyro and accelerometer), the paper's eq. 9.

For each triad (gyro: x = w_ib^b in rad/s; accelerometer: x = specific force f^b in m/s^2, body axes):

    out_k = sat( quant( (I + S + M) x_k + b_k + n_k ) )

- S = diag(s_x, s_y, s_z), s ~ N(0, scale_sigma^2), and M with zero diagonal and off-diagonal
  m_ij ~ N(0, misalignment_sigma^2) (small-angle axis misalignments), both drawn once per run;
- b_k: first-order Gauss-Markov bias with stationary sigma and correlation time tau, discretised exactly:
  b_{k+1} = phi b_k + sigma sqrt(1 - phi^2) w_k, phi = exp(-dt/tau), w_k ~ N(0, I), and b_0 ~ N(0, s0^2)
  with s0 = sigma (stationary start) unless an initial sigma is given; the recursion runs as an IIR filter;
- n_k ~ N(0, noise_sigma^2): white noise, sigma per sample (at ``rate_hz``);
- quant: rounding to a multiple of the resolution (if > 0); sat: clipping to +-range.

In free fall the accelerometer senses only the non-gravitational specific force (about zero).

Random numbers: ``simulate_imu`` takes a ``numpy.random.Generator`` (or a ``numpy.random.SeedSequence``) and
spawns children from its seed sequence in a fixed order, one per error source: 0 gyro scale/misalignment,
1 gyro bias, 2 gyro noise, 3 accel scale/misalignment, 4 accel bias, 5 accel noise. Changing one source
(its sigma, or adding a new source at the end) never changes the numbers drawn by another. Note that
spawning advances the parent's spawn counter: pass a fresh generator per run (as the simulator does).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import lfilter

from fgnav.errors import FgnavInputError

N_STREAMS = 6


@dataclass(frozen=True)
class ImuSpec:
    """IMU error specification, SI units; noise sigmas are per sample at ``rate_hz``.

    Ranges are symmetric (+-range); a resolution of 0 disables quantisation; an ``*_initial_sigma`` of None
    starts the bias in its stationary distribution (sigma).
    """

    rate_hz: float
    gyro_noise_sigma: float  # rad/s per sample
    gyro_bias_sigma: float  # rad/s, stationary
    gyro_bias_tau_s: float
    accel_noise_sigma: float  # m/s^2 per sample
    accel_bias_sigma: float  # m/s^2, stationary
    accel_bias_tau_s: float
    gyro_range: float = np.inf  # rad/s
    gyro_resolution: float = 0.0  # rad/s
    gyro_scale_sigma: float = 0.0  # dimensionless
    gyro_misalignment_sigma: float = 0.0  # rad
    gyro_bias_initial_sigma: float | None = None  # rad/s
    accel_range: float = np.inf  # m/s^2
    accel_resolution: float = 0.0  # m/s^2
    accel_scale_sigma: float = 0.0
    accel_misalignment_sigma: float = 0.0  # rad
    accel_bias_initial_sigma: float | None = None  # m/s^2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if not isinstance(value, int | float | np.floating | np.integer) or np.isnan(value) or value < 0:
                raise FgnavInputError(f"ImuSpec: field {f.name} must be a number >= 0, got {value!r}")
        for name in ("rate_hz", "gyro_bias_tau_s", "accel_bias_tau_s", "gyro_range", "accel_range"):
            if not getattr(self, name) > 0:
                raise FgnavInputError(f"ImuSpec: field {name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ImuOutput:
    """Simulated IMU samples (N,3) in body axes: gyro (rad/s), accel (m/s^2, specific force); the true
    biases (N,3) and the per-run (I + S + M) matrices (3,3) for truth."""

    gyro: np.ndarray
    accel: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    gyro_matrix: np.ndarray
    accel_matrix: np.ndarray


def _streams(rng: np.random.Generator | np.random.SeedSequence) -> list[np.random.Generator]:
    if isinstance(rng, np.random.SeedSequence):
        seeds = rng.spawn(N_STREAMS)
    elif isinstance(rng, np.random.Generator):
        seeds = rng.bit_generator.seed_seq.spawn(N_STREAMS)
    else:
        raise FgnavInputError(f"imu: rng must be a numpy Generator or SeedSequence, got {type(rng).__name__}")
    return [np.random.default_rng(s) for s in seeds]


def _scale_misalignment(gen: np.random.Generator, scale_sigma: float, mis_sigma: float) -> np.ndarray:
    draws = gen.standard_normal(9).reshape(3, 3)
    off = ~np.eye(3, dtype=bool)
    k = np.eye(3) + np.diag(scale_sigma * np.diag(draws))
    k[off] += mis_sigma * draws[off]
    return k


def markov_bias(
    n: int, dt: float, sigma: float, tau_s: float, gen: np.random.Generator, initial_sigma: float | None = None
) -> np.ndarray:
    """First-order Gauss-Markov sequence (n,3), exact discretisation (module docstring), via lfilter."""
    phi = np.exp(-dt / tau_s)
    drive = gen.standard_normal((n, 3))
    drive[0] *= sigma if initial_sigma is None else initial_sigma
    drive[1:] *= sigma * np.sqrt(-np.expm1(-2.0 * dt / tau_s))
    return lfilter([1.0], [1.0, -phi], drive, axis=0)


def _sensor_triad(x_true, k, bias, noise, resolution, value_range):
    # column sums instead of x @ k.T: numpy's matmul is slow for (N,3) @ (3,3)
    out = x_true[:, :1] * k[:, 0] + x_true[:, 1:2] * k[:, 1] + x_true[:, 2:] * k[:, 2]
    out += bias
    out += noise
    if resolution > 0:
        out = resolution * np.round(out / resolution)
    return np.clip(out, -value_range, value_range)


def simulate_imu(
    t: ArrayLike,
    w_ib_b_true: ArrayLike,
    f_b_true: ArrayLike,
    spec: ImuSpec,
    rng: np.random.Generator | np.random.SeedSequence,
) -> ImuOutput:
    """Gyro and accelerometer samples from true body rate (N,3) rad/s and specific force (N,3) m/s^2.

    ``t`` (N,) must be uniformly spaced at 1/spec.rate_hz (relative 1e-6). See the module docstring for
    the error model (eq. 9) and the random-stream layout.
    """
    t = np.asarray(t, dtype=np.float64)
    w = np.asarray(w_ib_b_true, dtype=np.float64)
    f = np.asarray(f_b_true, dtype=np.float64)
    n = t.shape[0]
    if t.ndim != 1 or w.shape != (n, 3) or f.shape != (n, 3):
        raise FgnavInputError(
            f"imu.simulate_imu: need t (N,), w_ib_b_true (N,3), f_b_true (N,3); got {t.shape}, {w.shape}, {f.shape}"
        )
    dt = 1.0 / spec.rate_hz
    if n > 1 and not np.allclose(np.diff(t), dt, rtol=1e-6, atol=0.0):
        raise FgnavInputError(f"imu.simulate_imu: t must be uniformly spaced at 1/rate_hz = {dt} s")
    g_km, g_bias, g_noise, a_km, a_bias, a_noise = _streams(rng)

    k_gyro = _scale_misalignment(g_km, spec.gyro_scale_sigma, spec.gyro_misalignment_sigma)
    b_gyro = markov_bias(n, dt, spec.gyro_bias_sigma, spec.gyro_bias_tau_s, g_bias, spec.gyro_bias_initial_sigma)
    n_gyro = spec.gyro_noise_sigma * g_noise.standard_normal((n, 3))
    gyro = _sensor_triad(w, k_gyro, b_gyro, n_gyro, spec.gyro_resolution, spec.gyro_range)

    k_acc = _scale_misalignment(a_km, spec.accel_scale_sigma, spec.accel_misalignment_sigma)
    b_acc = markov_bias(n, dt, spec.accel_bias_sigma, spec.accel_bias_tau_s, a_bias, spec.accel_bias_initial_sigma)
    n_acc = spec.accel_noise_sigma * a_noise.standard_normal((n, 3))
    accel = _sensor_triad(f, k_acc, b_acc, n_acc, spec.accel_resolution, spec.accel_range)
    return ImuOutput(gyro, accel, b_gyro, b_acc, k_gyro, k_acc)


def allan_deviation(y: ArrayLike, rate_hz: float, cluster_sizes: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Non-overlapping Allan deviation of rate samples y (N,) or (N,k) for clusters of m samples.

    sigma_A^2(tau) = 1/2 mean((ybar_{j+1} - ybar_j)^2), tau = m / rate_hz (IEEE Std 952 annex C).
    For white noise of sigma per sample: sigma_A = sigma / sqrt(m). Returns (tau (M,), adev (M,) or (M,k)).
    """
    y = np.asarray(y, dtype=np.float64)
    taus, adevs = [], []
    for m in np.asarray(cluster_sizes, dtype=int):
        k = y.shape[0] // m
        if k < 3:
            raise FgnavInputError(f"imu.allan_deviation: cluster size {m} leaves fewer than 3 clusters")
        means = y[: k * m].reshape(k, m, *y.shape[1:]).mean(axis=1)
        adevs.append(np.sqrt(0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0)))
        taus.append(m / rate_hz)
    return np.asarray(taus), np.asarray(adevs)
