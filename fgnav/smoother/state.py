"""The smoother's state at the keyframes and its conversion to and from ``gtsam.Values``.

Keys (``fgnav.smoother.factors``): ``x`` Pose3 (body -> J2000, position in J2000 m), ``v`` velocity
(J2000, m/s), ``b`` ``imuBias.ConstantBias`` [accel m/s^2, gyro rad/s], ``c``/``d`` receiver clock bias (s)
and drift (s/s), ``g`` gravity variable of an interval (J2000, m/s^2). A run without GNSS carries no clock
(``State.clock_bias_s`` is None): the clock is unobservable there and no factor would use it.

Values are inserted with the keyword of their type (``c=`` double, ``constant_bias=``, ``pose3=``, ``vector=``):
the Python ``Values.insert`` has 46 overloads tried in order and a double is the last, so a positional double or
bias costs ~37 us against ~11 us by keyword (measured); a run inserts tens of thousands.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fgnav.smoother.factors import B, C, D, G, V, X
from fgnav.smoother.preintegration import KeyframePath

__all__ = ["State", "insert_keyframes", "state_values", "read_keyframes", "keyframe_row",
           "read_latest_keyframe"]


@dataclass
class State:
    """Estimated trajectory at the keyframes: path (J2000), receiver clock (bias s, drift s/s; None without
    GNSS) and the gravity variables of the intervals ((K-1,3) J2000 m/s^2, None when not in the graph)."""

    path: KeyframePath
    clock_bias_s: np.ndarray | None
    clock_drift: np.ndarray | None
    gravity: np.ndarray | None = None

    @property
    def has_clock(self) -> bool:
        return self.clock_bias_s is not None

    def copy(self) -> State:
        p = self.path
        return State(
            KeyframePath(p.t.copy(), p.r.copy(), p.v.copy(), p.rot.copy(), p.gyro_bias.copy(), p.accel_bias.copy()),
            _copy(self.clock_bias_s),
            _copy(self.clock_drift),
            _copy(self.gravity),
        )

    @property
    def bias(self) -> np.ndarray:
        """(K,6) GTSAM bias vectors [accel, gyro]."""
        return np.hstack([self.path.accel_bias, self.path.gyro_bias])


def _copy(x: np.ndarray | None) -> np.ndarray | None:
    return None if x is None else x.copy()


def keyframe_keys(k: int, clock: bool) -> tuple[int, ...]:
    """The keys of keyframe k's variables (pose, velocity, bias and, with GNSS, clock bias and drift)."""
    return (X(k), V(k), B(k), C(k), D(k)) if clock else (X(k), V(k), B(k))


def insert_keyframes(values: gtsam.Values, state: State, ks) -> None:
    """Insert the variables of keyframes ``ks`` of ``state`` into ``values``."""
    p = state.path
    for k in ks:
        values.insert(X(k), pose3=gtsam.Pose3(gtsam.Rot3(p.rot[k]), p.r[k]))
        values.insert(V(k), vector=p.v[k])
        values.insert(B(k), constant_bias=gtsam.imuBias.ConstantBias(p.accel_bias[k], p.gyro_bias[k]))
        if state.has_clock:
            values.insert(C(k), c=float(state.clock_bias_s[k]))
            values.insert(D(k), c=float(state.clock_drift[k]))


def state_values(state: State) -> gtsam.Values:
    """Every variable of ``state`` as Values (keyframes, then the gravity variables)."""
    values = gtsam.Values()
    n_key = len(state.path.t)
    insert_keyframes(values, state, range(n_key))
    if state.gravity is not None:
        for k in range(n_key - 1):
            values.insertPoint3(G(k), state.gravity[k])
    return values


def read_keyframes(values: gtsam.Values, state: State, ks) -> None:
    """Copy keyframes ``ks`` (and the gravity variables of intervals ``ks`` present) into ``state``, in place."""
    for k in ks:
        write_row(state, k, keyframe_row(values, k, state.has_clock))
        if state.gravity is not None and k < len(state.gravity) and values.exists(G(k)):
            state.gravity[k] = values.atPoint3(G(k))


def keyframe_row(values: gtsam.Values, k: int, clock: bool) -> tuple:
    """Keyframe k of ``values`` as arrays: (rotation, position, velocity, accel bias, gyro bias, clock bias,
    clock drift); the clock entries are NaN without a clock."""
    pose = values.atPose3(X(k))
    bias = values.atConstantBias(B(k))
    clock_s = (values.atDouble(C(k)), values.atDouble(D(k))) if clock else (np.nan, np.nan)
    return (pose.rotation().matrix(), pose.translation(), values.atVector(V(k)), bias.accelerometer(),
            bias.gyroscope(), *clock_s)


def write_row(state: State, k: int, row: tuple) -> None:
    """Set keyframe k of ``state`` from a :func:`keyframe_row` tuple."""
    p = state.path
    p.rot[k], p.r[k], p.v[k], p.accel_bias[k], p.gyro_bias[k] = row[:5]
    if state.has_clock:
        state.clock_bias_s[k], state.clock_drift[k] = row[5:]


def read_latest_keyframe(solver, state: State, k: int) -> None:
    """Keyframe k's variables from an ISAM2 or fixed-lag smoother into ``state``, in place, without computing
    the whole solution (as :func:`read_keyframes` of those variables)."""
    pose = solver.calculateEstimatePose3(X(k))
    bias = solver.calculateEstimateConstantBias(B(k))
    clock_s = ((solver.calculateEstimateDouble(C(k)), solver.calculateEstimateDouble(D(k))) if state.has_clock
               else (np.nan, np.nan))
    write_row(state, k, (pose.rotation().matrix(), pose.translation(), solver.calculateEstimateVector(V(k)),
                         bias.accelerometer(), bias.gyroscope(), *clock_s))
