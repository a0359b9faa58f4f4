"""Physical constants used across fgnav (SI)."""

#: Speed of light in vacuum, m/s (exact; IS-GPS-200 uses the same value).
SPEED_OF_LIGHT = 299792458.0
