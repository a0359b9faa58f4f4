"""Nominal yaw-steering attitude of a GPS satellite (IGS body-frame convention).

The body frame of the IGS antenna conventions (ANTEX satellite offsets; Montenbruck et al. 2015, "GNSS
satellite geometry and attitude models", Adv. Space Res. 56, eqs. 2-4):

    e_z = -r_sat / |r_sat|                     (antenna boresight toward the Earth's centre)
    e_y = unit(e_z x (r_sun - r_sat))          (solar-panel axis, normal to the Sun-satellite-Earth plane)
    e_x = e_y x e_z                            (completes the right-handed frame; the Sun lies in +x, x-z plane)

Noon and midnight turn manoeuvres (where the Sun is nearly collinear with the Earth and the satellite and
nominal yaw steering would need a faster yaw rate than the satellite has) and eclipse-season yaw behaviour
are not modelled: for code their effect is through the x/y antenna offsets only, a few centimetres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def gps_nominal_attitude(r_sat: ArrayLike, r_sun: ArrayLike) -> np.ndarray:
    """Rotation matrices (N,3,3) whose columns are the body axes e_x, e_y, e_z expressed in the input frame.

    ``r_sat`` (N,3) or (3,) geocentric satellite position (m), ``r_sun`` (N,3) or (3,) geocentric Sun
    position (m), both in one geocentric frame (ITRF or J2000). A body-frame vector b maps to the input
    frame as R @ b. Rows where the Sun is exactly collinear with the satellite and the Earth are NaN.
    """
    rs = np.atleast_2d(np.asarray(r_sat, dtype=np.float64))
    sun = np.atleast_2d(np.asarray(r_sun, dtype=np.float64))
    rs, sun = np.broadcast_arrays(rs, sun)
    e_z = -rs / np.linalg.norm(rs, axis=1, keepdims=True)
    y = np.cross(e_z, sun - rs)
    norm_y = np.linalg.norm(y, axis=1, keepdims=True)
    e_y = np.where(norm_y > 0.0, y / np.where(norm_y > 0.0, norm_y, 1.0), np.nan)
    e_x = np.cross(e_y, e_z)
    return np.stack([e_x, e_y, e_z], axis=2)
