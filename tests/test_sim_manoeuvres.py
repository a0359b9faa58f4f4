"""Attitude profiles, eigen-axis slews, orbit burns and the star tracker's rate limit in the truth simulator.

Every check is against an independent truth: the energy balance of a burn (point-mass gravity, so the specific
orbital energy changes only by the thrust work), the Gauss equation of the semi-major axis, the Sun's direction
from the ephemeris, the numerical derivative of the quaternion history, and the gyro's known scale factor.
"""

from __future__ import annotations

import numpy as np
import pytest

from fgnav import attitude as att
from fgnav.attitude_profiles import SlewRequest, apply_slews, attitude_profile, minimum_slew_time
from fgnav.config import load_scenario
from fgnav.constants import GM_EGM2008
from fgnav.ephemerides import sun_position_j2000
from fgnav.errors import FgnavInputError
from fgnav.frames import rot_j2000_to_lvlh
from fgnav.orbit import propagate_truth
from fgnav.runlog import read_runlog, write_runlog
from fgnav.sensors.imu import ImuSpec, simulate_imu
from fgnav.sim import build_runlog
from fgnav.timescales import gps_seconds_from_iso

DEG = np.pi / 180.0
EPOCH = gps_seconds_from_iso("2022-01-01T02:00:00")
R0 = np.array([6938.0e3, -17.032e3, 119.9e3])
V0 = np.array([-132.0, -1066.0, 7506.5])

BASE = """
[run]
name = "manoeuvres"
start_gps = "2022-01-01T02:00:00"
duration_s = {duration}
seed = 3

[orbit]
r0_km = [6938.0, -17.032, 119.9]
v0_mps = [-132.0, -1066.0, 7506.5]
gravity = "point_mass"

[attitude]
{attitude}

[imu]
rate_hz = 100.0
gyro_range_deg_per_s = 10.0
gyro_noise_sigma_deg_per_h = 1.0
gyro_bias_sigma_deg_per_h = 0.0
gyro_bias_tau_h = 1.5
accel_noise_sigma_ug = 100.0
accel_bias_sigma_ug = 0.0
accel_bias_tau_h = 1.5

[gnss]
enabled = false

[star_tracker]
rate_hz = 1.0
noise_cross_arcsec = 20.0
noise_roll_arcsec = 100.0
{star}

[initial_error]
position_sigma_m = 5.0
velocity_sigma_mps = 0.1
attitude_sigma_deg = 0.1
"""


def write_scenario(tmp_path, extra: str = "", attitude: str = 'mode = "lvlh"\noffset_rpy_deg = [1.0, 1.0, 1.0]',
                   star: str = "", duration: float = 400.0, name: str = "s.toml"):
    path = tmp_path / name
    path.write_text(BASE.format(duration=duration, attitude=attitude, star=star) + extra)
    return path


def simulate(path):
    return build_runlog(load_scenario(path))[0]


def quat_rate(t, q):
    """Body rate from the quaternion history, 2 Log(q_k^* q_k+1)/dt, at the midpoints."""
    dq = att.quat_multiply(att.quat_conjugate(q[:-1]), q[1:])
    return att.quat_to_rotvec(dq) / np.diff(t)[:, None]


def specific_energy(r, v):
    return 0.5 * np.sum(v * v, axis=-1) - GM_EGM2008 / np.linalg.norm(r, axis=-1)


# ---------------------------------------------------------------- burns


@pytest.fixture(scope="module")
def burn_run(tmp_path_factory):
    extra = """
[[burn]]
start_s = 100.0
duration_s = 150.0
accel_mps2 = [0.003, -0.002, 0.004]
frame = "j2000"
"""
    return simulate(write_scenario(tmp_path_factory.mktemp("burn"), extra))


def test_burn_energy_equals_thrust_work(burn_run):
    """Point-mass gravity: E = v^2/2 - mu/r changes only by the work of the thrust, int a . v dt."""
    tr = burn_run.truth
    i0, i1 = np.searchsorted(tr.t, [100.0, 250.0])
    thrust = np.array([0.003, -0.002, 0.004])
    energy = specific_energy(tr.r_eci, tr.v_eci)
    power = tr.v_eci[i0:i1 + 1] @ thrust
    work = np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(tr.t[i0:i1 + 1]))
    assert abs(work) > 1e3  # J/kg: a real change
    # trapezoid error of a smooth power over 10 ms steps and DOP853 at rtol 1e-12: both far below 1e-6 J/kg
    assert energy[i1] - energy[i0] == pytest.approx(work, abs=1e-6)
    # free fall before and after: the energy is an integral of motion
    assert np.ptp(energy[:i0 + 1]) < 1e-4 and np.ptp(energy[i1:]) < 1e-4
    burns = tr.extra["burns"]
    assert burns["start_s"][0] == 100.0 and burns["end_s"][0] == 250.0
    assert burns["delta_v_mps"][0] == pytest.approx(np.linalg.norm(thrust) * 150.0, rel=1e-12)


def test_manoeuvre_truth_tables_are_written_to_the_run_log(burn_run, slew_run, tmp_path):
    back = read_runlog(write_runlog(tmp_path / "burn.h5", burn_run)).truth.extra["burns"]
    assert back["start_s"].tolist() == [100.0] and back["end_s"].tolist() == [250.0]
    assert back["delta_v_mps"][0] == burn_run.truth.extra["burns"]["delta_v_mps"][0]
    slews = read_runlog(write_runlog(tmp_path / "slew.h5", slew_run)).truth.extra["slews"]
    np.testing.assert_array_equal(slews["end_s"], slew_run.truth.extra["slews"]["end_s"])


def test_accelerometer_senses_the_burn(burn_run):
    """The mean body-frame specific force over the burn, rotated to J2000, is the thrust within noise / sqrt(N)."""
    imu, tr = burn_run.imu, burn_run.truth
    on = (imu.t >= 100.0) & (imu.t < 250.0)
    f_eci = np.einsum("nij,nj->ni", att.quat_to_rotmat(tr.q_ib[on]), imu.accel[on])
    sigma = 100.0 * 9.80665e-6 / np.sqrt(on.sum())
    # the scenario's accelerometer has no bias, scale or misalignment: noise only (4.5 sigma bound)
    assert np.all(np.abs(f_eci.mean(axis=0) - [0.003, -0.002, 0.004]) < 4.5 * sigma)
    off = (imu.t < 99.0) | (imu.t > 251.0)
    assert np.all(np.abs(imu.accel[off].mean(axis=0)) < 4.5 * 100.0 * 9.80665e-6 / np.sqrt(off.sum()))


def test_lvlh_along_track_burn_raises_the_semi_major_axis_by_gauss():
    """Gauss: da/dt = 2 a^2 / h (e sin(nu) a_R + p / r a_S); LVLH +x is the transverse direction S, so
    da/dt = 2 a^2 h a_S / (mu r), integrated along the truth; and about 2 dv / n for this near-circular orbit."""
    t = np.arange(0, 30001) / 100.0
    burn_accel = 0.01
    from fgnav.thrust import Burn

    orbit = propagate_truth(EPOCH, R0, V0, t, gravity="point_mass", burns=[Burn(50.0, 250.0, (burn_accel, 0, 0))])
    i0, i1 = np.searchsorted(t, [50.0, 250.0])
    sma = -GM_EGM2008 / (2.0 * specific_energy(orbit.r_eci, orbit.v_eci))
    h = np.linalg.norm(np.cross(orbit.r_eci, orbit.v_eci), axis=-1)
    rate = 2.0 * sma**2 * h * burn_accel / (GM_EGM2008 * np.linalg.norm(orbit.r_eci, axis=-1))
    gauss = np.sum(0.5 * (rate[i0 + 1:i1 + 1] + rate[i0:i1]) * 0.01)
    assert sma[i1] - sma[i0] == pytest.approx(gauss, rel=1e-7)
    mean_motion = np.sqrt(GM_EGM2008 / sma[i0] ** 3)
    assert sma[i1] - sma[i0] == pytest.approx(2.0 * burn_accel * 200.0 / mean_motion, rel=5e-3)
    # the thrust turns with the orbit frame: along LVLH x at every sample
    c_li = rot_j2000_to_lvlh(orbit.r_eci[i0:i1], orbit.v_eci[i0:i1])
    a_lvlh = np.einsum("nij,nj->ni", c_li, orbit.a_nongrav_eci[i0:i1])
    np.testing.assert_allclose(a_lvlh, np.tile([burn_accel, 0.0, 0.0], (i1 - i0, 1)), atol=1e-15)


def test_burns_leave_a_run_without_them_unchanged_and_draw_their_own_stream(tmp_path):
    """No [[burn]]: the orbit is the one integrated in a single piece; the magnitude error comes from the burn
    stream (the other streams' draws do not move)."""
    t = np.arange(0, 2001) / 10.0
    plain = propagate_truth(EPOCH, R0, V0, t, gravity="point_mass")
    again = propagate_truth(EPOCH, R0, V0, t, gravity="point_mass", burns=())
    assert np.array_equal(plain.r_eci, again.r_eci) and np.array_equal(plain.v_eci, again.v_eci)
    burn = "\n[[burn]]\nstart_s = 50.0\nduration_s = 20.0\naccel_mps2 = [0.0, 0.0, 0.02]\n"
    exact = simulate(write_scenario(tmp_path, burn, duration=100.0, name="a.toml"))
    noisy = simulate(write_scenario(tmp_path, burn + "magnitude_error_sigma = 0.05\n", duration=100.0, name="b.toml"))
    assert exact.truth.extra["burns"]["delta_v_mps"][0] == pytest.approx(0.4, rel=1e-12)
    realised = noisy.truth.extra["burns"]["delta_v_mps"][0] / 0.4 - 1.0
    assert 1e-5 < abs(realised) < 0.25
    # the other streams are untouched by the burn draw: the same initial-estimate errors and gyro noise
    assert np.array_equal(exact.initial.r_eci, noisy.initial.r_eci)
    assert np.array_equal(exact.initial.q_ib, noisy.initial.q_ib)
    np.testing.assert_allclose(exact.imu.gyro - exact.truth.w_ib_b, noisy.imu.gyro - noisy.truth.w_ib_b,
                               rtol=0, atol=1e-18)


# ---------------------------------------------------------------- attitude profiles


def test_inertial_mode_holds_the_lvlh_attitude_of_t0(tmp_path):
    log = simulate(write_scenario(tmp_path, attitude='mode = "inertial"\noffset_rpy_deg = [1.0, 1.0, 1.0]',
                                  duration=100.0))
    tr = log.truth
    assert np.all(tr.w_ib_b == 0.0)
    assert np.ptp(tr.q_ib, axis=0).max() == 0.0
    lvlh = simulate(write_scenario(tmp_path, duration=100.0, name="l.toml")).truth
    assert np.linalg.norm(att.attitude_error_body(lvlh.q_ib[0], tr.q_ib[0])) < 1e-15
    q = [0.5, 0.5, -0.5, 0.5]
    given = simulate(write_scenario(tmp_path, attitude=f'mode = "inertial"\ninertial_q_ib = {q}', duration=20.0,
                                    name="g.toml")).truth
    assert np.linalg.norm(att.attitude_error_body(np.array(q), given.q_ib[-1])) < 1e-15


def test_sun_mode_points_the_axis_at_the_sun_with_the_secondary_axis_on_the_orbit_normal(tmp_path):
    axis = np.array([0.0, 0.0, -1.0])
    log = simulate(write_scenario(tmp_path, attitude='mode = "sun"', duration=200.0))
    tr = log.truth
    to_sun = sun_position_j2000(EPOCH, tr.t) - tr.r_eci
    to_sun /= np.linalg.norm(to_sun, axis=-1, keepdims=True)
    pointing = att.quat_rotate(tr.q_ib, axis)
    assert np.max(np.arccos(np.clip(np.sum(pointing * to_sun, axis=-1), -1, 1))) < 1e-6
    # body x: as close to the orbit normal as a vector orthogonal to the Sun line can be
    normal = np.cross(tr.r_eci, tr.v_eci)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    best = normal - np.sum(normal * to_sun, axis=-1, keepdims=True) * to_sun
    best /= np.linalg.norm(best, axis=-1, keepdims=True)
    body_x = att.quat_rotate(tr.q_ib, [1.0, 0.0, 0.0])
    assert np.max(np.linalg.norm(body_x - best, axis=-1)) < 1e-6
    # the analytic rate against the quaternion's derivative (the rate is ~5e-7 rad/s: compare over 1 s)
    step = 100
    w_num = quat_rate(tr.t[::step], tr.q_ib[::step])
    w_mid = 0.5 * (tr.w_ib_b[::step][1:] + tr.w_ib_b[::step][:-1])
    assert np.max(np.linalg.norm(tr.w_ib_b, axis=-1)) > 1e-8
    assert np.max(np.abs(w_num - w_mid)) < 1e-11


def test_lvlh_mode_is_unchanged_by_the_profile_code(tmp_path):
    """``attitude_profile("lvlh", ...)`` is ``lvlh_hold`` bit for bit (the simulator calls the latter directly)."""
    t = np.arange(0, 1001) / 10.0
    orbit = propagate_truth(EPOCH, R0, V0, t, gravity="point_mass")
    offset = np.radians([1.0, 1.0, 1.0])
    q1, w1 = att.lvlh_hold(orbit.r_eci, orbit.v_eci, orbit.a_eci, offset)
    q2, w2 = attitude_profile("lvlh", t, orbit.r_eci, orbit.v_eci, orbit.a_eci, EPOCH, offset)
    assert np.array_equal(q1, q2) and np.array_equal(w1, w2)


# ---------------------------------------------------------------- slews


SLEWS = """
[[slew]]
start_s = 20.0
target = "sun"
max_rate_deg_per_s = 1.0
max_accel_deg_per_s2 = 0.1

[[slew]]
start_s = 200.0
target = "inertial"
target_q_ib = [0.5, 0.5, -0.5, 0.5]
max_rate_deg_per_s = 2.0
max_accel_deg_per_s2 = 0.5

[[slew]]
start_s = 300.0
target = "lvlh"
max_rate_deg_per_s = 0.5
max_accel_deg_per_s2 = 0.05
"""
LIMITS = [(1.0 * DEG, 0.1 * DEG), (2.0 * DEG, 0.5 * DEG), (0.5 * DEG, 0.05 * DEG)]


@pytest.fixture(scope="module")
def slew_run(tmp_path_factory):
    path = write_scenario(tmp_path_factory.mktemp("slew"), SLEWS, star="max_rate_deg_per_s = 0.2", duration=600.0)
    return simulate(path)


def _profiles(tr):
    """The three target profiles, recomputed from the truth orbit (the acceleration by differences of v)."""
    a = np.gradient(tr.v_eci, tr.t, axis=0)
    args = (tr.t, tr.r_eci, tr.v_eci, a, EPOCH)
    return [attitude_profile("sun", *args), attitude_profile("inertial", *args, q_inertial=[0.5, 0.5, -0.5, 0.5]),
            attitude_profile("lvlh", *args, offset_rpy_rad=np.radians([1.0, 1.0, 1.0]))]


def test_slews_respect_their_limits_and_land_on_their_targets(slew_run):
    tr = slew_run.truth
    table = tr.extra["slews"]
    assert table["start_s"].tolist() == [20.0, 200.0, 300.0]
    targets = _profiles(tr)
    for k, ((rate_max, accel_max), (q_target, _)) in enumerate(zip(LIMITS, targets, strict=True)):
        t0, t1 = table["start_s"][k], table["end_s"][k]
        inside = (tr.t >= t0) & (tr.t < t1)
        w = tr.w_ib_b[inside]
        speed = np.linalg.norm(w, axis=-1)
        assert speed.max() <= rate_max * (1 + 1e-12)
        assert speed[0] == 0.0  # rest to rest in J2000
        # the angular acceleration from the sampled rate (inside the slew, away from the steps at its ends)
        accel = np.linalg.norm(np.diff(w, axis=0), axis=-1) / 0.01
        assert accel.max() <= accel_max * (1 + 1e-9)
        assert accel.max() > 0.99 * accel_max
        # eigen-axis: the rate keeps one direction
        axis = w[speed > 1e-9] / speed[speed > 1e-9, None]
        assert np.max(np.linalg.norm(axis - axis[len(axis) // 2], axis=-1)) < 1e-12
        # the minimum time for the angle turned (the end falls on the first sample where it fits)
        assert t1 - t0 >= minimum_slew_time(table["angle_rad"][k], rate_max, accel_max) - 1e-9
        assert t1 - t0 <= minimum_slew_time(table["angle_rad"][k], rate_max, accel_max) + 0.01 + 1e-9
        # after the slew the body flies the target profile (recomputed independently from the truth orbit)
        after = (tr.t >= t1) & (tr.t < (table["start_s"][k + 1] if k + 1 < 3 else tr.t[-1] + 1))
        err = np.linalg.norm(att.attitude_error_body(q_target[after], tr.q_ib[after]), axis=-1)
        assert err.max() < 1e-6
    # landing: no attitude jump anywhere (each step turns by at most max |w| dt, also across the slew ends)
    turn = np.linalg.norm(quat_rate(tr.t, tr.q_ib), axis=-1) * 0.01
    assert turn.max() <= 2.0 * DEG * 0.01 * (1 + 1e-9)


def test_slew_rate_matches_the_quaternion_derivative(slew_run):
    """2 Log(q_k^* q_k+1) / dt against the mean of the analytic rates at the ends: equal to O(w' dt) except at the
    rate steps at the slew ends (bounded by the step), far from equal if w were not q's rate."""
    tr = slew_run.truth
    w_num = quat_rate(tr.t, tr.q_ib)
    w_mid = 0.5 * (tr.w_ib_b[1:] + tr.w_ib_b[:-1])
    err = np.linalg.norm(w_num - w_mid, axis=-1)
    edges = np.concatenate([tr.extra["slews"]["start_s"], tr.extra["slews"]["end_s"]])
    near_edge = np.any(np.abs(tr.t[:-1, None] + 0.005 - edges[None]) < 0.006, axis=1)
    # a trapezoid corner within a step: |w(t_k+1) - w(t_k)| <= alpha dt, the mean misses by at most alpha dt / 4
    assert err[~near_edge].max() <= 0.5 * DEG * 0.01 / 4 * (1 + 1e-6)
    # at the ends the rate steps by the profile's own rate (the LVLH orbit rate ~1.1e-3 rad/s, ~0 for sun/inertial)
    assert err[near_edge].max() <= 0.5 * 1.2e-3


@pytest.mark.parametrize(("sun_axis", "frames"), [("[0.0, 0.0, 1.0]", False), ("[0.0, 0.0, -1.0]", True)])
def test_sun_exclusion_follows_the_boresight(tmp_path, sun_axis, frames):
    """The tracker's boresight is body +z: pointing +z at the Sun blinds it (30 deg cone), -z leaves it clear."""
    path = write_scenario(tmp_path, attitude=f'mode = "sun"\nsun_axis_b = {sun_axis}', star="sun_exclusion_deg = 30.0",
                          duration=30.0)
    assert len(simulate(path).star.t) == (31 if frames else 0)


def test_star_tracker_drops_frames_while_the_body_turns_fast(slew_run):
    tr, star = slew_run.truth, slew_run.star
    k = np.searchsorted(tr.t, star.t - 1e-9)
    assert np.max(np.linalg.norm(tr.w_ib_b[k], axis=-1)) <= 0.2 * DEG
    expected = np.linalg.norm(tr.w_ib_b[::100], axis=-1) <= 0.2 * DEG
    assert np.array_equal(tr.t[::100][expected], star.t)
    assert 0 < expected.sum() < expected.size - 100  # slews do remove frames


def test_overlapping_or_late_slews_are_refused_naming_the_table(tmp_path):
    # the first slew (about 90 deg at 1 deg/s) lasts well over 10 s: the second one starts too early
    overlap = SLEWS.replace("start_s = 200.0", "start_s = 30.0")
    path = write_scenario(tmp_path, overlap, duration=600.0, name="overlap.toml")
    with pytest.raises(FgnavInputError, match=r"overlap\.toml: \[\[slew\]\]\[1\]\.start_s = 30\.0: starts before"):
        simulate(path)
    late = write_scenario(tmp_path, SLEWS, duration=320.0, name="late.toml")
    with pytest.raises(FgnavInputError, match=r"late\.toml: \[\[slew\]\]\[2\]\.start_s = 300\.0: .*run's end"):
        simulate(late)


def test_apply_slews_refuses_a_slew_before_the_previous_landing():
    t = np.arange(0, 2001) / 10.0
    q0, w0 = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1)), np.zeros((t.size, 3))
    target = (np.tile(att.quat_from_rotvec([0.0, 0.0, 1.0]), (t.size, 1)), np.zeros((t.size, 3)))
    first = SlewRequest(10.0, "inertial", 1.0 * DEG, 0.1 * DEG)
    q, w, plans = apply_slews(t, q0, w0, [first], [target])
    # 1 rad at 1 deg/s, 0.1 deg/s^2: A / w + w / alpha = 57.3 + 10 s
    assert plans[0].t_end - 10.0 == pytest.approx(1.0 / DEG + 10.0, abs=0.1)
    with pytest.raises(FgnavInputError, match="starts before the previous slew lands"):
        apply_slews(t, q0, w0, [first, SlewRequest(50.0, "inertial", DEG, 0.1 * DEG, where="x")], [target, target])


# ---------------------------------------------------------------- gyro scale factor under a slew


def test_gyro_scale_factor_error_grows_with_the_slew_angle():
    """Eq. 9 applies (I + S + M) to the true rate: over a slew of angle theta about k the integrated gyro error is
    (S + M) k theta, here with a 1000 ppm scale factor and no noise, bias or misalignment."""
    t = np.arange(0, 20001) / 100.0
    q0, w0 = np.tile([1.0, 0.0, 0.0, 0.0], (t.size, 1)), np.zeros((t.size, 3))
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    target = (np.tile(att.quat_from_rotvec(1.5 * axis), (t.size, 1)), np.zeros((t.size, 3)))
    _, w, plans = apply_slews(t, q0, w0, [SlewRequest(10.0, "inertial", 2.0 * DEG, 0.5 * DEG)], [target])
    spec = ImuSpec(rate_hz=100.0, gyro_noise_sigma=0.0, gyro_bias_sigma=0.0, gyro_bias_tau_s=3600.0,
                   accel_noise_sigma=0.0, accel_bias_sigma=0.0, accel_bias_tau_s=3600.0, gyro_scale_sigma=1e-3)
    out = simulate_imu(t, w, np.zeros_like(w), spec, np.random.default_rng(5))
    scale = np.diag(out.gyro_matrix) - 1.0
    assert np.all(np.abs(scale) > 1e-6)
    error = out.gyro - w
    integrated = np.sum(0.5 * (error[1:] + error[:-1]) * 0.01, axis=0)
    angle = np.sum(0.5 * (w[1:] + w[:-1]) * 0.01, axis=0)  # the turned angle, theta k
    np.testing.assert_allclose(angle, 1.5 * axis, atol=1e-9)
    np.testing.assert_allclose(integrated, scale * angle, rtol=1e-9, atol=1e-15)
    assert plans[0].angle == pytest.approx(1.5, abs=1e-12)


# ---------------------------------------------------------------- scenario keys


@pytest.mark.parametrize(("extra", "message"), [
    ("[[slew]]\nstart_s = 10.0\ntarget = \"lvlh\"\nmax_rate = 1.0\n", r"\[\[slew\]\]\[0\]\.max_rate"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"moon\"\n", r"\[\[slew\]\]\[0\]\.target = 'moon'"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"inertial\"\n", r"missing key \[\[slew\]\]\[0\]\.target_q_ib"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"sun\"\ntarget_q_ib = [1.0, 0.0, 0.0, 0.0]\n",
     r"\[\[slew\]\]\[0\]\.target_q_ib"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"sun\"\n[[slew]]\nstart_s = 5.0\ntarget = \"lvlh\"\n",
     r"\[\[slew\]\]\[1\]\.start_s = 5\.0: slews must be in time order"),
    ("[[slew]]\nstart_s = 500.0\ntarget = \"sun\"\n", r"\[\[slew\]\]\[0\]\.start_s = 500\.0"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"lvlh\"\nmax_accel_deg_per_s2 = 0.0\n",
     r"\[\[slew\]\]\[0\]\.max_accel_deg_per_s2 = 0\.0: must be positive"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"inertial\"\ntarget_q_ib = [1.0, 0.0, 0.0]\n",
     r"\[\[slew\]\]\[0\]\.target_q_ib = \[1\.0, 0\.0, 0\.0\]: expected a quaternion"),
    ("[[slew]]\nstart_s = 10.0\ntarget = \"inertial\"\ntarget_q_ib = [2.0, 0.0, 0.0, 0.0]\n",
     r"\[\[slew\]\]\[0\]\.target_q_ib .*unit quaternion"),
    ("[[burn]]\nstart_s = 10.0\nduration_s = 5.0\naccel_mps2 = [0.0, 0.0]\n",
     r"\[\[burn\]\]\[0\]\.accel_mps2 = \[0\.0, 0\.0\]: expected a list of 3 numbers"),
    ("[[burn]]\nstart_s = 10.0\nduration_s = 5.0\naccel_mps2 = [0.0, 0.0, 1.0]\nframe = \"ric\"\n",
     r"\[\[burn\]\]\[0\]\.frame = 'ric'"),
    ("[[burn]]\nstart_s = 390.0\nduration_s = 20.0\naccel_mps2 = [0.0, 0.0, 1.0]\n",
     r"\[\[burn\]\]\[0\]\.duration_s = 20\.0: .*ends after the run"),
    ("[[burn]]\nstart_s = 10.0\nduration_s = 5.0\naccel_mps2 = [0.0, 0.0, 1.0]\nmagnitude_sigma = 0.1\n",
     r"unknown key \[\[burn\]\]\[0\]\.magnitude_sigma.*magnitude_error_sigma"),
    ("[[burn]]\nstart_s = 10.0\naccel_mps2 = [0.0, 0.0, 1.0]\n", r"missing key \[\[burn\]\]\[0\]\.duration_s"),
    ("[[burn]]\nstart_s = 10.0\nduration_s = 5.0\naccel_mps2 = [0.0, 0.0, 1.0]\nmagnitude_error_sigma = -0.1\n",
     r"\[\[burn\]\]\[0\]\.magnitude_error_sigma = -0\.1: must be at least 0"),
])
def test_bad_manoeuvre_keys_are_refused_with_file_table_index_and_key(tmp_path, extra, message):
    path = write_scenario(tmp_path, "\n" + extra, name="bad.toml")
    with pytest.raises(FgnavInputError, match=r"bad\.toml: .*" + message):
        load_scenario(path)


@pytest.mark.parametrize(("attitude", "star", "message"), [
    ('mode = "spin"', "", r"\[attitude\]\.mode = 'spin'"),
    ('mode = "sun"\nsun_axis_b = [0.0, 0.0, 0.0]', "", r"\[attitude\]\.sun_axis_b .*non-zero"),
    ('mode = "inertial"\ninertial_q_ib = [1.0, 0.0, 0.0, "a"]', "", r"\[attitude\]\.inertial_q_ib"),
    ('mode = "lvlh"', "max_rate_deg_per_s = -1.0", r"\[star_tracker\]\.max_rate_deg_per_s = -1\.0"),
])
def test_bad_attitude_and_star_keys_are_refused(tmp_path, attitude, star, message):
    path = write_scenario(tmp_path, attitude=attitude, star=star, name="bad.toml")
    with pytest.raises(FgnavInputError, match=r"bad\.toml: .*" + message):
        load_scenario(path)


def test_observation_records_with_an_antenna_offset_need_the_lvlh_hold(tmp_path):
    """/obs names the LVLH hold as its attitude model (the antenna offset is turned by it): refused otherwise."""
    path = write_scenario(tmp_path, attitude='mode = "sun"', name="obs.toml")
    path.write_text(path.read_text().replace("[gnss]\nenabled = false",
                                             "[gnss]\nlever_arm_m = [0.0, 0.0, -1.0]\n\n[gnss.observations]\n"))
    with pytest.raises(FgnavInputError, match=r"obs\.toml: \[gnss\]\.lever_arm_m .*mode = 'lvlh'"):
        load_scenario(path)
    path.write_text(path.read_text().replace('mode = "sun"', 'mode = "lvlh"'))
    assert load_scenario(path).observations.enabled


def test_the_burn_stream_slot_keeps_the_earlier_slots_streams():
    """The burn slot was appended (9 children instead of 8): spawn(n) children are prefix-stable, so every
    earlier slot draws exactly what it drew before."""
    from fgnav import sim

    assert sim._STREAM_BURN == sim._N_STREAMS - 1 == 8
    old = np.random.SeedSequence(7).spawn(8)
    new = np.random.SeedSequence(7).spawn(sim._N_STREAMS)
    for a, b in zip(old, new[:8], strict=True):
        assert np.array_equal(np.random.default_rng(a).standard_normal(5), np.random.default_rng(b).standard_normal(5))
