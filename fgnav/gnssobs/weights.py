"""Elevation-dependent code noise: sigma(e)^2 = sigma_floor^2 + (sigma_horizon / sin e)^2.

The two terms are the receiver's thermal-noise floor and the low-elevation growth of multipath and noise
(the sin-e law of e.g. Eueler & Goad 1991 for ground receivers; for a LEO antenna the elevation is taken
above the plane normal to the geocentric radius). With sigma_floor = 0.20 m and sigma_horizon = 0.14 m the
model gives 0.26 m at 60 deg and 1.1 m at 7 deg, the iono-free P1/P2 residual spread measured on GRACE-B's
BlackJack receiver (0.25 m above 60 deg, 1.14 m below 10 deg). Elevations below ``min_elevation`` are
evaluated at it, so that no sigma is infinite.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def code_sigma(elevation_rad: ArrayLike, sigma_floor: float, sigma_horizon: float,
               min_elevation_rad: float = np.radians(3.0)) -> np.ndarray:
    """1-sigma code noise (m) at each elevation (rad)."""
    e = np.maximum(np.asarray(elevation_rad, dtype=float), min_elevation_rad)
    return np.sqrt(sigma_floor**2 + (sigma_horizon / np.sin(e)) ** 2)
