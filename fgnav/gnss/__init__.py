"""GPS: RINEX/SP3 readers, broadcast ephemeris, built-in constellation, spaceborne receiver model.

- :func:`fgnav.gnss.rinex.read_rinex_nav` -> ``NavData``; :class:`fgnav.gnss.ephemeris.BroadcastEphemeris`
  (IS-GPS-200 orbits and clocks, ``to_datasets``/``from_datasets`` for ``/gnss/ephemeris``).
- :func:`fgnav.gnss.rinex_obs.read_rinex_obs` -> :class:`fgnav.gnss.rinex_obs.RinexObs` (RINEX 2.x/3.x
  observation files, plain, gzip, Unix compress or Hatanaka); ``write_rinex_obs`` writes 2.11 or 3.04.
- :func:`fgnav.gnss.sp3.read_sp3` -> :class:`fgnav.gnss.sp3.PreciseEphemeris` (same ``sat_state_ecef``).
- :func:`fgnav.gnss.constellation.builtin_constellation` (no file needed).
- :mod:`fgnav.gnss.geometry`: ``transmit_states_eci`` and ``predict_pseudorange``, the one pseudorange model.
- :func:`fgnav.gnss.receiver.simulate_gnss` with :class:`fgnav.gnss.receiver.GnssSpec`.
- Precise products: :func:`fgnav.gnss.antex.read_antex` (antenna offsets), :func:`fgnav.gnss.dcb.read_dcb`
  (P1-C1, P1-P2 code biases), :func:`fgnav.gnss.rinex_clock.read_rinex_clock` (satellite clocks), gathered
  per PRN in :class:`fgnav.gnss.products.SatelliteProducts` (``/gnss/products``);
  :func:`fgnav.gnss.satellite_attitude.gps_nominal_attitude` (yaw steering).
- :mod:`fgnav.gnss.code_model`: ``precise_transmit_states`` (antenna phase centre, Shapiro) and
  ``elevation``, the precise code model of real receiver logs.
"""
