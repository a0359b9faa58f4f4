"""The linearised factors of the free-fall smoothers (batch, iSAM2, fixed lag), built in numpy for many epochs
at once and handed to GTSAM as native ``JacobianFactor``s.

Variables at observation epoch j: S_j = [r, v, a] (J2000 position and velocity; empirical acceleration in
the RTN axes of the interval's start state, in units of :data:`ACCEL_UNIT` so that every variable is of order
one) and B_j the receiver clock (m). In delta form about a linearisation point (S°, B°):

- dynamics between S_j and S_j+1: e = [X_j+1 - f(X_j, A_j); A_j+1 - m A_j] ~ N(0, Q_j), whitened by
  W = chol(Q)^-1: W (-J dS_j + dS_j+1) = -W e(S°), J = [[Phi, Gam u], [0, m I]];
- code row i at epoch j: (y_i - |s_i - r_j - R_ib l_b| - B_j) / sigma_i, Jacobian [-u_i^T, 0, 0] on S_j and 1
  on B_j, with sigma_i the elevation model times the correlated-code inflation, divided by sqrt(w_i) for a
  Huber weight w_i; rows beyond ``code_gate_sigma`` or screened by the single-point solution left out.
"""

from __future__ import annotations

import gtsam
import numpy as np

from fgnav.estimate import REJECT_WEIGHT, MeasStatus
from fgnav.gnssobs.dynamics import interval_noise
from fgnav.gnssobs.options import OrbitOptions, PhaseOptions
from fgnav.gnssobs.phase import PreparedPhase, antenna_at_phase
from fgnav.gnssobs.prepared import PreparedCode
from fgnav.orbitdet.propagate import propagate_intervals

#: Unit of the empirical-acceleration variables (m/s^2).
ACCEL_UNIT = 1.0e-8
_SCALE = np.r_[np.ones(6), np.full(3, 1.0 / ACCEL_UNIT)]


#: Key of the constant receiver antenna offset correction (body frame, m), when it is estimated.
OFFSET_KEY = gtsam.symbol("l", 0)


def state_key(j: int) -> int:
    """Key of S_j."""
    return gtsam.symbol("s", j)


def clock_key(j: int) -> int:
    """Key of B_j."""
    return gtsam.symbol("b", j)


def ambiguity_key(a: int) -> int:
    """Key of the ambiguity N_a of phase arc a (m)."""
    return gtsam.symbol("n", a)


def dynamics_rows(model, orbit: OrbitOptions, t0: np.ndarray, dt: np.ndarray, start: np.ndarray,
                  end: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Whitened dynamics rows of K intervals from t0 (K,) over dt (K,), linearised at the start and end states
    (K,9) each (``end`` None: at the propagated starts, b = 0): (A_prev (K,9,9), A_next (K,9,9), b (K,9),
    the propagated starts f (K,9))."""
    x1, phi, gam = propagate_intervals(model, t0, dt, start[:, :6], start[:, 6:] * ACCEL_UNIT)
    decay, Q = interval_noise(orbit, start[:, :6], dt)
    Q = Q * _SCALE[None, :, None] * _SCALE[None, None, :]
    whiten = np.linalg.inv(np.linalg.cholesky(Q))
    jac = np.zeros((len(dt), 9, 9))
    jac[:, :6, :6] = phi
    jac[:, :6, 6:] = gam * ACCEL_UNIT
    jac[:, np.arange(6, 9), np.arange(6, 9)] = decay
    f = np.hstack([x1, decay * start[:, 6:]])
    e = np.zeros_like(f) if end is None else end - f
    return -(whiten @ jac), whiten, -np.einsum("kij,kj->ki", whiten, e), f


def dynamics_factor(j: int, a_prev: np.ndarray, a_next: np.ndarray, b: np.ndarray) -> gtsam.JacobianFactor:
    """The dynamics factor between S_j and S_j+1 from its whitened rows."""
    return gtsam.JacobianFactor(state_key(j), a_prev, state_key(j + 1), a_next, b, gtsam.noiseModel.Unit.Create(9))


def code_residuals(p: PreparedCode, rows: np.ndarray, S_rows: np.ndarray, B_rows: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Residuals y - h (M,) and unit lines of sight (M,3) of code ``rows`` at states S_rows (M,9), clocks B_rows."""
    r, v = S_rows[:, :3], S_rows[:, 3:6]
    d = p.sat_pos[rows] - (r + p.antenna_offset_eci(r, v))
    rng = np.linalg.norm(d, axis=1)
    return p.y[rows] - rng - B_rows, d / rng[:, None]


def robust_weights(gate_sigma: float, huber_k: float, z: np.ndarray, screened: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Huber weights (threshold ``huber_k``) and statuses of standardised residuals ``z`` (NaN: unusable); rows
    beyond ``gate_sigma`` or ``screened`` get weight 0 (GATED)."""
    finite = np.isfinite(z)
    z = np.where(finite, np.abs(z), np.inf)
    gated = screened | (z > gate_sigma)
    weight = np.where(gated | ~finite, 0.0, np.where(z <= huber_k, 1.0, huber_k / np.maximum(z, 1e-12)))
    status = np.where(gated, int(MeasStatus.GATED),
                      np.where(weight < REJECT_WEIGHT, int(MeasStatus.DOWNWEIGHTED), int(MeasStatus.USED)))
    return weight, np.where(finite, status, int(MeasStatus.UNUSED))


def code_weights(orbit: OrbitOptions, z: np.ndarray, screened: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`robust_weights` of code rows with ``[orbit] code_gate_sigma`` and ``code_huber_k``."""
    return robust_weights(orbit.code_gate_sigma, orbit.code_huber_k, z, screened)


def phase_weights(phase: PhaseOptions, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`robust_weights` of phase rows with ``[phase] gate_sigma`` and ``huber_k`` (an undetected slip
    leaves a step in an arc's residuals: its rows are down-weighted or gated instead of bending the orbit)."""
    return robust_weights(phase.gate_sigma, phase.huber_k, z, np.zeros(z.shape, bool))


def code_factor(j: int, u: np.ndarray, sqrt_info: np.ndarray, res: np.ndarray,
                offset_rows: np.ndarray | None = None) -> gtsam.JacobianFactor:
    """One epoch's code rows on S_j and B_j (``sqrt_info`` = sqrt(w) / sigma per row), and on the antenna offset
    correction with ``offset_rows`` (M,3) = d h / d l_b = -u^T R_ib."""
    w = sqrt_info[:, None]
    a_s = np.zeros((len(u), 9))
    a_s[:, :3] = -u
    model = gtsam.noiseModel.Unit.Create(len(u))
    if offset_rows is None:
        return gtsam.JacobianFactor(state_key(j), w * a_s, clock_key(j), w, sqrt_info * res, model)
    return gtsam.JacobianFactor(state_key(j), w * a_s, clock_key(j), w, OFFSET_KEY, w * offset_rows,
                                sqrt_info * res, model)


def phase_residuals(code: PreparedCode, ph: PreparedPhase, rows: np.ndarray, S_rows: np.ndarray,
                    B_rows: np.ndarray, N_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals y - h (K,) and unit lines of sight (K,3) of phase ``rows`` at their epochs' states S_rows
    (K,9), clocks B_rows and ambiguities N_rows (h = |s - r - v dt - R_ib l_b| + b + N)."""
    r, v = S_rows[:, :3], S_rows[:, 3:6]
    d = ph.sat_pos[rows] - antenna_at_phase(code, ph.dt_state[rows], r, v)
    rng = np.linalg.norm(d, axis=1)
    return ph.y[rows] - rng - B_rows - N_rows, d / rng[:, None]


def phase_factors(graph, epoch: np.ndarray, arc: np.ndarray, u: np.ndarray, dt_state: np.ndarray,
                  sqrt_info: np.ndarray, res: np.ndarray) -> None:
    """One native factor per phase row on S_j, B_j and N_arc (``sqrt_info`` = sqrt(w) / sigma): Jacobian
    [-u^T, -u^T dt_state, 0] on S_j, 1 on B_j and N_arc."""
    a_s = np.zeros((len(u), 1, 9))
    a_s[:, 0, :3] = -u * sqrt_info[:, None]
    a_s[:, 0, 3:6] = -u * (dt_state * sqrt_info)[:, None]
    one = sqrt_info[:, None, None]
    b = (sqrt_info * res)[:, None]
    model = gtsam.noiseModel.Unit.Create(1)
    for i in range(len(u)):
        graph.add(gtsam.JacobianFactor(state_key(int(epoch[i])), a_s[i], clock_key(int(epoch[i])), one[i],
                                       ambiguity_key(int(arc[i])), one[i], b[i], model))


def ambiguity_prior(a: int, sigma: float, mean: float, at: float) -> gtsam.JacobianFactor:
    """The a-priori N_a ~ N(mean, sigma^2), linearised at ``at``."""
    return gtsam.JacobianFactor(ambiguity_key(a), np.array([[1.0 / sigma]]), np.array([(mean - at) / sigma]),
                                gtsam.noiseModel.Unit.Create(1))


def state_prior(orbit: OrbitOptions, mean: np.ndarray, at: np.ndarray) -> gtsam.JacobianFactor:
    """Prior on S_0: ``mean`` [r, v, a] with the initial sigmas (linearised at ``at``)."""
    s0 = np.r_[np.full(3, orbit.initial_sigma_r), np.full(3, orbit.initial_sigma_v),
               np.asarray(orbit.empirical_sigma) / ACCEL_UNIT]
    return gtsam.JacobianFactor(state_key(0), np.diag(1.0 / s0), (mean - at) / s0, gtsam.noiseModel.Unit.Create(9))


def clock_prior(j: int, sigma: float, at: float) -> gtsam.JacobianFactor:
    """A weak zero-mean prior on B_j (white clock), linearised at ``at``."""
    return gtsam.JacobianFactor(clock_key(j), np.array([[1.0 / sigma]]), np.array([-at / sigma]),
                                gtsam.noiseModel.Unit.Create(1))


def clock_walk(j: int, sigma: float, at_prev: float, at_next: float) -> gtsam.JacobianFactor:
    """Random-walk factor B_j+1 - B_j ~ N(0, sigma^2), linearised at (at_prev, at_next)."""
    return gtsam.JacobianFactor(clock_key(j), np.array([[-1.0 / sigma]]), clock_key(j + 1),
                                np.array([[1.0 / sigma]]), np.array([-(at_next - at_prev) / sigma]),
                                gtsam.noiseModel.Unit.Create(1))


def marginal_covariances(tree: gtsam.GaussianBayesTree, keys: list[int]) -> np.ndarray:
    """Marginal covariances of ``keys`` from a Bayes tree, each marginal eliminated by QR (the tree's own
    ``marginalCovariance`` eliminates by Cholesky, which the ~1e6 weight ratio of dynamics to code rows defeats
    on some logs): the marginal conditional's R gives Sigma = R^-1 R^-T."""
    out = []
    for key in keys:
        conditional = tree.marginalFactor(key, gtsam.EliminateQR)
        r = np.array(conditional.R())  # copy while the conditional lives: R() is a view into it
        r_inv = np.linalg.inv(r)
        out.append(r_inv @ r_inv.T)
    return np.array(out)
