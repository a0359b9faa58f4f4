"""Orbit dynamics of free-fall estimation (fgnav.orbitdet) and the degree-90 EGM2008 field.

Truths: the ICGEM gfc file of EGM2008 (../shared/data/gravity), an independent normalised-Legendre sum of
the potential, the exact ITRF -> J2000 chain of fgnav.frames, the IERS 2010 step-1 tide coefficients
(eq. 6.6), scipy's adaptive DOP853 at rtol 1e-13, central finite differences, the conservation of energy
and polar angular momentum in an inertially fixed zonal field, a Monte Carlo of the Gauss-Markov process,
and the GRACE-B POD orbit (slow).
"""

import datetime as dt
import gzip
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fgnav import frames, timescales
from fgnav.constants import GM_EGM2008, GM_MOON, GM_SUN, RADIUS_EGM2008
from fgnav.errors import FgnavInputError
from fgnav.gravity import SphericalHarmonicGravity, ZonalGravity, egm2008_coefficients, egm2008_max_degree
from fgnav.orbitdet.forces import LOVE_K2_MEAN, OrbitForceModel
from fgnav.orbitdet.propagate import (
    empirical_process_noise,
    propagate_arc,
    propagate_intervals,
)

EPOCH = timescales.gps_seconds_from_iso("2010-07-27T00:00:00")
# GRACE-B near 00:00 (POD state, Earth-fixed values used as a J2000 state: a LEO state at 455 km).
X_LEO = np.array([1828856.677, 255622.214, 6578281.838, -7312.129371, -669.3183586, 2067.191873])
GRACE_FILE = "leo/grace_b_2010-07-27/grcb_truth_0000_1200.csv"
GFC_FILE = "gravity/EGM2008_90.gfc.gz"


@pytest.fixture(scope="module")
def model70():
    return OrbitForceModel(EPOCH, (0.0, 7200.0), degree=70)


def _sphere_points(n, radius, seed=3):
    u = np.random.default_rng(seed).normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1)[:, None] * radius


# ----------------------------------------------------------------------------- EGM2008 to degree 90


def test_shipped_coefficients_equal_the_icgem_file_to_degree_90(shared_data):
    path = shared_data / GFC_FILE
    if not path.exists():
        pytest.skip(f"{path} absent")
    c, s = egm2008_coefficients(90)
    n_rows = 0
    with gzip.open(path, "rt") as f:
        for line in f:
            part = line.split()
            if part and part[0] == "gfc":
                n, m = int(part[1]), int(part[2])
                assert (c[n, m], s[n, m]) == (float(part[3]), float(part[4])), f"C/S {n},{m} differ from {path}"
                n_rows += 1
    assert n_rows == 91 * 92 // 2 - 2 and egm2008_max_degree() == 90


def test_published_low_degree_values():
    # EGM2008 tide-free (Pavlis et al. 2012): Cbar20, Cbar22, Sbar22, Cbar30 as published.
    c, s = egm2008_coefficients(90)
    assert c[2, 0] == -0.484165143790815e-03 and c[2, 2] == 0.243938357328313e-05
    assert s[2, 2] == -0.140027370385934e-05 and c[3, 0] == 0.957161207093473e-06
    c20, s20 = egm2008_coefficients(20)
    assert np.array_equal(c20, c[:21, :21]) and np.array_equal(s20, s[:21, :21])


def _normalised_legendre(nmax, t):
    """Fully normalised Pbar_nm(t) by the standard forward-column recursion (Holmes & Featherstone 2002,
    eq. 11-13): independent of the Cartesian unnormalised recursion under test."""
    p = np.zeros((nmax + 1, nmax + 1))
    u = math.sqrt(1.0 - t * t)
    p[0, 0] = 1.0
    for m in range(nmax + 1):
        if m > 0:
            p[m, m] = u * p[m - 1, m - 1] * math.sqrt((2 * m + 1) / (2 * m) * (2.0 if m == 1 else 1.0))
        for n in range(m + 1, nmax + 1):
            a = math.sqrt((2 * n - 1) * (2 * n + 1) / ((n - m) * (n + m)))
            p[n, m] = a * t * p[n - 1, m]
            if n > m + 1:
                p[n, m] -= math.sqrt((2 * n + 1) * (n + m - 1) * (n - m - 1) / ((n - m) * (n + m) * (2 * n - 3))
                                     ) * p[n - 2, m]
    return p


def _independent_potential(r, degree):
    c, s = egm2008_coefficients(degree)
    rn = float(np.linalg.norm(r))
    p = _normalised_legendre(degree, r[2] / rn)
    lam = math.atan2(r[1], r[0])
    m = np.arange(degree + 1)
    ratio = (RADIUS_EGM2008 / rn) ** np.arange(degree + 1)
    terms = p * (c * np.cos(m * lam)[None, :] + s * np.sin(m * lam)[None, :])
    return GM_EGM2008 / rn * float(np.sum(ratio[:, None] * np.tril(terms)))


def test_degree90_potential_matches_independent_legendre_sum():
    field = SphericalHarmonicGravity(90, 90)
    for r in _sphere_points(4, 6.83e6):
        ref = _independent_potential(r, 90)
        central = GM_EGM2008 / np.linalg.norm(r)
        err = abs((field.potential(r) - central) / (ref - central) - 1.0)
        assert err < 1e-10, f"degree 90 non-central potential at {r}: rel err {err:.1e} > 1e-10"


def test_degree90_accel_and_gradient_match_central_differences():
    field = SphericalHarmonicGravity(90, 90)
    for r in _sphere_points(3, 6.83e6, seed=5):
        # Rounding of V (6e7 m^2/s^2, ~1e-15 relative) over 2h = 100 m: ~1e-9 m/s^2.
        h = 50.0
        fd_a = np.array([(field.potential(r + h * e) - field.potential(r - h * e)) / (2 * h) for e in np.eye(3)])
        a, g = field.accel_and_gradient(r)
        err_a = np.abs(a - fd_a).max() / np.linalg.norm(a)
        assert err_a < 1e-9, f"degree 90 accel vs central differences of V: rel err {err_a:.1e} > 1e-9"
        h = 5.0
        fd_g = np.array([(field.accel(r + h * e) - field.accel(r - h * e)) / (2 * h) for e in np.eye(3)]).T
        err = np.abs(g - fd_g).max() / np.abs(g).max()
        assert err < 1e-7, f"degree 90 gradient vs central differences: rel err {err:.1e} > 1e-7"


# ----------------------------------------------------------------------------- force model


def test_geopotential_equals_field_rotated_by_the_exact_frame_chain():
    model = OrbitForceModel(EPOCH, (0.0, 86400.0), degree=30, sun_moon=False, solid_tides=False)
    t = np.linspace(0.0, 86400.0, 40)
    r = _sphere_points(40, 6.83e6)
    rot = frames.rot_itrf_to_j2000(EPOCH, t)
    field = SphericalHarmonicGravity(30, 30)
    ref = np.einsum("nij,nj->ni", rot, field.accel(np.einsum("nji,nj->ni", rot, r)))
    err = np.abs(model.accel(t, r) - ref).max()
    assert err < 1e-12, f"force model vs exact ITRF->J2000 chain: {err:.1e} m/s^2 > 1e-12"


def test_solid_tide_equals_iers_step1_coefficient_corrections():
    # IERS Conventions 2010 eq. 6.6 with k2m = LOVE_K2_MEAN: dC2m - i dS2m from the Sun and Moon in ITRF,
    # evaluated as a degree-2 spherical-harmonic field.
    model = OrbitForceModel(EPOCH, (0.0, 86400.0), degree=2, sun_moon=False, solid_tides=True)
    for t in (0.0, 30000.0, 70000.0):
        rot = frames.rot_itrf_to_j2000(EPOCH, np.array([t]))[0]
        sun, moon = model._bodies.many(np.array([t]))
        dc, ds = np.zeros((3, 3)), np.zeros((3, 3))
        for body, gm in ((sun[0], GM_SUN), (moon[0], GM_MOON)):
            b = rot.T @ body
            rb = np.linalg.norm(b)
            sphi, cphi, lam = b[2] / rb, math.hypot(b[0], b[1]) / rb, math.atan2(b[1], b[0])
            pbar = {0: math.sqrt(5.0) * (1.5 * sphi**2 - 0.5), 1: math.sqrt(15.0) * sphi * cphi,
                    2: math.sqrt(15.0) / 2.0 * cphi**2}
            for m in range(3):
                f = LOVE_K2_MEAN / 5.0 * gm / GM_EGM2008 * (RADIUS_EGM2008 / rb) ** 3 * pbar[m]
                dc[2, m] += f * math.cos(m * lam)
                ds[2, m] += f * math.sin(m * lam)
        tide_field = SphericalHarmonicGravity(2, 2, coefficients=(dc, ds))
        r = _sphere_points(5, 6.83e6, seed=int(t))
        ref = np.einsum("ij,nj->ni", rot, tide_field.accel(r @ rot))
        got = model.tide_accel(np.full(5, t), r)
        err = np.abs(got - ref).max() / np.abs(ref).max()
        assert err < 1e-9, f"solid tide vs IERS eq. 6.6 coefficients at t={t}: rel err {err:.1e}"
        assert 3e-8 < np.linalg.norm(ref, axis=1).max() < 1e-6, "tide acceleration should be ~1e-7 m/s^2"


# ----------------------------------------------------------------------------- propagation


@pytest.mark.parametrize(("dt", "method"), [(10.0, "rk4"), (10.0, "rk8"), (30.0, "rk4"), (60.0, "rk8")])
def test_interval_matches_dop853_of_the_same_model(model70, dt, method):
    def rhs(t, y):
        return np.concatenate((y[3:], model70.accel(np.array([t]), y[None, :3], y[None, 3:])[0]))

    ref = solve_ivp(rhs, (500.0, 500.0 + dt), X_LEO, method="DOP853", rtol=1e-13, atol=1e-9).y[:, -1]
    x1, _, _ = propagate_intervals(model70, [500.0], [dt], X_LEO[None], method=method)
    dr, dv = np.linalg.norm(x1[0, :3] - ref[:3]), np.linalg.norm(x1[0, 3:] - ref[3:])
    assert dr < 1e-3 and dv < 1e-6, f"{method} over {dt} s: {dr * 1e3:.2e} mm, {dv * 1e3:.2e} mm/s (1 mm, 1e-3 mm/s)"


def _central_differences(model, dt, x0, a0):
    # Steps large enough that rounding (|x1| ~ 7e6 m, 1e-9 m) stays at 1e-7 of the deviation from kinematics,
    # small enough that the curvature (h/|r|)^2 is below 1e-11.
    steps = np.array([10.0, 10.0, 10.0, 1e-2, 1e-2, 1e-2])
    phi = np.empty((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = steps[j]
        xp = propagate_intervals(model, [100.0], [dt], (x0 + d)[None], a0[None])[0][0]
        xm = propagate_intervals(model, [100.0], [dt], (x0 - d)[None], a0[None])[0][0]
        phi[:, j] = (xp - xm) / (2 * steps[j])
    gam = np.empty((6, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-5
        xp = propagate_intervals(model, [100.0], [dt], x0[None], (a0 + d)[None])[0][0]
        xm = propagate_intervals(model, [100.0], [dt], x0[None], (a0 - d)[None])[0][0]
        gam[:, j] = (xp - xm) / 2e-5
    return phi, gam


@pytest.mark.parametrize("dt", [10.0, 60.0])
def test_transition_and_empirical_sensitivity_match_central_differences(model70, dt):
    a0 = np.array([1e-6, -2e-6, 5e-7])
    _, phi, gam = propagate_intervals(model70, [100.0], [dt], X_LEO[None], a0[None])
    fd_phi, fd_gam = _central_differences(model70, dt, X_LEO, a0)
    e_phi = np.abs(phi[0] - fd_phi).max() / np.abs(fd_phi).max()
    e_gam = np.abs(gam[0] - fd_gam).max() / np.abs(fd_gam).max()
    assert e_phi < 1e-5 and e_gam < 1e-5, f"dt {dt}: phi rel err {e_phi:.1e}, gamma rel err {e_gam:.1e} (1e-5)"


def test_transition_deviation_from_kinematics_exact_with_the_full_gradient():
    # With the gradient of the whole field, the part of phi beyond free-particle kinematics (~G dt^2/2)
    # is itself right to the finite-difference noise.
    model = OrbitForceModel(EPOCH, (0.0, 7200.0), degree=12, sun_moon=False, solid_tides=False,
                            gradient_degree=12)
    dt = 60.0
    _, phi, _ = propagate_intervals(model, [100.0], [dt], X_LEO[None])
    fd_phi, _ = _central_differences(model, dt, X_LEO, np.zeros(3))
    kin = np.eye(6)
    kin[:3, 3:] = dt * np.eye(3)
    err = np.abs((phi[0] - kin) - (fd_phi - kin)).max() / np.abs(fd_phi - kin).max()
    assert err < 1e-5, f"phi - kinematics vs central differences: rel err {err:.1e} > 1e-5"


def test_many_intervals_at_once_equal_one_by_one(model70):
    rng = np.random.default_rng(2)
    t0 = rng.uniform(0.0, 7000.0, 4)
    dt = np.array([10.0, -10.0, 10.0, 10.0])
    x0 = X_LEO + np.hstack((rng.normal(0, 1e3, (4, 3)), rng.normal(0, 1.0, (4, 3))))
    a = rng.normal(0.0, 1e-6, (4, 3))
    x1, phi, gam = propagate_intervals(model70, t0, dt, x0, a)
    for k in range(4):
        xk, pk, gk = propagate_intervals(model70, t0[k : k + 1], dt[k : k + 1], x0[k : k + 1], a[k : k + 1])
        assert np.allclose(x1[k], xk[0], rtol=0, atol=1e-9) and np.allclose(phi[k], pk[0], rtol=0, atol=1e-12)
        assert np.allclose(gam[k], gk[0], rtol=0, atol=1e-12)
    # Without the empirical term (its RTN frame is that of each start state), back and forth is the identity
    # to the integration error (~1e-8 m).
    forth = propagate_intervals(model70, t0[:1], [10.0], x0[:1])[0]
    back = propagate_intervals(model70, t0[:1] + 10.0, [-10.0], forth)[0]
    err = np.abs(back[0, :3] - x0[0, :3]).max()
    assert err < 1e-6, f"forward then backward: {err:.1e} m from the start (1e-6)"


def test_energy_and_polar_angular_momentum_conserved_in_inertial_point_mass_j2():
    field = ZonalGravity(2, GM_EGM2008, RADIUS_EGM2008)
    model = OrbitForceModel(EPOCH, (0.0, 86400.0), degree=2, sun_moon=False, solid_tides=False, gradient_degree=2,
                            field_eci=field)
    c, s = math.cos(0.7), math.sin(0.7)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    x0 = np.array([X_LEO, np.concatenate((tilt @ X_LEO[:3], 1.01 * tilt @ X_LEO[3:]))])  # two inclinations
    t = np.arange(0.0, 86400.0 + 1.0, 600.0)
    arc = propagate_arc(model, t, x0, steps=6)  # 100 s rk8 steps

    def energy(x):
        return 0.5 * np.einsum("...i,...i->...", x[..., 3:], x[..., 3:]) - field.potential(x[..., :3].reshape(-1, 3)
                                                                                           ).reshape(x.shape[:-1])

    e = energy(arc)
    hz = arc[..., 0] * arc[..., 4] - arc[..., 1] * arc[..., 3]
    e_drift = np.abs(e / e[:, :1] - 1.0).max()
    hz_drift = np.abs(hz / hz[:, :1] - 1.0).max()
    assert e_drift < 1e-9 and hz_drift < 1e-9, f"over a day: energy {e_drift:.1e}, h_z {hz_drift:.1e} (1e-9)"


# ----------------------------------------------------------------------------- empirical process noise


def test_empirical_process_noise_matches_monte_carlo():
    dt, tau, sigma = 60.0, 300.0, 1e-6
    q, phi_a = empirical_process_noise(dt, sigma, tau)
    assert np.allclose(phi_a, math.exp(-dt / tau))
    assert math.isclose(q[6, 6], sigma**2 * (1 - math.exp(-2 * dt / tau)), rel_tol=1e-10)
    # Monte Carlo of the continuous process from [0, 0, 0]: exact Gauss-Markov steps for a, and r, v
    # integrated with a linear in between (error O(h^2)).
    rng = np.random.default_rng(7)
    n, h = 40000, 0.25
    r = np.zeros(n)
    v = np.zeros(n)
    a = np.zeros(n)
    decay = math.exp(-h / tau)
    for _ in range(int(dt / h)):
        a_next = decay * a + sigma * math.sqrt(1 - decay**2) * rng.standard_normal(n)
        r += v * h + (2 * a + a_next) * h * h / 6.0
        v += 0.5 * (a + a_next) * h
        a = a_next
    sample = np.cov(np.vstack((r, v, a)))
    block = q[np.ix_([0, 3, 6], [0, 3, 6])]
    scale = np.sqrt(np.outer(np.diag(block), np.diag(block)))
    err = np.abs(sample - block) / scale
    assert err.max() < 5 * math.sqrt(2.0 / n), f"Q vs Monte Carlo: max normalised err {err.max():.3f}"
    assert np.all(q[np.ix_([0, 3, 6], [1, 4, 7])] == 0.0), "axes must be independent"


def test_bad_inputs_are_refused(model70):
    with pytest.raises(FgnavInputError, match="x0"):
        propagate_intervals(model70, [0.0], [10.0], np.zeros((1, 5)))
    with pytest.raises(FgnavInputError, match="method"):
        propagate_intervals(model70, [0.0], [10.0], X_LEO[None], method="euler")
    with pytest.raises(FgnavInputError, match="tau"):
        empirical_process_noise(10.0, 1e-6, 0.0)
    with pytest.raises(FgnavInputError, match="gradient_degree"):
        OrbitForceModel(EPOCH, (0.0, 10.0), degree=4, gradient_degree=8)
    with pytest.raises(FgnavInputError, match="outside the tables"):
        propagate_intervals(model70, [7300.0], [60.0], X_LEO[None])
    with pytest.raises(FgnavInputError, match="drag"):
        OrbitForceModel(EPOCH, (0.0, 10.0), degree=4, drag={"ballistic_coefficient": 0.005}).accel(0.0, X_LEO[:3])


# ----------------------------------------------------------------------------- real orbit


@pytest.mark.slow
def test_grace_b_one_revolution_from_the_pod_state_stays_at_metres(shared_data):
    path = shared_data / GRACE_FILE
    if not path.exists():
        pytest.skip(f"{path} absent")
    rows = np.loadtxt(path, delimiter=",", dtype=str, max_rows=565)
    origin = dt.datetime(1980, 1, 6)
    gps_s = np.array([int((dt.datetime.strptime(f"{d} {h}", "%d/%m/%Y %H:%M:%S") - origin).total_seconds())
                      for d, h in rows[:, :2]])
    values = rows[:, 2:].astype(float)
    t = (gps_s - gps_s[0]).astype(float)
    earth = frames.EarthOrientation(int(gps_s[0]), 0.0, t[-1])
    r_pod, v_pod = earth.itrf_to_j2000(t, values[:, :3] * 1e3, values[:, 3:] * 0.1)
    # Degree 90, Sun, Moon, solid tides, no drag: the exponential atmosphere of fgnav.orbit (1.4e-12 kg/m^3
    # at 455 km) overestimates the solar-minimum density of July 2010 (with C_D A/m = 0.0047 the drift grows
    # to 5.2 m). Budget: drag left out, 3e-8..1e-7 m/s^2 -> 3/2 a t^2 = 1.4..5 m along track at 5640 s.
    # Measured 1.28 m 3-D max (R 0.27, T 1.26, N 0.20 m).
    model = OrbitForceModel(int(gps_s[0]), (0.0, t[-1]), degree=90)
    arc = propagate_arc(model, t, np.hstack((r_pod[0], v_pod[0])), method="rk8")
    ric = frames.rot_j2000_to_ric(r_pod, v_pod)
    err = np.einsum("nij,nj->ni", ric, arc[:, :3] - r_pod)
    e3 = np.linalg.norm(err, axis=1)
    peak = np.abs(err).max(axis=0)
    assert e3.max() < 5.0, f"GRACE-B one orbit: max {e3.max():.2f} m (RIC peaks {peak.round(2)}) > 5 m"
    assert peak[1] >= max(peak[0], peak[2]), f"the drift should be mostly along track: RIC peaks {peak.round(2)}"
