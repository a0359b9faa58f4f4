"""Least squares of many GNSS epochs at once: rows stacked epoch by epoch, one small normal matrix per epoch."""

from __future__ import annotations

import numpy as np

__all__ = ["epoch_least_squares"]


def epoch_least_squares(h: np.ndarray, y: np.ndarray, starts: np.ndarray,
                        solvable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-epoch step (H^T H)^-1 H^T y and inverse normal matrix (H^T H)^-1 of rows ``h`` (M,n), ``y`` (M,)
    stacked by epoch (epoch e begins at row ``starts[e]``). Epochs not ``solvable`` or with a singular normal
    matrix (|det| <= 1e-12) get NaN in both."""
    hth = np.add.reduceat(h[:, :, None] * h[:, None, :], starts, axis=0)
    hty = np.add.reduceat(h * y[:, None], starts, axis=0)
    inv = np.full_like(hth, np.nan)
    step = np.full_like(hty, np.nan)
    ok = solvable & (np.abs(np.linalg.det(hth)) > 1e-12)
    inv[ok] = np.linalg.inv(hth[ok])
    step[ok] = np.einsum("nij,nj->ni", inv[ok], hty[ok])
    return step, inv
