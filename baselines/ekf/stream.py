"""The filter over a long run log read window by window: memory bounded by the window, not the run.

The run is cut at multiples of ``stream_window_s`` from its first IMU sample (rounded to the output step). Window
j reads (:func:`fgnav.runlog.read_runlog` with ``window``) the measurements of [b_j, b_j+1) and the IMU samples
from the filter's current sample to b_j+1 (one more at each end when despiking), runs the epochs of the run's
schedule in [b_j, b_j+1) (:class:`fgnav.baselines.ekf.filter.FilterLoop`) and keeps only what the estimate needs
at the output epochs: state, covariance, the per-output monitor counts (epochs between outputs folded into the
next output, across windows too) and every measurement row. Receiver clock jumps (``clock_jumps``) are detected
once over the run's GNSS rows, which are small beside the IMU. The RTS smoother needs every epoch's covariances
and transitions, so ``ekf-rts`` reads the log whole.
"""

from __future__ import annotations

import os

import numpy as np

from fgnav.baselines.ekf.filter import EkfOptions, FilterHistory, FilterLoop
from fgnav.baselines.ekf.observers import FilterObserver, ProgressBar
from fgnav.runlog import GnssLog, has_group, log_span, read_imu_window, read_runlog

__all__ = ["stream_filter", "output_epochs", "fold_onto_outputs"]

_MONITOR_COUNTS = ("n_gnss_used", "n_gnss_rejected", "star_used")
_STATE_FIELDS = ("t", "k", "r", "v", "q", "bg", "ba", "cb", "cd", "dx", "ea")


def output_epochs(t: np.ndarray, step: float) -> np.ndarray:
    """Indices of the epochs on the output grid (multiples of ``step`` s)."""
    ratio = t / step
    return np.flatnonzero(np.abs(ratio - np.round(ratio)) < 1e-6)


def fold_onto_outputs(counts: np.ndarray, sel: np.ndarray, pending: int = 0) -> tuple[np.ndarray, int]:
    """Per-output sums of per-epoch ``counts``: each output gets its own epoch and those since the previous output
    (``pending``: the sum carried from before the first epoch). Returns (sums, what is left after the last output)."""
    slot = np.searchsorted(sel, np.arange(len(counts)))
    sums = np.zeros(len(sel), np.int64)
    inside = slot < len(sel)
    np.add.at(sums, slot[inside], counts[inside])
    if len(sel):
        sums[0] += pending
        return sums, int(counts[~inside].sum())
    return sums, pending + int(counts.sum())


def _clock_jumps(path: str | os.PathLike, options: EkfOptions, clock_jumps):
    """The jumps to apply: those given, else (``options.clock_jumps``) those detected over the run's GNSS rows."""
    if clock_jumps is not None or not options.clock_jumps:
        return clock_jumps
    from fgnav.gnss.clock_jumps import detect_clock_jumps
    from fgnav.h5io import open_checked
    from fgnav.runlog import FORMAT, VERSION

    with open_checked(path, FORMAT, (VERSION,)) as h5:
        if "gnss" not in h5 or "t" not in h5["gnss"]:
            return None
        g = GnssLog.read(os.fspath(path), h5["gnss"])
    return detect_clock_jumps(g.t, g.prn, g.pseudorange, g.pseudorange_rate)


class _Outputs:
    """The output epochs of the windows so far, joined into one history (outputs only)."""

    def __init__(self, step: float):
        self.step = step
        self.parts: list[FilterHistory] = []
        self.monitor: dict[str, list[np.ndarray]] = {}
        self.pending = dict.fromkeys(_MONITOR_COUNTS, 0)

    def add(self, hist: FilterHistory) -> None:
        sel = output_epochs(hist.t, self.step)
        mon = hist.monitor
        for name in _MONITOR_COUNTS:
            sums, self.pending[name] = fold_onto_outputs(mon[name], sel, self.pending[name])
            self.monitor.setdefault(name, []).append(sums.astype(mon[name].dtype))
        self.monitor.setdefault("cov_asymmetry", []).append(mon["cov_asymmetry"][sel])
        for name, value in mon.items():
            if name.startswith("meas_"):
                self.monitor.setdefault(name, []).append(value)
        keep = {name: getattr(hist, name)[sel] for name in _STATE_FIELDS}
        keep["kg"] = None if hist.kg is None else hist.kg[sel]
        keep["P_post"] = hist.P_post[sel]
        self.parts.append(FilterHistory(**keep, P_prior=keep["P_post"], phi=keep["P_post"],
                                        state_order=hist.state_order, scale_idx=hist.scale_idx,
                                        misalignment_idx=hist.misalignment_idx, star_coupling=hist.star_coupling))

    def joined(self) -> FilterHistory:
        first = self.parts[0]
        cat = {name: np.concatenate([getattr(h, name) for h in self.parts])
               for name in (*_STATE_FIELDS, "P_post")}
        cat["kg"] = None if first.kg is None else np.concatenate([h.kg for h in self.parts])
        out = FilterHistory(**cat, P_prior=cat["P_post"], phi=cat["P_post"], state_order=first.state_order,
                            scale_idx=first.scale_idx, misalignment_idx=first.misalignment_idx,
                            star_coupling=self.parts[-1].star_coupling)
        out.monitor = {name: np.concatenate(v) for name, v in self.monitor.items()}
        return out


def stream_filter(path: str | os.PathLike, options: EkfOptions, window_s: float, clock_jumps=None,
                  observers: tuple[FilterObserver, ...] = (),
                  progress: bool = False) -> tuple[FilterHistory, int, EkfOptions]:
    """Run the filter over the run log at ``path`` in windows of about ``window_s`` s; returns the history at the
    output epochs only (``P_prior`` and ``phi`` stand in for ``P_post``: there is no RTS pass), the log's
    ``epoch_gps_s`` and the options as run (the derived empirical accelerations filled in)."""
    t_first, t_last = log_span(path)
    step = options.output_step_s
    window_s = max(step, round(window_s / step) * step)
    bounds = list(np.arange(np.ceil(t_first / step) * step + window_s, t_last, window_s))
    jumps = _clock_jumps(path, options, clock_jumps)
    loop = outputs = None
    epoch = 0
    bar = None
    head = read_runlog(path, load_truth=False, window=(-np.inf, -np.inf), imu_samples=False)
    dt = 1.0 / float(head.imu.spec.rate_hz)
    tol = 1e-6 * dt  # a measurement belongs to the IMU sample at or before t + 1e-6 dt (ekf.schedule)
    try:
        for j, b_lo in enumerate([t_first, *bounds]):
            last = j == len(bounds)
            b_hi = np.inf if last else bounds[j]
            log = read_runlog(path, load_truth=False, window=(-np.inf if j == 0 else b_lo - tol, b_hi - tol),
                              imu_samples=False)
            t_cur = t_first if loop is None else float(loop.ekf.t)
            margin = (1.5 if options.imu_despike_sigma > 0 else 0.5) * dt
            log.imu = read_imu_window(path, (t_cur - margin, b_hi + margin))
            if loop is None:
                loop = FilterLoop(log, options, jumps, observers)
                outputs = _Outputs(step)
                epoch = log.epoch_gps_s
                if progress:
                    bar = ProgressBar(t_first, t_last, 0)
            t_imu = log.imu.t
            imu_from = int(np.searchsorted(t_imu, t_cur - 0.5 * dt))
            k_offset = int(round((t_imu[imu_from] - t_first) / dt))
            first = int(round((b_lo - t_imu[imu_from]) / dt)) if j else 0
            stop = None if last else int(round((b_hi - t_imu[imu_from]) / dt))
            hist, _ = loop.run_window(log, first, stop, k_offset, imu_from, bar)
            outputs.add(hist)
    finally:
        if bar is not None:
            bar.close()
    return loop.finish(outputs.joined()), epoch, loop.options


def needs_streaming(path: str | os.PathLike, window_s: float) -> bool:
    """True for a run log longer than ``window_s`` (> 0) with IMU samples."""
    if not window_s > 0 or not has_group(path, "imu"):
        return False
    t0, t1 = log_span(path)
    return t1 - t0 > window_s
