"""Factors of the smoother, all evaluated in GTSAM's C++ (no Python callbacks inside the optimisers).

Keys (``gtsam.symbol``): ``x`` Pose3 of the body in J2000, ``v`` velocity (J2000, m/s), ``b``
``imuBias.ConstantBias`` [accel m/s^2, gyro rad/s], ``c`` receiver clock bias (double, **seconds**, as
GTSAM's pseudorange factors take it), ``d`` receiver clock drift (double, s/s).

Linear relations (bias Markov process, clock eq. 2, linearised pseudorange rate) are Gaussian factors
wrapped in ``gtsam.LinearContainerFactor``: for a relation that is linear in vector-space variables the
wrapped Jacobian is exact at every linearisation point, and LM, ISAM2 and the fixed-lag smoother treat it
like any nonlinear factor.
"""

from __future__ import annotations

import functools

import gtsam
import numpy as np
from scipy.linalg import expm

from fgnav.constants import SPEED_OF_LIGHT as C_LIGHT

__all__ = [
    "C_LIGHT",
    "X",
    "V",
    "B",
    "C",
    "D",
    "G",
    "gravity_tie_factor",
    "gravity_tie_factors",
    "bias_markov_factor",
    "bias_markov_discrete",
    "clock_factor",
    "clock_discrete",
    "pseudorange_factor",
    "earth_rotation_pose",
    "pseudorange_rate_factor",
    "pseudorange_rate_factors",
    "process_factor",
    "zero_linpoint",
    "star_tracker_factor",
]


def X(k: int) -> int:  # noqa: N802 - GTSAM's key letters
    """Key of the Pose3 at keyframe k."""
    return gtsam.symbol("x", k)


def V(k: int) -> int:  # noqa: N802
    """Key of the J2000 velocity at keyframe k."""
    return gtsam.symbol("v", k)


def B(k: int) -> int:  # noqa: N802
    """Key of the IMU bias at keyframe k."""
    return gtsam.symbol("b", k)


def C(k: int) -> int:  # noqa: N802
    """Key of the receiver clock bias (s) at keyframe k."""
    return gtsam.symbol("c", k)


def D(k: int) -> int:  # noqa: N802
    """Key of the receiver clock drift (s/s) at keyframe k."""
    return gtsam.symbol("d", k)


def G(k: int) -> int:  # noqa: N802
    """Key of the gravity vector (J2000, m/s^2) of keyframe interval k -> k+1."""
    return gtsam.symbol("g", k)


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def gravity_tie_factor(
    k: int,
    g_now: np.ndarray,
    g_model: np.ndarray,
    grad: np.ndarray,
    rot: np.ndarray,
    sigma: float,
    phi: float,
    linpoint: gtsam.Values,
) -> gtsam.LinearContainerFactor:
    """The gravity variable of interval k tied to the gravity model along the path (3 rows, linear).

    e_k = g_k - g_model(m_k) - E_k dm_k is the model error at the interval's midpoint m_k = (r_k + r_k+1)/2,
    with E = dg/dr the gravity gradient (so the factor carries the gradient coupling the IMU factors lack)
    and dm_k = (R_k dt_k + R_k+1 dt_k+1)/2 from the Pose3 tangents. The error is a first-order Gauss-Markov
    acceleration: e_0 ~ N(0, sigma^2 I), e_k - phi e_k-1 ~ N(0, sigma^2 (1 - phi^2) I).
    Arrays are indexed by interval/keyframe around k: ``g_now`` (2,3) = gravity variables at the
    linearisation point for intervals k-1, k (row 0 unused for k = 0), ``g_model`` (2,3), ``grad`` (2,3,3)
    the model and its gradient at those midpoints, ``rot`` (3,3,3) the rotations of keyframes k-1, k, k+1.
    ``linpoint`` holds the variables these were computed at (only this factor's keys are copied)."""
    def pose_block(mat):
        out = np.zeros((3, 6))
        out[:, 3:] = mat
        return out

    if k == 0:
        s = 1.0 / sigma
        terms = [
            (G(0), s * _EYE3),
            (X(0), s * pose_block(-0.5 * grad[1] @ rot[1])),
            (X(1), s * pose_block(-0.5 * grad[1] @ rot[2])),
        ]
        r0 = g_now[1] - g_model[1]
    else:
        s = 1.0 / (sigma * np.sqrt(-np.expm1(2.0 * np.log(phi))))
        terms = [
            (G(k), s * _EYE3),
            (G(k - 1), -phi * s * _EYE3),
            (X(k + 1), s * pose_block(-0.5 * grad[1] @ rot[2])),
            (X(k), s * pose_block((-0.5 * grad[1] + 0.5 * phi * grad[0]) @ rot[1])),
            (X(k - 1), s * pose_block(0.5 * phi * grad[0] @ rot[0])),
        ]
        r0 = (g_now[1] - g_model[1]) - phi * (g_now[0] - g_model[0])
    cond = gtsam.GaussianConditional(terms, 1, -s * r0, gtsam.noiseModel.Unit.Create(3))
    return _linear(gtsam.JacobianFactor(cond), linpoint)


FEW_TIE_INTERVALS = 8  # below this many intervals gravity_tie_factors builds them one by one


def gravity_tie_factors(
    ks: np.ndarray,
    g_now: np.ndarray,
    g_model: np.ndarray,
    grad: np.ndarray,
    rot: np.ndarray,
    sigma: float,
    phi: float,
    linpoint: gtsam.Values,
) -> list[gtsam.LinearContainerFactor]:
    """:func:`gravity_tie_factor` of every interval in ``ks``, with the run-wide arrays ``g_now``, ``g_model``
    (K-1,3), ``grad`` (K-1,3,3) per interval and ``rot`` (K,3,3) per keyframe (only the rows around ``ks`` are
    read). The Jacobian blocks of all intervals are formed at once; only the GTSAM objects are made one by one
    (for a few intervals, as in the incremental smoothers, the per-interval form is cheaper: 50 against 150 us)."""
    ks = np.asarray(ks, dtype=int)
    if len(ks) < FEW_TIE_INTERVALS:
        out = []
        for k in ks.tolist():
            lo = max(k - 1, 0)
            out.append(gravity_tie_factor(k, g_now[[lo, k]], g_model[[lo, k]], grad[[lo, k]], rot[[lo, k, k + 1]],
                                          sigma, phi, linpoint))
        return out
    lo = np.maximum(ks - 1, 0)
    first = ks == 0
    s = np.where(first, 1.0 / sigma, 1.0 / (sigma * np.sqrt(-np.expm1(2.0 * np.log(phi)))))
    ph = np.where(first, 0.0, phi)[:, None, None]
    half_now = 0.5 * grad[ks]
    half_prev = 0.5 * ph * grad[lo]
    blocks = np.zeros((3, len(ks), 3, 6))  # pose blocks of keyframes k+1, k, k-1 (rotation columns zero)
    blocks[0, :, :, 3:] = -half_now @ rot[ks + 1]
    blocks[1, :, :, 3:] = (-half_now + half_prev) @ rot[ks]
    blocks[2, :, :, 3:] = half_prev @ rot[lo]
    blocks *= s[None, :, None, None]
    resid = (g_now[ks] - g_model[ks]) - ph[:, :, 0] * (g_now[lo] - g_model[lo])
    rhs = -s[:, None] * resid
    eye = s[:, None, None] * np.eye(3)
    unit = gtsam.noiseModel.Unit.Create(3)
    out = []
    for i, k in enumerate(ks.tolist()):
        if k == 0:
            terms = [(G(0), eye[i]), (X(0), blocks[1, i]), (X(1), blocks[0, i])]
        else:
            terms = [(G(k), eye[i]), (G(k - 1), -phi * eye[i]), (X(k + 1), blocks[0, i]), (X(k), blocks[1, i]),
                     (X(k - 1), blocks[2, i])]
        cond = gtsam.GaussianConditional(terms, 1, rhs[i], unit)
        out.append(_linear(gtsam.JacobianFactor(cond), linpoint))
    return out


def _linear(factor: gtsam.GaussianFactor, linpoint: gtsam.Values) -> gtsam.LinearContainerFactor:
    return gtsam.LinearContainerFactor(factor, linpoint)


def bias_markov_discrete(dt: float, sigma: float, tau: float) -> tuple[float, float]:
    """Exact discretisation of a first-order Gauss-Markov bias over dt s.

    b_k+1 = phi b_k + w, phi = exp(-dt/tau), Var(w) = sigma^2 (1 - exp(-2 dt/tau)), so the stationary
    standard deviation stays sigma (the paper's eq. 9 biases; tau = inf gives a constant bias, phi = 1, and
    a zero variance is replaced by a tiny one so the factor stays a proper density)."""
    if not np.isfinite(tau) or tau <= 0:
        return 1.0, 1e-30
    phi = float(np.exp(-dt / tau))
    var = sigma**2 * (-np.expm1(-2.0 * dt / tau))
    return phi, max(var, 1e-30)


def bias_markov_factor(
    k_i: int,
    k_j: int,
    dt: float,
    gyro_sigma: float,
    gyro_tau: float,
    accel_sigma: float,
    accel_tau: float,
) -> gtsam.LinearContainerFactor:
    """First-order Markov transition between the biases of keyframes k_i and k_j (6 rows).

    Residual (whitened): Q^-1/2 (b_j - Phi b_i), Phi = diag(phi_a I3, phi_g I3) on GTSAM's bias vector
    [accel, gyro]; see ``bias_markov_discrete`` for phi and Q. Exact (linear)."""
    phi_a, var_a = bias_markov_discrete(dt, accel_sigma, accel_tau)
    phi_g, var_g = bias_markov_discrete(dt, gyro_sigma, gyro_tau)
    phi = np.diag([phi_a] * 3 + [phi_g] * 3)
    sigmas = np.sqrt([var_a] * 3 + [var_g] * 3)
    jf = gtsam.JacobianFactor(B(k_i), -phi, B(k_j), np.eye(6), np.zeros(6), gtsam.noiseModel.Diagonal.Sigmas(sigmas))
    lin = gtsam.Values()
    zero = gtsam.imuBias.ConstantBias()
    lin.insert(B(k_i), constant_bias=zero)
    lin.insert(B(k_j), constant_bias=zero)
    return _linear(jf, lin)


@functools.lru_cache(maxsize=64)
def clock_discrete(dt: float, beta: float, q_bias: float, q_drift: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition Phi (2,2) and process covariance Q (2,2) of the receiver clock over dt s (paper eq. 2).

    State [bias, drift]; d(bias)/dt = drift + w_u, d(drift)/dt = -beta drift + w_ru with white-noise
    densities q_bias, q_drift (units of the state squared per second). Van Loan's exact discretisation."""
    f = np.array([[0.0, 1.0], [0.0, -beta]])
    qc = np.diag([q_bias, q_drift])
    m = np.zeros((4, 4))
    m[:2, :2] = -f
    m[:2, 2:] = qc
    m[2:, 2:] = f.T
    em = expm(m * dt)
    phi = em[2:, 2:].T
    q = phi @ em[:2, 2:]
    return phi, 0.5 * (q + q.T)


def clock_factor(
    k_i: int, k_j: int, dt: float, beta: float, q_bias_m2_s: float, q_drift_m2_s3: float
) -> gtsam.LinearContainerFactor:
    """Receiver clock transition (eq. 2) between keyframes k_i and k_j on the (c, d) keys, in seconds.

    Residual Q^-1/2 ([c_j, d_j] - Phi [c_i, d_i]) with Phi, Q from ``clock_discrete``; the densities are
    given in metres (m^2/s, m^2/s^3) and converted by c^2. Exact (linear)."""
    phi, q = clock_discrete(float(dt), float(beta), q_bias_m2_s / C_LIGHT**2, q_drift_m2_s3 / C_LIGHT**2)
    w = np.linalg.inv(np.linalg.cholesky(q + 1e-40 * np.eye(2)))
    terms = [
        (C(k_j), w @ np.array([[1.0], [0.0]])),
        (D(k_j), w @ np.array([[0.0], [1.0]])),
        (C(k_i), w @ -phi[:, :1]),
        (D(k_i), w @ -phi[:, 1:]),
    ]
    cond = gtsam.GaussianConditional(terms, 1, np.zeros(2), gtsam.noiseModel.Unit.Create(2))
    lin = gtsam.Values()
    for key in (C(k_i), D(k_i), C(k_j), D(k_j)):
        lin.insert(key, c=0.0)
    return _linear(gtsam.JacobianFactor(cond), lin)


def process_factor(
    k_i: int,
    k_j: int,
    dt: float,
    bias_markov: tuple[float, float, float, float],
    clock: tuple[float, float, float] | None,
    zero_linpoint: gtsam.Values,
) -> gtsam.LinearContainerFactor:
    """Bias Markov (6 rows) and receiver clock (2 rows) transitions k_i -> k_j in one linear factor.

    The same relations as ``bias_markov_factor`` and ``clock_factor`` (block-diagonal noise), stacked so
    the graph holds one process factor per interval. ``bias_markov`` = (gyro_sigma, gyro_tau, accel_sigma,
    accel_tau), ``clock`` = (beta, q_bias m^2/s, q_drift m^2/s^3), or None for a graph without receiver
    clock (bias rows only); ``zero_linpoint`` a Values holding zero biases and clocks for at least these
    keys (the factor is linear about zero; only its keys are copied)."""
    gyro_sigma, gyro_tau, accel_sigma, accel_tau = bias_markov
    phi_a, var_a = bias_markov_discrete(dt, accel_sigma, accel_tau)
    phi_g, var_g = bias_markov_discrete(dt, gyro_sigma, gyro_tau)
    w_b = np.diag(1.0 / np.sqrt([var_a] * 3 + [var_g] * 3))
    phi_b = np.diag([phi_a] * 3 + [phi_g] * 3)
    if clock is None:
        cond = gtsam.GaussianConditional([(B(k_j), w_b), (B(k_i), -w_b @ phi_b)], 1, np.zeros(6),
                                         gtsam.noiseModel.Unit.Create(6))
        return _linear(gtsam.JacobianFactor(cond), zero_linpoint)
    beta, q_bias, q_drift = clock
    phi_c, q_c = clock_discrete(float(dt), float(beta), q_bias / C_LIGHT**2, q_drift / C_LIGHT**2)
    w_c = np.linalg.inv(np.linalg.cholesky(q_c + 1e-40 * np.eye(2)))

    def rows(block_b=None, block_c=None):
        out = np.zeros((8, 6 if block_b is not None else 1))
        if block_b is not None:
            out[:6] = block_b
        else:
            out[6:] = block_c
        return out

    terms = [
        (B(k_j), rows(block_b=w_b)),
        (B(k_i), rows(block_b=-w_b @ phi_b)),
        (C(k_j), rows(block_c=w_c @ np.array([[1.0], [0.0]]))),
        (D(k_j), rows(block_c=w_c @ np.array([[0.0], [1.0]]))),
        (C(k_i), rows(block_c=w_c @ -phi_c[:, :1])),
        (D(k_i), rows(block_c=w_c @ -phi_c[:, 1:])),
    ]
    cond = gtsam.GaussianConditional(terms, 1, np.zeros(8), gtsam.noiseModel.Unit.Create(8))
    return _linear(gtsam.JacobianFactor(cond), zero_linpoint)


def zero_linpoint(n_key: int) -> gtsam.Values:
    """Values with zero biases, clock biases and drifts for keyframes 0..n_key-1 (process factors)."""
    values = gtsam.Values()
    zero = gtsam.imuBias.ConstantBias()
    for k in range(n_key):
        values.insert(B(k), constant_bias=zero)
        values.insert(C(k), c=0.0)
        values.insert(D(k), c=0.0)
    return values


def pseudorange_factor(
    k: int,
    pseudorange_m: float,
    sat_pos_ecef_tx: np.ndarray,
    sat_clock_m: float,
    rot_itrf_to_j2000_rx: np.ndarray,
    lever_arm_b: np.ndarray,
    noise: gtsam.noiseModel.Base,
) -> gtsam.PseudorangeFactorArm:
    """Pseudorange at keyframe k in J2000 with GTSAM's ``PseudorangeFactorArm`` (C++).

    rho = |r_sat,ITRF(t_tx) - R_ITRF<-J2000(t_rx) (r + R_ib l)| + Sagnac + c (dt_rx - dt_sat): the pose is
    mapped into ITRF at the receive time (``ecef_T_nav``), the satellite is at its ITRF position at
    transmit time, and the factor's first-order Sagnac term is then exactly the Earth rotation during the
    light time, so the range equals the inertial |r_sat,J2000(t_tx) - r_rx,J2000(t_rx)| (checked against
    ``fgnav.gnss.geometry.predict_pseudorange`` in the tests: < 1e-3 m). Satellite clock in metres here."""
    return gtsam.PseudorangeFactorArm(
        X(k),
        C(k),
        float(pseudorange_m),
        np.asarray(sat_pos_ecef_tx, dtype=float),
        np.asarray(lever_arm_b, dtype=float),
        earth_rotation_pose(rot_itrf_to_j2000_rx),
        float(sat_clock_m) / C_LIGHT,
        noise,
    )


def earth_rotation_pose(rot_itrf_to_j2000: np.ndarray) -> gtsam.Pose3:
    """``ecef_T_nav`` of ``PseudorangeFactorArm`` at a receive time: the rotation J2000 -> ITRF (the transpose
    of ``rot_itrf_to_j2000``), no translation."""
    return gtsam.Pose3(gtsam.Rot3(np.asarray(rot_itrf_to_j2000).T), np.zeros(3))


def pseudorange_rate_factor(
    k: int,
    residual_mps: float,
    d_rate_d_v: np.ndarray,
    v_lin: np.ndarray,
    drift_lin_s_s: float,
    sigma_mps: float,
) -> gtsam.LinearContainerFactor:
    """Pseudorange rate at keyframe k, linearised in velocity and clock drift (inertial model).

    rate(v, d) = rate(v0, d0) + H_v (v - v0) + c (d - d0), with ``residual_mps`` = measured - rate(v0, d0)
    from ``fgnav.gnss.geometry.predict_pseudorange`` and H_v = d rate / d v (1,3) at the current estimate.
    The rate is exactly linear in v and d for a fixed line of sight; the line of sight (position) is
    refreshed with the estimate (outer iterations). GTSAM's DopplerFactorArm lacks -Omega x r for an
    inertial velocity and is not used."""
    a_v = np.asarray(d_rate_d_v, dtype=float).reshape(1, 3) / sigma_mps
    a_d = np.array([[C_LIGHT / sigma_mps]])
    jf = gtsam.JacobianFactor(V(k), a_v, D(k), a_d, np.array([residual_mps / sigma_mps]),
                              gtsam.noiseModel.Unit.Create(1))
    lin = gtsam.Values()
    lin.insert(V(k), vector=np.asarray(v_lin, dtype=float))
    lin.insert(D(k), c=float(drift_lin_s_s))
    return _linear(jf, lin)


def pseudorange_rate_factors(
    k: int,
    residual_mps: np.ndarray,
    d_rate_d_v: np.ndarray,
    sigma_mps: float,
    linpoint: gtsam.Values,
) -> gtsam.LinearContainerFactor:
    """All pseudorange rates of keyframe k in one linear factor on (v_k, d_k) (rows as in
    ``pseudorange_rate_factor``); ``linpoint`` holds the (v, d) the residuals were computed at."""
    n = len(residual_mps)
    a_v = np.asarray(d_rate_d_v, dtype=float).reshape(n, 3) / sigma_mps
    a_d = np.full((n, 1), C_LIGHT / sigma_mps)
    jf = gtsam.JacobianFactor(V(k), a_v, D(k), a_d, np.asarray(residual_mps, dtype=float) / sigma_mps,
                              gtsam.noiseModel.Unit.Create(n))
    return _linear(jf, linpoint)


def star_tracker_factor(k: int, rot_ib_meas: np.ndarray, noise: gtsam.noiseModel.Base) -> gtsam.PoseRotationPrior3D:
    """Star-tracker attitude at keyframe k: ``PoseRotationPrior3D``, residual Logmap(R_meas^T R_ib) (body
    frame), with the full body-frame covariance of ``fgnav.sensors.startracker.star_tracker_covariance_body``."""
    return gtsam.PoseRotationPrior3D(X(k), gtsam.Rot3(np.asarray(rot_ib_meas, dtype=float)), noise)


def gtsam_star_factor(key: int, u_eci: np.ndarray, b_meas: np.ndarray, sigma: float,
                      model: gtsam.noiseModel.Base | None = None) -> gtsam.AttitudeFactorPose3:
    """A ``gtsam.AttitudeFactorPose3`` for one star: reference nRef = u_eci (J2000), bMeasured = b_meas.

    GTSAM's error is nRef.error(R b_meas) (2-dof, Unit3 tangent basis of nRef), isotropic noise sigma (rad).
    Its error equals ``fgnav.attitude_determination.star_vector_residual`` up to a rotation within the
    tangent plane and second-order terms, so the chi-square of one star is the same in both models.
    ``model``: a noise model to use instead of the isotropic one (e.g. that one under a robust loss).
    """
    if model is None:
        model = gtsam.noiseModel.Isotropic.Sigma(2, float(sigma))
    return gtsam.AttitudeFactorPose3(
        key, gtsam.Unit3(np.asarray(u_eci, dtype=float)), model, gtsam.Unit3(np.asarray(b_meas, dtype=float))
    )
