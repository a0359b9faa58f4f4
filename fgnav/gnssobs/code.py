"""Ionosphere-free code rows from a run log's observation records (``/obs``).

Signals (RINEX 2 and 3 names): band 1 code P1 (``P1``, ``C1W``, ``C1P``) or C/A (``C1``, ``C1C``); band 2
P2 (``P2``, ``C2W``, ``C2P``). The satellite clocks of IGS products (and the broadcast clock with T_GD
removed) refer to the P1/P2 ionosphere-free combination, so C/A code is first made P1-like with the
satellite's P1-C1 differential code bias (CODE convention, P1 - C1 in ns): P1 = C1 + c * DCB_P1C1.
Receiver-side biases are common to all satellites of an epoch and go into the receiver clock.

``pair``: ``P1P2`` (P1 only), ``C1P2`` (C1 corrected where the satellite's bias is known; rows without it
dropped), ``auto`` (C1P2 where the bias is known, else P1P2: corrected C/A code is slightly quieter on
GRACE-B's receiver than its P1; a row with neither P1 nor a known bias uses C1 as it is, which leaves the
satellite's P1-C1 bias, up to a metre, in the range: the ``uses_ca`` rows without a bias are counted in
``dropped['C1 without a P1-C1 bias (used)']``). Rows without a band-1 or band-2 code, non-GPS rows and non-finite values
are left out and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.gnss.corrections import iono_free
from fgnav.runlog import ObsLog

P1_CODES = ("P1", "C1W", "C1P")
CA_CODES = ("C1", "C1C")
P2_CODES = ("P2", "C2W", "C2P")
PAIRS = ("auto", "P1P2", "C1P2")


@dataclass(frozen=True)
class CodeRows:
    """Ionosphere-free code per epoch and satellite, sorted by time then PRN.

    t (M) GPS receive time (s since the log's epoch); prn (M); epoch (M) index into ``epochs`` (E) unique
    times; code (M) m; uses_ca (M) True where the band-1 code was C/A corrected by its P1-C1 bias;
    obs_row (M) the row of ``/obs`` each row came from; dropped: counts of rows left out, by reason."""

    t: np.ndarray
    prn: np.ndarray
    epoch: np.ndarray
    epochs: np.ndarray
    code: np.ndarray
    uses_ca: np.ndarray
    obs_row: np.ndarray
    dropped: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def first_column(obs: ObsLog, codes: tuple[str, ...]) -> np.ndarray | None:
    """The first of ``codes`` the log has, filled row-wise from the others where it is NaN."""
    out = None
    for code in codes:
        if code in obs.values:
            col = obs.values[code]
            out = col.copy() if out is None else np.where(np.isfinite(out), out, col)
    return out


def iono_free_code(obs: ObsLog, p1c1_m: np.ndarray | None = None, pair: str = "auto") -> CodeRows:
    """The ionosphere-free code rows of ``obs`` (see the module docstring for signals and ``pair``).

    ``p1c1_m``: the P1 - C1 bias (m) of each row's satellite (M,), NaN where unknown, or None."""
    if pair not in PAIRS:
        raise FgnavInputError(f"code pair {pair!r} is not one of {', '.join(PAIRS)}")
    n = len(obs)
    gps = obs.gps_rows()
    p1 = first_column(obs, P1_CODES)
    ca = first_column(obs, CA_CODES)
    p2 = first_column(obs, P2_CODES)
    nan = np.full(n, np.nan)
    p1 = nan if p1 is None else p1
    ca = nan if ca is None else ca
    if p2 is None:
        raise FgnavInputError(f"/obs has no band-2 code ({', '.join(P2_CODES)}): the ionosphere-free code needs "
                              f"two frequencies; codes present: {', '.join(sorted(obs.values)) or 'none'}")
    bias = np.full(n, np.nan) if p1c1_m is None else np.asarray(p1c1_m, dtype=float)
    ca_p1 = ca + bias
    if pair == "P1P2":
        band1, uses_ca = p1, np.zeros(n, bool)
    elif pair == "C1P2":
        band1, uses_ca = ca_p1, np.isfinite(ca_p1)
    else:
        uses_ca = np.isfinite(ca_p1)
        band1 = np.where(uses_ca, ca_p1, p1)
        raw_ca = ~np.isfinite(band1) & np.isfinite(ca)
        band1 = np.where(raw_ca, ca, band1)
        uses_ca |= raw_ca
    code = iono_free(band1, p2)
    keep = gps & np.isfinite(code)
    dropped = {"not GPS": int(np.count_nonzero(~gps)),
               "no band-1 code": int(np.count_nonzero(gps & ~np.isfinite(band1))),
               "no band-2 code": int(np.count_nonzero(gps & np.isfinite(band1) & ~np.isfinite(p2)))}
    if pair == "auto":
        dropped["C1 without a P1-C1 bias (used)"] = int(np.count_nonzero(gps & raw_ca))
    rows = np.flatnonzero(keep)
    t = obs.t[rows]
    epochs, epoch = np.unique(t, return_inverse=True)
    return CodeRows(t=t, prn=obs.prn[rows].astype(np.int64), epoch=epoch, epochs=epochs, code=code[rows],
                    uses_ca=uses_ca[rows], obs_row=rows, dropped=dropped)
