"""The satellite side of the precise code model for one run log.

Orbits and clocks come from the log's SP3 tables (``/gnss/precise``; clocks with the periodic relativistic
term added, :class:`fgnav.gnss.sp3.PreciseEphemeris`) or, without them, from its broadcast ephemeris
(``/gnss/ephemeris``, clocks without T_GD: :class:`IonoFreeBroadcast`); RINEX clocks (``/gnss/clock``) replace
the clocks of either (:class:`TabulatedClocks`). Satellite antenna offsets and code biases come from ``/gnss/products``
(:class:`fgnav.gnss.products.SatelliteProducts`; none: centre of mass, zero biases). The Earth orientation
covers the log's span. :meth:`SatelliteModel.transmit` is :func:`fgnav.gnss.code_model.precise_transmit_states`
at the receiver antenna: light time, phase-centre position, clock with relativity, Shapiro delay.
"""

from __future__ import annotations

import numpy as np

from fgnav.ephemerides import SunMoonTable
from fgnav.errors import FgnavInputError
from fgnav.frames import EarthOrientation
from fgnav.gnss.code_model import precise_transmit_states
from fgnav.gnss.corrections import relativistic_clock_term
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.gnss.geometry import TransmitStates
from fgnav.gnss.products import SatelliteProducts
from fgnav.gnss.rinex_clock import ClockTable
from fgnav.gnss.sp3 import PreciseEphemeris
from fgnav.runlog import RunLog


class IonoFreeBroadcast:
    """A broadcast ephemeris whose clocks refer to the ionosphere-free P1/P2 combination: the broadcast clock
    without its -T_GD (IS-GPS-200 20.3.3.3.3.2: T_GD is the L1 P(Y) single-frequency correction; the
    iono-free combination needs none)."""

    def __init__(self, ephemeris: BroadcastEphemeris) -> None:
        self.ephemeris = ephemeris

    def record_index(self, prn, epoch_gps_s, t):
        return self.ephemeris.record_index(prn, epoch_gps_s, t)

    def sat_state_ecef(self, prn, epoch_gps_s, t, **kwargs):
        return self.ephemeris.sat_state_ecef(prn, epoch_gps_s, t, tgd=False, **kwargs)


class TabulatedClocks:
    """An orbit source whose satellite clocks are replaced by a RINEX clock table (linear interpolation,
    :class:`fgnav.gnss.rinex_clock.ClockTable`) plus the periodic relativistic term -2 r.v / c^2 (the
    product's clocks exclude it, IGS convention; r.v is the same in ITRF and inertial axes). Clock rates
    are the tabulated slope (the relativistic term's rate, < 1e-12 s/s over an epoch, is left out)."""

    _RATE_STEP_S = 1.0

    def __init__(self, orbits, clocks: ClockTable) -> None:
        self.orbits, self.clocks = orbits, clocks

    def sat_state_ecef(self, prn, epoch_gps_s, t, **kwargs):
        pos, vel, _, _ = self.orbits.sat_state_ecef(prn, epoch_gps_s, t, **kwargs)
        t_abs = epoch_gps_s + np.asarray(t, dtype=float)
        clock = self.clocks.sat_clock(prn, t_abs) + relativistic_clock_term(pos, vel)
        later = self.clocks.sat_clock(prn, t_abs + self._RATE_STEP_S)
        rate = (later - self.clocks.sat_clock(prn, t_abs)) / self._RATE_STEP_S
        return pos, vel, clock, rate


#: Margin of the Earth-orientation grid beyond the log's span (s): light time and the first epoch's guess.
_EARTH_MARGIN_S = 120.0


class SatelliteModel:
    """Satellite orbits, clocks, antenna offsets and the Earth orientation of one run log."""

    def __init__(self, log: RunLog, t_start: float, t_end: float) -> None:
        where = log.path or "run log"
        if log.precise_orbit is not None:
            self.source = PreciseEphemeris.from_datasets(log.precise_orbit)
            self.source_name = "sp3"
        elif log.ephemeris is not None:
            self.source = IonoFreeBroadcast(BroadcastEphemeris.from_datasets(log.ephemeris))
            self.source_name = "broadcast"
        else:
            raise FgnavInputError(f"{where}: no satellite orbits (/gnss/precise or /gnss/ephemeris)")
        if log.clock_tables is not None:
            self.source = TabulatedClocks(self.source, ClockTable.from_datasets(log.clock_tables))
            self.source_name += " + RINEX clocks"
        self.products = SatelliteProducts.from_datasets(log.products) if log.products is not None else None
        self.epoch_gps_s = int(log.epoch_gps_s)
        self.earth = EarthOrientation(self.epoch_gps_s, t_start - _EARTH_MARGIN_S, t_end + _EARTH_MARGIN_S)
        self.sun = SunMoonTable(self.epoch_gps_s, t_start - _EARTH_MARGIN_S, t_end + _EARTH_MARGIN_S)

    def p1c1_for(self, prn: np.ndarray) -> np.ndarray | None:
        """The P1 - C1 bias (m) of each PRN, NaN where unknown; None without products."""
        return None if self.products is None else self.products.p1c1_for(prn)

    def transmit(self, t_rx: np.ndarray, prn: np.ndarray, r_ant_eci: np.ndarray) -> TransmitStates:
        """Satellite phase-centre states at transmit time for receptions at ``t_rx`` by antennas at
        ``r_ant_eci`` (M,3) J2000; rows without an orbit or clock are NaN."""
        return precise_transmit_states(self.source, self.earth, self.epoch_gps_s, t_rx, prn, r_ant_eci,
                                       self.products, self.sun)
