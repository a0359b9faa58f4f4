"""Topside ionosphere seen by a low-Earth-orbit receiver: vertical TEC above it and a thin-shell mapping.

A LEO at 450-500 km flies above most of the ionosphere; its GPS signals cross only the topside and the
plasmasphere, a few TECU at zenith (1 TECU = 1e16 electrons/m^2, 0.162 m of L1 delay).

- Vertical TEC above the receiver with a day/night variation driven by the solar zenith angle chi at the
  receiver: VTEC = VTEC_night + (VTEC_day - VTEC_night) max(cos chi, 0) (TECU).
- Slant factor of a single thin shell at height H above the receiver (the single-layer geometry of
  ground GPS, moved above the LEO; H of a few hundred km):
  M(e) = 1 / cos z', sin z' = r / (r + H) cos e, with r the receiver's geocentric distance and e the
  elevation above its local (geocentric) horizontal plane; STEC = M(e) VTEC. The same formula serves
  negative elevations (the ray still crosses the shell once); the plasma below the receiver's height,
  which such rays graze, is not modelled.
- First-order group delay on frequency f: I_f = 40.3e16 STEC / f^2 (m), so I_L2 = (f1/f2)^2 I_L1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgnav.gnss.corrections import IONO_M_PER_TECU_L1


def topside_vertical_tec(cos_solar_zenith: ArrayLike, vtec_day_tecu: float, vtec_night_tecu: float) -> np.ndarray:
    """Vertical TEC above the receiver (TECU): night value plus the day excess times max(cos chi, 0)."""
    c = np.maximum(np.asarray(cos_solar_zenith, dtype=float), 0.0)
    return vtec_night_tecu + (vtec_day_tecu - vtec_night_tecu) * c


def thin_shell_mapping(r_rx_m: ArrayLike, elevation_rad: ArrayLike, shell_height_m: float) -> np.ndarray:
    """Slant factor 1 / cos z' of a thin shell ``shell_height_m`` above the receiver (module docstring)."""
    r = np.asarray(r_rx_m, dtype=float)
    sin_z = r / (r + shell_height_m) * np.cos(np.asarray(elevation_rad, dtype=float))
    return 1.0 / np.sqrt(1.0 - sin_z * sin_z)


def l1_group_delay_m(stec_tecu: ArrayLike) -> np.ndarray:
    """First-order ionospheric group delay on L1 (m) of a slant TEC (TECU): 40.3e16 STEC / f1^2."""
    return IONO_M_PER_TECU_L1 * np.asarray(stec_tecu, dtype=float)
