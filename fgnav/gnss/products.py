"""Per-satellite precise products of one day for the code model: antenna offsets and code biases.

:class:`SatelliteProducts` gathers, for each PRN, the satellite antenna phase-centre offsets (PCO) of L1
and L2 from ANTEX (body frame, m), their ionosphere-free combination

    pco_if = a1 pco_L1 + a2 pco_L2,   a1 = f1^2/(f1^2 - f2^2), a2 = -f2^2/(f1^2 - f2^2)

(the phase centre the iono-free code refers to; IGS05 has pco_L1 = pco_L2 for GPS, so pco_if = pco_L1),
and the P1-C1 and P1-P2 differential code biases in metres (NaN where unknown). It is the run log's
``/gnss/products`` group. :meth:`SatelliteProducts.apc_offset_ecef` rotates pco_if by the nominal yaw
attitude (:func:`fgnav.gnss.satellite_attitude.gps_nominal_attitude`): SP3 positions refer to the centre of
mass, so r_apc = r_com + R_body(r_sat, r_sun) pco_if.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fgnav.gnss.antex import Antex
from fgnav.gnss.corrections import iono_free_coefficients
from fgnav.gnss.dcb import CodeBiases
from fgnav.gnss.satellite_attitude import gps_nominal_attitude

log = logging.getLogger(__name__)

_MAX_PRN = 64


@dataclass(frozen=True)
class SatelliteProducts:
    """Antenna offsets and code biases by PRN (K rows).

    ``prn`` (K,) int64; ``pco_l1``, ``pco_l2``, ``pco_if`` (K,3) m, satellite body frame (x, y, z);
    ``p1c1_m``, ``p1p2_m`` (K,) m, NaN where unknown; ``source``: the files (or "none") the values come from.
    """

    prn: np.ndarray
    pco_l1: np.ndarray
    pco_l2: np.ndarray
    pco_if: np.ndarray
    p1c1_m: np.ndarray
    p1p2_m: np.ndarray
    source: tuple[str, ...]

    @classmethod
    def build(
        cls,
        prns: ArrayLike,
        epoch_gps_s: int,
        antex: Antex | None = None,
        p1c1: CodeBiases | None = None,
        p1p2: CodeBiases | None = None,
    ) -> SatelliteProducts:
        """Products of ``prns`` valid at GPS seconds ``epoch_gps_s``; zero PCO (with a warning) without ANTEX.

        A PRN without an ANTEX entry valid then raises FgnavInputError (from :meth:`Antex.satellite_pco`).
        """
        prn = np.unique(np.asarray(prns, dtype=np.int64).reshape(-1))
        if antex is None:
            log.warning("no ANTEX file: satellite antenna offsets set to zero (metre-level biases by block remain)")
            pco_l1 = np.zeros((prn.size, 3))
            pco_l2 = np.zeros((prn.size, 3))
        else:
            pco_l1 = np.array([antex.satellite_pco(int(p), epoch_gps_s, "G01") for p in prn]).reshape(-1, 3)
            pco_l2 = np.array([antex.satellite_pco(int(p), epoch_gps_s, "G02") for p in prn]).reshape(-1, 3)
        a1, a2 = iono_free_coefficients()
        nan = np.full(prn.size, np.nan)
        sources = (
            f"ANTEX {antex.path.name}" if antex is not None else "ANTEX none",
            f"{p1c1.kind} {p1c1.path.name}" if p1c1 is not None else "P1-C1 none",
            f"{p1p2.kind} {p1p2.path.name}" if p1p2 is not None else "P1-P2 none",
        )
        return cls(
            prn=prn,
            pco_l1=pco_l1,
            pco_l2=pco_l2,
            pco_if=a1 * pco_l1 + a2 * pco_l2,
            p1c1_m=p1c1.biases_m(prn) if p1c1 is not None else nan,
            p1p2_m=p1p2.biases_m(prn) if p1p2 is not None else nan.copy(),
            source=sources,
        )

    def _rows(self, prn: ArrayLike) -> np.ndarray:
        """Row of each PRN in the table, -1 where absent."""
        table = np.full(_MAX_PRN + 1, -1)
        table[self.prn] = np.arange(self.prn.size)
        p = np.asarray(prn, dtype=np.int64).reshape(-1)
        return np.where((p >= 0) & (p <= _MAX_PRN), table[np.clip(p, 0, _MAX_PRN)], -1)

    def pco_if_for(self, prn: ArrayLike) -> np.ndarray:
        """Iono-free PCO (M,3) m body frame for each PRN; NaN rows for PRNs not in the table."""
        rows = self._rows(prn)
        return np.where((rows >= 0)[:, None], self.pco_if[np.maximum(rows, 0)], np.nan)

    def p1c1_for(self, prn: ArrayLike) -> np.ndarray:
        """P1-C1 bias (M,) m for each PRN; NaN where unknown."""
        rows = self._rows(prn)
        return np.where(rows >= 0, self.p1c1_m[np.maximum(rows, 0)], np.nan)

    def p1p2_for(self, prn: ArrayLike) -> np.ndarray:
        """P1-P2 bias (M,) m for each PRN; NaN where unknown."""
        rows = self._rows(prn)
        return np.where(rows >= 0, self.p1p2_m[np.maximum(rows, 0)], np.nan)

    def apc_offset_ecef(self, prn: ArrayLike, r_sat_ecef: ArrayLike, r_sun_ecef: ArrayLike) -> np.ndarray:
        """Iono-free antenna phase centre minus centre of mass (M,3) m, rotated by the nominal yaw attitude
        into the frame of ``r_sat_ecef`` and ``r_sun_ecef`` (ITRF here; any geocentric frame works)."""
        rot = gps_nominal_attitude(r_sat_ecef, r_sun_ecef)
        return np.einsum("nij,nj->ni", rot, self.pco_if_for(prn))

    def to_datasets(self) -> dict[str, np.ndarray]:
        """Datasets of the run log's ``/gnss/products`` group (numeric arrays and a byte-string ``source``)."""
        return {
            "prn": self.prn.copy(), "pco_l1": self.pco_l1.copy(), "pco_l2": self.pco_l2.copy(),
            "pco_if": self.pco_if.copy(), "p1c1_m": self.p1c1_m.copy(), "p1p2_m": self.p1p2_m.copy(),
            "source": np.array([s.encode("ascii") for s in self.source], dtype="S"),
        }

    @classmethod
    def from_datasets(cls, datasets: Mapping[str, ArrayLike]) -> SatelliteProducts:
        """Inverse of :meth:`to_datasets`."""
        source = tuple(s.decode("ascii") if isinstance(s, bytes) else str(s) for s in np.asarray(datasets["source"]))
        return cls(
            prn=np.asarray(datasets["prn"], dtype=np.int64),
            pco_l1=np.asarray(datasets["pco_l1"], dtype=np.float64),
            pco_l2=np.asarray(datasets["pco_l2"], dtype=np.float64),
            pco_if=np.asarray(datasets["pco_if"], dtype=np.float64),
            p1c1_m=np.asarray(datasets["p1c1_m"], dtype=np.float64),
            p1p2_m=np.asarray(datasets["p1p2_m"], dtype=np.float64),
            source=source,
        )
