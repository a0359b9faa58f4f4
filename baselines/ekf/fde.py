"""Epoch-level fault detection and exclusion (RAIM/FDE) on the innovations of one set of GNSS rows.

The tightly coupled form of the receiver's RAIM/FDE (the shape of RTKLIB's ``raim_fde``, with the filter's
prior in place of a least-squares fit): for the m rows of an epoch with innovation nu, Jacobian H and noise R,

    S = H P H^T + R,   T = nu^T S^-1 nu  ~ chi2(m) when every row is fault-free.

Detection: T > chi2.ppf(1 - p_fa, m) (global test, false-alarm probability p_fa per epoch), or a single row's
w-test w_i^2 = (S^-1 nu)_i^2 / (S^-1)_ii above the one-row gate (local test). w_i^2 is exactly the drop of T
when row i is removed (T_-i = T - w_i^2, the Schur complement of the partitioned S), so the row whose removal
leaves the smallest statistic is the one with the largest w_i^2 (Baarda's data snooping); it is excluded and
both tests are repeated on the rest, while more than ``min_rows`` rows remain. An epoch that still fails with
``min_rows`` left cannot be repaired by exclusion: the caller falls back to the one-row gate.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.stats import chi2


class Screening(NamedTuple):
    """The outcome of :func:`raim_fde`: rows kept (bool (m,)), whether the kept set passes both tests, and the
    statistics of the kept set (T, its threshold)."""

    keep: np.ndarray
    passed: bool
    statistic: float
    threshold: float


@lru_cache(maxsize=256)
def epoch_threshold(false_alarm: float, m: int) -> float:
    """chi2.ppf(1 - false_alarm, m): the global test's threshold for m rows."""
    return float(chi2.ppf(1.0 - false_alarm, m))


def fde_statistics(nu: np.ndarray, S: np.ndarray) -> tuple[float, np.ndarray]:
    """T = nu^T S^-1 nu and the w-test statistics w_i^2 = (S^-1 nu)_i^2 / (S^-1)_ii of every row."""
    S_inv = np.linalg.inv(S)
    a = S_inv @ nu
    return float(nu @ a), a * a / np.diag(S_inv)


def raim_fde(nu: np.ndarray, S: np.ndarray, false_alarm: float, row_gate: float, min_rows: int,
             keep: np.ndarray | None = None) -> Screening:
    """Exclude rows one at a time (largest w-test first) while the global or the local test fails and more
    than ``min_rows`` rows remain (module docstring). ``keep``: rows already left out are False."""
    keep = np.ones(len(nu), bool) if keep is None else keep.copy()
    while True:
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return Screening(keep, True, 0.0, 0.0)
        T, w2 = fde_statistics(nu[idx], S[np.ix_(idx, idx)])
        threshold = epoch_threshold(false_alarm, len(idx))
        failed = not (T <= threshold and np.max(w2) <= row_gate)
        if not failed or len(idx) <= min_rows:
            return Screening(keep, not failed, T, threshold)
        keep[idx[int(np.argmax(w2))]] = False
