"""Orbit burns: constant thrust accelerations over time windows, in J2000 or in the orbit (LVLH) frame.

A burn is a specific force a (m/s^2) applied over [start_s, end_s): in ``"j2000"`` a fixed inertial vector;
in ``"lvlh"`` a vector of the orbit frame of ``fgnav.frames.rot_j2000_to_lvlh`` (x along track, y against the
orbit normal, z to nadir) that turns with the current position and velocity, a_J2000 = C(r, v)^T a_LVLH.
Thrust is non-gravitational: the accelerometer senses it (f_b = R_bi a). The truth integrator splits its run at
every burn edge (``burn_edges``) so that no step straddles the discontinuity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fgnav.errors import FgnavInputError
from fgnav.frames import rot_j2000_to_lvlh

BURN_FRAMES = ("lvlh", "j2000")


@dataclass(frozen=True)
class Burn:
    """A constant-thrust window: ``accel`` (3,) m/s^2 in ``frame`` over [start_s, end_s) s since the run epoch."""

    start_s: float
    end_s: float
    accel: tuple[float, float, float]
    frame: str = "lvlh"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start_s) and np.isfinite(self.end_s) and self.end_s > self.start_s):
            raise FgnavInputError(f"thrust.Burn: need finite start_s < end_s, got {self.start_s}, {self.end_s}")
        if np.shape(self.accel) != (3,) or not np.all(np.isfinite(self.accel)):
            raise FgnavInputError(f"thrust.Burn: accel must be 3 finite numbers, got {self.accel!r}")
        if self.frame not in BURN_FRAMES:
            raise FgnavInputError(f"thrust.Burn: frame must be one of {', '.join(BURN_FRAMES)}, got {self.frame!r}")

    @property
    def delta_v_mps(self) -> float:
        """|a| (end - start): the velocity change the burn delivers (m/s)."""
        return float(np.linalg.norm(self.accel) * (self.end_s - self.start_s))

    def accel_eci(self, r_eci: ArrayLike, v_eci: ArrayLike) -> np.ndarray:
        """The burn's acceleration (N,3) m/s^2 in J2000 at the states (N,3) (whether or not it is active)."""
        r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
        a = np.asarray(self.accel, dtype=np.float64)
        if self.frame == "j2000":
            return np.broadcast_to(a, r.shape).copy()
        c_li = rot_j2000_to_lvlh(r, v_eci)
        return np.einsum("nji,nj->ni", c_li, np.broadcast_to(a, r.shape))


def burn_edges(burns: Sequence[Burn], t_end: float) -> np.ndarray:
    """Sorted unique start and end times of the burns strictly inside (0, t_end): where to split an integration."""
    edges = [x for b in burns for x in (b.start_s, b.end_s) if 0.0 < x < t_end]
    return np.unique(np.asarray(edges, dtype=np.float64))


def active_burns(burns: Sequence[Burn], t0: float, t1: float) -> list[Burn]:
    """The burns firing over the whole interval [t0, t1] (an interval between two edges is all on or all off)."""
    mid = 0.5 * (t0 + t1)
    return [b for b in burns if b.start_s <= mid < b.end_s]


def thrust_accel_eci(burns: Sequence[Burn], t: ArrayLike, r_eci: ArrayLike, v_eci: ArrayLike) -> np.ndarray:
    """Sum of the active burns' accelerations (N,3) m/s^2 in J2000 at times t (N,) and states (N,3)."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    r = np.atleast_2d(np.asarray(r_eci, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v_eci, dtype=np.float64))
    out = np.zeros_like(r)
    for b in burns:
        on = (t >= b.start_s) & (t < b.end_s)
        if np.any(on):
            out[on] += b.accel_eci(r[on], v[on])
    return out
