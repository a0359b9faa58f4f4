"""Spaceborne receiver model: visibility on the paper's orbit, noise statistics, clock, lever arm, outages."""

import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fgnav.errors import FgnavInputError
from fgnav.frames import EarthOrientation
from fgnav.gnss.constellation import builtin_constellation
from fgnav.gnss.geometry import SPEED_OF_LIGHT
from fgnav.gnss.receiver import GnssSpec, clock_transition, simulate_clock, simulate_gnss

EPOCH = 1325037600
GM = 3.986004418e14
R_E = 6378137.0
J2 = 1.08262668e-3


def _two_body_j2(_, y):
    r = y[:3]
    rn = np.linalg.norm(r)
    k = 1.5 * J2 * GM * R_E**2 / rn**5
    zz = 5.0 * r[2] ** 2 / rn**2
    a = -GM * r / rn**3 + k * r * np.array([zz - 1.0, zz - 1.0, zz - 3.0])
    return np.concatenate([y[3:], a])


@pytest.fixture(scope="module")
def paper_orbit():
    """The paper's Table 3 orbit, J2 two-body RK (DOP853) at 1 Hz over 6000 s."""
    t = np.arange(0.0, 6001.0)
    y0 = np.array([6938e3, -17.032e3, 119.9e3, -132.0, -1066.0, 7506.5])
    sol = solve_ivp(_two_body_j2, (0.0, 6000.0), y0, t_eval=t, rtol=1e-11, atol=1e-6, method="DOP853")
    return t, sol.y[:3].T.copy(), sol.y[3:].T.copy()


@pytest.fixture(scope="module")
def context():
    return EarthOrientation(EPOCH, 0.0, 6000.0), builtin_constellation(EPOCH)


@pytest.fixture(scope="module")
def paper_run(paper_orbit, context):
    t, r, v = paper_orbit
    earth, source = context
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    start = time.perf_counter()
    out = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(), source, earth, np.random.default_rng(2011))
    elapsed = time.perf_counter() - start
    print(f"\nsimulate_gnss, 6000 s at 1 Hz, builtin constellation: {elapsed:.2f} s, {out['t'].size} rows")
    return out, elapsed


def test_paper_orbit_visibility_is_plausible_for_a_zenith_antenna(paper_run):
    """560 km altitude, 90-deg half-cone zenith antenna, 50 km grazing mask, 31 satellites: about 9-16 in
    view (half the sky plus the band below the horizontal plane down to the limb), at most 12 tracked."""
    out, elapsed = paper_run
    n_view = out["n_visible_per_epoch"]
    n_track = out["n_tracked_per_epoch"]
    print(f"satellites in view min/mean/max: {n_view.min()} / {n_view.mean():.2f} / {n_view.max()}; "
          f"tracked mean {n_track.mean():.2f}")
    assert n_view.size == 6001
    assert n_view.min() >= 6, f"min {n_view.min()} in view, expected >= 6"
    assert 9.0 <= n_view.mean() <= 15.0, f"mean {n_view.mean():.2f} in view, expected 9-15"
    assert n_view.max() <= 20
    assert n_track.max() <= 12 and np.all(n_track == np.minimum(n_view, 12))
    assert elapsed < 10.0, f"simulate_gnss took {elapsed:.1f} s for 6000 epochs, bound 10 s"


def test_measurement_noise_statistics_match_the_spec(paper_run, paper_orbit):
    """Pseudorange minus true range minus clock terms is N(0, 15 m^2); the rate residual N(0, 0.04 m^2/s^2).
    Bounds from the sample size: mean within 5 sigma/sqrt(N), variance ratio within 1 +- 5 sqrt(2/N)."""
    out, _ = paper_run
    t, r, v = paper_orbit
    k = np.rint(out["t"]).astype(int)
    d = out["sat_pos_eci"] - r[k]
    rng = np.linalg.norm(d, axis=1)
    u = d / rng[:, None]
    u_vs = np.sum(u * out["sat_vel_eci"], axis=1)
    geo_rate = (u_vs - np.sum(u * v[k], axis=1)) / (1.0 + u_vs / SPEED_OF_LIGHT)
    res_rho = out["pseudorange"] - rng - out["clock_bias"][k] + out["sat_clock"]
    res_rate = out["pseudorange_rate"] - geo_rate - out["clock_drift"][k] + out["sat_clock_rate"]
    n = res_rho.size
    for name, res, sigma in (("pseudorange", res_rho, 15.0), ("rate", res_rate, 0.2)):
        mean_bound = 5.0 * sigma / np.sqrt(n)
        ratio = np.var(res) / sigma**2
        print(f"{name}: N={n} mean {res.mean():.4f} (bound {mean_bound:.4f}), std {res.std():.4f}, "
              f"variance ratio {ratio:.4f}")
        assert abs(res.mean()) < mean_bound
        assert abs(ratio - 1.0) < 5.0 * np.sqrt(2.0 / n), f"{name} variance ratio {ratio:.4f}"
    # Time/PRN ordering and shapes the run log expects.
    assert np.all(np.diff(out["t"]) >= 0) and out["prn"].dtype == np.int64
    assert out["clock_bias"].shape == t.shape


def test_clock_transition_matches_van_loan_integration():
    q_b, q_d = 0.009, 0.0355
    for beta, dt in ((0.0, 1.0), (0.0, 0.01), (1e-3, 1.0), (0.5, 2.0)):
        phi, q = clock_transition(dt, q_b, q_d, beta)
        f = np.array([[0.0, 1.0], [0.0, -beta]])
        g_qg = np.diag([q_b, q_d])
        big = np.block([[-f, g_qg], [np.zeros((2, 2)), f.T]]) * dt
        e = expm(big)
        phi_ref = e[2:, 2:].T
        q_ref = phi_ref @ e[:2, 2:]
        np.testing.assert_allclose(phi, phi_ref, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(q, q_ref, rtol=1e-7, atol=1e-16, err_msg=f"beta={beta}, dt={dt}")


def test_clock_random_walk_variances_follow_the_allan_coefficients():
    """2000 clocks over 100 s (1 s steps): var(d) = q_d T, var(b) = q_b T + q_d T^3/3 (TCXO h0, h_-2)."""
    spec = GnssSpec()
    t = np.arange(0.0, 101.0)
    rng = np.random.default_rng(7)
    ends = np.array([simulate_clock(t, spec, rng) for _ in range(2000)])[:, :, -1]
    total = 100.0
    var_b = spec.clock_q_bias * total + spec.clock_q_drift * total**3 / 3.0
    var_d = spec.clock_q_drift * total
    tol = 5.0 * np.sqrt(2.0 / 2000)
    assert abs(np.var(ends[:, 0]) / var_b - 1.0) < tol, f"bias variance ratio {np.var(ends[:, 0]) / var_b:.3f}"
    assert abs(np.var(ends[:, 1]) / var_d - 1.0) < tol, f"drift variance ratio {np.var(ends[:, 1]) / var_d:.3f}"
    assert spec.clock_q_bias == pytest.approx(SPEED_OF_LIGHT**2 * 2e-19 / 2)
    assert spec.clock_q_drift == pytest.approx(2 * np.pi**2 * SPEED_OF_LIGHT**2 * 2e-20)


def _short_arc(paper_orbit, n=301):
    t, r, v = paper_orbit
    return t[:n], r[:n], v[:n]


def test_outage_epochs_give_no_rows_and_the_clock_runs_on(paper_orbit, context):
    t, r, v = _short_arc(paper_orbit)
    earth, source = context
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    keep = ~((t >= 100.0) & (t < 200.0))
    out = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(), source, earth, np.random.default_rng(1), keep_mask=keep)
    assert not np.any((out["t"] >= 100.0) & (out["t"] < 200.0))
    assert np.isin(np.arange(0, 100), out["t"]).all() and np.isin(np.arange(200, 301), out["t"]).all()
    full = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(), source, earth, np.random.default_rng(1))
    np.testing.assert_array_equal(out["clock_bias"], full["clock_bias"])


def test_lever_arm_shifts_range_by_the_rotated_arm(paper_orbit, context):
    """Antenna at r + R(q_ib) l_b: the noise-free range changes by -u . (R l_b) (to the light-time factor)."""
    t, r, v = _short_arc(paper_orbit, 61)
    earth, source = context
    angle = 0.7
    q = np.tile([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0], (t.size, 1))  # rotation about body y
    lever = np.array([0.4, -0.3, 2.0])
    quiet = dict(pseudorange_sigma=0.0, pseudorange_rate_sigma=0.0, clock_h0=0.0, clock_h_minus2=0.0)
    base = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(**quiet), source, earth, np.random.default_rng(3))
    arm = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(lever_arm_b=lever, **quiet), source, earth,
                        np.random.default_rng(3))
    key_b = base["t"] * 100 + base["prn"]
    key_a = arm["t"] * 100 + arm["prn"]
    common, ib, ia = np.intersect1d(key_b, key_a, return_indices=True)
    assert common.size > 0.95 * key_b.size
    c, s = np.cos(angle), np.sin(angle)
    arm_eci = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ lever
    k = np.rint(base["t"][ib]).astype(int)
    u = base["sat_pos_eci"][ib] - r[k]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    shift = arm["pseudorange"][ia] - base["pseudorange"][ib]
    np.testing.assert_allclose(shift, -u @ arm_eci, atol=5e-5)  # light-time factor ~1e-5 of 2 m


def test_channel_limit_keeps_the_satellites_nearest_zenith(paper_orbit, context):
    t, r, v = _short_arc(paper_orbit, 121)
    earth, source = context
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    all_in_view = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(max_channels=99), source, earth,
                                np.random.default_rng(4))
    four = simulate_gnss(EPOCH, t, r, v, q, t, GnssSpec(max_channels=4), source, earth, np.random.default_rng(4))
    assert four["n_tracked_per_epoch"].max() == 4
    for epoch_t in (0.0, 60.0, 120.0):
        rows = all_in_view["t"] == epoch_t
        k = int(epoch_t)
        u = all_in_view["sat_pos_eci"][rows] - r[k]
        elevation = (u / np.linalg.norm(u, axis=1, keepdims=True)) @ (r[k] / np.linalg.norm(r[k]))
        best = np.sort(all_in_view["prn"][rows][np.argsort(-elevation)[:4]])
        np.testing.assert_array_equal(np.sort(four["prn"][four["t"] == epoch_t]), best)


def test_measurements_between_truth_samples_are_interpolated(paper_orbit, context):
    """Epochs off the truth grid: cubic Hermite truth gives the same noise-free pseudorange as truth sampled
    exactly at those epochs (two-body arc, 1 s grid) to 1 mm."""
    t, r, v = _short_arc(paper_orbit, 31)
    earth, source = context
    q = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1))
    quiet = GnssSpec(pseudorange_sigma=0.0, pseudorange_rate_sigma=0.0, clock_h0=0.0, clock_h_minus2=0.0)
    t_off = np.arange(0.5, 29.0, 2.0)
    sol = solve_ivp(_two_body_j2, (0.0, 30.0), np.concatenate([r[0], v[0]]), t_eval=t_off, rtol=1e-12,
                    atol=1e-7, method="DOP853")
    interp = simulate_gnss(EPOCH, t, r, v, q, t_off, quiet, source, earth, np.random.default_rng(0))
    exact = simulate_gnss(EPOCH, t_off, sol.y[:3].T, sol.y[3:].T, q[: t_off.size], t_off, quiet, source, earth,
                          np.random.default_rng(0))
    np.testing.assert_array_equal(interp["prn"], exact["prn"])
    assert np.max(np.abs(interp["pseudorange"] - exact["pseudorange"])) < 1e-3
    assert np.max(np.abs(interp["pseudorange_rate"] - exact["pseudorange_rate"])) < 1e-4


def test_bad_receiver_parameters_are_rejected():
    with pytest.raises(FgnavInputError, match="max_channels"):
        GnssSpec(max_channels=0)
    with pytest.raises(FgnavInputError, match="antenna_half_cone"):
        GnssSpec(antenna_half_cone=4.0)
