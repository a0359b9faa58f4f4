"""The smoother's state at the keyframes and its conversion to and from ``gtsam.Values``.

Keys (``fgnav.smoother.factors``): ``x`` Pose3 (body -> J2000, position in J2000 m), ``v`` velocity
(J2000, m/s), ``b`` ``imuBias.ConstantBias`` [accel m/s^2, gyro rad/s], ``c``/``d`` receiver clock bias (s)
and drift (s/s), ``g`` gravity variable of an interval (J2000, m/s^2). A run without GNSS carries no clock
(``State.clock_bias_s`` is None): the clock is unobservable there and no factor would use it.

Values are inserted with the keyword of their type (``pose3=``, ``vector=``): the Python ``Values.insert`` has 46
overloads tried in order, so a positional value costs more than a keyword one. A bias and a double are the last
two (~23 us each even by keyword), so with a zero point at hand (:func:`insert_keyframes`) they are made by one
retraction of it instead; a run inserts tens of thousands.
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


def insert_keyframes(values: gtsam.Values, state: State, ks, zero: gtsam.Values | None = None) -> None:
    """Insert the variables of keyframes ``ks`` of ``state`` into ``values``.

    With ``zero`` (a Values holding zero biases and clocks for at least these keyframes,
    :func:`fgnav.smoother.factors.zero_linpoint`) the biases and clocks are made as ``zero`` retracted by their
    vectors (exact: the retraction of a vector space adds) and merged in one call: the Python ``Values.insert`` of
    a bias or a double costs ~23 us (the last of its 46 overloads), the retraction ~5 us for the three."""
    p = state.path
    for k in ks:
        values.insert(X(k), pose3=gtsam.Pose3(gtsam.Rot3(p.rot[k]), p.r[k]))
        values.insert(V(k), vector=p.v[k])
    if zero is not None:
        delta = gtsam.VectorValues()
        keys = []
        for k in ks:
            delta.insert(B(k), np.concatenate([p.accel_bias[k], p.gyro_bias[k]]))
            keys.append(B(k))
            if state.has_clock:
                delta.insert(C(k), state.clock_bias_s[k : k + 1])
                delta.insert(D(k), state.clock_drift[k : k + 1])
                keys += [C(k), D(k)]
        values.insert(zero.extract(keys).retract(delta))
        return
    for k in ks:
        values.insert(B(k), constant_bias=gtsam.imuBias.ConstantBias(p.accel_bias[k], p.gyro_bias[k]))
        if state.has_clock:
            values.insert(C(k), c=float(state.clock_bias_s[k]))
            values.insert(D(k), c=float(state.clock_drift[k]))


def state_values(state: State, zero: gtsam.Values | None = None) -> gtsam.Values:
    """Every variable of ``state`` as Values (keyframes, then the gravity variables; ``zero``: see
    :func:`insert_keyframes`)."""
    values = gtsam.Values()
    n_key = len(state.path.t)
    insert_keyframes(values, state, range(n_key), zero)
    if state.gravity is not None:
        for k in range(n_key - 1):
            values.insertPoint3(G(k), state.gravity[k])
    return values


def read_keyframes(values: gtsam.Values, state: State, ks, zero: gtsam.Values | None = None) -> None:
    """Copy keyframes ``ks`` (and the gravity variables of intervals ``ks`` present) into ``state``, in place.

    Where ``ks`` is every keyframe of ``state``, ``values`` holds exactly those keyframes with their clocks and
    ``zero`` is :func:`fgnav.smoother.factors.zero_linpoint` of as many keyframes (zero biases and clocks), the
    poses and velocities are read as arrays in one call each (``gtsam.utilities``) and the biases and clocks as the
    tangent vector from ``zero`` (the same numbers; 15 ms instead of 0.25 s for 6000 keyframes)."""
    if not _read_every_keyframe(values, state, ks, zero):
        _read_each_keyframe(values, state, ks)


def _read_every_keyframe(values: gtsam.Values, state: State, ks, zero: gtsam.Values | None) -> bool:
    """The array read of :func:`read_keyframes`; False (nothing read) where it does not apply."""
    n = len(state.path.t)
    if (zero is None or not state.has_clock or zero.size() != 3 * n or not zero.exists(B(n - 1))
            or len(ks) != n or int(ks[0]) != 0 or int(ks[-1]) != n - 1
            or not all(values.exists(key(k)) for key in (X, V, B) for k in (0, n - 1))):
        return False
    poses = gtsam.utilities.extractPose3(values)
    vel = gtsam.utilities.extractVectors(values, "v")
    if poses.shape[0] != n or vel.shape[0] != n:
        return False
    tangent = zero.localCoordinates(values.extract(zero.keys())).vector()  # keys in order: b (6 each), c, d
    bias, clock = tangent[: 6 * n].reshape(n, 6), tangent[6 * n :].reshape(2, n)
    p = state.path
    p.rot[:] = poses[:, :9].reshape(n, 3, 3)
    p.r[:] = poses[:, 9:]
    p.v[:] = vel
    p.accel_bias[:], p.gyro_bias[:] = bias[:, :3], bias[:, 3:]
    state.clock_bias_s[:], state.clock_drift[:] = clock
    if state.gravity is not None:
        for k in range(len(state.gravity)):
            if values.exists(G(k)):
                state.gravity[k] = values.atPoint3(G(k))
    return True


def _read_each_keyframe(values: gtsam.Values, state: State, ks) -> None:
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
