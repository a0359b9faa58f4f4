"""SP3 precise orbit/clock reader and a Lagrange-interpolated satellite source.

Format: "The Extended Standard Product 3 Orbit Format (SP3-c)" (Hilla, 2010) and SP3-d (Hilla, 2016):
header line 1 ``#cP`` / ``#dP`` (version, position/velocity flag, first epoch, number of epochs), ``%c``
time system, epoch lines ``*  YYYY MM DD hh mm ss.ssssssss``, position-and-clock records
``PG01 x y z clk`` in km and microseconds (bad/absent position 0.000000, absent clock >= 999999).
Velocity records (``V``) and correlation records (``EP``/``EV``) are skipped by :func:`read_sp3`;
:func:`read_sp3_satellite` reads one named satellite of any system (a LEO orbit such as ``L51``) with its
velocity records when present (``V`` lines: dm/s, clock rate in 1e-4 us/s). Positions are in the
file's terrestrial frame (IGS realisation of ITRF), referred to the satellite centre of mass; clocks
exclude the periodic relativistic correction (IGS convention) and refer to the ionosphere-free signal.

:class:`PreciseEphemeris` interpolates positions with a Lagrange polynomial of ``order`` (default 10,
11 nodes centred on the query) and clocks with ``clock_order`` (default 3: clock noise makes high
orders harmful); velocities and clock rates are the analytic derivative of the same polynomials. It has
the ``sat_state_ecef`` interface of :class:`fgnav.gnss.ephemeris.BroadcastEphemeris`; to match the
broadcast convention the returned clock adds the periodic relativistic term -2 r.v / c^2 unless
``relativity=False`` (T_GD is not applied: SP3 clocks are ionosphere-free).
"""

from __future__ import annotations

import datetime as _dt
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import SPEED_OF_LIGHT
from fgnav.errors import FgnavInputError
from fgnav.gnss.textfile import read_text_lines

log = logging.getLogger(__name__)

_GPS_ORIGIN = _dt.datetime(1980, 1, 6)
_TIME_SYSTEM_OFFSET_TO_GPS = {"GPS": 0, "TAI": -19, "CCC": 0, "": 0}
_MAX_PRN = 64


def _epoch_seconds(path: Path, line_no: int, text: str) -> int:
    try:
        year, month, day, hour, minute = (int(text[k : k + w]) for k, w in ((3, 4), (8, 2), (11, 2), (14, 2),
                                                                             (17, 2)))
        second = float(text[20:31])
    except ValueError as exc:
        raise FgnavInputError(f"{path}: line {line_no}: field epoch: bad value {text.rstrip()!r}") from exc
    if abs(second - round(second)) > 1e-6:
        raise FgnavInputError(f"{path}: line {line_no}: field epoch: non-integer seconds {second} not supported")
    stamp = _dt.datetime(year, month, day, hour, minute) - _GPS_ORIGIN
    return int(stamp.total_seconds()) + int(round(second))


def _time_system_offset(path: Path, lines: list[str]) -> int:
    """Seconds to add to the file's epochs to get GPS time, from the first ``%c`` header line."""
    for i, line in enumerate(lines[:40]):
        if line.startswith("%c"):
            system = line[9:12].strip().upper()
            if system not in _TIME_SYSTEM_OFFSET_TO_GPS:
                raise FgnavInputError(f"{path}: line {i + 1}: field time system: {system!r} not supported "
                                      f"(GPS or TAI)")
            return _TIME_SYSTEM_OFFSET_TO_GPS[system]
    return 0


def _check_header(path: Path, lines: list[str]) -> None:
    if not lines or not lines[0].strip():
        raise FgnavInputError(f"{path}: line 1: file is empty, expected an SP3 header ('#cP' or '#dP')")
    first = lines[0]
    if not (first.startswith("#") and first[1:2] in "abcd" and first[2:3] in "PV" and len(first) >= 31):
        raise FgnavInputError(f"{path}: line 1: not an SP3 file (expected '#cP'/'#dP'...): {first[:40]!r}")


@dataclass
class SatelliteOrbit:
    """One satellite's tabulated orbit from an SP3 file, Earth-fixed (the file's ITRF realisation).

    ``time_gps_s`` (N,) int64 GPS seconds; ``pos_ecef`` (N,3) m; ``vel_ecef`` (N,3) m/s, or None when the
    file has no velocity records (NaN at an epoch whose velocity record is absent)."""

    satellite: str
    time_gps_s: np.ndarray
    pos_ecef: np.ndarray
    vel_ecef: np.ndarray | None


def _sp3_id(text: str) -> str:
    """Normalised SP3 satellite ID: system letter (blank = GPS) and two-digit number, e.g. ``L51``, ``G05``."""
    letter = text[0].strip().upper() or "G"
    return f"{letter}{int(text[1:]):02d}"


def read_sp3_satellite(path: str | Path, satellite: str | None = None) -> SatelliteOrbit:
    """Read one satellite's positions (and velocities when the file has ``V`` records) from an SP3 file.

    ``satellite``: its SP3 ID (``L51``, ``PL51`` as it appears in a record, or ``G05``); None takes the only
    satellite of the file. Positions km -> m, velocities dm/s -> m/s; a bad or absent position (0.000000)
    is dropped with its epoch. Raises FgnavInputError naming file and line for a record that does not parse,
    and naming the satellites present when ``satellite`` is not one of them.
    """
    path = Path(path)
    lines = read_text_lines(path, "SP3 file")
    _check_header(path, lines)
    offset = _time_system_offset(path, lines)
    want = None
    if satellite is not None:
        name = satellite.strip().upper()
        name = name[1:] if name[:1] == "P" and len(name) == 4 else name
        try:
            want = _sp3_id(name)
        except (ValueError, IndexError):
            raise FgnavInputError(f"{path}: satellite {satellite!r}: expected an SP3 ID such as L51 or G05") from None
    epochs: list[int] = []
    pos: dict[int, tuple[float, float, float]] = {}
    vel: dict[int, tuple[float, float, float]] = {}
    seen: set[str] = set()
    saw_eof = False
    for i, line in enumerate(lines):
        tag = line[:1]
        if tag == "*":
            epochs.append(_epoch_seconds(path, i + 1, line) + offset)
            continue
        if line.startswith("EOF"):
            saw_eof = True
            break
        if tag not in ("P", "V") or not epochs:
            continue
        try:
            sat = _sp3_id(line[1:4])
            xyz = (float(line[4:18]), float(line[18:32]), float(line[32:46]))
        except ValueError:
            raise FgnavInputError(f"{path}: line {i + 1}: field {tag} record: bad value {line.rstrip()!r}") from None
        seen.add(sat)
        if want is None and len(seen) > 1:
            raise FgnavInputError(f"{path}: holds several satellites ({', '.join(sorted(seen))}): name one")
        if want is not None and sat != want:
            continue
        (pos if tag == "P" else vel)[len(epochs) - 1] = xyz
    if not saw_eof:
        raise FgnavInputError(f"{path}: line {len(lines)}: truncated SP3 file (no 'EOF' line)")
    name = want or (next(iter(seen)) if seen else None)
    rows = sorted(k for k, xyz in pos.items() if any(c != 0.0 for c in xyz))
    if name is None or not rows:
        raise FgnavInputError(f"{path}: no position record of satellite {name or satellite!r} "
                              f"(satellites in the file: {', '.join(sorted(seen)) or 'none'})")
    times = np.array(epochs, dtype=np.int64)[rows]
    r = np.array([pos[k] for k in rows], dtype=np.float64) * 1e3
    v = None
    if vel:
        v = np.array([vel.get(k, (np.nan,) * 3) for k in rows], dtype=np.float64) * 0.1
    return SatelliteOrbit(name, times, r, v)


def read_sp3(path: str | Path, order: int = 10, clock_order: int = 3) -> PreciseEphemeris:
    """Read an SP3-a/b/c/d file (plain or gzip) into a :class:`PreciseEphemeris` (GPS satellites kept).

    Raises :class:`FgnavInputError` naming file and line for an empty, truncated or non-SP3 file.
    """
    path = Path(path)
    lines = read_text_lines(path, "SP3 file")
    _check_header(path, lines)
    n_expected = None
    try:
        n_expected = int(lines[0][32:39])
    except ValueError:
        pass
    offset = _time_system_offset(path, lines)

    epochs: list[int] = []
    rows_epoch: list[int] = []
    rows_prn: list[int] = []
    rows_values: list[tuple[float, float, float, float]] = []
    saw_eof = False
    for i, line in enumerate(lines):
        tag = line[:1]
        if tag == "*":
            epochs.append(_epoch_seconds(path, i + 1, line) + offset)
        elif tag == "P" and epochs:
            if line[1:2] not in ("G", " "):
                continue
            try:
                prn = int(line[2:4])
                values = (float(line[4:18]), float(line[18:32]), float(line[32:46]),
                          float(line[46:60]) if line[46:60].strip() else 999999.999999)
            except ValueError:
                log.warning("%s: line %d: unreadable position record, skipped", path, i + 1)
                continue
            rows_epoch.append(len(epochs) - 1)
            rows_prn.append(prn)
            rows_values.append(values)
        elif line.startswith("EOF"):
            saw_eof = True
            break
    if not epochs:
        raise FgnavInputError(f"{path}: line {len(lines)}: no epoch ('*') record in the SP3 file")
    if not saw_eof:
        raise FgnavInputError(f"{path}: line {len(lines)}: truncated SP3 file (no 'EOF' line)")
    if n_expected is not None and n_expected != len(epochs):
        log.warning("%s: header announces %d epochs, file holds %d", path, n_expected, len(epochs))

    prns = np.unique(np.array(rows_prn, dtype=np.int64))
    col = np.full(_MAX_PRN + 1, -1)
    col[prns] = np.arange(prns.size)
    values = np.array(rows_values, dtype=np.float64).reshape(-1, 4)
    ei = np.array(rows_epoch, dtype=np.int64)
    pos = np.full((len(epochs), prns.size, 3), np.nan)
    clock = np.full((len(epochs), prns.size), np.nan)
    cj = col[np.array(rows_prn, dtype=np.int64)]
    good_pos = np.any(values[:, :3] != 0.0, axis=1)
    pos[ei[good_pos], cj[good_pos]] = values[good_pos, :3] * 1e3
    good_clk = good_pos & (np.abs(values[:, 3]) < 999999.0)
    clock[ei[good_clk], cj[good_clk]] = values[good_clk, 3] * 1e-6
    return PreciseEphemeris(
        {"time_gps_s": np.array(epochs, dtype=np.int64), "prn": prns, "pos_ecef": pos, "clock_s": clock},
        order=order, clock_order=clock_order,
    )


class PreciseEphemeris:
    """Tabulated precise orbits and clocks (SP3) with Lagrange interpolation (see module docstring).

    ``tables``: ``time_gps_s`` (N,) int64 GPS seconds, increasing; ``prn`` (S,); ``pos_ecef`` (N,S,3) m
    (NaN where absent); ``clock_s`` (N,S) s (NaN where absent).
    """

    def __init__(self, tables: Mapping[str, ArrayLike], order: int = 10, clock_order: int = 3):
        self.time_gps_s = np.asarray(tables["time_gps_s"], dtype=np.int64).reshape(-1)
        self.prn = np.asarray(tables["prn"], dtype=np.int64).reshape(-1)
        self.pos_ecef = np.asarray(tables["pos_ecef"], dtype=np.float64)
        self.clock_s = np.asarray(tables["clock_s"], dtype=np.float64)
        n, s = self.time_gps_s.size, self.prn.size
        if self.pos_ecef.shape != (n, s, 3) or self.clock_s.shape != (n, s):
            raise FgnavInputError(f"precise ephemeris: shapes pos {self.pos_ecef.shape}, clock "
                                  f"{self.clock_s.shape} do not match ({n} epochs, {s} satellites)")
        if n < 2 or np.any(np.diff(self.time_gps_s) <= 0):
            raise FgnavInputError("precise ephemeris: need at least 2 strictly increasing epochs")
        self.order = int(min(order, n - 1))
        self.clock_order = int(min(clock_order, n - 1))
        self._col = np.full(_MAX_PRN + 1, -1)
        self._col[self.prn] = np.arange(s)
        self._t0 = int(self.time_gps_s[0])
        self._nodes = (self.time_gps_s - self._t0).astype(np.float64)

    @property
    def prns(self) -> np.ndarray:
        """PRNs with at least one valid position."""
        return self.prn[np.any(np.isfinite(self.pos_ecef[:, :, 0]), axis=0)]

    def to_datasets(self) -> dict[str, np.ndarray]:
        """Datasets for the run log's ``/gnss/precise`` group (copies)."""
        return {"time_gps_s": self.time_gps_s.copy(), "prn": self.prn.copy(), "pos_ecef": self.pos_ecef.copy(),
                "clock_s": self.clock_s.copy()}

    @classmethod
    def from_datasets(cls, datasets: Mapping[str, ArrayLike], order: int = 10, clock_order: int = 3):
        """Inverse of :meth:`to_datasets`."""
        return cls(datasets, order=order, clock_order=clock_order)

    def _interpolate(self, values: np.ndarray, col: np.ndarray, tq: np.ndarray, order: int):
        """Lagrange value and derivative at tq of values[:, col] ((N,S,D) table) with order+1 nodes."""
        k = order + 1
        n = self._nodes.size
        start = np.clip(np.searchsorted(self._nodes, tq) - (k + 1) // 2, 0, n - k)
        idx = start[:, None] + np.arange(k)
        x = self._nodes[idx]
        h = self._nodes[-1] / (n - 1)
        s = (tq[:, None] - x) / h
        xs = x / h
        # Barycentric denominators w_j = prod_{m != j} (x_j - x_m), in units of h.
        diff = xs[:, :, None] - xs[:, None, :]
        diff[:, np.arange(k), np.arange(k)] = 1.0
        denom = np.prod(diff, axis=2)
        # Numerators prod_{m != j} s_m and their derivatives, from prefix and suffix products.
        m = tq.size
        pre = np.ones((m, k + 1))
        pre_d = np.zeros((m, k + 1))
        suf = np.ones((m, k + 1))
        suf_d = np.zeros((m, k + 1))
        for j in range(k):
            pre[:, j + 1] = pre[:, j] * s[:, j]
            pre_d[:, j + 1] = pre_d[:, j] * s[:, j] + pre[:, j]
            r = k - 1 - j
            suf[:, r] = suf[:, r + 1] * s[:, r]
            suf_d[:, r] = suf_d[:, r + 1] * s[:, r] + suf[:, r + 1]
        numer = pre[:, :k] * suf[:, 1:]
        numer_d = pre_d[:, :k] * suf[:, 1:] + pre[:, :k] * suf_d[:, 1:]
        weights = numer / denom
        weights_d = numer_d / denom / h
        table = values[idx, col[:, None]]
        if table.ndim == 2:
            table = table[:, :, None]
        value = np.einsum("mk,mkd->md", weights, table)
        rate = np.einsum("mk,mkd->md", weights_d, table)
        outside = (tq < self._nodes[0]) | (tq > self._nodes[-1])
        value[outside] = np.nan
        rate[outside] = np.nan
        return value, rate

    def sat_state_ecef(
        self, prn: ArrayLike, epoch_gps_s: int, t: ArrayLike, *, relativity: bool = True, **_: object
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Interpolated ``pos`` (M,3) m, ``vel`` (M,3) m/s (ITRF), ``clock_s`` (M) s, ``clock_rate`` (M) s/s.

        Times are GPS seconds epoch_gps_s + t; NaN outside the table or where a window node is absent.
        ``relativity`` adds the periodic relativistic clock term -2 r.v/c^2 (broadcast convention).
        """
        prn = np.asarray(prn, dtype=np.int64)
        t = np.asarray(t, dtype=np.float64)
        prn, t = np.broadcast_arrays(prn, t)
        prn, t = prn.reshape(-1), t.reshape(-1)
        col = self._col[np.clip(prn, 0, _MAX_PRN)]
        known = (prn >= 0) & (prn <= _MAX_PRN) & (col >= 0)
        col = np.where(known, col, 0)
        tq = float(int(epoch_gps_s) - self._t0) + t
        pos, vel = self._interpolate(self.pos_ecef, col, tq, self.order)
        clk, clk_rate = self._interpolate(self.clock_s, col, tq, self.clock_order)
        clock, clock_rate = clk[:, 0], clk_rate[:, 0]
        if relativity:
            # Periodic term -2 r.v/c^2 (IS-GPS-200 20.3.3.3.3.1, equivalent form), in the inertial sense;
            # ECEF r.v equals the inertial r.v (omega x r is orthogonal to r).
            clock = clock - 2.0 * np.einsum("ni,ni->n", pos, vel) / SPEED_OF_LIGHT**2
        pos[~known] = np.nan
        vel[~known] = np.nan
        clock = np.where(known, clock, np.nan)
        clock_rate = np.where(known, clock_rate, np.nan)
        return pos, vel, clock, clock_rate
