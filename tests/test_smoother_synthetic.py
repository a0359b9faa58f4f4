"""A small self-contained GPS/IMU/star-tracker run for the smoother tests (no simulator needed).

Truth: J2 orbit from the paper's initial state (DOP853, rtol 1e-12), body rotating at a constant rate
(near LVLH pitch rate), free fall (specific force zero). IMU at 20 Hz with white noise and constant
biases; GPS: 8 satellites on inertial circular orbits of radius 26,560 km, pseudoranges with the exact
inertial light time, receiver clock bias/drift; "ITRF" is J2000 rotated about z at the Earth's rate.
Star tracker at 1 Hz with sensor-frame noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from scipy.integrate import solve_ivp
from sensor_specs import gnss_spec, imu_spec, star_spec

from fgnav.attitude import rotmat_to_quat
from fgnav.gnss.geometry import TransmitStates
from fgnav.gravity import EstimatorGravity
from fgnav.runlog import GnssLog, ImuLog, StarLog

C_LIGHT = 299792458.0
OMEGA_E = 7.2921151467e-5
GRAVITY = EstimatorGravity(1325037600, degree=2, rotation=np.eye(3))


def rot_z(a: np.ndarray) -> np.ndarray:
    a = np.atleast_1d(a)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((len(a), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
    return out


class ZEarth:
    """ITRF -> J2000 as a pure rotation about z at the Earth's rate."""

    def r_itrf_to_j2000(self, t):
        return rot_z(OMEGA_E * np.atleast_1d(t))


@dataclass
class CircularSats:
    """GPS-like satellites on inertial circular orbits (radius 26,560 km, 12 h)."""

    n: int = 8
    seed: int = 3
    radius: float = 26_560e3
    planes: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        self.inc = np.deg2rad(55.0) * np.ones(self.n)
        self.raan = rng.uniform(0, 2 * np.pi, self.n)
        self.phase = rng.uniform(0, 2 * np.pi, self.n)
        self.rate = np.sqrt(3.986004418e14 / self.radius**3)

    def pos_vel(self, prn: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = self.phase[prn] + self.rate * t
        i, o = self.inc[prn], self.raan[prn]
        x = np.stack([np.cos(u), np.sin(u), np.zeros_like(u)], 1)
        dx = np.stack([-np.sin(u), np.cos(u), np.zeros_like(u)], 1) * self.rate
        ri = np.stack([np.stack([np.ones_like(i), 0 * i, 0 * i], 1), np.stack([0 * i, np.cos(i), -np.sin(i)], 1),
                       np.stack([0 * i, np.sin(i), np.cos(i)], 1)], 1)
        ro = rot_z(o)
        m = ro @ ri
        return self.radius * np.einsum("nij,nj->ni", m, x), self.radius * np.einsum("nij,nj->ni", m, dx)

    def clock_m(self, prn: np.ndarray) -> np.ndarray:
        return 1e3 * np.sin(prn + 1.0)


class ExactInertialGnss:
    """Inertial light-time model for CircularSats (independent of fgnav.gnss.geometry)."""

    def __init__(self, sats: CircularSats) -> None:
        self.sats = sats
        self.earth = ZEarth()

    def states(self, t_rx, prn, r_rx_eci):
        t_rx = np.asarray(t_rx, float)
        prn = np.asarray(prn, int)
        tau = np.full(len(t_rx), 0.07)
        for _ in range(6):
            pos, vel = self.sats.pos_vel(prn, t_rx - tau)
            tau = np.linalg.norm(pos - r_rx_eci, axis=1) / C_LIGHT
        pos, vel = self.sats.pos_vel(prn, t_rx - tau)
        rot = rot_z(OMEGA_E * (t_rx - tau))
        # fgnav's container of transmit states (rows selectable like the real model's), filled by this model
        return TransmitStates(sat_pos_eci=pos, sat_vel_eci=vel, sat_pos_ecef_tx=np.einsum("nji,nj->ni", rot, pos),
                              sat_clock_m=self.sats.clock_m(prn), sat_clock_rate_mps=np.zeros(len(prn)), tau_s=tau,
                              t_tx=t_rx - tau)

    def predict(self, r_rx, v_rx, clock_bias_m, clock_drift_mps, sats):
        d = sats.sat_pos_eci - r_rx
        rng = np.linalg.norm(d, axis=1)
        u = d / rng[:, None]
        rho = rng + clock_bias_m - sats.sat_clock_m
        rate = np.einsum("ni,ni->n", u, sats.sat_vel_eci - v_rx) + clock_drift_mps - sats.sat_clock_rate_mps
        return rho, rate

    def rate_and_velocity_jacobian(self, r_rx, v_rx, clock_bias_m, clock_drift_mps, sats):
        """The rate of :meth:`predict` and its slope in the receiver velocity, -u (no light-time factor here)."""
        _, rate = self.predict(r_rx, v_rx, clock_bias_m, clock_drift_mps, sats)
        d = sats.sat_pos_eci - r_rx
        return rate, -d / np.linalg.norm(d, axis=1)[:, None]


def make_run(duration_s: float = 300.0, imu_hz: float = 20.0, seed: int = 1, gps_outage=(120.0, 200.0),
             star_outage=None, q_bias: float = 0.1, q_drift: float = 1e-3):
    """Return (runlog-like namespace, truth namespace at keyframes 1 s, ExactInertialGnss)."""
    rng = np.random.default_rng(seed)
    r0 = np.array([6938e3, -17.032e3, 119.9e3])
    v0 = np.array([-132.0, -1066.0, 7506.5])
    t_imu = np.arange(int(round(duration_s * imu_hz)) + 1) / imu_hz
    sol = solve_ivp(lambda t, y: np.r_[y[3:], GRAVITY.accel(y[:3])], (0, duration_s), np.r_[r0, v0],
                    method="DOP853", rtol=1e-12, atol=1e-9, dense_output=True)
    w_b = np.array([2e-5, -1.1e-3, 1e-5])
    # attitude R(t) = R0 Exp(w t)
    from fgnav.smoother.preintegration import rotvec_to_rotmat

    rot0 = rotvec_to_rotmat(np.array([[0.3, -0.2, 0.5]]))[0]
    gyro_sigma, accel_sigma = 4.85e-6, 9.8e-4
    b_g = np.array([3e-7, -2e-7, 4e-7])
    b_a = np.array([1e-4, -1.5e-4, 5e-5])
    gyro = w_b + b_g + gyro_sigma * rng.standard_normal((len(t_imu), 3))
    accel = b_a + accel_sigma * rng.standard_normal((len(t_imu), 3))
    t_key = np.arange(0, duration_s + 1e-9, 1.0)
    y = sol.sol(t_key)
    r_key, v_key = y[:3].T, y[3:].T
    rot_key = np.einsum("ij,njk->nik", rot0, rotvec_to_rotmat(t_key[:, None] * w_b))
    # clock (metres): random walk bias + drift
    clk = np.zeros(len(t_key))
    drift = np.zeros(len(t_key))
    clk[0], drift[0] = 3e4, 2.0
    for k in range(1, len(t_key)):
        drift[k] = drift[k - 1] + np.sqrt(q_drift) * rng.standard_normal()
        clk[k] = clk[k - 1] + drift[k - 1] + np.sqrt(q_bias) * rng.standard_normal()
    sats = CircularSats()
    model = ExactInertialGnss(sats)
    gps_t = t_key[(t_key < gps_outage[0]) | (t_key >= gps_outage[1])] if gps_outage else t_key
    kk = np.rint(gps_t).astype(int)
    t_g = np.repeat(gps_t, sats.n)
    prn = np.tile(np.arange(sats.n), len(gps_t))
    kg = np.repeat(kk, sats.n)
    lever = np.array([0.5, -0.2, 1.0])
    r_ant = r_key[kg] + np.einsum("nij,j->ni", rot_key[kg], lever)
    st = model.states(t_g, prn, r_ant)
    rho, rate = model.predict(r_ant, v_key[kg], clk[kg], drift[kg], st)
    rho = rho + 15.0 * rng.standard_normal(len(rho))
    rate = rate + 0.2 * rng.standard_normal(len(rho))
    star_t = t_key.copy() if star_outage is None else t_key[(t_key < star_outage[0]) | (t_key >= star_outage[1])]
    ks = np.rint(star_t).astype(int)
    sig_cross, sig_roll = 1e-4, 5e-4
    noise_s = rng.standard_normal((len(ks), 3)) * np.array([sig_cross, sig_cross, sig_roll])
    rot_bs = rotvec_to_rotmat(np.array([[0.0, np.pi / 2, 0.0]]))[0]  # boresight along body -x
    rot_meas = np.einsum("nij,njk->nik", rot_key[ks], rotvec_to_rotmat(noise_s @ rot_bs.T))
    q_meas = rotmat_to_quat(rot_meas)
    q_bs = rotmat_to_quat(rot_bs[None])[0]
    e_r = 5.0 * rng.standard_normal(3)
    e_v = 0.1 * rng.standard_normal(3)
    e_att = np.deg2rad(0.1) * rng.standard_normal(3)
    initial = SimpleNamespace(
        r_eci=r_key[0] + e_r, v_eci=v_key[0] + e_v,
        q_ib=rotmat_to_quat((rot_key[0] @ rotvec_to_rotmat(e_att[None])[0])[None])[0],
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3), clock_bias=clk[0] + 100.0, clock_drift=drift[0] + 0.5,
        sigma_r=np.full(3, 5.0), sigma_v=np.full(3, 0.1), sigma_att=np.full(3, np.deg2rad(0.1)),
        sigma_gyro_bias=np.full(3, 4.85e-7), sigma_accel_bias=np.full(3, 1.96e-4),
        sigma_clock_bias=300.0, sigma_clock_drift=3.0,
    )
    log = SimpleNamespace(
        path=None, epoch_gps_s=1325037600, initial=initial, ephemeris=None,
        imu=ImuLog(t=t_imu, gyro=gyro, accel=accel, spec=imu_spec(
            rate_hz=imu_hz, gyro_noise_sigma=gyro_sigma, accel_noise_sigma=accel_sigma, gyro_bias_sigma=4.85e-7,
            gyro_bias_tau_s=5400.0, accel_bias_sigma=1.96e-4, accel_bias_tau_s=5400.0, accel_resolution=0.0)),
        gnss=GnssLog(t=t_g, prn=prn, pseudorange=rho, pseudorange_rate=rate, spec=gnss_spec(
            pseudorange_sigma=15.0, pseudorange_rate_sigma=0.2, lever_arm_b=lever, clock_q_bias=q_bias,
            clock_q_drift=q_drift, clock_beta=0.0)),
        star=StarLog(t=star_t, q_ib=q_meas, spec=star_spec(sigma_cross=sig_cross, sigma_roll=sig_roll, q_bs=q_bs)),
        star_vectors=None,
    )
    truth = SimpleNamespace(t=t_key, r=r_key, v=v_key, rot=rot_key, clock_m=clk, drift_mps=drift, b_g=b_g, b_a=b_a)
    return log, truth, model


def nees_with_bounds(e: np.ndarray, cov: np.ndarray, probability: float = 0.998) -> tuple[float, float, float, float]:
    """Time-averaged NEES of errors e (N,3) against covariance blocks (N,3,3), and its two-sided chi-square
    interval at ``probability``: the whitened errors z = L^-1 e (cov = L L^T) are correlated in time, so the
    degrees of freedom are the sum of their effective sample sizes (``scenario_cuts.effective_samples``);
    mean NEES ~ 3 chi2(dof) / dof. Returns (nees, low, high, dof)."""
    from scipy.stats import chi2

    from fgnav.evaluate.consistency import effective_samples

    z = np.linalg.solve(np.linalg.cholesky(cov), e[..., None])[..., 0]
    dof = sum(effective_samples(z[:, i]) for i in range(3))
    tail = 0.5 * (1.0 - probability)
    nees = float(np.mean(np.sum(z**2, axis=1)))
    return nees, 3.0 * chi2.ppf(tail, dof) / dof, 3.0 * chi2.ppf(1.0 - tail, dof) / dof, dof
