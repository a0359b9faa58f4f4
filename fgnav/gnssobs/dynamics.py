"""The free-fall dynamics of the orbit estimators from their options: force model, interval propagation,
empirical-acceleration transition and process noise in the estimators' axes.

State per epoch: x = [r, v] (J2000, m and m/s), a = empirical acceleration (RTN axes of the interval's start
state, m/s^2). Over an interval of length dt, a decays by m = exp(-dt/tau) and the exact discrete noise of
the joint [r, v, a] Gauss-Markov system (:func:`fgnav.orbitdet.propagate.empirical_process_noise`, RTN axes)
is rotated into J2000 for its r and v blocks: Q = T Q_RTN T^T with T = diag(C, C, I), C the RTN axes in J2000.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.interpolate import CubicSpline

from fgnav.frames import rot_j2000_to_ric
from fgnav.gnssobs.options import OrbitOptions
from fgnav.gravity import EstimatorGravity
from fgnav.orbitdet.forces import OrbitForceModel
from fgnav.orbitdet.propagate import empirical_process_noise


def force_model(options: OrbitOptions, epoch_gps_s: int, t_start: float, t_end: float) -> OrbitForceModel:
    """The force model of ``options`` over [t_start, t_end] (s since ``epoch_gps_s``)."""
    drag = {"ballistic_coefficient": options.drag_cd_area_over_mass} if options.drag_cd_area_over_mass > 0 else None
    srp = {"cr_area_over_mass": options.srp_cr_area_over_mass} if options.srp_cr_area_over_mass > 0 else None
    return OrbitForceModel(epoch_gps_s, (t_start, t_end), degree=options.geopotential_degree,
                           sun_moon=options.sun_moon, solid_tides=options.solid_tides, drag=drag, srp=srp,
                           gradient_degree=min(options.gradient_degree, options.geopotential_degree))


@functools.lru_cache(maxsize=64)
def _rtn_noise(dt: float, sigma: tuple[float, float, float], tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fgnav.orbitdet.propagate.empirical_process_noise` remembered per interval length (a filter asks for
    the same 10 s interval thousands of times; the lengths are rounded to the microsecond)."""
    q, decay = empirical_process_noise(dt, sigma, tau)
    q.flags.writeable = False
    decay.flags.writeable = False
    return q, decay


def interval_noise(options: OrbitOptions, x0: np.ndarray, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(m (K,3), Q (K,9,9)) for K intervals starting at states x0 (K,6) with lengths dt (K,): the empirical
    acceleration's decay and the process noise of [r, v, a] with r, v in J2000 and a in RTN."""
    x0 = np.atleast_2d(x0)
    dt = np.atleast_1d(np.asarray(dt, dtype=float))
    unique, inverse = np.unique(np.round(dt, 6), return_inverse=True)
    q_rtn = np.empty((len(unique), 9, 9))
    decay = np.empty((len(unique), 3))
    for i, step in enumerate(unique):
        q_rtn[i], decay[i] = _rtn_noise(float(step), options.empirical_sigma, options.empirical_tau_s)
    c = np.swapaxes(rot_j2000_to_ric(x0[:, :3], x0[:, 3:]), 1, 2)
    T = np.zeros((len(x0), 9, 9))
    T[:, :3, :3] = c
    T[:, 3:6, 3:6] = c
    T[:, 6:, 6:] = np.eye(3)
    Q = T @ q_rtn[inverse] @ np.swapaxes(T, 1, 2)
    return decay[inverse], 0.5 * (Q + np.swapaxes(Q, 1, 2))


class PathForceModel:
    """A force model for one-interval-at-a-time propagation (the filter): the zonal J2 field, exact at every
    state, plus the rest of a full model (higher degrees, Sun, Moon, tides) tabulated along a path that the
    orbit stays close to (the single-point track) and interpolated linearly in time.

    The rest varies over ~100 km (degree 70: 570 km wavelengths); its gradient along GRACE is ~1e-11 s^-2,
    so a path offset of metres changes it by ~1e-10 m/s^2, far below the empirical accelerations. Nodes at
    every epoch and every mid-interval are exactly the stages of one RK4 step per interval: there the table
    is exact. One call costs microseconds instead of the full field's milliseconds. ``gradient`` is J2's.
    """

    def __init__(self, full: OrbitForceModel, epoch_gps_s: int, t_nodes: np.ndarray, r_nodes: np.ndarray,
                 v_nodes: np.ndarray) -> None:
        self.zonal = EstimatorGravity(epoch_gps_s, degree=2)
        self.t_nodes = np.asarray(t_nodes, dtype=float)
        self.rest = full.accel(self.t_nodes, r_nodes, v_nodes) - self.zonal.accel(r_nodes)
        self._last = None

    def _rest_at(self, t: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.t_nodes, t) - 1, 0, len(self.t_nodes) - 2)
        t0, t1 = self.t_nodes[i], self.t_nodes[i + 1]
        w = ((t - t0) / (t1 - t0))[:, None]
        return (1.0 - w) * self.rest[i] + w * self.rest[i + 1]

    def _zonal(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J2 acceleration and gradient at ``r``, both from one evaluation (the integrator asks for the
        acceleration, then the gradient, at the same stage)."""
        if self._last is None or not np.array_equal(self._last[0], r):
            g, G = self.zonal.accel_and_gradient(r)
            self._last = (r.copy(), np.atleast_2d(g), np.reshape(G, (len(r), 3, 3)))
        return self._last[1], self._last[2]

    def accel(self, t, r_eci, v_eci=None) -> np.ndarray:
        r = np.atleast_2d(r_eci)
        t = np.broadcast_to(np.asarray(t, dtype=float), (len(r),))
        return self._zonal(r)[0] + self._rest_at(t)

    def gradient(self, t, r_eci) -> np.ndarray:
        return self._zonal(np.atleast_2d(r_eci))[1]


def path_model(full: OrbitForceModel, epoch_gps_s: int, epochs: np.ndarray, r_epochs: np.ndarray) -> PathForceModel:
    """:class:`PathForceModel` with nodes at ``epochs`` and their mid-points, the path positions (and, for drag,
    velocities) there by cubic interpolation of ``r_epochs`` (E,3)."""
    mid = 0.5 * (epochs[1:] + epochs[:-1])
    nodes = np.sort(np.r_[epochs, mid])
    path = CubicSpline(epochs, r_epochs, axis=0)
    return PathForceModel(full, epoch_gps_s, nodes, path(nodes), path(nodes, 1))
