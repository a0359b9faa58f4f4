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
minutes, a fix's error (PDOP x 15 m) is white. So the offsets are fitted by one weighted quadratic per window of
the 121 nearest fixes of a stretch (at most two minutes of them: :func:`half_window_rows`), to the positions and
to the velocities as its derivative (:func:`smoothed_offsets`: 0.16 of the fixes' error); the fits are taken
every 30 s and joined by cubic Hermite curves (:func:`bridged_offsets`), which also bridge the gaps between
stretches and the start (from the free run's zero offset at /initial); after the last fix the offset goes on at
its rate. The guess is the free run moved by these offsets: its velocity is the derivative of its position, as
the IMU factors tie them. Its attitude and gyro bias are the gyro chain smoothed onto the star tracker
(:mod:`fgnav.smoother.attitude_guess`: the batch solution's attitude to 4e-8 rad, where an attitude error
couples the first LM step's rotation and translation). Clock bias and drift are the fixes'. On the
6000 s paper outage run the guess is 1.2 m (median, 5.1 m at worst) from the batch solution at the GNSS
keyframes, inside the 20 m GNSS rebuild distance, and 11 m at worst in the outages; the solve takes one outer
iteration. With 10 s keyframes (13 fixes per fit) it is 4.7 m (median, 15.5 m at worst) from the truth there,
against 17 m for the raw fixes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgnav.gnss.epoch_lsq import epoch_least_squares
from fgnav.smoother.attitude_guess import smooth_attitude
from fgnav.smoother.factors import C_LIGHT
from fgnav.smoother.state import State

__all__ = ["EpochFixes", "epoch_fixes", "gnss_held_guess", "smoothed_offsets", "bridged_offsets", "spaced_rows",
           "keyframe_offsets", "half_window_rows", "FIX_MIN_ROWS", "FIX_FALSE_ALARM", "FIX_MAX_PDOP"]

FIX_MIN_ROWS = 5  # rows of each kind a fix needs (one redundant row for its residual test)
FIX_FALSE_ALARM = 1e-3  # false-alarm probability of a fix's residual test
FIX_MAX_PDOP = 10.0  # weaker geometries (position sigma above 10 x the pseudorange sigma) are not kept
_POSITION_ITERATIONS = 4  # Gauss-Newton passes from the strapdown guess (transmit states recomputed after two)
SMOOTH_HALF_WINDOW = 60  # fixes each side of a keyframe in the local fit of the fixes' offsets from the free run
SMOOTH_HALF_WINDOW_S = 60.0  # ... at most this long: a quadratic follows the free run's drift over two minutes
SMOOTH_MAX_GAP_S = 30.0  # a longer gap between fixes ends a stretch of the local fits
SMOOTH_NODE_SPACING_S = 30.0  # the local fits taken this far apart and joined by cubic Hermite curves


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


def _stretches(t: np.ndarray, max_gap_s: float) -> list[tuple[int, int]]:
    """(first, end) row ranges of ascending times ``t`` split where consecutive times are more than ``max_gap_s``
    apart."""
    breaks = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    return list(zip(np.r_[0, breaks].tolist(), np.r_[breaks, len(t)].tolist(), strict=True))


def smoothed_offsets(t: np.ndarray, dr: np.ndarray, dv: np.ndarray, w_r: np.ndarray, w_v: np.ndarray,
                     half_window: int = SMOOTH_HALF_WINDOW, max_gap_s: float = SMOOTH_MAX_GAP_S
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Offsets of position ``dr`` (n,3) and velocity ``dv`` (n,3) at times ``t`` (n,) ascending, smoothed by one
    quadratic per row and axis, d(tau) = a + b tau + c tau^2 about t_i, fitted to the positions (weights ``w_r``,
    inverse variances) and to the velocities as its derivative b + 2 c tau (weights ``w_v``) over the row's
    2 ``half_window`` + 1 nearest rows of its stretch (fewer at a stretch's ends, the window then shifted inside
    it). A stretch ends where consecutive times are more than ``max_gap_s`` apart. Returns the fits' values a and
    rates b at every row: the velocity is the derivative of the position, as the IMU factors tie them."""
    out_r, out_v = np.empty_like(dr), np.empty_like(dv)
    for lo, hi in _stretches(t, max_gap_s):
        n = hi - lo
        width = min(n, 2 * half_window + 1)
        first = np.clip(np.arange(n) - half_window, 0, n - width)
        idx = lo + first[:, None] + np.arange(width)  # (n, width) rows of each point's window
        scale = max(1.0, float(t[hi - 1] - t[lo]))  # tau in units of the stretch, for the normal equations
        tau = (t[idx] - t[lo:hi, None]) / scale
        one, zero = np.ones_like(tau), np.zeros_like(tau)
        a_r = np.stack([one, tau, tau * tau], axis=2)  # (n, width, 3): value rows
        a_v = np.stack([zero, one, 2.0 * tau], axis=2) / scale  # derivative rows (per second)
        wr, wv = w_r[idx][:, :, None], w_v[idx][:, :, None]
        normal = np.einsum("nla,nlb->nab", wr * a_r, a_r) + np.einsum("nla,nlb->nab", wv * a_v, a_v)
        rhs = np.einsum("nla,nlc->nac", wr * a_r, dr[idx]) + np.einsum("nla,nlc->nac", wv * a_v, dv[idx])
        coef = np.linalg.solve(normal, rhs)  # (n, 3 coefficients, 3 axes)
        out_r[lo:hi] = coef[:, 0, :]
        out_v[lo:hi] = coef[:, 1, :] / scale
    return out_r, out_v


def half_window_rows(t: np.ndarray) -> int:
    """Rows each side of a local fit (:func:`smoothed_offsets`) for rows at times ``t``: ``SMOOTH_HALF_WINDOW``, or
    fewer where that many would span more than ``SMOOTH_HALF_WINDOW_S`` at the rows' median spacing (10 s
    keyframes: 6 rows, where 60 would span 20 min, a third of an orbit, and a quadratic would not follow the drift
    there)."""
    spacing = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    return int(max(2, min(SMOOTH_HALF_WINDOW, round(SMOOTH_HALF_WINDOW_S / max(spacing, 1e-9)))))


def spaced_rows(t: np.ndarray, spacing_s: float, max_gap_s: float) -> np.ndarray:
    """Indices of rows of ascending times ``t`` about ``spacing_s`` apart: each stretch's first row (a stretch ends
    where consecutive times are more than ``max_gap_s`` apart), then every row at least ``spacing_s`` after the
    last one taken, and the stretch's last row."""
    keep = np.zeros(len(t), dtype=bool)
    for lo, hi in _stretches(t, max_gap_s):
        keep[lo] = keep[hi - 1] = True
        bins = np.floor((t[lo:hi] - t[lo]) / spacing_s)
        keep[lo + np.flatnonzero(np.diff(bins) > 0) + 1] = True
    return np.flatnonzero(keep)


def bridged_offsets(t_key: np.ndarray, k_fix: np.ndarray, dr: np.ndarray, dv: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity offsets (K,3) at every keyframe from those at the fix keyframes ``k_fix``: a cubic
    Hermite curve between consecutive fixes, matching both ends' offsets and rates; from the first keyframe
    (offset and rate zero: the free run starts at /initial) to the first fix likewise; after the last fix, its
    offset carried on at its rate. The free run's drift is smooth over a gap, so the cubic leaves only its fourth
    order, (omega T)^4 / 384 of it for an orbit rate omega: 1.5 m per km of drift across an 800 s outage."""
    n_key = len(t_key)
    out_r, out_v = np.zeros((n_key, 3)), np.zeros((n_key, 3))
    out_r[k_fix], out_v[k_fix] = dr, dv
    if k_fix[0] > 0:  # the free run's start as a fix of zero offset
        k_ends, e_r, e_v = np.r_[0, k_fix], np.vstack([np.zeros(3), dr]), np.vstack([np.zeros(3), dv])
    else:
        k_ends, e_r, e_v = k_fix, dr, dv
    rest = np.setdiff1d(np.arange(n_key), k_ends)
    after = rest > k_ends[-1]
    if after.any():
        k = rest[after]
        out_r[k] = e_r[-1] + e_v[-1] * (t_key[k] - t_key[k_ends[-1]])[:, None]
        out_v[k] = e_v[-1]
    k = rest[~after]
    if len(k):
        j = np.searchsorted(k_ends, k) - 1  # the end before each keyframe
        t0, t1 = t_key[k_ends[j]], t_key[k_ends[j + 1]]
        h = (t1 - t0)[:, None]
        s = ((t_key[k] - t0) / (t1 - t0))[:, None]
        p0, m0, p1, m1 = e_r[j], e_v[j], e_r[j + 1], e_v[j + 1]
        out_r[k] = ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * h * m0
                    + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * h * m1)
        out_v[k] = ((6 * s**2 - 6 * s) * p0 + (3 * s**2 - 4 * s + 1) * h * m0
                    + (-6 * s**2 + 6 * s) * p1 + (3 * s**2 - 2 * s) * h * m1) / h
    return out_r, out_v


def keyframe_offsets(t_key: np.ndarray, k: np.ndarray, dr: np.ndarray, dv: np.ndarray, w_r: np.ndarray,
                     w_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (K,3) and their rates at every keyframe from noisy ones ``dr`` (and rates ``dv``, weights ``w_r``,
    ``w_v``) at keyframes ``k`` ascending: the local fits (:func:`smoothed_offsets`, :func:`half_window_rows`)
    taken every ``SMOOTH_NODE_SPACING_S`` (:func:`spaced_rows`) and joined by :func:`bridged_offsets`."""
    t = t_key[k]
    fit, rate = smoothed_offsets(t, dr, dv, w_r, w_v, half_window_rows(t))
    nodes = spaced_rows(t, SMOOTH_NODE_SPACING_S, SMOOTH_MAX_GAP_S)
    return bridged_offsets(t_key, k[nodes], fit[nodes], rate[nodes])


def gnss_held_guess(problem) -> tuple[State, int]:
    """The free strapdown guess held to the kept single-epoch fixes (module docstring); returns the guess and
    the number of keyframes held to a fix. Without GNSS rows, or with the IMU left on the file
    (:mod:`fgnav.smoother.imu_stream`), the free guess."""
    state = problem.initial_state()
    fixes = epoch_fixes(problem, state) if problem.t_imu is not None else None
    if fixes is None or not fixes.ok.any():
        return state, 0
    path = state.path
    ok = fixes.ok
    k_fix = fixes.k[ok]
    t_key = problem.t_key
    lever = np.einsum("nij,j->ni", path.rot[k_fix], problem.gnss.lever_arm_b)
    w_r = 1.0 / np.trace(fixes.cov_position_clock[ok, :3, :3], axis1=1, axis2=2)
    w_v = 1.0 / np.trace(fixes.cov_velocity_drift[ok, :3, :3], axis1=1, axis2=2)
    dr_all, dv_all = keyframe_offsets(t_key, k_fix, fixes.r_ant[ok] - lever - path.r[k_fix],
                                      fixes.v[ok] - path.v[k_fix], w_r, w_v)
    path.r += dr_all
    path.v += dv_all
    state.clock_bias_s[k_fix] = fixes.clock_m[ok] / C_LIGHT
    state.clock_drift = np.interp(t_key, t_key[k_fix], fixes.drift_mps[ok] / C_LIGHT)
    smooth_attitude(problem, state)
    if problem.options.gravity_variables:
        state.gravity = problem.gravity_model(state)[0]
    return state, int(len(k_fix))
