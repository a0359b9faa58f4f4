"""RINEX clock files (2.x, 3.x): satellite (``AS``) and receiver (``AR``) clock records, linear interpolation.

Format: "RINEX Extensions to Handle Clock Information", version 2.00 (Ray & Gurtner, 1998) and 3.00/3.04
(IGS): header lines labelled in columns 61-80 up to ``END OF HEADER``; then one record a line, ``AS G01
2010 07 27 00 00  0.000000  2  bias_s  sigma_s`` (type, name, epoch y m d h m s in the file's time system,
number of values, clock bias in seconds and optional sigma, rate, acceleration; values beyond the second
continue on the next line). Satellite clocks refer to the ionosphere-free signal and, like SP3 clocks,
exclude the periodic relativistic term -2 r.v/c^2 (IGS convention).

:meth:`ClockTable.sat_clock` interpolates linearly between the two records that bracket the query: on
15-min to 30-s products this is as good as high-order Lagrange, the clock noise being larger than the
curvature. Queries outside a satellite's records, or inside a gap longer than two record intervals, are NaN.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_text_lines

_GPS_ORIGIN = _dt.datetime(1980, 1, 6)
_TIME_SYSTEM_OFFSET_TO_GPS = {"GPS": 0.0, "TAI": -19.0, "": 0.0}


def _record_epoch(path: Path, line_no: int, fields: list[str]) -> float:
    try:
        year, month, day, hour, minute = (int(v) for v in fields[:5])
        second = float(fields[5])
    except (ValueError, IndexError) as exc:
        raise FgnavInputError(f"{path}: line {line_no}: field epoch: bad value {' '.join(fields[:6])!r}") from exc
    return (_dt.datetime(year, month, day, hour, minute) - _GPS_ORIGIN).total_seconds() + second


@dataclass(frozen=True)
class ClockTable:
    """Satellite clock records of a RINEX clock file (GPS time), sorted by PRN then time.

    ``t_gps_s`` (N,) float64 GPS seconds; ``prn`` (N,) int64; ``bias_s`` (N,) satellite clock offset (s);
    ``receivers``: station name -> ((n,) times GPS s, (n,) bias s), the ``AR`` records kept apart.
    """

    t_gps_s: np.ndarray
    prn: np.ndarray
    bias_s: np.ndarray
    receivers: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        order = np.lexsort((self.t_gps_s, self.prn))
        object.__setattr__(self, "t_gps_s", np.asarray(self.t_gps_s, dtype=np.float64)[order])
        object.__setattr__(self, "prn", np.asarray(self.prn, dtype=np.int64)[order])
        object.__setattr__(self, "bias_s", np.asarray(self.bias_s, dtype=np.float64)[order])

    def sat_clock(self, prn: ArrayLike, t_gps_s: ArrayLike) -> np.ndarray:
        """Satellite clock offset (s) at GPS seconds ``t_gps_s`` for ``prn`` (broadcast together), linear
        between bracketing records; NaN outside the records or inside a gap longer than 2 record intervals
        (a query on a record's time takes its value)."""
        prn_q, t_q = np.broadcast_arrays(np.asarray(prn, dtype=np.int64), np.asarray(t_gps_s, dtype=np.float64))
        out = np.full(t_q.shape, np.nan)
        for p in np.unique(prn_q):
            rows = self.prn == p
            t_p, b_p = self.t_gps_s[rows], self.bias_s[rows]
            if t_p.size < 2:
                continue
            interval = float(np.median(np.diff(t_p)))
            mask = prn_q == p
            tq = t_q[mask]
            right = np.clip(np.searchsorted(t_p, tq, side="right"), 1, t_p.size - 1)
            left = right - 1
            span = t_p[right] - t_p[left]
            w = (tq - t_p[left]) / span
            value = b_p[left] + w * (b_p[right] - b_p[left])
            on_record = (tq == t_p[left]) | (tq == t_p[right])
            bad = (tq < t_p[0]) | (tq > t_p[-1]) | ((span > 2.0 * interval + 1e-6) & ~on_record)
            out[mask] = np.where(bad, np.nan, value)
        return out

    def to_datasets(self) -> dict[str, np.ndarray]:
        """Arrays ``t`` (GPS s), ``prn``, ``bias_s`` for the run log's ``/gnss/clock`` group (copies)."""
        return {"t": self.t_gps_s.copy(), "prn": self.prn.copy(), "bias_s": self.bias_s.copy()}

    @classmethod
    def from_datasets(cls, datasets: Mapping[str, ArrayLike]) -> ClockTable:
        """Inverse of :meth:`to_datasets` (receiver records are not stored in the run log)."""
        return cls(np.asarray(datasets["t"]), np.asarray(datasets["prn"]), np.asarray(datasets["bias_s"]))


def read_rinex_clock(path: str | Path) -> ClockTable:
    """Read a RINEX clock 2.x/3.x file (plain or gzip): GPS ``AS`` records and all ``AR`` records.

    Raises FgnavInputError naming file and line for a file that is not RINEX clock or a bad record.
    """
    path = Path(path)
    lines = read_text_lines(path, "RINEX clock file")
    if not lines or "RINEX VERSION / TYPE" not in lines[0] or lines[0][20:21] != "C":
        raise FgnavInputError(f"{path}: line 1: not a RINEX clock file (expected 'C' in column 21 of "
                              f"'RINEX VERSION / TYPE'): {(lines[0] if lines else '')[:60]!r}")
    offset = 0.0
    end = None
    for i, line in enumerate(lines):
        label = line[60:80].strip()
        if label == "TIME SYSTEM ID":
            system = line[:60].strip().upper()
            if system not in _TIME_SYSTEM_OFFSET_TO_GPS:
                raise FgnavInputError(f"{path}: line {i + 1}: field TIME SYSTEM ID: {system!r} not supported "
                                      f"(GPS or TAI)")
            offset = _TIME_SYSTEM_OFFSET_TO_GPS[system]
        if label == "END OF HEADER":
            end = i + 1
            break
    if end is None:
        raise FgnavInputError(f"{path}: line {len(lines)}: no 'END OF HEADER' in the RINEX clock file")

    t_sat: list[float] = []
    prn_sat: list[int] = []
    bias_sat: list[float] = []
    receivers: dict[str, tuple[list[float], list[float]]] = {}
    i = end
    while i < len(lines):
        line = lines[i]
        fields = line.split()
        i += 1
        if not fields:
            continue
        kind = fields[0]
        if kind not in ("AS", "AR", "CR", "DR", "MS"):
            raise FgnavInputError(f"{path}: line {i}: field record type: unknown {kind!r}")
        try:
            name = fields[1]
            n_values = int(fields[8])
            bias = float(fields[9])
        except (ValueError, IndexError) as exc:
            raise FgnavInputError(f"{path}: line {i}: field clock record: bad value {line.strip()!r}") from exc
        t = _record_epoch(path, i, fields[2:8]) + offset
        if n_values > 2:
            i += 1  # values 3-6 (rate, acceleration and their sigmas) continue on the next line
        if kind == "AS" and name[0] == "G" and name[1:].isdigit():
            t_sat.append(t)
            prn_sat.append(int(name[1:]))
            bias_sat.append(bias)
        elif kind == "AR":
            times, biases = receivers.setdefault(name, ([], []))
            times.append(t)
            biases.append(bias)
    return ClockTable(
        np.array(t_sat, dtype=np.float64), np.array(prn_sat, dtype=np.int64), np.array(bias_sat, dtype=np.float64),
        receivers={k: (np.array(a), np.array(b)) for k, (a, b) in receivers.items()},
    )
