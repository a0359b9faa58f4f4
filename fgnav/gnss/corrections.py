"""Signal corrections of the precise code model that need no product file: relativity, Shapiro, iono-free.

- Periodic relativistic satellite clock term (IS-GPS-200 20.3.3.3.3.1 in its orbit-state form; IERS
  Conventions 2010 eq. 10.16): dt_rel = -2 r.v / c^2 (s), added to the satellite clock of products that
  exclude it (IGS SP3 and RINEX clock files); the broadcast F e sqrt(A) sin E is the same term.
- Shapiro (gravitational) delay of the signal path (IERS Conventions 2010 eq. 11.17, Earth term only):
  d_shapiro = (2 GM / c^2) ln((r_s + r_r + rho) / (r_s + r_r - rho)) (m), with r_s, r_r the geocentric
  distances of satellite and receiver and rho their distance: 12.7 mm at a ground receiver's zenith,
  18.7 mm at its horizon, 12.0 mm above a LEO at 470 km.
- Ionosphere-free code combination of two frequencies (first order): P_IF = (f1^2 P1 - f2^2 P2)/(f1^2 - f2^2),
  which removes the 40.3 TEC / f^2 delay and amplifies white noise by sqrt(f1^4 + f2^4)/(f1^2 - f2^2)
  (2.98 for GPS L1/L2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import GM_WGS84, SPEED_OF_LIGHT

F_L1 = 1575.42e6
F_L2 = 1227.60e6
F_L5 = 1176.45e6
#: Carrier wavelengths (m).
LAMBDA_L1 = SPEED_OF_LIGHT / F_L1
LAMBDA_L2 = SPEED_OF_LIGHT / F_L2
#: First-order ionospheric delay per unit TEC at L1 (m per 1e16 el/m^2): 40.3e16 / f1^2.
IONO_M_PER_TECU_L1 = 40.3e16 / F_L1**2


def iono_free_coefficients(f1: float = F_L1, f2: float = F_L2) -> tuple[float, float]:
    """(a1, a2) with P_IF = a1 P1 + a2 P2: a1 = f1^2/(f1^2 - f2^2), a2 = -f2^2/(f1^2 - f2^2); a1 + a2 = 1."""
    d = f1 * f1 - f2 * f2
    return f1 * f1 / d, -f2 * f2 / d


def iono_free(p1: ArrayLike, p2: ArrayLike, f1: float = F_L1, f2: float = F_L2) -> np.ndarray:
    """First-order ionosphere-free combination of two code (or phase-in-metres) observations."""
    a1, a2 = iono_free_coefficients(f1, f2)
    return a1 * np.asarray(p1, dtype=float) + a2 * np.asarray(p2, dtype=float)


def relativistic_clock_term(r_sat: ArrayLike, v_sat: ArrayLike) -> np.ndarray:
    """Periodic relativistic satellite clock correction -2 r.v / c^2 (s), inertial or Earth-fixed states
    alike to < 1e-12 s; r (.., 3) m, v (.., 3) m/s."""
    r = np.asarray(r_sat, dtype=float)
    v = np.asarray(v_sat, dtype=float)
    return -2.0 * np.einsum("...i,...i->...", r, v) / SPEED_OF_LIGHT**2


def shapiro_delay(r_sat: ArrayLike, r_rx: ArrayLike, gm: float = GM_WGS84) -> np.ndarray:
    """Gravitational path delay of the Earth (m) between satellite and receiver positions (.., 3), any
    geocentric frame (the delay depends on distances only)."""
    rs = np.asarray(r_sat, dtype=float)
    rr = np.asarray(r_rx, dtype=float)
    ns = np.linalg.norm(rs, axis=-1)
    nr = np.linalg.norm(rr, axis=-1)
    rho = np.linalg.norm(rs - rr, axis=-1)
    return 2.0 * gm / SPEED_OF_LIGHT**2 * np.log((ns + nr + rho) / (ns + nr - rho))
