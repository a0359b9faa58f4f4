"""The batch smoother's initial guess held to single-epoch GNSS fixes (fgnav.smoother.guess)."""

from __future__ import annotations

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run

from fgnav.smoother.batch import lm_params, solve_batch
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


def test_smoothed_offsets_recover_a_quadratic_per_stretch():
    """Noise-free quadratics, a different one on each side of a 50 s gap, are recovered at every row (ends
    included: their windows shift inside the stretch and never reach across the gap); a two-row stretch is fitted
    by its line, a single row is kept."""
    t = np.r_[np.arange(0.0, 300.0), np.arange(350.0, 500.0), 600.0, 601.0, 700.0]
    y = np.where(t < 320, 3.0 + 0.2 * t - 1e-3 * t**2, -40.0 + 0.05 * (t - 400) + 2e-3 * (t - 400) ** 2)
    y[-3:] = [5.0, 7.0, -1.0]
    got = smoothed_offsets(t, np.column_stack([y, -2 * y]), np.linspace(1.0, 2.0, t.size))
    assert np.allclose(got[:, 0], y, rtol=0, atol=1e-8 * np.max(np.abs(y)))
    assert np.allclose(got[:, 1], -2 * y, rtol=0, atol=2e-8 * np.max(np.abs(y)))


def test_smoothed_offsets_equal_a_weighted_polyfit_of_each_window():
    """Noisy offsets: each row's value is numpy's weighted quadratic fit of its 2 x 60 + 1 nearest rows of the
    stretch (shifted inside at the ends), evaluated at the row."""
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 400.0, 300))
    y = 10.0 * np.sin(t / 80.0) + rng.normal(0.0, 3.0, t.size)
    w = rng.uniform(0.5, 2.0, t.size)
    got = smoothed_offsets(t, y[:, None], w, half_window=60, max_gap_s=1e9)[:, 0]
    for i in (0, 1, 59, 60, 150, 239, 240, 299):
        lo = min(max(i - 60, 0), t.size - 121)
        sel = slice(lo, lo + 121)
        ref = np.polyval(np.polyfit(t[sel], y[sel], 2, w=np.sqrt(w[sel])), t[i])
        assert abs(got[i] - ref) < 1e-8, f"row {i}: {got[i]} against {ref}"


def test_batch_from_held_guess_ends_at_a_solution_of_its_graph(run):
    """The batch solve from the held guess stops once an outer iteration would rebuild nothing; the graph it
    returns is the one its values solve: one more LM solve of it moves no keyframe by 1 mm."""
    log, truth, model = run
    problem = _problem(log, model)
    state, graph, values, info = solve_batch(problem)
    assert info["guess_fixes"] > 200
    # the guess is within the GNSS rebuild distance of the solution: one outer iteration
    assert len(info["outer_steps"]) == 1, info["outer_steps"]
    again = state.copy()
    read_keyframes(gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params()).optimize(), again,
                   range(len(problem.t_key)))
    move = np.max(np.linalg.norm(again.path.r - state.path.r, axis=1))
    assert move < 1e-3, f"a re-solve of the returned graph moves a keyframe by {move:.4f} m"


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
