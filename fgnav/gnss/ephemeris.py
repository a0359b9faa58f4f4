"""GPS broadcast ephemeris: satellite position, velocity and clock per IS-GPS-200.

Position follows the user algorithm of IS-GPS-200 sec. 20.3.3.4.3 (Table 20-IV) with the WGS 84 values
GM = 3.986005e14 m^3/s^2 and Omega_E = 7.2921151467e-5 rad/s; the velocity is the analytic time
derivative of the same expressions (the rate equations of Table 20-IV in IS-GPS-200 rev. H and later).
Output frame: the Earth-fixed frame of the broadcast (WGS 84, taken as ITRF), at the requested GPS time.

Satellite clock (sec. 20.3.3.3.3.1 and 20.3.3.3.3.2):
    dt_sv = af0 + af1 (t - toc) + af2 (t - toc)^2 + dt_r - T_GD,   dt_r = F e sqrt(A) sin(E_k),
with F = -2 sqrt(GM)/c^2 = -4.442807633e-10 s/m^0.5; T_GD is the L1 C/A single-frequency correction.

Record selection: among the healthy records (SV health 0) of a PRN, the one whose Toe is nearest to the
requested time, provided |t - Toe| is within half its curve-fit interval (sec. 20.3.4.4, 4 hours by
default). Times are absolute (integer Toe in GPS seconds), so week crossovers need no special case:
t_k = (epoch_gps_s - toe_gps_s) + t is formed from integers first (INTERFACES.md time convention).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

from fgnav.constants import GM_GPS, OMEGA_EARTH_WGS84
from fgnav.errors import FgnavInputError
from fgnav.gnss.rinex import RECORD_FIELDS, SECONDS_PER_WEEK, NavData

F_RELATIVITY = -4.442807633e-10
"""Relativistic clock constant F = -2 sqrt(GM)/c^2 of IS-GPS-200 20.3.3.3.3.1 (s/m^0.5)."""

_INT_FIELDS = ("prn", "toc_gps_s", "toe_gps_s")
DATASET_FIELDS: tuple[str, ...] = _INT_FIELDS + RECORD_FIELDS
"""Names of the ``/gnss/ephemeris`` datasets (one per parameter, one row per record)."""

_KEY_SHIFT = np.int64(1) << np.int64(40)


class BroadcastEphemeris:
    """A set of GPS broadcast ephemeris records, evaluated per IS-GPS-200 (see module docstring).

    ``records``: a :class:`~fgnav.gnss.rinex.NavData` or a mapping with the :data:`DATASET_FIELDS`
    arrays (``prn``, ``toc_gps_s``, ``toe_gps_s`` integers; the rest float64, SI as broadcast).
    """

    def __init__(self, records: NavData | Mapping[str, ArrayLike]):
        if isinstance(records, NavData):
            records = records.records
        missing = [name for name in DATASET_FIELDS if name not in records]
        if missing:
            raise FgnavInputError(f"broadcast ephemeris: missing fields {missing}")
        self.records: dict[str, np.ndarray] = {}
        for name in DATASET_FIELDS:
            dtype = np.int64 if name in _INT_FIELDS else np.float64
            self.records[name] = np.array(records[name], dtype=dtype).reshape(-1)
        sizes = {arr.size for arr in self.records.values()}
        if len(sizes) != 1 or 0 in sizes:
            raise FgnavInputError(f"broadcast ephemeris: fields must be non-empty 1-D arrays of one length, "
                                  f"got sizes {sorted(sizes)}")
        self._build_selection()
        self._cache_arrays()

    # ---- run-log form -------------------------------------------------------------------------------
    def to_datasets(self) -> dict[str, np.ndarray]:
        """The records as ``/gnss/ephemeris`` datasets: one array per parameter (copies)."""
        return {name: self.records[name].copy() for name in DATASET_FIELDS}

    @classmethod
    def from_datasets(cls, datasets: Mapping[str, ArrayLike]) -> BroadcastEphemeris:
        """Inverse of :meth:`to_datasets` (exact round trip)."""
        return cls(datasets)

    # ---- selection ----------------------------------------------------------------------------------
    def _build_selection(self) -> None:
        rec = self.records
        healthy = np.flatnonzero(rec["sv_health"] == 0)
        keys = rec["prn"][healthy] * _KEY_SHIFT + rec["toe_gps_s"][healthy]
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        first = np.ones(keys.size, dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        self._sel_keys = keys[first]
        self._sel_index = healthy[order][first]
        self._sel_half_fit = rec["fit_interval"][self._sel_index] * 1800.0

    def _cache_arrays(self) -> None:
        """Per-record constants of Table 20-IV in one (F, K) table, so an evaluation gathers once."""
        rec = self.records
        a = rec["sqrt_a"] ** 2
        toe_sow = np.mod(rec["toe_gps_s"], SECONDS_PER_WEEK).astype(np.float64)
        columns = {
            "a": a, "n": np.sqrt(GM_GPS / a**3) + rec["delta_n"], "e": rec["e"], "m0": rec["m0"],
            "omega": rec["omega"], "cus": rec["cus"], "cuc": rec["cuc"], "crs": rec["crs"], "crc": rec["crc"],
            "cis": rec["cis"], "cic": rec["cic"], "i0": rec["i0"], "idot": rec["idot"],
            "omega_dot_k": rec["omega_dot"] - OMEGA_EARTH_WGS84,
            "omega_toe": rec["omega0"] - OMEGA_EARTH_WGS84 * toe_sow,
            "af0": rec["af0"], "af1": rec["af1"], "af2": rec["af2"], "sqrt_a": rec["sqrt_a"], "tgd": rec["tgd"],
        }  # fmt: skip
        self._columns = {name: i for i, name in enumerate(columns)}
        self._table = np.vstack(list(columns.values()))
        self._times = np.vstack([rec["toe_gps_s"], rec["toc_gps_s"]])

    @property
    def prns(self) -> np.ndarray:
        """PRNs with at least one healthy record (sorted)."""
        return np.unique(self.records["prn"][self._sel_index])

    def record_index(self, prn: ArrayLike, epoch_gps_s: int, t: ArrayLike) -> np.ndarray:
        """Index into the records of the one to use for each (prn, epoch_gps_s + t); -1 where none is valid."""
        prn = np.asarray(prn, dtype=np.int64)
        t = np.asarray(t, dtype=np.float64)
        prn, t = np.broadcast_arrays(prn, t)
        t_floor = np.floor(t)
        t_int = int(epoch_gps_s) + t_floor.astype(np.int64)
        query = prn * _KEY_SHIFT + t_int
        pos = np.searchsorted(self._sel_keys, query, side="right")
        n = self._sel_keys.size
        best = np.full(prn.shape, -1, dtype=np.int64)
        best_dt = np.full(prn.shape, np.inf)
        for cand in (pos - 1, pos):
            ok = (cand >= 0) & (cand < n)
            c = np.clip(cand, 0, n - 1)
            same = ok & ((self._sel_keys[c] >> np.int64(40)) == prn)
            toe = self._sel_keys[c] - prn * _KEY_SHIFT
            dt = np.abs((t_int - toe).astype(np.float64) + (t - t_floor))
            better = same & (dt <= self._sel_half_fit[c]) & (dt < best_dt)
            best = np.where(better, self._sel_index[c], best)
            best_dt = np.where(better, dt, best_dt)
        return best

    # ---- evaluation ---------------------------------------------------------------------------------
    def sat_state_ecef(
        self,
        prn: ArrayLike,
        epoch_gps_s: int,
        t: ArrayLike,
        *,
        index: np.ndarray | None = None,
        tgd: bool = True,
        relativity: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Satellite state at GPS time epoch_gps_s + t (IS-GPS-200 Table 20-IV).

        Returns ``pos`` (M,3) m and ``vel`` (M,3) m/s in the Earth-fixed frame (WGS 84/ITRF; velocity
        relative to that rotating frame), ``clock_s`` (M) satellite clock offset in s (polynomial, plus
        the relativistic term if ``relativity``, minus T_GD if ``tgd``), ``clock_rate`` (M) in s/s.
        Rows without a valid healthy record are NaN. ``index`` (from :meth:`record_index`) skips the
        record selection.
        """
        prn = np.asarray(prn, dtype=np.int64)
        t = np.asarray(t, dtype=np.float64)
        prn, t = np.broadcast_arrays(prn, t)
        shape = t.shape
        prn, t = prn.reshape(-1), t.reshape(-1)
        if index is None:
            index = self.record_index(prn, epoch_gps_s, t)
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        valid = index >= 0
        k = np.where(valid, index, 0)
        c = self._table[:, k]
        col = self._columns
        toe, toc = self._times[:, k]
        tk = (int(epoch_gps_s) - toe).astype(np.float64) + t
        a, e, n = c[col["a"]], c[col["e"]], c[col["n"]]
        mk = c[col["m0"]] + n * tk
        ek = mk.copy()
        for _ in range(10):
            step = (ek - e * np.sin(ek) - mk) / (1.0 - e * np.cos(ek))
            ek -= step
            if np.max(np.abs(step), initial=0.0) < 1e-10:
                # Newton converges quadratically: one more step reaches machine precision.
                ek -= (ek - e * np.sin(ek) - mk) / (1.0 - e * np.cos(ek))
                break
        sin_e, cos_e = np.sin(ek), np.cos(ek)
        one_m_ecos = 1.0 - e * cos_e
        sq = np.sqrt(1.0 - e * e)
        vk = np.arctan2(sq * sin_e, cos_e - e)
        phi = vk + c[col["omega"]]
        s2, c2 = np.sin(2.0 * phi), np.cos(2.0 * phi)
        cus, cuc = c[col["cus"]], c[col["cuc"]]
        crs, crc = c[col["crs"]], c[col["crc"]]
        cis, cic = c[col["cis"]], c[col["cic"]]
        idot = c[col["idot"]]
        uk = phi + cus * s2 + cuc * c2
        rk = a * one_m_ecos + crs * s2 + crc * c2
        ik = c[col["i0"]] + cis * s2 + cic * c2 + idot * tk
        omega_dot_k = c[col["omega_dot_k"]]
        big_omega = c[col["omega_toe"]] + omega_dot_k * tk

        # Rates: the derivatives of the expressions above with respect to tk.
        ek_dot = n / one_m_ecos
        vk_dot = ek_dot * sq / one_m_ecos
        uk_dot = vk_dot * (1.0 + 2.0 * (cus * c2 - cuc * s2))
        rk_dot = a * e * sin_e * ek_dot + 2.0 * vk_dot * (crs * c2 - crc * s2)
        ik_dot = idot + 2.0 * vk_dot * (cis * c2 - cic * s2)

        cu, su = np.cos(uk), np.sin(uk)
        xp, yp = rk * cu, rk * su
        xp_dot = rk_dot * cu - rk * uk_dot * su
        yp_dot = rk_dot * su + rk * uk_dot * cu
        co, so = np.cos(big_omega), np.sin(big_omega)
        ci, si = np.cos(ik), np.sin(ik)

        pos = np.empty((t.size, 3))
        vel = np.empty((t.size, 3))
        pos[:, 0] = xp * co - yp * ci * so
        pos[:, 1] = xp * so + yp * ci * co
        pos[:, 2] = yp * si
        vel[:, 0] = xp_dot * co - yp_dot * ci * so + yp * si * ik_dot * so - pos[:, 1] * omega_dot_k
        vel[:, 1] = xp_dot * so + yp_dot * ci * co - yp * si * ik_dot * co + pos[:, 0] * omega_dot_k
        vel[:, 2] = yp_dot * si + yp * ci * ik_dot

        dtc = (int(epoch_gps_s) - toc).astype(np.float64) + t
        af1, af2 = c[col["af1"]], c[col["af2"]]
        clock = c[col["af0"]] + af1 * dtc + af2 * dtc * dtc
        clock_rate = af1 + 2.0 * af2 * dtc
        if relativity:
            rel = F_RELATIVITY * e * c[col["sqrt_a"]]
            clock = clock + rel * sin_e
            clock_rate = clock_rate + rel * cos_e * ek_dot
        if tgd:
            clock = clock - c[col["tgd"]]

        if not valid.all():
            pos[~valid] = np.nan
            vel[~valid] = np.nan
            clock = np.where(valid, clock, np.nan)
            clock_rate = np.where(valid, clock_rate, np.nan)
        return (pos.reshape(shape + (3,)), vel.reshape(shape + (3,)), clock.reshape(shape),
                clock_rate.reshape(shape))
