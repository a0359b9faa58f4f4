"""Propagation of many orbit intervals at once, with the state transition and the empirical-acceleration
sensitivity from the variational equations; the Gauss-Markov empirical-acceleration process noise.

Per interval k (start t0_k, length dt_k, start state x0_k = [r, v] in J2000, empirical acceleration a_k
constant over the interval in the radial / along-track / cross-track axes of the START state,
C_k = [e_R e_T e_N] from ``fgnav.frames.rot_j2000_to_ric(r0, v0)`` transposed):

    r' = v,  v' = a_model(t, r, v) + C_k a_k
    Phi' = [[0, I], [G(t, r), 0]] Phi,            Phi(t0) = I        (6x6, Phi = dx(t)/dx0)
    Gam' = [[0, I], [G(t, r), 0]] Gam + [0; C_k], Gam(t0) = 0        (6x3, Gam = dx(t)/da_k)

with G the model's gravity gradient (``OrbitForceModel.gradient``: a low-degree field; the gradients of
drag, SRP and third bodies, and the dependence of C_k on x0, are left out: C_k a_k changes by |a_k|/|r|
~1e-14 1/s^2 per metre). All K intervals advance together, each with its own step dt_k / steps, by a
fixed-step explicit Runge-Kutta method:

- ``"rk4"`` (default): the classical 4th-order formula, steps of at most 10 s (4 force evaluations);
- ``"rk8"``: the 8th-order, 12-stage Dormand-Prince formula underlying DOP853 (Hairer, Norsett & Wanner,
  Solving ODEs I, 2nd ed., 1993, sec. II.10; the tableau is read from scipy's DOP853 module), steps of at
  most 60 s (12 force evaluations): the cheaper of the two for intervals of 30 s and more.

One pass of the force model costs one vectorised call for all K intervals per stage.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from fgnav.errors import FgnavInputError
from fgnav.frames import rot_j2000_to_ric


def _tableau(method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A (s,s), b (s,), c (s,)) of an explicit Runge-Kutta method."""
    if method == "rk4":
        a = np.zeros((4, 4))
        a[1, 0], a[2, 1], a[3, 2] = 0.5, 0.5, 1.0
        return a, np.array([1.0, 2.0, 2.0, 1.0]) / 6.0, np.array([0.0, 0.5, 0.5, 1.0])
    if method == "rk8":
        from scipy.integrate._ivp import dop853_coefficients as dop

        s = dop.N_STAGES
        return np.array(dop.A[:s, :s], dtype=float), np.array(dop.B, dtype=float), np.array(dop.C[:s], dtype=float)
    raise FgnavInputError(f"propagate_intervals: method must be 'rk8' or 'rk4', got {method!r}")


def default_steps(dt: ArrayLike, method: str = "rk4") -> int:
    """Sub-steps per interval: steps of at most 60 s (rk8) or 10 s (rk4). Measured at GRACE height against
    DOP853 (rtol 1e-13) of the same degree-70 model: rk8 one 60 s step 8e-8 m, 7e-10 m/s; rk4 one 10 s step
    1e-5 m, 9e-9 m/s (one 60 s step: 8 cm)."""
    longest = float(np.max(np.abs(np.asarray(dt, dtype=float)))) if np.size(dt) else 0.0
    return max(1, math.ceil(longest / (60.0 if method == "rk8" else 10.0)))


def _check(t0, dt, x0, a_emp) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t0 = np.asarray(t0, dtype=float).reshape(-1)
    dt = np.asarray(dt, dtype=float).reshape(-1)
    x0 = np.asarray(x0, dtype=float)
    x0 = x0[None, :] if x0.ndim == 1 else x0
    k = x0.shape[0]
    a_emp = np.zeros((k, 3)) if a_emp is None else np.asarray(a_emp, dtype=float).reshape(-1, 3)
    if t0.size == 1 and k > 1:
        t0 = np.full(k, t0[0])
    if dt.size == 1 and k > 1:
        dt = np.full(k, dt[0])
    if x0.shape != (k, 6) or t0.shape != (k,) or dt.shape != (k,) or a_emp.shape != (k, 3):
        raise FgnavInputError(f"propagate_intervals: need t0 (K,), dt (K,), x0 (K,6), a_emp (K,3); got "
                              f"{t0.shape}, {dt.shape}, {x0.shape}, {a_emp.shape}")
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(t0)) and np.all(np.isfinite(dt))
            and np.all(np.isfinite(a_emp))):
        raise FgnavInputError("propagate_intervals: t0, dt, x0 and a_emp must be finite")
    return t0, dt, x0, a_emp


def propagate_intervals(model, t0: ArrayLike, dt: ArrayLike, x0: ArrayLike, a_emp: ArrayLike | None = None,
                        steps: int | None = None, method: str = "rk4",
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Propagate K intervals at once (module docstring): returns (x1 (K,6), phi (K,6,6), gamma (K,6,3)).

    ``model`` an :class:`fgnav.orbitdet.forces.OrbitForceModel` (anything with ``accel(t, r, v)`` and
    ``gradient(t, r)``); ``t0`` (K,) s since the model's epoch; ``dt`` (K,) s (may be negative: backward);
    ``x0`` (K,6) [m, m/s] J2000; ``a_emp`` (K,3) m/s^2 in the RTN axes of x0 (None: zero); ``steps``
    sub-steps per interval (default :func:`default_steps`); ``method`` "rk4" or "rk8".
    x1 = x(t0 + dt), phi = dx1/dx0, gamma = dx1/da_emp.
    """
    t0, dt, x0, a_emp = _check(t0, dt, x0, a_emp)
    k = x0.shape[0]
    n_steps = default_steps(dt, method) if steps is None else int(steps)
    if n_steps < 1:
        raise FgnavInputError(f"propagate_intervals: steps must be >= 1, got {steps!r}")
    a_tab, b_tab, c_tab = _tableau(method)
    rtn_to_eci = np.swapaxes(rot_j2000_to_ric(x0[:, :3], x0[:, 3:]), 1, 2)
    a_rtn_eci = np.einsum("kij,kj->ki", rtn_to_eci, a_emp)
    # y = [r, v | S] with S (K,6,9) = [Phi | Gam] stacked: rows 0-2 the position part, 3-5 the velocity.
    drive = np.zeros((k, 6, 9))
    drive[:, 3:, 6:] = rtn_to_eci

    def derivative(t, r, v, s):
        acc = model.accel(t, r, v) + a_rtn_eci
        grad = model.gradient(t, r)
        ds = np.empty_like(s)
        ds[:, :3] = s[:, 3:]
        ds[:, 3:] = np.einsum("kij,kjl->kil", grad, s[:, :3])
        ds += drive
        return v, acc, ds

    h = dt / n_steps
    r, v = x0[:, :3].copy(), x0[:, 3:].copy()
    s = np.zeros((k, 6, 9))
    s[:, np.arange(6), np.arange(6)] = 1.0
    n_stage = b_tab.size
    for step in range(n_steps):
        t_step = t0 + step * h
        kr, kv, ks = [None] * n_stage, [None] * n_stage, [None] * n_stage
        for i in range(n_stage):
            ri, vi, si = r.copy(), v.copy(), s.copy()
            for j in range(i):
                if a_tab[i, j] != 0.0:
                    w = a_tab[i, j] * h
                    ri += w[:, None] * kr[j]
                    vi += w[:, None] * kv[j]
                    si += w[:, None, None] * ks[j]
            kr[i], kv[i], ks[i] = derivative(t_step + c_tab[i] * h, ri, vi, si)
        for i in range(n_stage):
            if b_tab[i] != 0.0:
                w = b_tab[i] * h
                r += w[:, None] * kr[i]
                v += w[:, None] * kv[i]
                s += w[:, None, None] * ks[i]
    return np.hstack((r, v)), np.ascontiguousarray(s[:, :, :6]), np.ascontiguousarray(s[:, :, 6:])


def empirical_process_noise(dt: float, sigma: ArrayLike, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discrete process noise of [r, v, a] (9 states, per axis r' = v, v' = a, a' = -a/tau + w) and the
    transition of a over ``dt``.

    a is a first-order Gauss-Markov acceleration with steady-state standard deviation ``sigma`` (m/s^2,
    scalar or (3,) per RTN axis) and correlation time ``tau`` (s): white noise w of spectral density
    q = 2 sigma^2 / tau. Q = int_0^dt e^{F s} L q L^T e^{F^T s} ds from Van Loan's method (C. F. Van Loan,
    Computing integrals involving the matrix exponential, IEEE TAC 23, 1978): with
    M = [[-F, L q L^T], [0, F^T]] dt, e^M = [[., E12], [0, E22]], Q = E22^T E12. The r and v blocks are
    those of the linearised (free-particle) kinematics, in the same RTN axes as a.
    Returns (Q (9,9) ordered [r_R, r_T, r_N, v_R, v_T, v_N, a_R, a_T, a_N], exp(-dt/tau) (3,) per axis).
    """
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (3,)).copy()
    if not (np.isfinite(dt) and dt >= 0.0 and np.isfinite(tau) and tau > 0.0 and np.all(sig >= 0.0)):
        raise FgnavInputError(f"empirical_process_noise: need dt >= 0, tau > 0, sigma >= 0; got dt={dt}, "
                              f"tau={tau}, sigma={sigma!r}")
    q = np.zeros((9, 9))
    for axis in range(3):
        f = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / tau]])
        qc = np.zeros((3, 3))
        qc[2, 2] = 2.0 * sig[axis] ** 2 / tau
        m = np.zeros((6, 6))
        m[:3, :3], m[:3, 3:], m[3:, 3:] = -f, qc, f.T
        e = expm(m * dt)
        q_axis = e[3:, 3:].T @ e[:3, 3:]
        idx = np.array([0, 3, 6]) + axis
        q[np.ix_(idx, idx)] = 0.5 * (q_axis + q_axis.T)
    return q, np.exp(-dt / tau) * np.ones(3)
