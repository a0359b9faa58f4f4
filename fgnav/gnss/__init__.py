"""GPS: RINEX/SP3 readers, broadcast ephemeris, built-in constellation, spaceborne receiver model."""
