"""The precise code model: satellite states at transmit time referred to the antenna phase centre, with the
Shapiro delay, for the iono-free pseudorange of real receiver logs (one model for every estimator).

    P_IF = |r_apc(t_rx - tau) - r_ant(t_rx)| + d_shapiro + b_rx - c (dt_sat - 2 r.v/c^2)

- Light time and Earth rotation: :func:`fgnav.gnss.geometry.transmit_states_eci` solved at the receiver
  *antenna* positions ``r_ant_eci`` (centre of mass plus the receiver antenna offset rotated by the attitude).
- Satellite antenna: r_apc = r_com + R_body pco_if, with pco_if the iono-free ANTEX offset of the satellite
  (:class:`fgnav.gnss.products.SatelliteProducts`) and R_body the nominal yaw-steering attitude
  (:mod:`fgnav.gnss.satellite_attitude`) from the Sun (``fgnav.ephemerides.sun_position_j2000``) at the
  transmit time, formed in ITRF. The offset is added after the light time is solved: its effect on the
  light time (< 1e-8 s) moves the satellite by < 1e-4 m and is neglected, as is the offset's rate in the
  satellite velocity (< 2e-4 m/s).
- Relativity: the periodic clock term -2 r.v/c^2 is added by the source (``PreciseEphemeris`` with
  ``relativity=True``, the default; the broadcast clock includes it).
- Shapiro: :func:`fgnav.gnss.corrections.shapiro_delay` between the phase centre and the antenna, carried in
  ``TransmitStates.path_delay_m`` and added to the range by :func:`fgnav.gnss.geometry.predict_pseudorange`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgnav.ephemerides import SunMoonTable, sun_position_j2000
from fgnav.gnss.corrections import shapiro_delay
from fgnav.gnss.geometry import TransmitStates, transmit_states_eci
from fgnav.gnss.products import SatelliteProducts


def precise_transmit_states(
    source,
    earth,
    epoch_gps_s: int,
    t_rx: ArrayLike,
    prn: ArrayLike,
    r_ant_eci: ArrayLike,
    products: SatelliteProducts | None,
    sun: SunMoonTable | None = None,
) -> TransmitStates:
    """Satellite states at transmit time (J2000) for receiver antenna positions ``r_ant_eci`` (M,3) or (3,)
    at receive times ``t_rx`` (M,) (s since ``epoch_gps_s``, GPS time), with the satellite position moved
    to its iono-free antenna phase centre (when ``products`` is given; PRNs missing from it give NaN rows)
    and the Shapiro delay in ``path_delay_m``. ``source``/``earth`` as for ``transmit_states_eci``; ``sun``: a
    Sun and Moon table over the span (the exact series costs ~1.5 ms per row: pass one for long logs).
    """
    t_rx = np.atleast_1d(np.asarray(t_rx, dtype=np.float64))
    prn = np.broadcast_to(np.asarray(prn, dtype=np.int64), t_rx.shape)
    r_ant = np.broadcast_to(np.asarray(r_ant_eci, dtype=np.float64), t_rx.shape + (3,))
    sats = transmit_states_eci(source, earth, epoch_gps_s, t_rx, prn, r_ant)
    r_sat_eci = sats.sat_pos_eci
    r_sat_ecef = sats.sat_pos_ecef_tx
    if products is not None:
        rows = np.flatnonzero(np.isfinite(sats.t_tx))
        to_itrf = earth.r_j2000_to_itrf(sats.t_tx[rows])
        sun_eci = sun.many(sats.t_tx[rows])[0] if sun is not None else sun_position_j2000(epoch_gps_s, sats.t_tx[rows])
        sun_ecef = np.einsum("nij,nj->ni", to_itrf, sun_eci)
        offset_ecef = np.full(r_sat_ecef.shape, np.nan)
        offset_ecef[rows] = products.apc_offset_ecef(prn[rows], r_sat_ecef[rows], sun_ecef)
        offset_eci = np.full(r_sat_eci.shape, np.nan)
        offset_eci[rows] = np.einsum("nji,nj->ni", to_itrf, offset_ecef[rows])
        r_sat_ecef = r_sat_ecef + offset_ecef
        r_sat_eci = r_sat_eci + offset_eci
    return TransmitStates(
        sat_pos_eci=r_sat_eci,
        sat_vel_eci=sats.sat_vel_eci,
        sat_pos_ecef_tx=r_sat_ecef,
        sat_clock_m=sats.sat_clock_m,
        sat_clock_rate_mps=sats.sat_clock_rate_mps,
        tau_s=sats.tau_s,
        t_tx=sats.t_tx,
        path_delay_m=shapiro_delay(r_sat_eci, r_ant),
    )


def elevation(r_ant_eci: ArrayLike, los_eci: ArrayLike) -> np.ndarray:
    """Elevation (rad) of unit lines of sight ``los_eci`` (M,3) above the plane normal to the geocentric
    radius of the antenna ``r_ant_eci`` (M,3) or (3,): asin(los . r / |r|), a LEO antenna's horizon."""
    r = np.asarray(r_ant_eci, dtype=np.float64)
    los = np.asarray(los_eci, dtype=np.float64)
    up = r / np.linalg.norm(r, axis=-1, keepdims=True)
    return np.arcsin(np.clip(np.einsum("...i,...i->...", los, np.broadcast_to(up, los.shape)), -1.0, 1.0))
