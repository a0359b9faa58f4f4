"""The batch smoother's initial guess held to single-epoch GNSS fixes (fgnav.smoother.guess)."""

from __future__ import annotations

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run

from fgnav.smoother.batch import keyframe_marginals, lm_params, qr_marginals, solve_batch
from fgnav.smoother.graph import Problem
from fgnav.smoother.guess import epoch_fixes, gnss_held_guess, smoothed_offsets
from fgnav.smoother.options import SmootherOptions
from fgnav.smoother.state import read_keyframes


def _problem(log, model) -> Problem:
    return Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)


@pytest.fixture(scope="module")
def run():
    return make_run(duration_s=300.0, gps_outage=(120.0, 200.0))


def _antenna(truth, k, lever):
    return truth.r[k] + np.einsum("nij,j->ni", truth.rot[k], lever)


def _antenna_at(truth, rows, lever):
    """The true antenna position at truth rows ``rows``."""
    return truth.r[rows] + np.einsum("nij,j->ni", truth.rot[rows], lever)


def test_fix_errors_match_their_covariance(run):
    """Over the 220 GNSS epochs, the chi-square of each fix's error against its covariance from the stated noise
    (15 m, 0.2 m/s) averages 4 (4 unknowns each) within 4 standard errors of the mean, for [r, b] and [v, d]."""
    log, truth, model = run
    problem = _problem(log, model)
    fx = epoch_fixes(problem, problem.initial_state())
    assert fx.ok.mean() > 0.99
    k = fx.k[fx.ok]
    e_pos = np.column_stack([fx.r_ant[fx.ok] - _antenna(truth, k, log.gnss.spec.lever_arm_b),
                             fx.clock_m[fx.ok] - truth.clock_m[k]])
    e_vel = np.column_stack([fx.v[fx.ok] - truth.v[k], fx.drift_mps[fx.ok] - truth.drift_mps[k]])
    half_width = 4 * np.sqrt(2 * 4 / len(k))
    for name, e, cov in (("position/clock", e_pos, fx.cov_position_clock[fx.ok]),
                         ("velocity/drift", e_vel, fx.cov_velocity_drift[fx.ok])):
        chi = np.einsum("ni,ni->n", e, np.linalg.solve(cov, e[..., None])[..., 0])
        assert abs(chi.mean() - 4) < half_width, (
            f"{name}: mean chi-square {chi.mean():.2f}, expected 4 +- {half_width:.2f}")


def test_a_faulty_pseudorange_fails_its_fix(run):
    """A 10-sigma pseudorange error on one satellite at epochs 20..59 fails the residual test there (8 satellites:
    one fault leaves a weighted residual sum of ~70 against the 99.9 % quantile 18.5), and the other fixes pass."""
    log, truth, model = run
    rho = log.gnss.pseudorange.copy()
    bad = (log.gnss.prn == 3) & (log.gnss.t >= 20) & (log.gnss.t < 60)
    rho[bad] += 150.0
    faulty = SimpleNamespace(**vars(log))
    faulty.gnss = type(log.gnss)(**{**vars(log.gnss), "pseudorange": rho})
    problem = _problem(faulty, model)
    fx = epoch_fixes(problem, problem.initial_state())
    hit = (fx.k >= 20) & (fx.k < 60)
    assert not fx.ok[hit].any(), f"{fx.ok[hit].sum()} faulty epochs kept"
    assert fx.ok[~hit].mean() > 0.99


def test_held_guess_follows_the_fixes_and_bridges_the_outage():
    """With a 2 m/s error in the initial velocity the free strapdown run is off by ~600 m after 300 s; the held
    guess is within 4 sigma of each fix's position at the GNSS keyframes, and inside the 80 s outage within what
    the last fix's position and velocity sigmas allow (4 sigma of each, the velocity's over 80 s)."""
    log, truth, model = make_run(duration_s=300.0, gps_outage=(120.0, 200.0))
    log.initial.v_eci = log.initial.v_eci + np.array([2.0, 0.0, 0.0])
    problem = _problem(log, model)
    free = problem.initial_state()
    held, n_fix = gnss_held_guess(problem)
    assert n_fix > 200
    err_free = np.linalg.norm(free.path.r - truth.r, axis=1)
    err = np.linalg.norm(held.path.r - truth.r, axis=1)
    assert err_free[-1] > 300.0
    fx = epoch_fixes(problem, free)
    sig_r = np.sqrt(np.trace(fx.cov_position_clock[:, :3, :3], axis1=1, axis2=2))
    sig_v = np.sqrt(np.trace(fx.cov_velocity_drift[:, :3, :3], axis1=1, axis2=2))
    k = fx.k[fx.ok]
    assert np.all(err[k] < 4 * sig_r[fx.ok]), f"largest fix-keyframe error {np.max(err[k] / sig_r[fx.ok]):.1f} sigma"
    last = np.flatnonzero(fx.ok & (fx.k < 120))[-1]
    bound = 4 * sig_r[last] + 4 * sig_v[last] * 80.0
    inside = (truth.t > 120) & (truth.t < 200)
    assert err[inside].max() < bound, f"outage error {err[inside].max():.1f} m against {bound:.1f} m"
    # the local fits average the fixes' noise: far below the single fixes' errors at the same keyframes
    err_fix = np.linalg.norm(fx.r_ant[fx.ok] - _antenna(truth, k, log.gnss.spec.lever_arm_b), axis=1)
    ratio = np.sqrt(np.mean(err[k] ** 2) / np.mean(err_fix**2))
    print(f"held guess RMS error {ratio:.2f} of the fixes'")
    assert ratio < 0.4, f"held guess {ratio:.2f} of the fixes' RMS error"
    # the attitudes held to the star tracker: its smoothed noise instead of the free run's gyro drift
    from fgnav.attitude import rotmat_to_rotvec

    att_free = np.linalg.norm(rotmat_to_rotvec(np.einsum("nji,njk->nik", free.path.rot, truth.rot)), axis=1)
    att_held = np.linalg.norm(rotmat_to_rotvec(np.einsum("nji,njk->nik", held.path.rot, truth.rot)), axis=1)
    star_sigma = np.sqrt(np.trace(problem.star.cov_body if not problem.star.per_frame_cov
                                  else np.mean(problem.star.cov_body, axis=0)))
    print(f"attitude RMS: free {np.sqrt(np.mean(att_free**2)):.2e} rad, held {np.sqrt(np.mean(att_held**2)):.2e} rad, "
          f"one frame {star_sigma:.2e} rad")
    assert np.sqrt(np.mean(att_held**2)) < 0.5 * star_sigma


def test_smoothed_offsets_recover_a_quadratic_per_stretch():
    """Noise-free quadratic position offsets, a different one on each side of a 50 s gap, with their derivatives as
    velocity offsets: values and rates recovered at every row (ends included: the windows shift inside the
    stretch and never reach across the gap), from positions and velocities together or from positions alone."""
    t = np.r_[np.arange(0.0, 300.0), np.arange(350.0, 500.0)]
    first = t < 320
    y = np.where(first, 3.0 + 0.2 * t - 1e-3 * t**2, -40.0 + 0.05 * (t - 400) + 2e-3 * (t - 400) ** 2)
    dy = np.where(first, 0.2 - 2e-3 * t, 0.05 + 4e-3 * (t - 400))
    dr = np.column_stack([y, -2 * y, 0.5 * y])
    dv = np.column_stack([dy, -2 * dy, 0.5 * dy])
    w_r = np.linspace(1.0, 2.0, t.size)
    for w_v in (np.full(t.size, 50.0), np.zeros(t.size)):
        fit_r, fit_v = smoothed_offsets(t, dr, dv, w_r, w_v)
        assert np.allclose(fit_r, dr, rtol=0, atol=1e-8 * np.max(np.abs(dr)))
        assert np.allclose(fit_v, dv, rtol=0, atol=1e-9)


def test_smoothed_offsets_equal_a_weighted_least_squares_of_each_window():
    """Noisy offsets: each row's value and rate are those of the weighted least-squares quadratic of its 2 x 60 + 1
    nearest rows (shifted inside at the ends), fitted to positions and to velocities as its derivative, solved by
    numpy's lstsq in seconds about the row."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 400.0, 300))
    dr = 10.0 * np.sin(t / 80.0)[:, None] + rng.normal(0.0, 3.0, (t.size, 3))
    dv = (10.0 / 80.0) * np.cos(t / 80.0)[:, None] + rng.normal(0.0, 0.05, (t.size, 3))
    w_r, w_v = rng.uniform(0.5, 2.0, t.size), rng.uniform(100.0, 400.0, t.size)
    fit_r, fit_v = smoothed_offsets(t, dr, dv, w_r, w_v, half_window=60, max_gap_s=1e9)
    for i in (0, 1, 59, 60, 150, 239, 240, 299):
        lo = min(max(i - 60, 0), t.size - 121)
        sel = slice(lo, lo + 121)
        tau = t[sel] - t[i]
        a = np.vstack([np.column_stack([np.ones(121), tau, tau**2]) * np.sqrt(w_r[sel])[:, None],
                       np.column_stack([np.zeros(121), np.ones(121), 2 * tau]) * np.sqrt(w_v[sel])[:, None]])
        b = np.vstack([dr[sel] * np.sqrt(w_r[sel])[:, None], dv[sel] * np.sqrt(w_v[sel])[:, None]])
        coef = np.linalg.lstsq(a, b, rcond=None)[0]
        assert np.allclose(fit_r[i], coef[0], rtol=0, atol=1e-8), i
        assert np.allclose(fit_v[i], coef[1], rtol=0, atol=1e-10), i


def test_bridged_offsets_are_exact_for_cubics_and_carry_on_after_the_last_fix():
    """Offsets f(t) = a t^2 + b t^3 (zero, with zero rate, at the first keyframe where the free run starts) given at
    sparse fix keyframes with their rates are reproduced at every keyframe up to the last fix (cubic Hermite
    curves are exact for cubics), with the rates; after the last fix the offset goes on at its rate."""
    from fgnav.smoother.guess import bridged_offsets

    t_key = np.arange(0.0, 1000.0)
    coef = np.array([[2e-4, -1e-4, 5e-5], [3e-7, 2e-7, -4e-7]])

    def f(t):
        return coef[0] * t[:, None] ** 2 + coef[1] * t[:, None] ** 3

    def df(t):
        return 2 * coef[0] * t[:, None] + 3 * coef[1] * t[:, None] ** 2

    k_fix = np.array([200, 201, 202, 260, 400, 401, 700, 900])
    out_r, out_v = bridged_offsets(t_key, k_fix, f(t_key[k_fix]), df(t_key[k_fix]))
    upto = t_key <= 900
    assert np.allclose(out_r[upto], f(t_key[upto]), rtol=0, atol=1e-9)
    assert np.allclose(out_v[upto], df(t_key[upto]), rtol=0, atol=1e-11)
    after = t_key > 900
    expect = f(t_key[[900]]) + df(t_key[[900]]) * (t_key[after] - 900.0)[:, None]
    assert np.allclose(out_r[after], expect, rtol=0, atol=1e-9)
    assert np.allclose(out_v[after], df(t_key[[900]]), rtol=0, atol=1e-12)


def test_fit_windows_span_at_most_two_minutes():
    """60 fixes each side at 1 s keyframes; at 10 s keyframes 6 (60 would span 20 min, a third of an orbit); never
    fewer than 2; the cap holds for denser fixes."""
    from fgnav.smoother.guess import half_window_rows

    assert half_window_rows(np.arange(0.0, 600.0, 1.0)) == 60
    assert half_window_rows(np.arange(0.0, 6000.0, 10.0)) == 6
    assert half_window_rows(np.arange(0.0, 6000.0, 100.0)) == 2
    assert half_window_rows(np.arange(0.0, 60.0, 0.1)) == 60


def test_held_guess_at_10_s_keyframes_beats_the_fixes():
    """With 10 s keyframes the fits take 13 fixes over two minutes: the held guess's RMS error at the fix keyframes is
    below 0.7 of the fixes' own (about 0.5 expected for a quadratic over 13 points)."""
    log, truth, model = make_run(duration_s=600.0, gps_outage=None)
    problem = Problem(log, SmootherOptions(keyframe_interval_s=10.0), gravity=GRAVITY, gnss_model=model)
    held, n_fix = gnss_held_guess(problem)
    fx = epoch_fixes(problem, problem.initial_state())
    k = fx.k[fx.ok]
    assert n_fix == len(k) > 50
    k_truth = np.searchsorted(truth.t, problem.t_key[k])
    err = np.linalg.norm(held.path.r[k] - truth.r[k_truth], axis=1)
    err_fix = np.linalg.norm(fx.r_ant[fx.ok] - _antenna_at(truth, k_truth, log.gnss.spec.lever_arm_b), axis=1)
    ratio = np.sqrt(np.mean(err**2) / np.mean(err_fix**2))
    print(f"10 s keyframes: held guess RMS error {ratio:.2f} of the fixes'")
    assert ratio < 0.7


def test_spaced_rows_keep_each_stretch_ends_and_a_row_per_spacing():
    from fgnav.smoother.guess import spaced_rows

    t = np.r_[np.arange(0.0, 100.0, 1.0), np.arange(200.0, 231.0, 1.0), 400.0]
    rows = spaced_rows(t, 30.0, 30.0)
    assert list(t[rows]) == [0.0, 30.0, 60.0, 90.0, 99.0, 200.0, 230.0, 400.0]


def test_batch_from_held_guess_ends_at_a_solution_of_its_graph(run):
    """The batch solve from the held guess stops once an outer iteration would rebuild nothing; the graph it
    returns is the one its values solve: one more LM solve of it moves no keyframe by 1 mm. Its LM solve ends on
    the QR step whose tree gives the marginals: they equal those of a QR elimination of the returned graph at
    the returned values to 1e-6 of each sigma."""
    log, truth, model = run
    problem = _problem(log, model)
    state, graph, values, info = solve_batch(problem, keep_tree=True)
    ks = np.arange(len(problem.t_key))
    assert info["tree"] is not None
    # the guess's attitude leaves the first LM step's linear model good to the tolerance: one LM step, the QR one
    assert info["lm_iterations"] == [2], info["lm_iterations"]
    from_tree = keyframe_marginals(info.pop("tree"), values, ks)
    for got, ref in zip(from_tree, qr_marginals(graph, values, ks), strict=True):
        sig_got = np.sqrt(np.diagonal(got, axis1=1, axis2=2))
        sig_ref = np.sqrt(np.diagonal(ref, axis1=1, axis2=2))
        np.testing.assert_allclose(sig_got, sig_ref, rtol=1e-6)
    assert info["guess_fixes"] > 200
    # the guess is within the GNSS rebuild distance of the solution: one outer iteration
    assert len(info["outer_steps"]) == 1, info["outer_steps"]
    again = state.copy()
    read_keyframes(gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params()).optimize(), again,
                   range(len(problem.t_key)))
    move = np.max(np.linalg.norm(again.path.r - state.path.r, axis=1))
    assert move < 1e-3, f"a re-solve of the returned graph moves a keyframe by {move:.4f} m"


def test_smoothed_attitude_is_the_batch_solution_s(run):
    """The guess's attitude and gyro bias from the linear attitude smoother (gyro chain, star tracker, priors) equal
    the batch solution's, which also weighs every translation factor, to 1 % of one star frame's sigma and 1 % of
    the free run's gyro-bias error (measured: 4e-4 of each)."""
    from fgnav.attitude import rotmat_to_rotvec

    log, truth, model = run
    problem = _problem(log, model)
    guess, _ = gnss_held_guess(problem)
    free = problem.initial_state()
    state, _, _, _ = solve_batch(_problem(log, model))
    att = np.linalg.norm(rotmat_to_rotvec(np.einsum("nji,njk->nik", state.path.rot, guess.path.rot)), axis=1)
    star_sigma = np.sqrt(np.trace(problem.star.cov_body if not problem.star.per_frame_cov
                                  else np.mean(problem.star.cov_body, axis=0)))
    rms = float(np.sqrt(np.mean(att**2)))
    assert rms < 0.01 * star_sigma, f"attitude {rms:.2e} rad from the solution, one frame {star_sigma:.2e} rad"

    def bias_rms(path):
        return float(np.sqrt(np.mean(np.sum((state.path.gyro_bias - path.gyro_bias) ** 2, axis=1))))

    assert bias_rms(guess.path) < 0.01 * bias_rms(free.path), (bias_rms(guess.path), bias_rms(free.path))


def test_smoothed_attitude_with_a_random_constant_gyro_bias(run):
    """With the gyro bias a random constant (tau infinite, its step variance 1e-30 as in the process factors) the
    smoother's normal equations, columns scaled to unit norm, still solve: the guess's attitude is within 1 % of a
    star frame's sigma of the batch solution of the same problem."""
    from fgnav.attitude import rotmat_to_rotvec

    log, truth, model = run
    problem = _problem(log, model)
    problem.gyro_bias_tau = float("inf")
    guess, _ = gnss_held_guess(problem)
    solved = _problem(log, model)
    solved.gyro_bias_tau = float("inf")
    state, _, _, _ = solve_batch(solved)
    att = np.linalg.norm(rotmat_to_rotvec(np.einsum("nji,njk->nik", state.path.rot, guess.path.rot)), axis=1)
    star_sigma = np.sqrt(np.trace(problem.star.cov_body if not problem.star.per_frame_cov
                                  else np.mean(problem.star.cov_body, axis=0)))
    assert np.all(np.isfinite(att)) and np.sqrt(np.mean(att**2)) < 0.01 * star_sigma


def test_group_medians_equal_numpy_per_group():
    """The one-sort medians equal numpy's per group, for groups of odd and even sizes (1..12 rows) given in any
    order."""
    from fgnav.smoother.graph import group_medians

    rng = np.random.default_rng(3)
    sizes = rng.integers(1, 13, 400)
    group = rng.permutation(np.repeat(np.arange(400) * 7, sizes))
    x = rng.normal(size=len(group)) * 1e4
    uniq, med = group_medians(group, x)
    np.testing.assert_array_equal(uniq, np.arange(400) * 7)
    np.testing.assert_allclose(med, [np.median(x[group == g]) for g in uniq], rtol=0, atol=1e-9)
