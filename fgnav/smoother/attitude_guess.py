"""The batch guess's attitude and gyro bias: a linear smoother of the gyro chain and the star tracker.

The batch solve's first LM step is linear but for one coupling: a pose steps in its tangent space, so a rotation
step taken with a translation or velocity step lands off the linear prediction by their product, and the IMU
factors, whose position sigma over one interval is micrometres, see it. Measured on the 6000 s paper runs from a
guess whose attitude is 4e-5 rad (median) off the solution: the cost after the first step misses the linear
model's by 8e-5 (continuous) to 6e-3 (outage) of itself, where each of position, velocity, attitude or bias off
alone leaves 2e-11; the misfit falls as the square of the attitude error. So LM needs a second step, and a third
to confirm it. A guess whose attitude is the solution's to a few per cent of that leaves the first step's model
good to 1e-6, and the QR step that the marginals need confirms it (:mod:`fgnav.smoother.lm_qr`).

The attitude hardly depends on the translation (the specific force of a coasting spacecraft is micro-g, the
antenna lever arm a metre), so it is solved alone, with the batch's own models, as a linear least-squares
problem about a reference attitude R_h (the free strapdown run, then the previous pass). Inertial-frame offsets
e_k with R_k = Exp(e_k) R_h,k and gyro bias offsets db_k = b_k - b^ from the free run's bias b^:

- gyro chain: R_k+1 = R_k dR_k Exp(-h db_k) with dR_k = R_free,k^T R_free,k+1 the free run's relative
  rotation, so e_k+1 = e_k + d_k - h R_h,k+1 db_k + n, Exp(d_k) = R_h,k dR_k R_h,k+1^T, n ~ N(0, q_g h I)
  (``ImuNoise.gyro_psd``, the IMU factors' rotation noise);
- gyro bias: first-order Markov (``factors.bias_markov_discrete``), b_k+1 - phi b_k ~ N(0, var);
- star tracker: e_k = Log(R_star R_h,k^T) + R_star n, n ~ N(0, cov_body) (the star factors' body-frame noise);
- priors at keyframe 0 from /initial (``Problem.initial_sigmas``).

The sparse normal equations are solved directly (columns scaled to unit norm); two passes, the second about the
first's attitudes, leave the linearisation error of the first (|e|^2 ~ 2e-6 rad after the 600 s outage at the
start of the outage run) below 1e-9 rad.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from fgnav.attitude import quat_to_rotmat, rotmat_from_rotvec, rotmat_to_rotvec
from fgnav.smoother.factors import bias_markov_discrete
from fgnav.smoother.state import State

__all__ = ["smooth_attitude", "PASSES"]

PASSES = 2  # Gauss-Newton passes of the linear attitude smoother (the second about the first's attitudes)


def _whitening(cov: np.ndarray) -> np.ndarray:
    """W (n,3,3) with W^T W = cov^-1 for covariances (n,3,3): the inverse of each Cholesky factor."""
    return np.linalg.inv(np.linalg.cholesky(cov))


def smooth_attitude(problem, state: State) -> None:
    """Set ``state``'s attitudes and gyro biases, in place, to the smoothed gyro chain held to the used star
    attitudes (module docstring); ``state`` holds the free strapdown run and its bias. Without star attitudes the
    free run stands (the gyro chain and the priors alone would return it)."""
    star = problem.star
    if star is None or not star.used.any():
        return
    rows = np.flatnonzero(star.used)
    k_star = star.k[rows]
    rot_star = star.rot[rows]
    cov_body = star.cov_body[rows] if star.per_frame_cov else np.broadcast_to(star.cov_body, (len(rows), 3, 3))
    ini = problem.runlog.initial
    sig = problem.initial_sigmas()
    rot0 = quat_to_rotmat(np.asarray(ini.q_ib, dtype=float).reshape(-1, 4))[0]
    free = state.path.rot.copy()
    rel = np.einsum("kji,kjl->kil", free[:-1], free[1:])  # dR_k = R_free,k^T R_free,k+1
    b_hat = state.path.gyro_bias.copy()
    h = np.diff(problem.t_key)
    phi, var_b = np.vectorize(lambda dt: bias_markov_discrete(float(dt), problem.gyro_bias_sigma,
                                                              problem.gyro_bias_tau))(h)
    # whitenings that do not depend on the reference: star (inertial frame), priors, chain and bias steps
    w_star = _whitening(np.einsum("nij,njk,nlk->nil", rot_star, cov_body, rot_star))
    w_att0 = _whitening((rot0 @ np.diag(sig["att"] ** 2) @ rot0.T)[None])[0]
    w_chain = 1.0 / np.sqrt(problem.noise.gyro_psd * h)
    w_bias = 1.0 / np.sqrt(var_b)
    ref = free
    n_key = len(ref)
    for _ in range(PASSES):
        d = rotmat_to_rotvec(np.einsum("kij,kjl,kml->kim", ref[:-1], rel, ref[1:]))
        z_star = rotmat_to_rotvec(np.einsum("nij,nkj->nik", rot_star, ref[k_star]))
        z_0 = rotmat_to_rotvec(rot0 @ ref[0].T)
        x = _solve(n_key, ref, h, d, w_chain, phi, w_bias, b_hat, k_star, z_star, w_star, z_0, w_att0,
                   np.ravel(ini.gyro_bias) - b_hat[0], sig["gyro_bias"])
        e, db = x[:, :3], x[:, 3:]
        ref = np.einsum("kij,kjl->kil", rotmat_from_rotvec(e), ref)
    # the last pass's offsets are about the attitudes before it: the bias offsets are about b^ throughout
    state.path.rot[:] = ref
    state.path.gyro_bias[:] = b_hat + db


def _solve(n_key, ref, h, d, w_chain, phi, w_bias, b_hat, k_star, z_star, w_star, z_0, w_att0, db0, s_bg):
    """The whitened linear least squares of :func:`smooth_attitude` in the unknowns [e_k, db_k] (K,6)."""
    entries: list = []  # (first row, column of each row triple (n,), values (n,3,3))
    rhs: list = []
    first = 0

    def rows(n: int, terms: list, b: np.ndarray) -> None:
        nonlocal first
        entries.extend((first, cols, vals) for cols, vals in terms)
        rhs.append(np.asarray(b, dtype=float).reshape(-1))
        first += 3 * n

    eye = np.broadcast_to(np.eye(3), (n_key - 1, 3, 3))
    e_col = 6 * np.arange(n_key)
    b_col = e_col + 3
    wc = w_chain[:, None, None]
    # gyro chain: w (e_k+1 - e_k + h R_h,k+1 db_k) = w d_k
    rows(n_key - 1, [(e_col[1:], wc * eye), (e_col[:-1], -wc * eye), (b_col[:-1], (wc * h[:, None, None]) * ref[1:])],
         w_chain[:, None] * d)
    # gyro bias Markov: w (db_k+1 - phi db_k) = -w (1 - phi) b^
    wb = w_bias[:, None, None]
    rows(n_key - 1, [(b_col[1:], wb * eye), (b_col[:-1], -(wb * phi[:, None, None]) * eye)],
         -(w_bias * (1.0 - phi))[:, None] * b_hat[:-1])
    # star attitudes: W e_k = W z
    rows(len(k_star), [(e_col[k_star], w_star)], np.einsum("nij,nj->ni", w_star, z_star))
    # priors at keyframe 0
    rows(1, [(e_col[:1], w_att0[None])], w_att0 @ z_0)
    rows(1, [(b_col[:1], np.diag(1.0 / s_bg)[None])], db0 / s_bg)
    r_idx, c_idx, vals = [], [], []
    three = np.arange(3)
    for row0, cols, v in entries:
        n = len(cols)
        row_of = (row0 + 3 * np.arange(n))[:, None, None] + three[None, :, None]
        r_idx.append(np.broadcast_to(row_of, (n, 3, 3)).ravel())
        c_idx.append(np.broadcast_to(np.asarray(cols)[:, None, None] + three[None, None, :], (n, 3, 3)).ravel())
        vals.append(np.asarray(v).ravel())
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(r_idx), np.concatenate(c_idx))), shape=(first, 6 * n_key))
    b = np.concatenate(rhs)
    scale = 1.0 / np.sqrt(np.asarray(a.multiply(a).sum(axis=0)).ravel())
    a_s = a @ sp.diags(scale)
    x = spsolve((a_s.T @ a_s).tocsc(), a_s.T @ b) * scale
    return x.reshape(n_key, 6)
