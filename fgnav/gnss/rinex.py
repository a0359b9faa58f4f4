"""RINEX navigation file reader: GPS broadcast ephemeris records from RINEX 2.x, 3.x and 4.x.

Formats (IGS/RTCM RINEX 2.11, 3.05 and 4.00 format descriptions, "GPS navigation message file"):

- RINEX 2 (``*.YYn``): record = 8 lines; first line ``I2 5(1X,I2) F5.1 3D19.12`` (PRN, epoch of clock
  Toc, af0, af1, af2); then 7 "broadcast orbit" lines ``3X 4D19.12``.
- RINEX 3: first line ``A1 I2.2 1X I4 5(1X,I2.2) 3D19.12`` (``G05 2018 07 29 00 00 00 ...``), then
  7 lines ``4X 4D19.12``; other systems (GLONASS, Galileo, BeiDou, QZSS, IRNSS, SBAS) are skipped
  and counted.
- RINEX 4: records are introduced by ``> EPH G05 LNAV`` lines; GPS LNAV records are read, every other
  record type (CNAV, STO, EOP, ION, other systems) is skipped and counted.

Numbers may use Fortran ``D`` exponents; blank fields read as NaN (a blank or zero fit interval is the
4-hour default of IS-GPS-200 20.3.4.4). A record that cannot be parsed is skipped with a logged warning
naming the file and line; an empty, truncated or non-RINEX file raises
:class:`fgnav.errors.FgnavInputError` naming the file and line.

The returned record arrays are keyed by the IS-GPS-200 parameter names in :data:`RECORD_FIELDS`
(SI units as broadcast: seconds, metres, radians, rad/s; ``sqrt_a`` in m^0.5), plus the absolute
times ``toc_gps_s`` and ``toe_gps_s`` (int64 GPS seconds since 1980-01-06). ``toe_gps_s`` is placed
within half a week of Toc from the Toe seconds-of-week, which resolves week crossovers and any
week-number ambiguity of the file.
"""

from __future__ import annotations

import datetime as _dt
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_text_lines

log = logging.getLogger(__name__)

SECONDS_PER_WEEK = 604800
_GPS_ORIGIN = _dt.date(1980, 1, 6)

RECORD_FIELDS: tuple[str, ...] = (
    "af0", "af1", "af2",
    "iode", "crs", "delta_n", "m0",
    "cuc", "e", "cus", "sqrt_a",
    "toe_sow", "cic", "omega0", "cis",
    "i0", "crc", "omega", "omega_dot",
    "idot", "l2_codes", "week", "l2p_flag",
    "sv_accuracy", "sv_health", "tgd", "iodc",
    "transmission_time", "fit_interval",
)  # fmt: skip
"""Broadcast parameters in RINEX order (after PRN and Toc), named after IS-GPS-200 Table 20-III."""

_N_LINES_GPS = 8
_DEFAULT_FIT_INTERVAL_H = 4.0


@dataclass
class NavData:
    """GPS broadcast records and header fields of one RINEX navigation file.

    ``records``: dict of 1-D arrays (one entry per record): ``prn`` (int64), ``toc_gps_s`` and
    ``toe_gps_s`` (int64 GPS seconds), and every name of :data:`RECORD_FIELDS` (float64).
    ``iono_alpha``/``iono_beta``: Klobuchar coefficients (s, s/semicircle^n) or None.
    ``leap_seconds``: GPS - UTC in s from the header, or None. ``skipped``: count of records skipped
    per kind (``"R"``, ``"E"``, ``"bad"``, ``"G CNAV"``...).
    """

    path: str
    version: float
    records: dict[str, np.ndarray]
    iono_alpha: np.ndarray | None = None
    iono_beta: np.ndarray | None = None
    leap_seconds: int | None = None
    skipped: dict[str, int] = field(default_factory=dict)

    @property
    def n_records(self) -> int:
        return int(self.records["prn"].size)


def _open_text(path: Path) -> list[str]:
    return read_text_lines(path, "RINEX navigation file")


def _to_float(field_text: str) -> float:
    s = field_text.strip()
    if not s:
        return np.nan
    return float(s.replace("D", "E").replace("d", "E"))


def _gps_seconds(year: int, month: int, day: int, hour: int, minute: int, second: float) -> int:
    days = (_dt.date(year, month, day) - _GPS_ORIGIN).days
    return days * 86400 + hour * 3600 + minute * 60 + int(round(second))


def _parse_header(path: Path, lines: list[str]) -> tuple[float, int, dict]:
    """Version, index of the first data line, header fields; raises on a non-RINEX or headerless file."""
    if not lines or not any(ln.strip() for ln in lines):
        raise FgnavInputError(f"{path}: line 1: file is empty, expected a RINEX navigation header")
    first = lines[0]
    if first[60:80].strip() != "RINEX VERSION / TYPE":
        raise FgnavInputError(
            f"{path}: line 1: not a RINEX file (no 'RINEX VERSION / TYPE' label in columns 61-80): "
            f"{first[:60].rstrip()!r}"
        )
    try:
        version = float(first[:9])
    except ValueError as exc:
        raise FgnavInputError(f"{path}: line 1: field version: bad value {first[:9]!r}") from exc
    file_type = first[20:21].upper()
    if file_type != "N":
        raise FgnavInputError(
            f"{path}: line 1: field file type: {first[20:21]!r} is not a GPS/GNSS navigation file ('N')"
        )
    if version < 3.0 and first[40:41].strip() not in ("", "G"):
        raise FgnavInputError(f"{path}: line 1: field satellite system: {first[40:41]!r} is not GPS")
    header: dict = {"iono_alpha": None, "iono_beta": None, "leap_seconds": None}
    for i, line in enumerate(lines):
        label = line[60:80].strip()
        if label == "END OF HEADER":
            return version, i + 1, header
        try:
            if label == "ION ALPHA":
                header["iono_alpha"] = np.array([_to_float(line[2 + 12 * k : 14 + 12 * k]) for k in range(4)])
            elif label == "ION BETA":
                header["iono_beta"] = np.array([_to_float(line[2 + 12 * k : 14 + 12 * k]) for k in range(4)])
            elif label == "IONOSPHERIC CORR" and line[:4] in ("GPSA", "GPSB"):
                coeffs = np.array([_to_float(line[5 + 12 * k : 17 + 12 * k]) for k in range(4)])
                header["iono_alpha" if line[:4] == "GPSA" else "iono_beta"] = coeffs
            elif label == "LEAP SECONDS":
                header["leap_seconds"] = int(line[:6])
        except ValueError as exc:
            raise FgnavInputError(f"{path}: line {i + 1}: field {label}: bad value {line[:60].rstrip()!r}") from exc
    raise FgnavInputError(
        f"{path}: line {len(lines)}: truncated header, no 'END OF HEADER' label before the end of the file"
    )


def _split_records_v2_v3(lines: list[str], start: int, version: float) -> list[tuple[int, str, list[str]]]:
    """(first line number 1-based, kind, lines) per record: a record starts on a non-indented line."""
    records: list[tuple[int, str, list[str]]] = []
    for i in range(start, len(lines)):
        line = lines[i]
        if not line.strip():
            continue
        is_start = line[:2].strip() != "" if version < 3.0 else line[:1] != " "
        if is_start:
            kind = "G" if version < 3.0 else line[0]
            records.append((i + 1, kind, [line]))
        elif records:
            records[-1][2].append(line)
        else:
            records.append((i + 1, "bad", [line]))
    return records


def _split_records_v4(lines: list[str], start: int) -> list[tuple[int, str, list[str]]]:
    records: list[tuple[int, str, list[str]]] = []
    for i in range(start, len(lines)):
        line = lines[i]
        if line.startswith(">"):
            tokens = line[1:].split()
            if len(tokens) >= 3 and tokens[0] == "EPH" and tokens[1].startswith("G") and tokens[2] == "LNAV":
                kind = "G"
            elif len(tokens) >= 3 and tokens[0] == "EPH":
                kind = tokens[1][:1] if not tokens[1].startswith("G") else f"G {tokens[2]}"
            else:
                kind = tokens[0] if tokens else "bad"
            records.append((i + 2, kind, []))
        elif records:
            if line.strip():
                records[-1][2].append(line)
        elif line.strip():
            records.append((i + 1, "bad", [line]))
    return records


def _parse_gps_record(lines: list[str], version: float) -> tuple[int, int, list[float]]:
    """(prn, toc_gps_s, values in RECORD_FIELDS order) of one 8-line GPS record; raises ValueError."""
    if version < 3.0:
        head, first_col, cont_col = lines[0][:22], 22, 3
        tokens = head.split()
        if len(tokens) != 7:
            raise ValueError(f"epoch field {head!r}")
        prn = int(tokens[0])
        year = int(tokens[1])
        year += 1900 if year >= 80 else 2000
    else:
        head, first_col, cont_col = lines[0][:23], 23, 4
        tokens = head.split()
        if len(tokens) != 7 or len(tokens[0]) != 3:
            raise ValueError(f"epoch field {head!r}")
        prn = int(tokens[0][1:])
        year = int(tokens[1])
    month, day, hour, minute = (int(tok) for tok in tokens[2:6])
    second = float(tokens[6])
    toc = _gps_seconds(year, month, day, hour, minute, second)
    values = [_to_float(lines[0][first_col + 19 * k : first_col + 19 * (k + 1)]) for k in range(3)]
    for line in lines[1:]:
        values.extend(_to_float(line[cont_col + 19 * k : cont_col + 19 * (k + 1)]) for k in range(4))
    values = values[: len(RECORD_FIELDS)]
    if not 1 <= prn <= 63:
        raise ValueError(f"PRN {prn}")
    return prn, toc, values


_REQUIRED_FINITE = ("af0", "af1", "af2", "crs", "delta_n", "m0", "cuc", "e", "cus", "sqrt_a", "toe_sow",
                    "cic", "omega0", "cis", "i0", "crc", "omega", "omega_dot", "idot")  # fmt: skip


def read_rinex_nav(path: str | Path) -> NavData:
    """Read the GPS broadcast ephemeris records of a RINEX 2/3/4 navigation file (plain or gzip).

    Returns a :class:`NavData`. Records of other systems are counted in ``skipped`` and reported in one
    INFO log line; unreadable records are skipped with a WARNING naming file and line. Raises
    :class:`FgnavInputError` (naming file and line) for an empty, truncated or non-RINEX file, or a file
    without any GPS record.
    """
    path = Path(path)
    lines = _open_text(path)
    version, data_start, header = _parse_header(path, lines)
    if version >= 4.0:
        blocks = _split_records_v4(lines, data_start)
    else:
        blocks = _split_records_v2_v3(lines, data_start, version)

    skipped: dict[str, int] = {}
    prns: list[int] = []
    tocs: list[int] = []
    rows: list[list[float]] = []
    line_nos: list[int] = []
    for index, (line_no, kind, block) in enumerate(blocks):
        if kind != "G":
            skipped[kind] = skipped.get(kind, 0) + 1
            if kind == "bad":
                log.warning("%s: line %d: text outside any navigation record, skipped", path, line_no)
            continue
        n_lines = len(block)
        if n_lines != _N_LINES_GPS:
            if index == len(blocks) - 1 and n_lines < _N_LINES_GPS:
                raise FgnavInputError(
                    f"{path}: line {line_no + n_lines - 1}: truncated file, the GPS record starting at line "
                    f"{line_no} has {n_lines} of {_N_LINES_GPS} lines"
                )
            log.warning("%s: line %d: GPS record with %d lines (expected %d), skipped", path, line_no, n_lines,
                        _N_LINES_GPS)
            skipped["bad"] = skipped.get("bad", 0) + 1
            continue
        try:
            prn, toc, values = _parse_gps_record(block, version)
        except (ValueError, IndexError) as exc:
            log.warning("%s: line %d: unreadable GPS record (%s), skipped", path, line_no, exc)
            skipped["bad"] = skipped.get("bad", 0) + 1
            continue
        values += [np.nan] * (len(RECORD_FIELDS) - len(values))
        prns.append(prn)
        tocs.append(toc)
        line_nos.append(line_no)
        rows.append(values)

    if not rows:
        raise FgnavInputError(f"{path}: line {len(lines)}: no GPS ephemeris record in the file")

    table = np.array(rows, dtype=np.float64)
    records: dict[str, np.ndarray] = {"prn": np.array(prns, dtype=np.int64)}
    for k, name in enumerate(RECORD_FIELDS):
        records[name] = table[:, k]

    finite = np.ones(table.shape[0], dtype=bool)
    for name in _REQUIRED_FINITE:
        finite &= np.isfinite(records[name])
    finite &= records["sqrt_a"] > 0
    if not finite.all():
        for k in np.flatnonzero(~finite):
            log.warning("%s: line %d: GPS record PRN %02d has blank or invalid orbit fields, skipped", path,
                        line_nos[k], records["prn"][k])
        skipped["bad"] = skipped.get("bad", 0) + int((~finite).sum())
        records = {name: arr[finite] for name, arr in records.items()}
        tocs = [toc for toc, ok in zip(tocs, finite, strict=True) if ok]
        if not finite.any():
            raise FgnavInputError(f"{path}: line {len(lines)}: no valid GPS ephemeris record in the file")

    toc_abs = np.array(tocs, dtype=np.int64)
    toc_sow = np.mod(toc_abs, SECONDS_PER_WEEK)
    toe_sow = np.round(records["toe_sow"]).astype(np.int64)
    shift = np.mod(toe_sow - toc_sow + SECONDS_PER_WEEK // 2, SECONDS_PER_WEEK) - SECONDS_PER_WEEK // 2
    records["toc_gps_s"] = toc_abs
    records["toe_gps_s"] = toc_abs + shift
    fit = records["fit_interval"]
    records["fit_interval"] = np.where(np.isfinite(fit) & (fit >= _DEFAULT_FIT_INTERVAL_H), fit,
                                       _DEFAULT_FIT_INTERVAL_H)
    for name in ("sv_health", "iode", "iodc", "tgd", "sv_accuracy", "l2_codes", "l2p_flag", "week"):
        records[name] = np.nan_to_num(records[name], nan=0.0)

    others = {k: v for k, v in skipped.items() if k != "bad"}
    if others:
        log.info("%s: %d GPS records read; skipped %s", path, records["prn"].size,
                 ", ".join(f"{v} {k}" for k, v in sorted(others.items())))
    return NavData(
        path=str(path),
        version=version,
        records=records,
        iono_alpha=header["iono_alpha"],
        iono_beta=header["iono_beta"],
        leap_seconds=header["leap_seconds"],
        skipped=skipped,
    )
