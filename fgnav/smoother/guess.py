"""The batch smoother's initial guess: the strapdown run held to smoothed single-epoch GNSS fixes.

The free strapdown run from /initial (:meth:`fgnav.smoother.graph.Problem.initial_state`) drifts by kilometres
over a paper run (5.2 km on the 6000 s outage scenario). The pseudorange-rate factors are linearised on the
guess's line of sight, which is off by dr / rho (2.6e-4 rad for 5.2 km at 20,000 km), so their rates are off
by that times the relative velocity (~1 m/s against a 0.2 m/s noise), and the batch solve needs an outer
iteration more than from a guess a few tens of metres off (the rebuild distance is 20 m,
``fgnav.smoother.batch.GNSS_REBUILD_M``).

Every keyframe with GNSS rows gets a fix (:func:`epoch_fixes`): antenna position and clock bias from its
pseudoranges by Gauss-Newton from the strapdown guess, y = |s - r| + b + (path delay - satellite clock), with
H = [-u, 1] per row (u the unit line of sight), the transmit states recomputed once at the fix; velocity and
clock drift from its rates, linear in both (H = [-u, 1]). A fix is kept only with at least
``FIX_MIN_ROWS`` rows of each kind, both weighted residual sums below the chi-square quantile of
1 - ``FIX_FALSE_ALARM`` with n - 4 degrees of freedom, and a PDOP below ``FIX_MAX_PDOP``: one faulty
satellite then fails the test instead of dragging the guess.

The kept fixes' offsets from the free run (position less the lever arm R l, velocity; the lever arm's rotation
term, |w x l| < 1e-3 m/s here, left out) are smooth where the fixes are noisy: the free run's drift grows over
minutes, a fix's error (PDOP x 15 m) is white. So each offset is replaced by a weighted local quadratic fit over
the 121 nearest fixes of its stretch (:func:`smoothed_offsets`), which keeps 0.16 of the fixes' error: on the
6000 s paper outage run the guess is 2.3 m (median, 8.3 m at worst) from the batch solution at the GNSS keyframes,
inside the 20 m GNSS rebuild distance, and the solve takes one outer iteration. A held keyframe takes the free
run moved by the fitted offsets, and the fix's clock bias and drift; the keyframes after it up to the next are
propagated from it by the shared strapdown (:func:`fgnav.ins.propagate`, the free run's attitude at the fix and
the /initial biases). Keyframes before the first fix keep the free run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgnav.attitude import rotmat_to_quat
from fgnav.gnss.epoch_lsq import epoch_least_squares
from fgnav.smoother.factors import C_LIGHT
from fgnav.smoother.state import State

__all__ = ["EpochFixes", "epoch_fixes", "gnss_held_guess", "smoothed_offsets", "FIX_MIN_ROWS", "FIX_FALSE_ALARM",
           "FIX_MAX_PDOP"]

FIX_MIN_ROWS = 5  # rows of each kind a fix needs (one redundant row for its residual test)
FIX_FALSE_ALARM = 1e-3  # false-alarm probability of a fix's residual test
FIX_MAX_PDOP = 10.0  # weaker geometries (position sigma above 10 x the pseudorange sigma) are not kept
_POSITION_ITERATIONS = 4  # Gauss-Newton passes from the strapdown guess (transmit states recomputed after two)
SMOOTH_HALF_WINDOW = 60  # fixes each side of a keyframe in the local fit of the fixes' offsets from the free run
SMOOTH_MAX_GAP_S = 30.0  # a longer gap between fixes ends a stretch of the local fits


@dataclass
class EpochFixes:
    """Single-epoch GNSS fixes at keyframes ``k`` (ascending): antenna position (J2000, m), velocity (m/s),
    clock bias (m) and drift (m/s), their covariances from the stated noise (``cov_position_clock`` (n,4,4) of
    [r, b], ``cov_velocity_drift`` of [v, d]; NaN where not solvable), PDOP, and ``ok`` for the fixes that passed
    every test."""

    k: np.ndarray
    r_ant: np.ndarray
    v: np.ndarray
    clock_m: np.ndarray
    drift_mps: np.ndarray
    cov_position_clock: np.ndarray
    cov_velocity_drift: np.ndarray
    pdop: np.ndarray
    ok: np.ndarray


def epoch_fixes(problem, state: State) -> EpochFixes | None:
    """Single-epoch fixes of every keyframe with GNSS rows in the graph, from ``state`` (see module docstring);
    None without GNSS rows."""
    used = problem.gnss_used
    if problem.gnss is None or len(used) == 0:
        return None
    g = problem.gnss
    order = np.argsort(g.k[used], kind="stable")
    rows = used[order]
    k_rows = g.k[rows]
    k, starts, counts = np.unique(k_rows, return_index=True, return_counts=True)
    epoch = np.repeat(np.arange(len(k)), counts)
    rho_meas = g.pseudorange[rows]
    rate_meas = np.where(problem.rate_excluded[rows], np.nan, g.pseudorange_rate[rows])
    has_rate = np.isfinite(rate_meas)
    n_rate = np.add.reduceat(has_rate.astype(int), starts)

    path = state.path
    lever = np.einsum("nij,j->ni", path.rot[k], g.lever_arm_b)
    x = np.concatenate([path.r[k] + lever, np.zeros((len(k), 1))], axis=1)  # antenna position, clock (m)
    solvable = counts >= FIX_MIN_ROWS
    zeros = np.zeros(len(rows))
    sats = None
    for it in range(_POSITION_ITERATIONS):
        if it in (0, 2):
            sats = problem.row_transmit_states(rows, x[epoch, :3])
        rho, _ = problem.gnss_model.predict(x[epoch, :3], np.zeros((len(rows), 3)), x[epoch, 3], zeros, sats)
        los = sats.sat_pos_eci - x[epoch, :3]
        los /= np.linalg.norm(los, axis=1, keepdims=True)
        step, inv_rho = epoch_least_squares(np.concatenate([-los, np.ones((len(rows), 1))], axis=1),
                                             rho_meas - rho, starts, solvable)
        x = np.where(np.isfinite(step), x + step, x)
    rho, _ = problem.gnss_model.predict(x[epoch, :3], np.zeros((len(rows), 3)), x[epoch, 3], zeros, sats)
    ss_rho = np.add.reduceat(((rho_meas - rho) / g.pseudorange_sigma) ** 2, starts)

    # velocity and drift: the rate model is linear in both (H = [-u, 1] to 1 + u.v_sat / c)
    rate_ok = solvable & (n_rate >= FIX_MIN_ROWS)
    w = has_rate.astype(float)
    _, rate0 = problem.gnss_model.predict(x[epoch, :3], np.zeros((len(rows), 3)), x[epoch, 3], zeros, sats)
    h_rate = np.concatenate([-los, np.ones((len(rows), 1))], axis=1) * w[:, None]
    step, inv_rate = epoch_least_squares(h_rate, np.where(has_rate, rate_meas - rate0, 0.0), starts, rate_ok)
    y = np.where(np.isfinite(step), step, np.nan)
    _, rate = problem.gnss_model.predict(x[epoch, :3], np.nan_to_num(y[epoch, :3]), x[epoch, 3],
                                         np.nan_to_num(y[epoch, 3]), sats)
    ss_rate = np.add.reduceat(np.where(has_rate, ((rate_meas - rate) / g.pseudorange_rate_sigma) ** 2, 0.0), starts)

    pdop = np.sqrt(np.trace(inv_rho[:, :3, :3], axis1=1, axis2=2))
    dof_rho = np.maximum(counts - 4, 1)
    dof_rate = np.maximum(n_rate - 4, 1)
    ok = (solvable & rate_ok & np.isfinite(pdop) & (pdop < FIX_MAX_PDOP)
          & (ss_rho <= chi2.ppf(1 - FIX_FALSE_ALARM, dof_rho))
          & (ss_rate <= chi2.ppf(1 - FIX_FALSE_ALARM, dof_rate)) & np.all(np.isfinite(y), axis=1))
    return EpochFixes(k=k, r_ant=x[:, :3], v=y[:, :3], clock_m=x[:, 3], drift_mps=y[:, 3],
                      cov_position_clock=g.pseudorange_sigma**2 * inv_rho,
                      cov_velocity_drift=g.pseudorange_rate_sigma**2 * inv_rate, pdop=pdop, ok=ok)


def smoothed_offsets(t: np.ndarray, offsets: np.ndarray, weights: np.ndarray, half_window: int = SMOOTH_HALF_WINDOW,
                     max_gap_s: float = SMOOTH_MAX_GAP_S) -> np.ndarray:
    """Weighted local quadratic fits of ``offsets`` (n, m) at times ``t`` (n,) ascending: row i is the fit's value
    at t_i over its 2 ``half_window`` + 1 nearest rows (fewer at a stretch's ends, the window then shifted inside
    it) of the same stretch. A stretch ends where consecutive times are more than ``max_gap_s`` apart; one of
    fewer than three rows is fitted by a lower degree. ``weights`` (n,): inverse variances."""
    out = np.empty_like(offsets)
    breaks = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, len(t)], strict=True):
        n = hi - lo
        width = min(n, 2 * half_window + 1)
        degree = min(2, width - 1)
        first = np.clip(np.arange(n) - half_window, 0, n - width)
        idx = lo + first[:, None] + np.arange(width)  # (n, width) rows of each point's window
        tau = (t[idx] - t[lo:hi, None]) / max(1.0, float(t[hi - 1] - t[lo]))  # scaled for the normal equations
        a = tau[:, :, None] ** np.arange(degree + 1)  # (n, width, degree + 1)
        wa = weights[idx][:, :, None] * a
        normal = np.einsum("nla,nlb->nab", wa, a)
        rhs = np.einsum("nla,nlc->nac", wa, offsets[idx])
        out[lo:hi] = np.linalg.solve(normal, rhs)[:, 0, :]
    return out


def gnss_held_guess(problem) -> tuple[State, int]:
    """The free strapdown guess held to the kept single-epoch fixes (module docstring); returns the guess and
    the number of keyframes held to a fix. Without GNSS rows, or with the IMU left on the file
    (:mod:`fgnav.smoother.imu_stream`), the free guess."""
    from fgnav import ins

    state = problem.initial_state()
    fixes = epoch_fixes(problem, state) if problem.t_imu is not None else None
    if fixes is None or not fixes.ok.any():
        return state, 0
    path = state.path
    k_fix = fixes.k[fixes.ok]
    t_key = problem.t_key
    lever = np.einsum("nij,j->ni", path.rot[k_fix], problem.gnss.lever_arm_b)
    offsets = np.concatenate([fixes.r_ant[fixes.ok] - lever - path.r[k_fix], fixes.v[fixes.ok] - path.v[k_fix]],
                             axis=1)
    weights = 1.0 / np.trace(fixes.cov_position_clock[fixes.ok, :3, :3], axis1=1, axis2=2)
    smooth = smoothed_offsets(t_key[k_fix], offsets, weights)
    path.r[k_fix] += smooth[:, :3]
    path.v[k_fix] += smooth[:, 3:]
    state.clock_bias_s[k_fix] = fixes.clock_m[fixes.ok] / C_LIGHT
    state.clock_drift = np.interp(t_key, t_key[k_fix], fixes.drift_mps[fixes.ok] / C_LIGHT)

    # the keyframes between a fix and the next, propagated from the fix
    n_key = len(t_key)
    next_fix = np.r_[k_fix[1:], n_key]
    t_imu = problem.t_imu
    dt = float(np.median(np.diff(t_imu)))
    ini = problem.runlog.initial
    for k0, k1 in zip(k_fix, next_fix, strict=True):
        if k1 - k0 < 2:
            continue
        j0 = int(np.rint((t_key[k0] - t_imu[0]) / dt))
        j1 = min(int(np.rint((t_key[k1 - 1] - t_imu[0]) / dt)) + 2, len(t_imu))
        start = ins.InsState(path.r[k0].copy(), path.v[k0].copy(), rotmat_to_quat(path.rot[k0]))
        traj = ins.propagate(start, problem.gyro[j0:j1], problem.accel[j0:j1], dt, problem.gravity,
                             gyro_bias=np.ravel(ini.gyro_bias), accel_bias=np.ravel(ini.accel_bias),
                             block=ins.GUESS_BLOCK)
        t_samples = t_imu[0] + dt * (j0 + np.arange(len(traj)))
        gap = np.arange(k0 + 1, k1)
        for i in range(3):
            path.r[gap, i] = np.interp(t_key[gap], t_samples, traj.r_eci[:, i])
            path.v[gap, i] = np.interp(t_key[gap], t_samples, traj.v_eci[:, i])
    if problem.options.gravity_variables:
        state.gravity = problem.gravity_model(state)[0]
    return state, int(len(k_fix))
