"""ANTEX antenna phase-centre reader: satellite and receiver phase-centre offsets (PCO) and NOAZI patterns.

Format: Rothacher & Schmid, "ANTEX: The Antenna Exchange Format, Version 1.4" (IGS, 2010). Each antenna
lies between ``START OF ANTENNA`` and ``END OF ANTENNA``; the label is in columns 61-80. ``TYPE / SERIAL
NO``: antenna type (cols 1-20), serial number (21-40; for a satellite its ``Gnn`` PRN code), SVN code
(41-50, ``Gnnn``), COSPAR id (51-60). ``VALID FROM`` / ``VALID UNTIL``: year month day hour minute second
(GPS time; no ``VALID UNTIL`` means still valid). Per frequency (``G01`` = L1, ``G02`` = L2) a ``NORTH /
EAST / UP`` line (3F10.2, millimetres) and a ``NOAZI`` line of phase-centre variations (mm) on the
``ZEN1 / ZEN2 / DZEN`` grid. For a satellite the three offsets are the x, y, z of the satellite body frame
(IGS convention: z toward the Earth, y along the solar-panel axis, see
:mod:`fgnav.gnss.satellite_attitude`); for a receiver antenna they are north, east, up of the antenna
reference point.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_text_lines

_GPS_ORIGIN = _dt.datetime(1980, 1, 6)


@dataclass(frozen=True)
class AntennaEntry:
    """One ANTEX antenna block.

    ``antenna_type`` (e.g. ``BLOCK IIA``, or a receiver type with its radome); ``serial`` (``G01`` for a GPS
    satellite); ``svn`` (``G032``); ``valid_from_gps_s`` / ``valid_until_gps_s`` (GPS seconds; -inf / +inf
    when absent); ``pco_m``: frequency code -> (3,) offset in metres (satellite: body x, y, z; receiver:
    north, east, up); ``noazi_m``: frequency code -> phase-centre variation (m) on ``zenith_deg``.
    """

    antenna_type: str
    serial: str
    svn: str
    valid_from_gps_s: float
    valid_until_gps_s: float
    pco_m: dict[str, np.ndarray]
    noazi_m: dict[str, np.ndarray] = field(default_factory=dict)
    zenith_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def is_satellite(self) -> bool:
        """Satellite antennas carry a PRN code (``Gnn``, ``Rnn``...) in the serial field and an SVN code."""
        return len(self.serial) == 3 and self.serial[0].isalpha() and self.serial[1:].isdigit() and bool(self.svn)


def _gps_seconds(path: Path, line_no: int, line: str) -> float:
    try:
        fields = line[:60].split()
        year, month, day, hour, minute = (int(v) for v in fields[:5])
        second = float(fields[5])
    except (ValueError, IndexError) as exc:
        raise FgnavInputError(f"{path}: line {line_no}: field {line[60:].strip()}: bad date "
                              f"{line[:60].strip()!r}") from exc
    stamp = _dt.datetime(year, month, day, hour, minute) - _GPS_ORIGIN
    return stamp.total_seconds() + second


def _floats(path: Path, line_no: int, text: str, what: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError as exc:
        raise FgnavInputError(f"{path}: line {line_no}: field {what}: bad value {text.strip()!r}") from exc


def _normalised_type(antenna_type: str) -> str:
    """Receiver type and radome as one space-separated key ("TRM59800.80 SCIS")."""
    return " ".join(antenna_type.split())


class Antex:
    """The antennas of one ANTEX file: satellites by PRN with validity intervals, receivers by type."""

    def __init__(self, path: Path, entries: list[AntennaEntry]) -> None:
        self.path = path
        self.satellites = [e for e in entries if e.is_satellite]
        self.receivers = {_normalised_type(e.antenna_type): e for e in entries if not e.is_satellite}

    def satellite_entry(self, prn: int, epoch_gps_s: float, system: str = "G") -> AntennaEntry:
        """The satellite antenna valid at ``epoch_gps_s`` (GPS seconds) for PRN ``prn`` of ``system``.

        Raises FgnavInputError naming the file, the PRN and the date when no entry is valid then.
        """
        code = f"{system}{int(prn):02d}"
        for entry in self.satellites:
            if entry.serial == code and entry.valid_from_gps_s <= epoch_gps_s < entry.valid_until_gps_s:
                return entry
        date = (_GPS_ORIGIN + _dt.timedelta(seconds=float(epoch_gps_s))).isoformat(sep=" ")
        raise FgnavInputError(f"{self.path}: no satellite antenna for PRN {code} valid at {date} (GPS time)")

    def satellite_pco(self, prn: int, epoch_gps_s: float, freq: str = "G01") -> np.ndarray:
        """Phase-centre offset (3,) m in the satellite body frame (x, y, z) for ``freq`` (``G01``, ``G02``)."""
        entry = self.satellite_entry(prn, epoch_gps_s, freq[0])
        if freq not in entry.pco_m:
            raise FgnavInputError(f"{self.path}: satellite antenna {entry.serial} ({entry.svn}) has no "
                                  f"frequency {freq!r}")
        return entry.pco_m[freq].copy()

    def receiver_pco(self, antenna_type: str, freq: str = "G01") -> np.ndarray:
        """Receiver antenna offset (3,) m (north, east, up) for ``antenna_type`` (type and radome, e.g.
        ``"TRM59800.80 SCIS"``; a type without radome is looked up with radome ``NONE``)."""
        key = _normalised_type(antenna_type)
        entry = self.receivers.get(key) or self.receivers.get(f"{key} NONE")
        if entry is None:
            raise FgnavInputError(f"{self.path}: no receiver antenna of type {antenna_type!r}")
        if freq not in entry.pco_m:
            raise FgnavInputError(f"{self.path}: receiver antenna {key!r} has no frequency {freq!r}")
        return entry.pco_m[freq].copy()


def read_antex(path: str | Path) -> Antex:
    """Read an ANTEX 1.3/1.4 file (plain or gzip) into an :class:`Antex`.

    Raises FgnavInputError naming file and line for a file that is not ANTEX or a record that does not parse.
    """
    path = Path(path)
    lines = read_text_lines(path, "ANTEX file")
    if not lines or "ANTEX VERSION / SYST" not in lines[0]:
        raise FgnavInputError(f"{path}: line 1: not an ANTEX file (expected 'ANTEX VERSION / SYST'): "
                              f"{(lines[0] if lines else '')[:60]!r}")
    entries: list[AntennaEntry] = []
    current: dict | None = None
    freq: str | None = None
    for i, line in enumerate(lines):
        line_no = i + 1
        label = line[60:80].strip()
        if label == "START OF ANTENNA":
            current = {"antenna_type": "", "serial": "", "svn": "", "valid_from_gps_s": -np.inf,
                       "valid_until_gps_s": np.inf, "pco_m": {}, "noazi_m": {}, "zenith_deg": np.zeros(0)}
            continue
        if current is None:
            continue
        if label == "END OF ANTENNA":
            if not current["antenna_type"]:
                raise FgnavInputError(f"{path}: line {line_no}: antenna without a 'TYPE / SERIAL NO' record")
            entries.append(AntennaEntry(**current))
            current, freq = None, None
        elif label == "TYPE / SERIAL NO":
            current["antenna_type"] = line[0:20].strip()
            current["serial"] = line[20:40].strip()
            current["svn"] = line[40:50].strip()
        elif label == "ZEN1 / ZEN2 / DZEN":
            zen = _floats(path, line_no, line[:60], label)
            if zen.size != 3 or zen[2] <= 0:
                raise FgnavInputError(f"{path}: line {line_no}: field {label}: bad value {line[:60].strip()!r}")
            current["zenith_deg"] = np.arange(zen[0], zen[1] + 0.5 * zen[2], zen[2])
        elif label == "VALID FROM":
            current["valid_from_gps_s"] = _gps_seconds(path, line_no, line)
        elif label == "VALID UNTIL":
            current["valid_until_gps_s"] = _gps_seconds(path, line_no, line)
        elif label == "START OF FREQUENCY":
            freq = line[3:6].strip()
        elif label == "END OF FREQUENCY":
            freq = None
        elif label == "NORTH / EAST / UP" and freq is not None:
            neu = _floats(path, line_no, line[:60], label)
            if neu.size != 3:
                raise FgnavInputError(f"{path}: line {line_no}: field {label}: expected 3 values, got "
                                      f"{line[:60].strip()!r}")
            current["pco_m"][freq] = neu * 1e-3
        elif freq is not None and line[3:8] == "NOAZI":
            current["noazi_m"][freq] = _floats(path, line_no, line[8:], "NOAZI") * 1e-3
    if current is not None:
        raise FgnavInputError(f"{path}: line {len(lines)}: truncated ANTEX file (no 'END OF ANTENNA')")
    if not entries:
        raise FgnavInputError(f"{path}: line {len(lines)}: no antenna in the ANTEX file")
    return Antex(path, entries)
