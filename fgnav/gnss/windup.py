"""Carrier-phase wind-up: the phase a right-hand circularly polarised signal gains when the transmitting or the
receiving antenna turns about the line of sight (Wu, Wu, Hajj, Bertiger, Lichten 1993, "Effects of antenna
orientation on GPS carrier phase", Manuscripta Geodaetica 18: 91-98).

With k the unit vector from the transmitter to the receiver and (x, y) the dipole axes of each antenna (x, y
and the boresight a right-handed triad), the effective dipoles are

    D_t = x_t - k (k . x_t) - k x y_t,      D_r = x_r - k (k . x_r) + k x y_r,

and the wind-up is dphi = sign(k . (D_t x D_r)) arccos(D_t . D_r / (|D_t| |D_r|)) (one turn = one cycle),
made continuous along each arc by whole turns (:func:`unwrap_along_arcs`). The modelled carrier phase, in
metres on each frequency, carries + lambda_i dphi / 2pi; in the ionosphere-free combination the wind-up is
c / (f1 + f2) = 10.7 cm per cycle (:data:`IONO_FREE_WINDUP_M_PER_CYCLE`). A constant wind-up is absorbed by
the arc's ambiguity: only its change along an arc matters (centimetres for a LEO under a yaw-steering GPS
satellite, tens of centimetres through a noon or midnight turn, which nominal attitude does not model).

GPS transmitter axes: the IGS body frame of :func:`fgnav.gnss.satellite_attitude.gps_nominal_attitude` (z
toward the Earth). Receiver: a zenith-looking antenna on a spacecraft whose body z points to nadir (the
LVLH and GRACE attitudes of :func:`fgnav.attitude.orbit_frame_attitude`): antenna x = body x, antenna
y = -body y, boresight = -body z (:data:`ZENITH_ANTENNA_AXES_B`; a turn of the antenna about its boresight
is a constant wind-up).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import SPEED_OF_LIGHT
from fgnav.gnss.corrections import F_L1, F_L2

#: Ionosphere-free wind-up (m per cycle): alpha lambda_1 - beta lambda_2 = c / (f1 + f2).
IONO_FREE_WINDUP_M_PER_CYCLE = SPEED_OF_LIGHT / (F_L1 + F_L2)

#: Columns: the receiver antenna's x, y and boresight in the body frame (zenith antenna, body z to nadir).
ZENITH_ANTENNA_AXES_B = np.diag([1.0, -1.0, -1.0])


def windup_fraction(k: ArrayLike, tx_axes: ArrayLike, rx_axes: ArrayLike) -> np.ndarray:
    """Wind-up (cycles, in (-1/2, 1/2]) of unit lines of sight ``k`` (N,3) from transmitter to receiver, with
    the antennas' axes as matrix columns (x, y, boresight) ``tx_axes`` and ``rx_axes`` (N,3,3), all in one
    frame (module docstring)."""
    k = np.atleast_2d(np.asarray(k, dtype=float))
    tx = np.asarray(tx_axes, dtype=float).reshape(-1, 3, 3)
    rx = np.asarray(rx_axes, dtype=float).reshape(-1, 3, 3)
    xt, yt = tx[..., 0], tx[..., 1]
    xr, yr = rx[..., 0], rx[..., 1]
    kx_t = np.einsum("ni,ni->n", k, xt)[:, None]
    kx_r = np.einsum("ni,ni->n", k, xr)[:, None]
    d_t = xt - k * kx_t - np.cross(k, yt)
    d_r = xr - k * kx_r + np.cross(k, yr)
    cos = np.einsum("ni,ni->n", d_t, d_r) / (np.linalg.norm(d_t, axis=1) * np.linalg.norm(d_r, axis=1))
    angle = np.arccos(np.clip(cos, -1.0, 1.0))
    sign = np.where(np.einsum("ni,ni->n", k, np.cross(d_t, d_r)) < 0.0, -1.0, 1.0)
    return sign * angle / (2.0 * np.pi)


def unwrap_along_arcs(fraction: ArrayLike, arc: ArrayLike, t: ArrayLike) -> np.ndarray:
    """Continuous wind-up (cycles) per arc: each arc's rows in time order, each step the fractional change
    nearest zero (a true change of more than half a turn between two epochs cannot be told from its
    complement). Rows with a negative ``arc`` or a non-finite fraction are NaN."""
    frac = np.asarray(fraction, dtype=float)
    arc = np.asarray(arc)
    t = np.asarray(t, dtype=float)
    out = np.full(frac.shape, np.nan)
    ok = np.flatnonzero((arc >= 0) & np.isfinite(frac))
    if ok.size == 0:
        return out
    order = ok[np.lexsort((t[ok], arc[ok]))]
    f = frac[order]
    step = np.diff(f)
    step -= np.round(step)
    new_arc = np.r_[True, arc[order][1:] != arc[order][:-1]]
    step = np.where(new_arc[1:], 0.0, step)
    cum = np.r_[0.0, np.cumsum(step)]
    start = np.flatnonzero(new_arc)
    arc_of_row = np.cumsum(new_arc) - 1
    out[order] = f[start][arc_of_row] + cum - cum[start][arc_of_row]
    return out
