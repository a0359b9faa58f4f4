"""Receiver clock jumps found in the pseudoranges themselves (millisecond clock steering and the like).

A receiver that steers its clock in steps (e.g. 1 ms = 299,792.458 m) makes every pseudorange of an epoch jump
by the same amount while the Doppler-derived pseudorange rates do not. Between consecutive epochs e-1 and e,
for each satellite tracked at both, the range change predicted by the rates (trapezoid rule) is removed:

    d_i = (rho_i(e) - rho_i(e-1)) - (rhodot_i(e) + rhodot_i(e-1)) dt / 2,

which leaves the clock jump J plus the pseudorange noise (sqrt(2) sigma_rho) and the trapezoid error
dt^3 max|rho'''| / 12 (< 0.1 m for a LEO receiver at 1 Hz). A jump is declared when the median of d_i exceeds
``threshold_m`` and at least ``min_sats`` satellites agree with it within ``agree_m``; its size is that median.
Without rates (NaN) the second difference of the ranges over three epochs stands in for d_i (noise sqrt(6)
sigma_rho; its J appears with the opposite sign one epoch later, which the detector skips).

The test is causal (epoch e uses epochs e-1, e and, without rates, e-2), so a filter may use it online.
Across gaps longer than ``max_gap_s`` nothing is tested: a jump inside an outage is the estimator's business
(its clock variance or its own innovation test).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ClockJumps", "detect_clock_jumps"]


@dataclass(frozen=True)
class ClockJumps:
    """Detected jumps: receive time of the first epoch after each (s), size in c*dt_rx (m; positive: the
    pseudoranges grew) and the size's 1-sigma uncertainty (m)."""

    t: np.ndarray
    size_m: np.ndarray
    sigma_m: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)

    def cumulative_at(self, t) -> np.ndarray:
        """Sum of the jumps at or before each time ``t`` (m): what to subtract from a pseudorange at t."""
        t = np.asarray(t, dtype=float)
        if not len(self):
            return np.zeros(t.shape)
        csum = np.concatenate([[0.0], np.cumsum(self.size_m)])
        return csum[np.searchsorted(self.t, t, side="right")]


def _epoch_table(t: np.ndarray, prn: np.ndarray, values: np.ndarray, epochs: np.ndarray) -> np.ndarray:
    """(E, P) table of one value per epoch and PRN (NaN where not tracked)."""
    prns = np.unique(prn)
    table = np.full((epochs.size, prns.size), np.nan)
    table[np.searchsorted(epochs, t), np.searchsorted(prns, prn)] = values
    return table


def detect_clock_jumps(t, prn, pseudorange, pseudorange_rate=None, *, threshold_m: float = 1000.0,
                       min_sats: int = 3, agree_m: float | None = None, max_gap_s: float = 10.0) -> ClockJumps:
    """Receiver clock jumps in a set of pseudorange rows (t (M) s, prn (M), pseudorange (M) m, rate (M) m/s or
    None); see the module docstring. ``agree_m``: how close to the median a satellite's d_i must be to count
    (default threshold / 4)."""
    t = np.asarray(t, dtype=float)
    prn = np.asarray(prn, dtype=np.int64)
    rho = np.asarray(pseudorange, dtype=float)
    rate = np.full(rho.shape, np.nan) if pseudorange_rate is None else np.asarray(pseudorange_rate, dtype=float)
    agree = threshold_m / 4.0 if agree_m is None else float(agree_m)
    empty = ClockJumps(np.zeros(0), np.zeros(0), np.zeros(0))
    if t.size == 0:
        return empty
    epochs = np.unique(t)
    if epochs.size < 2:
        return empty
    rho_tab = _epoch_table(t, prn, rho, epochs)
    rate_tab = _epoch_table(t, prn, rate, epochs)
    dt = np.diff(epochs)
    first_diff = np.diff(rho_tab, axis=0)  # (E-1, P): epoch e against e-1, row e-1
    d = first_diff - 0.5 * (rate_tab[1:] + rate_tab[:-1]) * dt[:, None]
    # second difference where the rates are missing: (rho(e) - rho(e-1)) - (rho(e-1) - rho(e-2)) dt_e / dt_{e-1}
    second = np.full_like(d, np.nan)
    second[1:] = first_diff[1:] - first_diff[:-1] * (dt[1:] / dt[:-1])[:, None]
    second[1:][dt[:-1] > max_gap_s] = np.nan
    from_second = ~np.isfinite(d) & np.isfinite(second)
    d = np.where(from_second, second, d)
    d[dt > max_gap_s] = np.nan
    found_t, found_size, found_sigma = [], [], []
    counted = np.flatnonzero(np.sum(np.isfinite(d), axis=1) >= min_sats)
    # only rows whose median reaches the threshold can hold a jump; a row changed by the jump before it is tested
    # again below whatever its first median
    todo = counted[np.abs(np.nanmedian(d[counted], axis=1)) >= threshold_m].tolist()
    while todo:
        row = todo.pop(0)
        di = d[row][np.isfinite(d[row])]
        if di.size < min_sats:
            continue
        med = float(np.median(di))
        close = di[np.abs(di - med) < agree]
        if abs(med) < threshold_m or close.size < min_sats:
            continue
        size = float(np.mean(close))
        spread = float(np.std(close)) if close.size > 1 else agree
        found_t.append(epochs[row + 1])
        found_size.append(size)
        found_sigma.append(spread / np.sqrt(close.size))
        if row + 1 < d.shape[0] and np.any(from_second[row + 1]):
            # the next second difference holds this jump with the opposite sign: take it out, test that row again
            nxt = from_second[row + 1]
            d[row + 1, nxt] += size * dt[row + 1] / dt[row]
            if row + 1 not in todo:
                todo.insert(0, row + 1)
    if not found_t:
        return empty
    return ClockJumps(np.asarray(found_t), np.asarray(found_size), np.asarray(found_sigma))
