"""Rauch-Tung-Striebel smoother over the stored history of the closed-loop error-state EKF.

At every filter epoch e the filter stored its prior and posterior covariances P-_e, P+_e, the transition
Phi_e from epoch e-1, the correction dx_e it fed back, and the posterior nominal state x+_e. Because the
filter resets its error state after each feedback, the prior error mean at e+1 is zero and the classical
RTS recursion (Rauch, Tung, Striebel 1965) becomes, for the smoothed correction s_e to x+_e:

    C_e   = P+_e Phi_e+1^T (P-_e+1)^-1
    s_e   = C_e (dx_e+1 + s_e+1)            (dx_e+1 + s_e+1: the smoothed error of the prior nominal at e+1)
    Ps_e  = P+_e + C_e (Ps_e+1 - P-_e+1) C_e^T

and the smoothed state is x+_e (+) s_e (additive, the attitude by q (x) Exp(s_theta), the same body-frame
right perturbation as the filter). The two attitude corrections are added to first order (they are
arcseconds). The inverse is taken on the correlation-scaled prior, whose condition is moderate, where the raw
covariance mixes units over twenty decades.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fgnav.baselines.ekf.filter import FilterHistory


def rts_smooth(hist: FilterHistory, done: Callable[[np.ndarray, int], None] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed corrections s (E,n) to the posterior nominal states and smoothed covariances (E,n,n) (``done``:
    see :func:`rts_corrections`)."""
    return rts_corrections(hist.P_prior, hist.P_post, hist.phi, hist.dx, done)


_CHUNK = 1024
"""Epochs whose smoother gains are computed together (bounds the memory of a long run's gains)."""


def _gains(P_prior_next: np.ndarray, P_post: np.ndarray, phi_next: np.ndarray) -> np.ndarray:
    """C_e = P+_e Phi_e+1^T (P-_e+1)^-1 for a stack of epochs (K,n,n), solved on the correlation-scaled
    prior D P-_e+1 D, D = diag(P-_e+1)^-1/2 (the gains do not depend on the recursion)."""
    d = 1.0 / np.sqrt(np.einsum("eii->ei", P_prior_next))
    Pn = P_prior_next * d[:, :, None] * d[:, None, :]
    X = (phi_next @ P_post) * d[:, :, None]
    return np.swapaxes(np.linalg.solve(Pn, X) * d[:, :, None], 1, 2)


def rts_corrections(P_prior: np.ndarray, P_post: np.ndarray, phi: np.ndarray, dx: np.ndarray,
                    done: Callable[[np.ndarray, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The recursion of the module docstring on a closed-loop filter's stored arrays (E epochs): priors and
    posteriors (E,n,n), transitions phi[e] from epoch e-1 to e (E,n,n), corrections fed back (E,n). The
    gains C_e are computed per chunk of epochs (:func:`_gains`), the recursion epoch by epoch. ``done(Ps,
    first)``, when given, is called after each chunk: the smoothed covariances ``Ps[first:]`` are final."""
    n = len(P_post)
    s = np.zeros_like(dx)
    Ps = np.empty_like(P_post)
    Ps[-1] = P_post[-1]
    if n == 1 and done is not None:
        done(Ps, 0)
    for stop in range(n - 1, 0, -_CHUNK):
        start = max(0, stop - _CHUNK)
        gains = _gains(P_prior[start + 1:stop + 1], P_post[start:stop], phi[start + 1:stop + 1])
        for e in range(stop - 1, start - 1, -1):
            C = gains[e - start]
            s[e] = C @ (dx[e + 1] + s[e + 1])
            M = P_post[e] + C @ (Ps[e + 1] - P_prior[e + 1]) @ C.T
            Ps[e] = 0.5 * (M + M.T)
        if done is not None:
            done(Ps, start)
    return s, Ps
