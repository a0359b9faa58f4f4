"""The reference error-state EKF in J2000 (Lu, Yang, Zhou 2011, eqs. 3-16) and its RTS smoother.

``run_ekf(log_or_path)`` returns ``{"ekf": Estimate}``; ``run_ekf(log_or_path, rts=True)`` also the
Rauch-Tung-Striebel smoothed estimate ``"ekf-rts"`` from the same filter pass. Options as data:
:class:`EkfOptions`. Modules of :mod:`fgnav.baselines.ekf` (installed from the folder ``baselines/ekf``): the
filter object ``engine``; its measurement models ``measurements``; epochs ``schedule``; the loop ``filter``;
the robust GNSS and star updates ``robust_update`` with their fault detection and exclusion ``fde``; monitors
and live view ``observers``; error-state model ``model``; smoother ``rts``. ``run_ekf(..., EkfRobustOptions(),
method="ekf-robust")`` is the filter with RAIM/FDE, clock-jump handling and Huber weights on (``ekf-robust``,
``ekf-robust-rts``).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from fgnav import attitude as att
from fgnav.baselines.ekf.filter import EkfOptions, EkfRobustOptions, FilterHistory, run_filter, with_empirical_accel
from fgnav.baselines.ekf.model import (
    BA_IDX,
    BG_IDX,
    CB_IDX,
    CD_IDX,
    MISALIGNMENT_PAIRS,
    R_IDX,
    TH_IDX,
    V_IDX,
)
from fgnav.baselines.ekf.observers import (
    LiveView,
    OutputHealth,
    covariance_health,
    gathered_health,
    on_output_grid,
)
from fgnav.baselines.ekf.rts import rts_smooth
from fgnav.baselines.ekf.stream import needs_streaming, stream_filter
from fgnav.estimate import Estimate
from fgnav.runlog import RunLog, read_runlog

__all__ = ["EkfOptions", "EkfRobustOptions", "run_ekf"]


def _estimate(method: str, hist: FilterHistory, sel: np.ndarray, states: dict, P: np.ndarray,
              epoch_gps_s: int, path: str, wall: float, store_cov: bool, attrs: dict,
              monitor: dict) -> Estimate:
    sig = np.sqrt(np.clip(np.einsum("nii->ni", P), 0.0, None))
    return Estimate(
        method=method, epoch_gps_s=epoch_gps_s, t=hist.t[sel],
        r_eci=states["r"], v_eci=states["v"], q_ib=states["q"], gyro_bias=states["bg"],
        accel_bias=states["ba"], clock_bias=states["cb"], clock_drift=states["cd"],
        sigma_r=sig[:, R_IDX], sigma_v=sig[:, V_IDX], sigma_att=sig[:, TH_IDX],
        cov_r=P[:, R_IDX, R_IDX], cov_v=P[:, V_IDX, V_IDX], cov_att=P[:, TH_IDX, TH_IDX],
        cov=P if store_cov else None,
        state_order=hist.state_order if store_cov else None,
        run_log=path, wall_time_s=wall, attrs=attrs, monitor=monitor)


_ARCSEC_PER_RAD = 180.0 * 3600.0 / np.pi


def _calibration_attrs(hist: FilterHistory, e: int, dx: np.ndarray, P: np.ndarray) -> dict:
    """The gyro calibration at epoch ``e`` (the nominal K there moved by the error state ``dx``, covariance P):
    ``gyro_scale_ppm`` (3,), ``gyro_misalignment_arcsec`` (6, K_ij in ``gyro_misalignment_order``) and their
    sigmas; empty when the filter did not estimate it."""
    if hist.kg is None:
        return {}
    attrs = {}
    K = hist.kg[e]
    if hist.scale_idx is not None:
        i = hist.scale_idx
        attrs["gyro_scale_ppm"] = (np.diag(K) + dx[i]) * 1e6
        attrs["gyro_scale_sigma_ppm"] = np.sqrt(np.diag(P)[i]) * 1e6
    if hist.misalignment_idx is not None:
        i = hist.misalignment_idx
        rows, cols = np.array(MISALIGNMENT_PAIRS).T
        attrs["gyro_misalignment_arcsec"] = (K[rows, cols] + dx[i]) * _ARCSEC_PER_RAD
        attrs["gyro_misalignment_sigma_arcsec"] = np.sqrt(np.diag(P)[i]) * _ARCSEC_PER_RAD
        attrs["gyro_misalignment_order"] = "xy,xz,yx,yz,zx,zy"
    return attrs


def _output_monitor(hist: FilterHistory, sel: np.ndarray, health: tuple[np.ndarray, np.ndarray]
                    ) -> dict[str, np.ndarray]:
    """Monitor arrays at the output epochs ``sel``: per-epoch counts with those of the epochs between two
    outputs (measurements between integer seconds) folded into the next output, covariance health
    (:func:`covariance_health` of the output covariances), and every measurement row."""
    min_eig, cond = health
    mon = hist.monitor
    monitor = {"t": hist.t[sel], "n_gnss_used": mon["n_gnss_used"][sel],
               "n_gnss_rejected": mon["n_gnss_rejected"][sel], "star_used": mon["star_used"][sel],
               "cov_min_eig": min_eig, "cov_asymmetry": mon["cov_asymmetry"][sel], "cov_condition": cond}
    if len(sel) and len(sel) < len(hist.t):
        slot = np.searchsorted(sel, np.arange(len(hist.t)))
        ok = slot < len(sel)
        for name in ("n_gnss_used", "n_gnss_rejected", "star_used"):
            acc = np.zeros(len(sel), np.int64)
            np.add.at(acc, slot[ok], mon[name][ok])
            monitor[name] = acc.astype(mon[name].dtype)
    for name in ("meas_t", "meas_prn", "meas_kind", "meas_status", "meas_nis", "meas_residual", "meas_weight"):
        monitor[name] = mon[name]
    return monitor


class _SmoothedHealth:
    """:func:`covariance_health` of the RTS pass's output covariances, handed to the worker ``pool`` chunk by chunk
    as the backward pass makes them final (:func:`fgnav.baselines.ekf.rts.rts_corrections`' ``done``)."""

    def __init__(self, sel: np.ndarray, pool: ThreadPoolExecutor):
        self.sel = sel
        self.pool = pool
        self._final_from = None  # the first epoch of the final rows so far
        self._futures: list = []  # newest rows first

    def done(self, Ps: np.ndarray, first: int) -> None:
        upto = len(Ps) if self._final_from is None else self._final_from
        rows = self.sel[(self.sel >= first) & (self.sel < upto)]
        if len(rows):
            self._futures.append(self.pool.submit(covariance_health, Ps[rows]))
        self._final_from = first

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return gathered_health(reversed(self._futures))


def _smoothed_states(states: dict, s_out: np.ndarray) -> dict:
    """Filter states corrected by the RTS corrections s (additive; attitude q (x) Exp(s_theta))."""
    states_s = {"r": states["r"] + s_out[:, R_IDX], "v": states["v"] + s_out[:, V_IDX],
                "q": att.quat_multiply(states["q"], att.quat_from_rotvec(s_out[:, TH_IDX])),
                "bg": states["bg"] + s_out[:, BG_IDX], "ba": states["ba"] + s_out[:, BA_IDX],
                "cb": states["cb"] + s_out[:, CB_IDX], "cd": states["cd"] + s_out[:, CD_IDX]}
    states_s["q"] /= np.linalg.norm(states_s["q"], axis=1, keepdims=True)
    return states_s


def run_ekf(log_or_path: RunLog | str | os.PathLike, options: EkfOptions | None = None, *, rts: bool = False,
            progress: bool = False, live=None, method: str = "ekf", clock_jumps=None) -> dict[str, Estimate]:
    """Run the EKF (and with ``rts=True`` its RTS smoother) on a run log; outputs every ``output_step_s``.

    Returns ``{"ekf": ...}`` or ``{"ekf": ..., "ekf-rts": ...}`` (``method`` names them: ``"ekf-robust"`` gives
    ``ekf-robust`` and ``ekf-robust-rts``). ``log_or_path``: a :class:`fgnav.runlog.RunLog`
    already read, or its path. Options (:class:`EkfOptions`, defaults when None): ``gravity_degree`` (2 = J2),
    ``empirical_accel_sigma`` (m/s^2; 0 gives the paper's 17-state filter) and ``empirical_accel_tau_s``
    (s): Gauss-Markov empirical accelerations for the field beyond ``gravity_degree``, derived from the orbit of
    the initial estimate when unset (:func:`fgnav.baselines.ekf.filter.with_empirical_accel`; the attributes
    hold the values used); ``gravity_psd`` (m^2/s^3, 1e-8,
    white acceleration on dv), ``light_time_block_s`` (10 s), ``gate_probability`` (chi-square gate,
    0.99999), ``cov_step_s`` (longest covariance step, 1 s), ``output_step_s`` (1 s), ``use_pseudorange``,
    ``use_pseudorange_rate``, ``use_star``, ``use_star_vectors`` (one 2-dof direction update per star from
    ``/star_vectors`` instead of the ``/star`` quaternion, when the log has them; monitor rows with
    ``meas_kind`` 3 and ``meas_prn`` the star's catalog number, attrs ``n_star_vector_used``/``_rejected``),
    ``use_star_cov`` (quaternion updates with the per-frame ``/star/cov`` when present, default True; attr
    ``star_coupling`` says which model ran), ``pseudorange_sigma``/``pseudorange_rate_sigma`` (override
    the log's), ``store_cov`` (full covariance in the estimate). Every estimate carries the position,
    velocity and attitude covariance blocks, the full covariance in :data:`fgnav.baselines.ekf.model.STATE_ORDER`
    (``store_cov``), the gating counts as attributes and the monitor arrays. Works without ``/truth``.
    ``live``: optional live logger (``fgnav.evaluate.view.LiveLogger``) that receives the state, sigmas and
    monitors at every filter epoch; closed when the run ends, also on error. Robust options (``raim``,
    ``clock_jumps``, ``iterations``, ``robust``: :class:`EkfOptions`) are in the attributes, with the clock
    jumps applied in ``clock_jump_t`` (s) and ``clock_jump_m`` (m); ``clock_jumps``: jumps to apply
    (``t``, ``size_m``) instead of detecting them. ``gyro_scale_sigma`` (dimensionless) and
    ``gyro_misalignment_sigma`` (rad), 0 by default, estimate the gyro scale factors and misalignments: the
    estimate then carries ``gyro_scale_ppm``, ``gyro_misalignment_arcsec`` (``gyro_misalignment_order``)
    and their ``*_sigma_*`` (the filter's at its last epoch; the RTS pass's smoothed values at its first).
    """
    opts = options if options is not None else EkfOptions()
    with ThreadPoolExecutor(max_workers=1) as pool:  # the covariance health's LAPACK beside the Python
        return _run_ekf(log_or_path, opts, rts, progress, live, method, clock_jumps, pool)


def _run_ekf(log_or_path, opts: EkfOptions, rts: bool, progress: bool, live, method: str, clock_jumps,
             pool: ThreadPoolExecutor) -> dict[str, Estimate]:
    """:func:`run_ekf` with the worker ``pool`` that computes the covariance health of the filter's outputs while
    it runs and of the RTS pass's while that runs."""
    view = LiveView(live) if live is not None else None
    health = OutputHealth(opts.output_step_s, pool)
    observers = (health,) if view is None else (view, health)
    start = time.perf_counter()
    try:
        if not isinstance(log_or_path, RunLog) and not rts and needs_streaming(log_or_path, opts.stream_window_s):
            hist, epoch_gps_s, opts = stream_filter(log_or_path, opts, opts.stream_window_s, clock_jumps,
                                                    observers=observers, progress=progress)
        else:
            log = log_or_path if isinstance(log_or_path, RunLog) else read_runlog(log_or_path, load_truth=False)
            epoch_gps_s = log.epoch_gps_s
            opts = with_empirical_accel(opts, log)
            hist = run_filter(log, opts, progress=progress, observers=observers, clock_jumps=clock_jumps)
    finally:
        if view is not None:
            view.close()
    t_filter = time.perf_counter() - start

    sel = np.flatnonzero(on_output_grid(hist.t, opts.output_step_s))
    P_out = hist.P_post[sel]
    if rts:
        smoothed_health = _SmoothedHealth(sel, pool)
        s, Ps = rts_smooth(hist, smoothed_health.done)
    filter_health = health.result()
    if len(filter_health[0]) != len(sel):  # the observer saw other epochs than the history holds
        filter_health = covariance_health(P_out)
    monitor = _output_monitor(hist, sel, filter_health)
    attrs = {f"n_{k}": int(v) for k, v in hist.counts.items()}
    attrs.update({"gravity_degree": opts.gravity_degree, "gravity_psd": opts.gravity_psd,
                  "gate_probability": opts.gate_probability, "cov_step_s": opts.cov_step_s,
                  "empirical_accel_sigma": opts.empirical_accel_sigma,
                  "empirical_accel_tau_s": opts.empirical_accel_tau_s, "star_coupling": hist.star_coupling,
                  "attitude_error": "body-frame right perturbation R_true = R_est Exp(dtheta)"})
    if hist.kg is not None:
        attrs.update({"gyro_scale_sigma": opts.gyro_scale_sigma,
                      "gyro_misalignment_sigma": opts.gyro_misalignment_sigma})
    if opts.block_gnss or opts.clock_jumps or clock_jumps is not None:
        attrs.update({"raim": opts.raim, "raim_false_alarm": opts.raim_false_alarm,
                      "raim_min_sats": opts.raim_min_sats, "clock_jumps": opts.clock_jumps,
                      "iterations": opts.iterations, "robust": opts.robust or "none", "robust_k": opts.robust_k,
                      "clock_jump_t": hist.clock_jump_t, "clock_jump_m": hist.clock_jump_m})
    if opts.star_lockout_reset_s > 0:
        attrs.update({"star_lockout_reset_s": opts.star_lockout_reset_s, "star_reset_t": hist.star_reset_t})
    states = {"r": hist.r[sel], "v": hist.v[sel], "q": hist.q[sel], "bg": hist.bg[sel], "ba": hist.ba[sel],
              "cb": hist.cb[sel], "cd": hist.cd[sel]}
    path = str(log_or_path if not isinstance(log_or_path, RunLog) else log_or_path.path)
    rts_name = f"{method}-rts"
    ekf = _estimate(method, hist, sel, states, P_out, epoch_gps_s, path, t_filter, opts.store_cov,
                    {**attrs, **_calibration_attrs(hist, -1, np.zeros(hist.dx.shape[1]), hist.P_post[-1])},
                    monitor)
    if not rts:
        return {method: ekf}

    states_s = _smoothed_states(states, s[sel])
    Ps_out = Ps[sel]
    min_eig_s, cond_s = smoothed_health.result()
    monitor_s = dict(monitor)
    monitor_s.update({"cov_min_eig": min_eig_s, "cov_condition": cond_s,
                      "cov_asymmetry": np.zeros(len(sel))})
    smoothed = _estimate(rts_name, hist, sel, states_s, Ps_out, epoch_gps_s, path,
                         time.perf_counter() - start, opts.store_cov,
                         {**attrs, **_calibration_attrs(hist, 0, s[0], Ps[0])}, monitor_s)
    return {method: ekf, rts_name: smoothed}
