"""Physical constants used across fgnav (SI), each with the convention it belongs to.

Several constants exist in more than one convention, and each use takes the one its model is defined
with:

- Earth's gravitational parameter: ``GM_EGM2008`` for the truth field (the EGM2008 coefficients are
  scaled to it), ``GM_WGS84`` for the estimators' zonal field and two-body approximations, ``GM_GPS``
  (the original WGS 84 value that IS-GPS-200 prescribes) in the broadcast-ephemeris algorithm.
- Earth's rotation: ``OMEGA_EARTH_WGS84`` is the value IS-GPS-200 prescribes for the broadcast-ephemeris
  algorithm (and the GPS light-time approximations built on it); ``ERA_RATE_NOMINAL`` is the rate of the
  Earth rotation angle of the IERS Conventions (2010) eq. 5.15, the rotation the truth orbit's
  ITRF <-> J2000 transformation uses, so also the rotation of the truth's co-rotating atmosphere. They
  agree to 1.5e-14 rad/s; the IERS "nominal mean angular velocity" 7.292115e-5 rad/s (IERS Conventions
  2010, Table 1.1, a rounded value for geodetic constants) is not used.
"""

import math

#: Speed of light in vacuum, m/s (exact; IS-GPS-200 uses the same value).
SPEED_OF_LIGHT = 299792458.0

#: EGM2008 geocentric gravitational constant, m^3/s^2 (Pavlis et al. 2012).
GM_EGM2008 = 3.986004415e14
#: EGM2008 reference radius, m.
RADIUS_EGM2008 = 6378136.3

#: WGS 84 geocentric gravitational constant (with the atmosphere), m^3/s^2 (NIMA TR8350.2, 3rd ed.).
GM_WGS84 = 3.986004418e14
#: WGS 84 semi-major axis (equatorial radius R_E), m.
RADIUS_WGS84 = 6378137.0
#: WGS 84 flattening.
FLATTENING_WGS84 = 1.0 / 298.257223563
#: WGS 84 semi-minor axis (polar radius), m.
POLAR_RADIUS_WGS84 = 6356752.314245

#: Earth gravitational constant of the IS-GPS-200 user algorithm (Table 20-IV), m^3/s^2.
GM_GPS = 3.986005e14
#: Earth rotation rate of WGS 84 and of the IS-GPS-200 user algorithm (Table 20-IV), rad/s.
OMEGA_EARTH_WGS84 = 7.2921151467e-5

#: Nominal rate of the Earth rotation angle, dERA/dUT1 (rad/s), IERS Conventions 2010 eq. 5.15.
ERA_RATE_NOMINAL = 2.0 * math.pi * 1.00273781191135448 / 86400.0

#: Astronomical unit, m (IAU 2012 Resolution B2).
AU_M = 149597870700.0
#: Sun's gravitational parameter, m^3/s^2 (JPL DE421/DE430, TDB-compatible).
GM_SUN = 1.32712440041e20
#: Moon's gravitational parameter, m^3/s^2 (JPL DE421).
GM_MOON = 4.902800066e12
