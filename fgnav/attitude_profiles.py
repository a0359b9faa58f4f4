"""Truth attitude profiles (LVLH hold, inertial hold, Sun pointing) and eigen-axis slews between them.

Profiles, each an attitude q_ib (N,4) with its analytic body rate w_ib^b (N,3) on the truth grid:

- ``lvlh``: ``fgnav.attitude.lvlh_hold`` (body z nadir, y against the orbit normal, plus a fixed offset).
- ``inertial``: a fixed J2000 attitude, w = 0.
- ``sun``: the body axis ``sun_axis_b`` points at the Sun as seen from the spacecraft (s - r, the parallax of
  the orbit radius is 5e-5 rad); the secondary body axis f2 (body x made orthogonal to the Sun axis, body y
  when the Sun axis is within 25 deg of x) lies as close as possible to the orbit normal n = h/|h|:
  J2000 triad e1 = u = (s - r)/|s - r|, e2 = (n - (n.u) u)/|...|, e3 = e1 x e2 against the body triad
  f1 = sun_axis_b, f2, f3 = f1 x f2; R_ib = [e1 e2 e3] [f1 f2 f3]^T. Body rate from the triad's analytic
  derivatives (u' from s' - v, n' from h' = r x a): omega_J2000 = 1/2 sum_k e_k x e_k', w_b = R_ib^T omega.
  Undefined when the Sun is along the orbit normal (refused within 1 deg).

Slews (``plan_slew``, ``apply_slews``): rest-to-rest eigen-axis turns q(t) = q_0 (x) Exp(theta(t) k), k a
fixed unit axis (the same in body and J2000 axes during the turn, since the turn is about it), w_b = theta' k.
theta follows a trapezoidal rate profile (accelerate at alpha, coast at omega' <= omega, decelerate at alpha;
triangular when the angle is too short to reach the rate). The slew starts at the first truth sample at or
after its start time, from the attitude flown there, and ends at the first truth sample t_e at which the
minimum-time turn onto the target profile's attitude at t_e fits: t_e - t_s >= T_min(|Log(q_0^* q_target(t_e))|)
with T_min(A) = A/omega + omega/alpha (A >= omega^2/alpha) or 2 sqrt(A/alpha); the coast rate is then lowered
to omega' = (alpha D - sqrt(alpha^2 D^2 - 4 alpha A))/2 so that the turn lasts exactly D = t_e - t_s. The body is
at rest in J2000 at both ends: the rate steps by the previous profile's rate at the start and by the target's
own rate at the end (0.06 deg/s for LVLH at 560 km; zero for an inertial target).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from fgnav.attitude import (
    quat_conjugate,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_sign_continuous,
    quat_to_rotvec,
    rotmat_to_quat,
)
from fgnav.ephemerides import sun_position_j2000
from fgnav.errors import FgnavInputError

PROFILE_MODES = ("lvlh", "inertial", "sun")
_SUN_GRID_S = 600.0  # spline spacing of the Sun's position (error ~1e-6 m, module docstring of ephemerides)


def inertial_hold(q_ib: ArrayLike, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A fixed J2000 attitude: q_ib (n,4) (normalised, w >= 0) and w_ib^b = 0 (n,3)."""
    q = quat_normalize(np.asarray(q_ib, dtype=np.float64).reshape(4))
    q = -q if q[0] < 0 else q
    return np.tile(q, (n, 1)), np.zeros((n, 3))


def sun_position_velocity(epoch_gps_s: int, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Geocentric Sun position (N,3) m and velocity (N,3) m/s in J2000 at times t (N,) s: a cubic spline of
    ``ephemerides.sun_position_j2000`` on a 600 s grid and its derivative."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    lo, hi = float(t.min()), float(t.max())
    n = max(int(np.ceil((hi - lo) / _SUN_GRID_S)), 1)
    grid = lo + _SUN_GRID_S * np.arange(-2, n + 3, dtype=float)
    spline = CubicSpline(grid, sun_position_j2000(epoch_gps_s, grid), axis=0)
    return spline(t), spline(t, 1)


def _unit_and_rate(x: np.ndarray, x_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u = x/|x| and u' = (x' - (u.x') u)/|x| for rows of x (N,3)."""
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    u = x / norm
    return u, (x_dot - np.sum(u * x_dot, axis=-1, keepdims=True) * u) / norm


def _body_triad(sun_axis_b: ArrayLike) -> np.ndarray:
    """Body triad F = [f1 f2 f3] (3,3) of Sun pointing (module docstring): columns f1 Sun axis, f2 secondary."""
    f1 = np.asarray(sun_axis_b, dtype=np.float64).reshape(3)
    if not np.linalg.norm(f1) > 0:
        raise FgnavInputError(f"attitude_profiles: sun_axis_b must be a non-zero vector, got {sun_axis_b!r}")
    f1 = f1 / np.linalg.norm(f1)
    ref = np.array([1.0, 0.0, 0.0]) if abs(f1[0]) < np.cos(np.radians(25.0)) else np.array([0.0, 1.0, 0.0])
    f2 = ref - (ref @ f1) * f1
    f2 /= np.linalg.norm(f2)
    return np.stack([f1, f2, np.cross(f1, f2)], axis=-1)


def sun_pointing(r_eci: ArrayLike, v_eci: ArrayLike, a_eci: ArrayLike, sun_eci: ArrayLike, sun_vel_eci: ArrayLike,
                 sun_axis_b: ArrayLike = (0.0, 0.0, -1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Sun-pointing attitude q_ib (N,4) and analytic body rate w_ib^b (N,3) rad/s (module docstring).

    Inputs (N,3): the spacecraft's position, velocity and total acceleration, the geocentric Sun position and
    velocity (``sun_position_velocity``), all J2000 SI; ``sun_axis_b`` the body axis to point at the Sun.
    """
    r, v, a = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (r_eci, v_eci, a_eci))
    s, s_dot = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (sun_eci, sun_vel_eci))
    f = _body_triad(sun_axis_b)
    e1, e1_dot = _unit_and_rate(s - r, s_dot - v)
    n, n_dot = _unit_and_rate(np.cross(r, v), np.cross(r, a))
    nu = np.sum(n * e1, axis=-1, keepdims=True)
    nu_dot = np.sum(n_dot * e1, axis=-1, keepdims=True) + np.sum(n * e1_dot, axis=-1, keepdims=True)
    m = n - nu * e1
    if np.min(np.linalg.norm(m, axis=-1)) < np.sin(np.radians(1.0)):
        raise FgnavInputError("attitude_profiles: Sun pointing is undefined about the Sun line: the Sun comes "
                              "within 1 deg of the orbit normal (the secondary axis)")
    e2, e2_dot = _unit_and_rate(m, n_dot - nu_dot * e1 - nu * e1_dot)
    e3 = np.cross(e1, e2)
    e3_dot = np.cross(e1_dot, e2) + np.cross(e1, e2_dot)
    big_e = np.stack([e1, e2, e3], axis=-1)  # columns e_k in J2000
    r_ib = big_e @ f.T
    omega = 0.5 * (np.cross(e1, e1_dot) + np.cross(e2, e2_dot) + np.cross(e3, e3_dot))
    w_b = np.einsum("nji,nj->ni", r_ib, omega)
    return quat_sign_continuous(rotmat_to_quat(r_ib)), w_b


def minimum_slew_time(angle: ArrayLike, max_rate: float, max_accel: float) -> np.ndarray:
    """Shortest rest-to-rest turn time (s) through ``angle`` (rad) with |w| <= max_rate, |w'| <= max_accel."""
    angle = np.abs(np.asarray(angle, dtype=np.float64))
    reach = max_rate**2 / max_accel  # angle of the accelerate + decelerate phases at full rate
    return np.where(angle >= reach, angle / max_rate + max_rate / max_accel, 2.0 * np.sqrt(angle / max_accel))


@dataclass(frozen=True)
class SlewPlan:
    """One eigen-axis slew: q(t) = q_start (x) Exp(theta(t) axis) over [t_start, t_end] (grid samples
    i_start .. i_end); theta accelerates at ``accel`` for t_accel s, coasts at ``coast_rate``, decelerates."""

    t_start: float
    t_end: float
    i_start: int
    i_end: int
    q_start: np.ndarray
    axis: np.ndarray
    angle: float
    coast_rate: float
    accel: float

    @property
    def t_accel(self) -> float:
        return self.coast_rate / self.accel if self.accel > 0 else 0.0

    def angle_rate_accel(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """theta (rad), theta' (rad/s) and theta'' (rad/s^2) at times t (clipped to the slew)."""
        d = self.t_end - self.t_start
        tau = np.clip(np.asarray(t, dtype=np.float64) - self.t_start, 0.0, d)
        ta, w, al = self.t_accel, self.coast_rate, self.accel
        rise, fall = tau < ta, tau > d - ta
        theta = np.where(rise, 0.5 * al * tau**2,
                         np.where(fall, self.angle - 0.5 * al * (d - tau) ** 2, 0.5 * al * ta**2 + w * (tau - ta)))
        rate = np.where(rise, al * tau, np.where(fall, al * (d - tau), w))
        acc = np.where(rise, al, np.where(fall, -al, 0.0))
        return theta, rate, acc

    def attitude(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """q_ib (N,4) and w_ib^b (N,3) of the slew at times t."""
        theta, rate, _ = self.angle_rate_accel(t)
        q = quat_multiply(self.q_start, quat_from_rotvec(theta[:, None] * self.axis))
        return q, rate[:, None] * self.axis


def plan_slew(t: np.ndarray, q_now: np.ndarray, q_target: np.ndarray, start_s: float, max_rate: float,
              max_accel: float, where: str = "slew") -> SlewPlan:
    """The slew starting at the first sample of the grid t (N,) at or after ``start_s`` from q_now there, landing
    on the target profile q_target (N,4) at the first sample where the minimum-time turn fits (module docstring).
    ``where`` names the slew in errors (a slew that cannot end before the grid does is refused)."""
    i0 = int(np.searchsorted(t, start_s - 1e-9))
    if i0 >= t.size - 1:
        raise FgnavInputError(f"{where}.start_s = {start_s!r}: starts at or after the run's end ({t[-1]:g} s)")
    q0 = q_now[i0]
    # any turn (at most pi) fits within T_min(pi): search no further than that
    i_max = int(np.searchsorted(t, t[i0] + float(minimum_slew_time(np.pi, max_rate, max_accel)) + 1e-9)) + 2
    phi = quat_to_rotvec(quat_multiply(quat_conjugate(q0), q_target[i0:i_max]))
    angle = np.linalg.norm(phi, axis=-1)
    fits = np.flatnonzero(t[i0:i_max] - t[i0] >= minimum_slew_time(angle, max_rate, max_accel) * (1.0 + 1e-12))
    if fits.size == 0:
        raise FgnavInputError(f"{where}.start_s = {start_s!r}: the slew onto its target does not end before the run's "
                              f"end ({t[-1]:g} s)")
    j = int(fits[0])
    a, d = float(angle[j]), float(t[i0 + j] - t[i0])
    axis = phi[j] / a if a > 0 else np.array([1.0, 0.0, 0.0])
    # coast rate that makes the trapezoid last exactly d: w^2/alpha - w d + A = 0, smaller root
    disc = max(max_accel**2 * d * d - 4.0 * max_accel * a, 0.0)
    coast = 0.5 * (max_accel * d - np.sqrt(disc)) if d > 0 else 0.0
    return SlewPlan(t_start=float(t[i0]), t_end=float(t[i0 + j]), i_start=i0, i_end=i0 + j, q_start=q0,
                    axis=axis, angle=a, coast_rate=float(min(coast, max_rate)), accel=float(max_accel))


@dataclass(frozen=True)
class SlewRequest:
    """A scheduled slew: start time (s), the target profile's name, rate and acceleration limits (rad/s, rad/s^2);
    ``where`` names it in errors (file and table)."""

    start_s: float
    target: str
    max_rate: float
    max_accel: float
    where: str = "slew"


def apply_slews(t: np.ndarray, q_base: np.ndarray, w_base: np.ndarray, slews: Sequence[SlewRequest],
                targets: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, list[SlewPlan]]:
    """The attitude history (q (N,4), w (N,3)) of the base profile interrupted by the slews, in time order: each
    slew turns from the attitude flown at its start onto its target profile (q, w) on the grid t (``targets``,
    one per slew), which the body then follows. A slew starting before the previous one has landed is refused.
    Returns the plans too."""
    q = np.array(q_base, dtype=np.float64)
    w = np.array(w_base, dtype=np.float64)
    plans: list[SlewPlan] = []
    for req, (q_t, w_t) in zip(slews, targets, strict=True):
        if plans and req.start_s < plans[-1].t_end:
            raise FgnavInputError(f"{req.where}.start_s = {req.start_s!r}: starts before the previous slew lands "
                                  f"(at {plans[-1].t_end:g} s)")
        plan = plan_slew(t, q, quat_sign_continuous(q_t), req.start_s, req.max_rate, req.max_accel, req.where)
        inside = slice(plan.i_start, plan.i_end)
        q[inside], w[inside] = plan.attitude(t[inside])
        q[plan.i_end:], w[plan.i_end:] = q_t[plan.i_end:], w_t[plan.i_end:]
        plans.append(plan)
    return quat_sign_continuous(q), w, plans


def attitude_profile(mode: str, t: np.ndarray, r_eci: np.ndarray, v_eci: np.ndarray, a_eci: np.ndarray,
                     epoch_gps_s: int, offset_rpy_rad: ArrayLike = (0.0, 0.0, 0.0),
                     q_inertial: ArrayLike | None = None,
                     sun_axis_b: ArrayLike = (0.0, 0.0, -1.0)) -> tuple[np.ndarray, np.ndarray]:
    """The profile ``mode`` (one of PROFILE_MODES) on the truth grid: q_ib (N,4), w_ib^b (N,3).

    ``lvlh`` uses ``offset_rpy_rad``; ``inertial`` holds ``q_inertial`` [w,x,y,z] (default: the LVLH + offset
    attitude at the first sample); ``sun`` points ``sun_axis_b`` at the Sun.
    """
    from fgnav.attitude import lvlh_hold

    if mode == "lvlh":
        return lvlh_hold(r_eci, v_eci, a_eci, np.asarray(offset_rpy_rad, dtype=np.float64))
    if mode == "inertial":
        if q_inertial is None:
            q_inertial = lvlh_hold(r_eci[:1], v_eci[:1], a_eci[:1], np.asarray(offset_rpy_rad, dtype=np.float64))[0][0]
        return inertial_hold(q_inertial, len(t))
    if mode == "sun":
        sun, sun_vel = sun_position_velocity(epoch_gps_s, t)
        return sun_pointing(r_eci, v_eci, a_eci, sun, sun_vel, sun_axis_b)
    raise FgnavInputError(f"attitude_profiles: mode must be one of {', '.join(PROFILE_MODES)}, got {mode!r}")
