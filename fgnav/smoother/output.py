"""Smoother results as estimate records: covariance blocks from the pose/velocity marginals, their health,
and the :class:`fgnav.estimate.Estimate` of a state."""

from __future__ import annotations

import numpy as np

from fgnav.attitude import rotmat_to_quat
from fgnav.estimate import Estimate
from fgnav.smoother.factors import C_LIGHT
from fgnav.smoother.graph import Problem
from fgnav.smoother.state import State

__all__ = ["CovarianceBlocks", "covariance_blocks", "covariance_health", "make_estimate", "star_attrs"]


class CovarianceBlocks:
    """Position (J2000, m^2), velocity (J2000, (m/s)^2) and body-frame attitude (rad^2) covariances (N,3,3)
    of N keyframes, and their 1-sigma per axis."""

    def __init__(self, cov_r: np.ndarray, cov_v: np.ndarray, cov_att: np.ndarray) -> None:
        self.cov_r, self.cov_v, self.cov_att = cov_r, cov_v, cov_att

    @classmethod
    def unknown(cls, n: int) -> CovarianceBlocks:
        nan = np.full((n, 3, 3), np.nan)
        return cls(nan, nan.copy(), nan.copy())

    def sigmas(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """1-sigma (N,3) of position, velocity and attitude: the square roots of the diagonals."""
        return tuple(np.sqrt(np.clip(np.einsum("nii->ni", c), 0, None)) for c in (self.cov_r, self.cov_v, self.cov_att))


def covariance_blocks(rot: np.ndarray, cov_pose: np.ndarray, cov_vel: np.ndarray) -> CovarianceBlocks:
    """Blocks from GTSAM marginals: Pose3 tangent [rot, trans] in the body frame (K,6,6), velocity (K,3,3) in
    J2000. The position block is rotated to J2000, P_r = R_ib P_trans R_ib^T; the attitude block stays in
    the body frame (R_true = R_est Exp(dtheta))."""
    cov_r = np.einsum("nij,njk,nlk->nil", rot, cov_pose[:, 3:, 3:], rot)
    return CovarianceBlocks(cov_r, np.asarray(cov_vel), np.array(cov_pose[:, :3, :3]))


def covariance_health(cov_pose: np.ndarray) -> dict[str, np.ndarray]:
    """Per-epoch minimum eigenvalue, asymmetry and condition number of the pose marginal."""
    sym = 0.5 * (cov_pose + np.swapaxes(cov_pose, 1, 2))
    eig = np.linalg.eigvalsh(sym)
    asym = np.max(np.abs(cov_pose - sym), axis=(1, 2)) / np.maximum(np.max(np.abs(sym), axis=(1, 2)), 1e-300)
    return {"cov_min_eig": eig[:, 0], "cov_asymmetry": asym,
            "cov_condition": eig[:, -1] / np.where(eig[:, 0] > 0, eig[:, 0], np.nan)}


def star_attrs(problem: Problem) -> dict:
    """Which star model ran and, for star directions, the counts of used and screened-out stars."""
    if problem.star_vectors is not None:
        return {"star_coupling": "star_vectors", "n_star_vector_used": int(problem.star_vectors.used.sum()),
                "n_star_vector_rejected": int(problem.star_vectors.gated.sum())}
    if problem.star is not None:
        return {"star_coupling": "quaternion_cov" if problem.star.per_frame_cov else "quaternion"}
    return {"star_coupling": "none"}


def make_estimate(problem: Problem, state: State, method: str, cov: CovarianceBlocks | None = None,
                  wall_time_s: float = float("nan"), attrs: dict | None = None, monitor: dict | None = None,
                  ks=None) -> Estimate:
    """Estimate of keyframes ``ks`` (default all) of ``state``; without a receiver clock (no GNSS) the clock
    columns are NaN. The clock includes the detected receiver clock jumps that the pseudoranges had taken out
    (``Problem.clock_jumps``, also in the attributes ``clock_jump_t`` s and ``clock_jump_m``). The attributes
    carry the gravity-error sigma and tau the graph used (``gravity_error_sigma``, ``gravity_error_tau_s``)."""
    ks = np.arange(len(problem.t_key)) if ks is None else np.asarray(ks)
    attrs = {"gravity_error_sigma": float(problem.options.gravity_error_sigma),
             "gravity_error_tau_s": float(problem.options.gravity_error_tau_s), **(attrs or {})}
    if problem.clock_jumps is not None:
        attrs["clock_jump_t"] = np.asarray(problem.clock_jumps.t, dtype=float)
        attrs["clock_jump_m"] = np.asarray(problem.clock_jumps.size_m, dtype=float)
    n = len(ks)
    cov = CovarianceBlocks.unknown(n) if cov is None else cov
    sig_r, sig_v, sig_att = cov.sigmas()
    p = state.path
    nan = np.full(n, np.nan)
    return Estimate(
        method=method,
        epoch_gps_s=int(problem.runlog.epoch_gps_s),
        t=problem.t_key[ks],
        r_eci=p.r[ks],
        v_eci=p.v[ks],
        q_ib=rotmat_to_quat(p.rot[ks]),
        gyro_bias=p.gyro_bias[ks],
        accel_bias=p.accel_bias[ks],
        clock_bias=state.clock_bias_s[ks] * C_LIGHT + problem.clock_jump_offset_m(problem.t_key[ks])
        if state.has_clock else nan,
        clock_drift=state.clock_drift[ks] * C_LIGHT if state.has_clock else nan,
        sigma_r=sig_r,
        sigma_v=sig_v,
        sigma_att=sig_att,
        run_log=str(problem.runlog.path or ""),
        wall_time_s=wall_time_s,
        attrs=dict(attrs or {}),
        monitor=monitor,
        cov_r=cov.cov_r,
        cov_v=cov.cov_v,
        cov_att=cov.cov_att,
    )
