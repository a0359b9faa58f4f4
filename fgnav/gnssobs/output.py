"""Estimates of free-fall (orbit-only) estimators in the common estimate layout.

An orbit estimator has no attitude, gyro or accelerometer states: ``q_ib`` is the log's nominal attitude
model along the estimated orbit, the attitude sigmas and blocks are NaN (not estimated), the biases zero.
The monitor holds one row per code measurement (``meas_kind`` PSEUDORANGE: the ionosphere-free code) with
its elevation, then, when the carrier phase was used, one row per phase measurement (CARRIER_PHASE, the
ionosphere-free phase) with its arc (``meas_arc``); ``n_gnss_used`` / ``n_gnss_rejected`` count code rows.
The arcs' ambiguities go into the attributes (:func:`ambiguity_attrs`).
"""

from __future__ import annotations

import numpy as np

from fgnav.attitude import orbit_frame_attitude, rotmat_to_quat
from fgnav.estimate import Estimate, MeasKind, MeasStatus
from fgnav.gnssobs.phase import PreparedPhase
from fgnav.gnssobs.prepared import PreparedCode


def unused_rows(n: int, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per-row monitor arrays of n measurement rows before an estimator has seen them: ``status`` UNUSED and
    each of ``fields`` NaN."""
    out = {name: np.full(n, np.nan) for name in fields}
    out["status"] = np.full(n, int(MeasStatus.UNUSED), np.int8)
    return out


def ambiguity_attrs(phase: PreparedPhase, value_m: np.ndarray, sigma_m: np.ndarray) -> dict:
    """Attributes of the arcs: PRN, first and last phase time, the estimated ambiguity and its marginal sigma
    (m; NaN for an arc the estimator did not reach), and the breaks the slip detector found, by reason
    (``arc_breaks_lli``, ``_gap``, ``_gf``, ``_mw``)."""
    return {"arc_prn": phase.arc_prn.tolist(), "arc_t_start": phase.arc_t[:, 0].tolist(),
            "arc_t_end": phase.arc_t[:, 1].tolist(), "ambiguity_m": np.asarray(value_m, float).tolist(),
            "ambiguity_sigma_m": np.asarray(sigma_m, float).tolist(),
            **{f"arc_breaks_{k}": int(v) for k, v in phase.segmentation.counts().items()}}


def orbit_estimate(method: str, epoch_gps_s: int, prepared: PreparedCode, t: np.ndarray, r: np.ndarray,
                   v: np.ndarray, cov_rv: np.ndarray, clock: np.ndarray, clock_drift: np.ndarray,
                   rows: dict[str, np.ndarray], attrs: dict | None = None, phase: PreparedPhase | None = None,
                   phase_rows: dict[str, np.ndarray] | None = None) -> Estimate:
    """Estimate of ``method`` from states (N) and their [r, v] covariances (N,6,6).

    ``rows``: per code row of ``prepared`` (M) ``status`` (MeasStatus), ``residual`` (m), ``weight`` and
    optionally ``nis``; ``phase_rows`` the same per row of ``phase``."""
    n = len(t)
    finite = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(v), axis=1)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    if finite.any():
        q[finite] = rotmat_to_quat(orbit_frame_attitude(prepared.attitude_model, r[finite], v[finite]))
    nan3 = np.full((n, 3), np.nan)
    cov_r, cov_v = cov_rv[:, :3, :3], cov_rv[:, 3:, 3:]
    sig = lambda c: np.sqrt(np.einsum("nii->ni", c))  # noqa: E731
    status = rows["status"]
    used_epoch = np.bincount(prepared.epoch, status == MeasStatus.USED, len(prepared.epochs))
    rejected_epoch = np.bincount(prepared.epoch, (status == MeasStatus.GATED) | (status == MeasStatus.DOWNWEIGHTED),
                                 len(prepared.epochs))
    index = np.searchsorted(prepared.epochs, t)
    index = np.clip(index, 0, len(prepared.epochs) - 1)
    on_epoch = prepared.epochs[index] == t
    monitor = {
        "t": t,
        "n_gnss_used": np.where(on_epoch, used_epoch[index], 0).astype(np.int64),
        "n_gnss_rejected": np.where(on_epoch, rejected_epoch[index], 0).astype(np.int64),
        "star_used": np.zeros(n, np.int8),
        "meas_t": prepared.t,
        "meas_prn": prepared.prn,
        "meas_kind": np.full(len(prepared), int(MeasKind.PSEUDORANGE), np.int8),
        "meas_status": status.astype(np.int8),
        "meas_nis": rows.get("nis", np.full(len(prepared), np.nan)),
        "meas_residual": rows["residual"],
        "meas_weight": rows["weight"],
        "meas_elevation": prepared.elevation,
        "meas_arc": np.full(len(prepared), -1, np.int64),
    }
    if phase is not None:
        k = len(phase)
        extra = {"meas_t": phase.t, "meas_prn": phase.prn,
                 "meas_kind": np.full(k, int(MeasKind.CARRIER_PHASE), np.int8),
                 "meas_status": phase_rows["status"].astype(np.int8),
                 "meas_nis": phase_rows.get("nis", np.full(k, np.nan)), "meas_residual": phase_rows["residual"],
                 "meas_weight": phase_rows["weight"], "meas_elevation": phase.elevation, "meas_arc": phase.arc}
        for name, value in extra.items():
            monitor[name] = np.concatenate([monitor[name], np.asarray(value).astype(monitor[name].dtype)])
    return Estimate(
        method=method, epoch_gps_s=int(epoch_gps_s), t=t, r_eci=r, v_eci=v, q_ib=q,
        gyro_bias=np.zeros((n, 3)), accel_bias=np.zeros((n, 3)), clock_bias=clock, clock_drift=clock_drift,
        sigma_r=sig(cov_r), sigma_v=sig(cov_v), sigma_att=nan3, cov_r=cov_r, cov_v=cov_v,
        cov_att=np.full((n, 3, 3), np.nan), attrs=dict(attrs or {}), monitor=monitor)
