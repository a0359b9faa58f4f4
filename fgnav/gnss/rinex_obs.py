"""RINEX observation files (receiver logs): reader for RINEX 2.10-2.20 and 3.0x, writer for 2.11 and 3.04.

Formats (IGS/RTCM "RINEX: The Receiver Independent Exchange Format", versions 2.11 and 3.04; 2.20 adds the
spaceborne observation types such as ``LA``/``SA``):

- RINEX 2 epoch line ``1X,I2.2,4(1X,I2),F11.7,2X,I1,I3,12(A1,I2),F12.9``: two-digit year, month, day,
  hour, minute, seconds, epoch flag, number of satellites, up to 12 satellites (continued in columns 33-68
  of the next lines), receiver clock offset in seconds (columns 69-80, optional). A blank system letter
  means the file's system (GPS for GPS and mixed files). Each satellite then has ``ceil(n_types / 5)``
  lines of ``5(F14.3,I1,I1)``: value, loss-of-lock indicator (LLI), signal strength (SSI).
- RINEX 3 epoch line ``'>',1X,I4,4(1X,I2.2),F11.7,2X,I1,I3,6X,F15.12`` then one line per satellite:
  ``A1,I2.2`` (``G05``) and ``m(F14.3,I1,I1)`` with the types of ``SYS / # / OBS TYPES`` of its system.
- Epoch flags: 0 (OK) and 1 (power failure since the previous epoch) are data epochs and are kept (the flag
  is stored per row); 2-5 are event records followed by ``n`` special lines (a flag-4 record may redefine
  the RINEX 2 observation types, which is honoured); 6 is a cycle-slip record (satellite records, skipped).

Plain text, gzip (magic ``1f 8b``), Unix compress (magic ``1f 9d``) and Hatanaka Compact RINEX 1.0/3.0
(first line ``CRINEX VERS   / TYPE``, expanded with ``hatanaka.decompress``) are recognised by their
content, not by the file name. Epoch times are converted from the file's time system to GPS seconds since
1980-01-06 (GPS, QZSS and Galileo system times are GPS time to within nanoseconds; BeiDou time is GPS - 14 s;
GLONASS and UTC time tags are refused). The fraction of the epoch second (F11.7) is kept exactly: ``t_tag``
is (integer seconds since ``epoch_gps_s``) + fraction.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import hatanaka
import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_bytes_gunzipped

_GPS_ORIGIN = _dt.datetime(1980, 1, 6)
_FIELD = 16  # F14.3 value + LLI digit + SSI digit
_VALUE = 14
_TYPES_PER_LINE_V2 = 5
_SATS_PER_LINE_V2 = 12

#: Offset added to a calendar epoch in the file's time system to get GPS time (s).
_TIME_SYSTEM_TO_GPS_S = {"GPS": 0, "QZS": 0, "GAL": 0, "IRN": 0, "BDT": 14}
_TIME_SYSTEM_NOTES = {
    "GAL": "Galileo system time taken as GPS time (the two are steered to within tens of nanoseconds)",
    "BDT": "BeiDou time converted to GPS time by +14 s",
}
_DEFAULT_TIME_SYSTEM = {"R": "GLO", "E": "GAL", "C": "BDT", "J": "QZS", "I": "IRN"}


@dataclass(frozen=True)
class RinexObs:
    """Observation records of one RINEX file, one row per epoch and satellite, sorted by time, system, PRN.

    ``epoch_gps_s``: integer GPS second (since 1980-01-06) of the first data epoch (floor); ``t_tag`` (M)
    the epoch as tagged in the file, in seconds since it (receiver time when the receiver did not steer its
    clock; see ``clock_offset``). ``system`` (M) uint8 ASCII letter, ``prn`` (M) int16. ``values``: code ->
    (M,) float64 in the file's units (m, cycles, Hz, dB-Hz or receiver units), NaN where blank or where the
    row's system has no such type. ``lli``/``ssi``: code -> (M,) int8, 0 where blank, present only for codes
    with a non-zero flag. ``epoch_flag`` (M) int8 (0 or 1). ``clock_offset`` (M) float64 receiver clock
    offset of the epoch line in s, NaN when absent. ``header``: marker, receiver, antenna, approx_position
    (3,) m, antenna_delta_hen (3,) m, interval (s or None), time_system, rcv_clock_offs_appl (bool or
    None), obs_types (system letter -> tuple of codes; RINEX 2 files list their one set under every system
    letter they use), leap_seconds (int or None). ``counts``: rows per system letter and ``epochs``,
    ``power_failure_epochs``, ``event_records``, ``cycle_slip_records``."""

    version: float
    epoch_gps_s: int
    t_tag: np.ndarray
    system: np.ndarray
    prn: np.ndarray
    values: dict[str, np.ndarray]
    lli: dict[str, np.ndarray]
    ssi: dict[str, np.ndarray]
    epoch_flag: np.ndarray
    clock_offset: np.ndarray
    header: dict
    counts: dict

    def __len__(self) -> int:
        return int(self.t_tag.size)


# ----------------------------------------------------------------------------------------------- reading


def _decompressed_lines(path: Path) -> list[str]:
    """Lines of a plain, gzip, Unix-compress or Hatanaka file, decided by the first bytes (``hatanaka.decompress``
    expands a Unix-compress stream and the Compact RINEX inside it in one call)."""
    raw = read_bytes_gunzipped(path, "RINEX observation file")
    if raw[:2] == b"\x1f\x9d" or raw[60:80].startswith(b"CRINEX VERS"):
        try:
            raw = hatanaka.decompress(raw)
        except Exception as exc:  # hatanaka raises its own exception type and ValueError
            kind = "Unix compress" if raw[:2] == b"\x1f\x9d" else "Hatanaka (Compact RINEX)"
            raise FgnavInputError(f"{path}: corrupt or truncated {kind} data ({exc})") from exc
    return raw.decode("latin-1").splitlines()


def _float_or_nan(text: str) -> float:
    s = text.strip()
    return float(s.replace("D", "E")) if s else math.nan


def _header_floats(path: Path, lineno: int, line: str, n: int, width: int, what: str) -> np.ndarray:
    try:
        return np.array([_float_or_nan(line[k * width : (k + 1) * width]) for k in range(n)])
    except ValueError:
        raise FgnavInputError(f"{path}: line {lineno}: {what}: bad value {line[:60].rstrip()!r}") from None


def _header_int(path: Path, lineno: int, text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise FgnavInputError(f"{path}: line {lineno}: {what}: bad value {text.strip()!r}") from None


def _type_list(path: Path, lines: list[str], i: int, label: str, n: int, first: int, width: int,
               per_line: int) -> tuple[list[str], int]:
    """The ``n`` observation codes of a type-list header record and its continuation lines from line index
    i: ``per_line`` fields of ``width`` columns (code in the last 2 or 3) from column ``first``; (codes, next i)."""
    codes: list[str] = []
    while len(codes) < n:
        if i >= len(lines) or lines[i][60:80].strip() != label:
            raise FgnavInputError(f"{path}: line {i + 1}: {label} announces {n} types, found {len(codes)}: {codes}")
        line = lines[i]
        count = min(per_line, n - len(codes))
        codes += [line[first + width * k: first + width * (k + 1)].strip() for k in range(count)]
        i += 1
    return codes, i


def _parse_types_v2(path: Path, lines: list[str], i: int) -> tuple[tuple[str, ...], int]:
    """``# / TYPES OF OBSERV`` (I6, 9(4X,A2), continued with 6X, 9(4X,A2)) from line index i; (types, next i)."""
    n = _header_int(path, i + 1, lines[i][:6], "# / TYPES OF OBSERV count")
    codes, i = _type_list(path, lines, i, "# / TYPES OF OBSERV", n, 6, 6, 9)
    if any(not c for c in codes):
        raise FgnavInputError(f"{path}: line {i}: # / TYPES OF OBSERV has a blank type: {codes}")
    return tuple(codes), i


def _parse_types_v3(path: Path, lines: list[str], i: int) -> tuple[str, tuple[str, ...], int]:
    """``SYS / # / OBS TYPES`` (A1,2X,I3,13(1X,A3), continued with 6X,13(1X,A3)); (system, types, next i)."""
    system = lines[i][0]
    n = _header_int(path, i + 1, lines[i][3:6], "SYS / # / OBS TYPES count")
    codes, i = _type_list(path, lines, i, "SYS / # / OBS TYPES", n, 6, 4, 13)
    if any(len(c) != 3 for c in codes):
        raise FgnavInputError(f"{path}: line {i}: SYS / # / OBS TYPES of {system!r} has a malformed type: {codes}")
    return system, tuple(codes), i


def _parse_header(path: Path, lines: list[str]) -> tuple[dict, int]:
    """Header fields and the index of the first line after ``END OF HEADER``."""
    if not any(ln.strip() for ln in lines):
        raise FgnavInputError(f"{path}: line 1: file is empty, expected a RINEX observation header")
    first = lines[0]
    if first[60:80].strip() != "RINEX VERSION / TYPE":
        raise FgnavInputError(f"{path}: line 1: not a RINEX file (no 'RINEX VERSION / TYPE' label in columns "
                              f"61-80): {first[:80].rstrip()!r}")
    try:
        version = float(first[:9])
    except ValueError:
        raise FgnavInputError(f"{path}: line 1: RINEX version: bad value {first[:9].strip()!r}") from None
    if first[20:21].upper() != "O":
        raise FgnavInputError(f"{path}: line 1: file type {first[20:21]!r} is not an observation file ('O')")
    if not (2.0 <= version < 4.0):
        raise FgnavInputError(f"{path}: line 1: RINEX version {version} is not 2.x or 3.x")
    file_system = first[40:41].strip().upper() or "G"
    header: dict = {
        "version": version, "file_system": file_system, "marker": "", "receiver": "", "antenna": "",
        "approx_position": np.full(3, np.nan), "antenna_delta_hen": np.zeros(3), "interval": None,
        "time_system": None, "rcv_clock_offs_appl": None, "obs_types": {}, "leap_seconds": None,
        "scale_factors": {},
    }  # fmt: skip
    types_v2: tuple[str, ...] = ()
    i = 1
    while i < len(lines):
        line = lines[i]
        label = line[60:80].strip()
        if label == "END OF HEADER":
            break
        if label == "# / TYPES OF OBSERV" and version < 3.0:
            types_v2, i = _parse_types_v2(path, lines, i)
            continue
        if label == "SYS / # / OBS TYPES" and version >= 3.0:
            system, codes, i = _parse_types_v3(path, lines, i)
            header["obs_types"][system] = codes
            continue
        if label == "MARKER NAME":
            header["marker"] = line[:60].strip()
        elif label == "REC # / TYPE / VERS":
            header["receiver"] = line[20:40].strip()
        elif label == "ANT # / TYPE":
            header["antenna"] = line[20:40].strip()
        elif label == "APPROX POSITION XYZ":
            header["approx_position"] = _header_floats(path, i + 1, line, 3, 14, label)
        elif label == "ANTENNA: DELTA H/E/N":
            header["antenna_delta_hen"] = _header_floats(path, i + 1, line, 3, 14, label)
        elif label == "INTERVAL":
            header["interval"] = float(_header_floats(path, i + 1, line, 1, 10, label)[0])
        elif label == "TIME OF FIRST OBS":
            header["time_system"] = line[48:51].strip() or None
        elif label == "RCV CLOCK OFFS APPL":
            header["rcv_clock_offs_appl"] = bool(_header_int(path, i + 1, line[:6], label))
        elif label == "LEAP SECONDS":
            header["leap_seconds"] = _header_int(path, i + 1, line[:6], label)
        elif label == "SYS / SCALE FACTOR" and line[:1].strip():
            factor = _header_int(path, i + 1, line[2:6], label)
            n = _header_int(path, i + 1, line[8:10], label) if line[8:10].strip() else 0
            codes = [line[11 + 4 * k : 14 + 4 * k].strip() for k in range(n)]
            header["scale_factors"][line[0]] = {c: factor for c in codes} if n else {"*": factor}
        i += 1
    else:
        raise FgnavInputError(f"{path}: line {len(lines)}: truncated header, no 'END OF HEADER' label before "
                              f"the end of the file")
    if version < 3.0:
        if not types_v2:
            raise FgnavInputError(f"{path}: line {i + 1}: header has no '# / TYPES OF OBSERV'")
        header["obs_types"] = {"*": types_v2}
    elif not header["obs_types"]:
        raise FgnavInputError(f"{path}: line {i + 1}: header has no 'SYS / # / OBS TYPES'")
    if header["time_system"] is None:
        header["time_system"] = _DEFAULT_TIME_SYSTEM.get(file_system, "GPS")
    ts = header["time_system"]
    if ts not in _TIME_SYSTEM_TO_GPS_S:
        raise FgnavInputError(f"{path}: TIME OF FIRST OBS: time system {ts!r} is not supported (GPS, QZS, GAL, "
                              f"IRN, BDT); GLONASS/UTC-tagged files need a leap-second table")
    if ts in _TIME_SYSTEM_NOTES:
        header["time_system_note"] = _TIME_SYSTEM_NOTES[ts]
    return header, i + 1


def _gps_seconds(path: Path, lineno: int, line: str, fields: tuple[str, ...], time_offset_s: int
                 ) -> tuple[int, float]:
    """(integer GPS seconds, fraction of the second) of an epoch's calendar fields (year .. seconds text)."""
    try:
        year, month, day, hour, minute = (int(f) for f in fields[:5])
        whole, dot, frac = fields[5].strip().partition(".")
        if not dot or not frac.isdigit():
            raise ValueError
        second = int(whole)
        if year < 100:
            year += 2000 if year < 80 else 1900
        days = (_dt.datetime(year, month, day) - _GPS_ORIGIN).days
    except ValueError:
        raise FgnavInputError(f"{path}: line {lineno}: epoch line does not parse: {line.rstrip()!r}") from None
    if not (0 <= hour < 24 and 0 <= minute < 60 and 0 <= second <= 60):
        raise FgnavInputError(f"{path}: line {lineno}: epoch time out of range: {line.rstrip()!r}")
    return days * 86400 + hour * 3600 + minute * 60 + second + time_offset_s, float("0." + frac)


class _Rows:
    """Per-satellite record texts of one observation-type set, parsed into columns at the end."""

    def __init__(self, codes: tuple[str, ...]) -> None:
        self.codes = codes
        self.width = _FIELD * len(codes)
        self.texts: list[str] = []
        self.linenos: list[int] = []
        self.index: list[int] = []  # row number in the file-wide arrays


def _flag_digits(path: Path, chars: np.ndarray, rows: _Rows, what: str) -> np.ndarray:
    """LLI or SSI characters -> int8 digits (blank -> 0); a non-digit names its line and column."""
    digits = chars.astype(np.int16) - ord("0")
    bad = (chars != ord(" ")) & ((digits < 0) | (digits > 9))
    if bad.any():
        r, k = np.argwhere(bad)[0]
        raise FgnavInputError(f"{path}: {_where(rows, r, k, 14 if what == 'LLI' else 15)}: {what} flag of "
                              f"{rows.codes[k]} is not a digit: {chr(chars[r, k])!r}")
    return np.where(chars == ord(" "), 0, digits).astype(np.int8)


def _where(rows: _Rows, r: int, k: int, offset: int) -> str:
    """'line L, column C' (1-based) of character ``offset`` of field k of record r."""
    lineno, first_col = rows.linenos[r]
    if first_col == 0:  # RINEX 2: five fields per line
        return f"line {lineno + k // _TYPES_PER_LINE_V2}, column {(k % _TYPES_PER_LINE_V2) * _FIELD + offset + 1}"
    return f"line {lineno}, column {first_col + k * _FIELD + offset + 1}"


def _parse_rows(path: Path, rows: _Rows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values (n, k) float64, lli (n, k) int8, ssi (n, k) int8) of fixed-width record texts."""
    n, k = len(rows.texts), len(rows.codes)
    block = np.frombuffer("".join(rows.texts).encode("latin-1"), dtype=np.uint8).reshape(n, k, _FIELD)
    number_bytes = np.ascontiguousarray(block[:, :, :_VALUE])
    blank = (number_bytes == ord(" ")).all(axis=2)
    numbers = number_bytes.view(f"S{_VALUE}").reshape(n, k).copy()
    numbers[blank] = b"nan"
    try:
        values = numbers.astype(np.float64)
    except ValueError:
        for r in range(n):
            for j in range(k):
                try:
                    float(numbers[r, j])
                except ValueError:
                    text = numbers[r, j].decode("latin-1")
                    raise FgnavInputError(f"{path}: {_where(rows, r, j, 0)}: value of {rows.codes[j]} is not a "
                                          f"number: {text!r}") from None
        raise
    if np.isinf(values).any() or (np.isnan(values) & ~blank).any():
        r, j = np.argwhere(~np.isfinite(values) & ~blank)[0]
        raise FgnavInputError(f"{path}: {_where(rows, r, j, 0)}: value of {rows.codes[j]} is not a finite "
                              f"number: {numbers[r, j].decode('latin-1')!r}")
    return values, _flag_digits(path, block[:, :, 14], rows, "LLI"), _flag_digits(path, block[:, :, 15], rows, "SSI")


class _EpochRecords:
    """What the epoch loop collects: per-row epoch facts plus the record texts grouped by type set."""

    def __init__(self) -> None:
        self.t_int: list[int] = []
        self.t_frac: list[float] = []
        self.system: list[int] = []
        self.prn: list[int] = []
        self.flag: list[int] = []
        self.clock: list[float] = []
        self.groups: dict[tuple[str, ...], _Rows] = {}
        self.counts = {"epochs": 0, "power_failure_epochs": 0, "event_records": 0, "cycle_slip_records": 0}

    def add(self, codes: tuple[str, ...], texts: list[str], linenos: list[tuple[int, int]],
            epoch: tuple[int, float, int, float], systems: list[int], prns: list[int]) -> None:
        """Satellite records of one epoch sharing one type list (``linenos``: (line, first column))."""
        rows = self.groups.get(codes)
        if rows is None:
            rows = self.groups[codes] = _Rows(codes)
        width = rows.width
        rows.texts += [text.ljust(width)[:width] for text in texts]
        rows.linenos += linenos
        first, n = len(self.t_int), len(texts)
        rows.index += range(first, first + n)
        self.t_int += [epoch[0]] * n
        self.t_frac += [epoch[1]] * n
        self.flag += [epoch[2]] * n
        self.clock += [epoch[3]] * n
        self.system += systems
        self.prn += prns


def _need_lines(path: Path, lines: list[str], end: int, lineno: int, what: str) -> None:
    if end > len(lines):
        raise FgnavInputError(f"{path}: line {lineno}: truncated file: {what} needs lines up to {end}, the file "
                              f"ends at line {len(lines)}")


def _satellite(path: Path, lineno: int, token: str, default_system: str, line: str) -> tuple[str, int]:
    system = token[0] if token[0] != " " else default_system
    try:
        prn = int(token[1:3])
    except ValueError:
        raise FgnavInputError(f"{path}: line {lineno}: satellite {token!r} does not parse: {line.rstrip()!r}"
                              ) from None
    if not system.isalpha():
        raise FgnavInputError(f"{path}: line {lineno}: satellite {token!r} has no system letter: {line.rstrip()!r}")
    return system.upper(), prn


def _read_epochs_v2(path: Path, lines: list[str], i: int, header: dict, out: _EpochRecords) -> None:
    codes = header["obs_types"]["*"]
    default_system = header["file_system"] if header["file_system"] != "M" else "G"
    offset = _TIME_SYSTEM_TO_GPS_S[header["time_system"]]
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        lineno = i + 1
        flag_text, count_text = line[28:29], line[29:32]
        if not flag_text.isdigit() or not count_text.strip().isdigit() or line[26:28].strip():
            raise FgnavInputError(f"{path}: line {lineno}: epoch line does not parse (or the satellite count of "
                                  f"the previous epoch does not match its records): {line.rstrip()!r}")
        flag, n = int(flag_text), int(count_text)
        if 2 <= flag <= 5:
            _need_lines(path, lines, i + 1 + n, lineno, f"event record (flag {flag}) of {n} lines")
            special = lines[i + 1 : i + 1 + n]
            if flag == 4 and any(s[60:80].strip() == "# / TYPES OF OBSERV" for s in special):
                j = next(j for j, s in enumerate(special) if s[60:80].strip() == "# / TYPES OF OBSERV")
                codes, _ = _parse_types_v2(path, lines, i + 1 + j)
                header["obs_types"]["*"] = codes
            out.counts["event_records"] += 1
            i += 1 + n
            continue
        if flag > 6:
            raise FgnavInputError(f"{path}: line {lineno}: epoch flag {flag} is not 0-6: {line.rstrip()!r}")
        n_sat_lines = max(1, -(-n // _SATS_PER_LINE_V2))
        n_obs_lines = -(-len(codes) // _TYPES_PER_LINE_V2)
        end = i + n_sat_lines + n * n_obs_lines
        _need_lines(path, lines, end, lineno, f"epoch of {n} satellites")
        if flag == 6:
            out.counts["cycle_slip_records"] += 1
            i = end
            continue
        t_int, t_frac = _gps_seconds(path, lineno, line, (line[1:3], line[4:6], line[7:9], line[10:12],
                                                          line[13:15], line[15:26]), offset)
        try:
            clock = _float_or_nan(line[68:80])
        except ValueError:
            raise FgnavInputError(f"{path}: line {lineno}, column 69: receiver clock offset does not parse: "
                                  f"{line[68:80]!r}") from None
        sat_text = "".join(lines[i + j][32:68].ljust(36) for j in range(n_sat_lines))
        epoch = (t_int, t_frac, flag, clock)
        out.counts["epochs"] += 1
        out.counts["power_failure_epochs"] += flag == 1
        first = i + n_sat_lines
        systems, prns, texts, linenos = [], [], [], []
        for s in range(n):
            token = sat_text[3 * s : 3 * s + 3]
            if not token.strip():
                raise FgnavInputError(f"{path}: line {lineno}: epoch announces {n} satellites, lists {s}: "
                                      f"{line.rstrip()!r}")
            system, prn = _satellite(path, lineno + s // _SATS_PER_LINE_V2, token, default_system, line)
            systems.append(ord(system))
            prns.append(prn)
            start = first + s * n_obs_lines
            texts.append("".join([lines[j].ljust(80)[:80] for j in range(start, start + n_obs_lines)]))
            linenos.append((start + 1, 0))
        out.add(codes, texts, linenos, epoch, systems, prns)
        i = end


def _read_epochs_v3(path: Path, lines: list[str], i: int, header: dict, out: _EpochRecords) -> None:
    obs_types = header["obs_types"]
    offset = _TIME_SYSTEM_TO_GPS_S[header["time_system"]]
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        lineno = i + 1
        if line[:1] != ">":
            raise FgnavInputError(f"{path}: line {lineno}: expected an epoch line starting with '>' (or the "
                                  f"satellite count of the previous epoch does not match): {line.rstrip()!r}")
        flag_text, count_text = line[31:32], line[32:35]
        if not flag_text.isdigit() or not count_text.strip().isdigit():
            raise FgnavInputError(f"{path}: line {lineno}: epoch line does not parse: {line.rstrip()!r}")
        flag, n = int(flag_text), int(count_text)
        _need_lines(path, lines, i + 1 + n, lineno, f"epoch (flag {flag}) of {n} records")
        if 2 <= flag <= 6:
            out.counts["event_records" if flag < 6 else "cycle_slip_records"] += 1
            i += 1 + n
            continue
        if flag > 6:
            raise FgnavInputError(f"{path}: line {lineno}: epoch flag {flag} is not 0-6: {line.rstrip()!r}")
        t_int, t_frac = _gps_seconds(path, lineno, line, (line[2:6], line[7:9], line[10:12], line[13:15],
                                                          line[16:18], line[18:29]), offset)
        try:
            clock = _float_or_nan(line[41:56])
        except ValueError:
            raise FgnavInputError(f"{path}: line {lineno}, column 42: receiver clock offset does not parse: "
                                  f"{line[41:56]!r}") from None
        epoch = (t_int, t_frac, flag, clock)
        out.counts["epochs"] += 1
        out.counts["power_failure_epochs"] += flag == 1
        for j in range(i + 1, i + 1 + n):
            sat_line = lines[j]
            if sat_line[:1] == ">":
                raise FgnavInputError(f"{path}: line {j + 1}: epoch at line {lineno} announces {n} satellites, "
                                      f"found {j - i - 1}")
            system, prn = _satellite(path, j + 1, sat_line[:3], "G", sat_line)
            codes = obs_types.get(system)
            if codes is None:
                raise FgnavInputError(f"{path}: line {j + 1}: system {system!r} has no SYS / # / OBS TYPES in "
                                      f"the header")
            out.add(codes, [sat_line[3:]], [(j + 1, 3)], epoch, [ord(system)], [prn])
        i += 1 + n


def read_rinex_obs(path: str | Path) -> RinexObs:
    """Read a RINEX 2.10/2.11/2.20 or 3.0x observation file (plain, gzip, Unix compress or Hatanaka).

    Bad input raises :class:`fgnav.errors.FgnavInputError` naming the file, the line (and column for a
    value) and the offending text."""
    path = Path(path)
    lines = _decompressed_lines(path)
    header, start = _parse_header(path, lines)
    out = _EpochRecords()
    if header["version"] < 3.0:
        _read_epochs_v2(path, lines, start, header, out)
    else:
        _read_epochs_v3(path, lines, start, header, out)
    if not out.t_int:
        raise FgnavInputError(f"{path}: line {len(lines)}: no observation epoch after the header")

    m = len(out.t_int)
    all_codes: list[str] = []
    for codes in out.groups:
        all_codes += [c for c in codes if c not in all_codes]
    values = {c: np.full(m, np.nan) for c in all_codes}
    lli = {c: np.zeros(m, np.int8) for c in all_codes}
    ssi = {c: np.zeros(m, np.int8) for c in all_codes}
    system = np.array(out.system, dtype=np.uint8)
    for rows in out.groups.values():
        v, flags_lli, flags_ssi = _parse_rows(path, rows)
        index = np.array(rows.index)
        for k, code in enumerate(rows.codes):
            values[code][index] = v[:, k]
            lli[code][index] = flags_lli[:, k]
            ssi[code][index] = flags_ssi[:, k]
    for sys_letter, factors in header["scale_factors"].items():
        on_system = system == ord(sys_letter)
        for code in values:
            factor = factors.get(code, factors.get("*"))
            if factor:
                values[code][on_system] /= factor

    t_int = np.array(out.t_int, dtype=np.int64)
    epoch_gps_s = int(t_int.min())
    t_tag = (t_int - epoch_gps_s).astype(np.float64) + np.array(out.t_frac)
    prn = np.array(out.prn, dtype=np.int16)
    order = np.lexsort((prn, system, t_tag))
    if header["version"] < 3.0:
        types = header["obs_types"].pop("*")
        header["obs_types"] = {chr(s): types for s in np.unique(system)}
    header.pop("scale_factors")
    counts = {chr(s): int(c) for s, c in zip(*np.unique(system, return_counts=True), strict=True)}
    counts.update(out.counts)
    return RinexObs(
        version=header.pop("version"), epoch_gps_s=epoch_gps_s, t_tag=t_tag[order], system=system[order],
        prn=prn[order], values={c: v[order] for c, v in values.items()},
        lli={c: f[order] for c, f in lli.items() if f.any()}, ssi={c: f[order] for c, f in ssi.items() if f.any()},
        epoch_flag=np.array(out.flag, dtype=np.int8)[order], clock_offset=np.array(out.clock)[order],
        header=header, counts=counts,
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------- writing

WRITE_VERSIONS = (2.11, 3.04)


def _header_line(content: str, label: str) -> str:
    return f"{content:<60.60s}{label:<20s}"


def _calendar(gps_s: int) -> _dt.datetime:
    return _GPS_ORIGIN + _dt.timedelta(seconds=int(gps_s))


def _epoch_seconds_text(when: _dt.datetime, frac_ticks: int) -> str:
    """F11.7 seconds of an epoch from its whole second and the fraction in units of 1e-7 s."""
    return f"{when.second:3d}.{frac_ticks:07d}"


def _column_fields(obs: RinexObs, code: str) -> list[str]:
    """The F14.3,I1,I1 field of ``code`` on every row; NaN is a blank value and a zero flag a blank digit."""
    values = obs.values[code]
    too_wide = np.abs(values) >= 1e10
    if too_wide.any():
        raise ValueError(f"observation {code} value {values[too_wide][0]!r} does not fit the F14.3 field of RINEX")
    digits = [" "] + [str(d) for d in range(1, 10)]
    zeros = np.zeros(values.size, np.int8)
    lli = [digits[d] for d in obs.lli.get(code, zeros).tolist()]
    ssi = [digits[d] for d in obs.ssi.get(code, zeros).tolist()]
    numbers = [" " * _VALUE if v != v else f"{v:14.3f}" for v in values.tolist()]
    return [n + a + b for n, a, b in zip(numbers, lli, ssi, strict=True)]


def _codes_by_system(obs: RinexObs, version: float, code_map: dict[str, str]) -> dict[str, list[tuple[str, str]]]:
    """(source code, written code) pairs per system letter present in ``obs``."""
    pairs: dict[str, list[tuple[str, str]]] = {}
    for s in np.unique(obs.system):
        letter = chr(int(s))
        on = obs.system == s
        source = obs.header.get("obs_types", {}).get(letter)
        if source is None:
            source = [c for c, v in obs.values.items() if np.isfinite(v[on]).any()]
        pairs[letter] = [(c, code_map.get(c, c)) for c in source if c in obs.values]
    width = 3 if version >= 3.0 else 2
    for letter, codes in pairs.items():
        bad = [w for _, w in codes if len(w) != width and not (width == 2 and len(w) == 1)]
        if bad:
            raise ValueError(f"RINEX {version} needs {width}-character observation codes; system {letter} has "
                             f"{bad} (pass code_map to rename them)")
    return pairs


def _header_lines(obs: RinexObs, version: float, pairs: dict[str, list[tuple[str, str]]]) -> list[str]:
    h = obs.header
    letters = sorted(pairs)
    system_field = letters[0] if len(letters) == 1 else "M"
    out = [
        _header_line(f"{version:9.2f}{'':11s}{'OBSERVATION DATA':20s}{system_field}", "RINEX VERSION / TYPE"),
        _header_line(f"{'fgnav':20s}{'':20s}{'':20s}", "PGM / RUN BY / DATE"),
        _header_line(h.get("marker", "") or "UNKNOWN", "MARKER NAME"),
        _header_line(f"{'':20s}{h.get('receiver', ''):20.20s}", "REC # / TYPE / VERS"),
        _header_line(f"{'':20s}{h.get('antenna', ''):20.20s}", "ANT # / TYPE"),
    ]
    xyz = np.nan_to_num(np.asarray(h.get("approx_position", np.zeros(3)), dtype=float))
    hen = np.nan_to_num(np.asarray(h.get("antenna_delta_hen", np.zeros(3)), dtype=float))
    out.append(_header_line("".join(f"{x:14.4f}" for x in xyz), "APPROX POSITION XYZ"))
    out.append(_header_line("".join(f"{x:14.4f}" for x in hen), "ANTENNA: DELTA H/E/N"))
    if version < 3.0:
        out.append(_header_line(f"{1:6d}{1:6d}", "WAVELENGTH FACT L1/2"))
        codes = [w for _, w in _v2_pairs(pairs)]
        for k in range(0, max(len(codes), 1), 9):
            lead = f"{len(codes):6d}" if k == 0 else " " * 6
            out.append(_header_line(lead + "".join(f"{c:>6s}" for c in codes[k : k + 9]), "# / TYPES OF OBSERV"))
    else:
        for letter in letters:
            codes = [w for _, w in pairs[letter]]
            for k in range(0, max(len(codes), 1), 13):
                lead = f"{letter}  {len(codes):3d}" if k == 0 else " " * 6
                out.append(_header_line(lead + "".join(f" {c}" for c in codes[k : k + 13]), "SYS / # / OBS TYPES"))
    if h.get("interval"):
        out.append(_header_line(f"{h['interval']:10.3f}", "INTERVAL"))
    first = _calendar(obs.epoch_gps_s + int(np.floor(obs.t_tag[0])))
    sec = first.second + (obs.t_tag[0] - np.floor(obs.t_tag[0]))
    out.append(_header_line(f"{first.year:6d}{first.month:6d}{first.day:6d}{first.hour:6d}{first.minute:6d}"
                            f"{sec:13.7f}{'':5s}GPS", "TIME OF FIRST OBS"))
    if h.get("rcv_clock_offs_appl") is not None:
        out.append(_header_line(f"{int(h['rcv_clock_offs_appl']):6d}", "RCV CLOCK OFFS APPL"))
    if h.get("leap_seconds") is not None:
        out.append(_header_line(f"{h['leap_seconds']:6d}", "LEAP SECONDS"))
    out.append(_header_line("", "END OF HEADER"))
    return out


def _v2_pairs(pairs: dict[str, list[tuple[str, str]]]) -> list[tuple[str, str]]:
    """The one (source code, written code) list of a RINEX 2 file: the union over systems."""
    union: list[tuple[str, str]] = []
    for letter in sorted(pairs):
        union += [p for p in pairs[letter] if p[1] not in [w for _, w in union]]
    return union


def write_rinex_obs(path: str | Path, obs: RinexObs, version: float = 3.04,
                    code_map: dict[str, str] | None = None) -> Path:
    """Write ``obs`` as a plain-text RINEX 2.11 or 3.04 observation file (GPS time tags, F14.3 values with
    their LLI/SSI digits, the receiver clock offset on the epoch line when known).

    ``code_map`` renames observation codes on the way out (RINEX 3 needs three-character codes, e.g.
    ``{"C1": "C1C", "P2": "C2W"}``; RINEX 2 two-character ones). Event records are not written. Returns the
    path written."""
    if version not in WRITE_VERSIONS:
        raise ValueError(f"RINEX observation version {version} cannot be written; choose one of {WRITE_VERSIONS}")
    path = Path(path)
    pairs = _codes_by_system(obs, version, code_map or {})
    lines = _header_lines(obs, version, pairs)
    ticks = np.round(obs.t_tag * 1e7).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(ticks) != 0])
    ends = np.r_[starts[1:], ticks.size]
    v2_codes = [c for c, _ in _v2_pairs(pairs)] if version < 3.0 else []
    fields = {c: _column_fields(obs, c) for c in obs.values}
    blank_field = " " * _FIELD
    for a, b in zip(starts, ends, strict=True):
        whole, frac = divmod(int(ticks[a]), 10**7)
        when = _calendar(obs.epoch_gps_s + whole)
        seconds = _epoch_seconds_text(when, frac)
        flag, clock = int(obs.epoch_flag[a]), float(obs.clock_offset[a])
        sats = [f"{chr(int(obs.system[r]))}{int(obs.prn[r]):02d}" for r in range(a, b)]
        if version < 3.0:
            lines += _epoch_v2(when, seconds, flag, sats, clock)
            for r in range(a, b):
                row = [fields[c][r] if c in fields else blank_field for c in v2_codes]
                lines += ["".join(row[k : k + 5]).rstrip() for k in range(0, len(row), 5)]
        else:
            clock_text = f"{'':6s}{clock:15.12f}" if math.isfinite(clock) else ""
            lines.append(f"> {when.year:4d} {when.month:02d} {when.day:02d} {when.hour:02d} {when.minute:02d}"
                         f"{seconds}  {flag:1d}{b - a:3d}{clock_text}")
            for r, sat in zip(range(a, b), sats, strict=True):
                row = [fields[c][r] for c, _ in pairs[sat[0]]]
                lines.append((sat + "".join(row)).rstrip())
    path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return path


def _epoch_v2(when: _dt.datetime, seconds: str, flag: int, sats: list[str], clock: float) -> list[str]:
    head = (f" {when.year % 100:02d} {when.month:2d} {when.day:2d} {when.hour:2d} {when.minute:2d}{seconds}"
            f"  {flag:1d}{len(sats):3d}")
    lines = [head + "".join(sats[:12])]
    if math.isfinite(clock):
        lines[0] = f"{lines[0]:<68s}{clock:12.9f}"
    lines += [" " * 32 + "".join(sats[k : k + 12]) for k in range(12, len(sats), 12)]
    return lines
