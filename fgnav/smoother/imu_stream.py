"""IMU samples of a long run-log file for the incremental smoothers, held one window at a time.

A smoother :class:`fgnav.smoother.graph.Problem` holds the IMU as arrays indexed by run-wide sample and segment
indices (``gyro``, ``accel``, ``seg``: :class:`fgnav.smoother.preintegration.ImuSegments`). For a log longer than
the smoother's ``stream_window_s`` the Problem holds instead the arrays of one window of keyframe intervals
(:class:`OffsetArray`: a window of a longer array, indexed with the longer array's indices), loaded from the file
when a keyframe interval outside it is asked for (:meth:`StreamedImu.ensure`). What the Problem needs from the
whole IMU up front is computed in one pass over the file (:meth:`StreamedImu.scan`): the segment index of each
keyframe (``seg.first``), the gyro integral at the keyframe and star-frame times (the star association's
transport), and the strapdown initial guess at the keyframes. Each window is despiked with one sample of margin
at each end, as the whole log would be.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.imu_spikes import despike
from fgnav.smoother.preintegration import ImuSegments, segment_imu

__all__ = ["OffsetArray", "StreamedImu", "ScanResult"]


class OffsetArray:
    """Rows ``offset .. offset + len(data) - 1`` of a longer array of ``length`` rows, indexed with that array's
    row indices (an int, a slice, an integer array, or a tuple starting with one of them). A row outside the
    window raises IndexError naming the window."""

    __slots__ = ("data", "offset", "length")

    def __init__(self, data: np.ndarray, offset: int, length: int) -> None:
        self.data, self.offset, self.length = data, int(offset), int(length)

    def __len__(self) -> int:
        return self.length

    def _local(self, idx):
        lo, hi = self.offset, self.offset + len(self.data)
        if isinstance(idx, slice):
            start = 0 if idx.start is None else idx.start
            stop = self.length if idx.stop is None else idx.stop
            if start < lo or stop > hi:
                raise IndexError(f"rows {start}:{stop} outside the loaded window {lo}:{hi}")
            return slice(start - lo, stop - lo, idx.step)
        arr = np.asarray(idx)
        if arr.size and (arr.min() < lo or arr.max() >= hi):
            raise IndexError(f"rows {arr.min()}..{arr.max()} outside the loaded window {lo}:{hi}")
        return arr - lo

    def __getitem__(self, idx):
        if isinstance(idx, tuple):
            return self.data[(self._local(idx[0]), *idx[1:])]
        return self.data[self._local(idx)]


@dataclass
class ScanResult:
    """What one pass over the IMU gives: ``first`` (K,) segment index of each keyframe; ``cum_t`` (Q,) and
    ``cum`` (Q,3) the gyro integral int w dt (rad) from the first keyframe at the query times; the strapdown
    initial guess ``r``, ``v`` (K,3) and ``q`` (K,4) at the keyframes."""

    first: np.ndarray
    cum_t: np.ndarray
    cum: np.ndarray
    r: np.ndarray
    v: np.ndarray
    q: np.ndarray

    def _cum(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.cum_t, self.cum[:, i]) for i in range(3)], axis=-1)

    def transport(self, t_key: np.ndarray, gyro_bias: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Rotation vectors (N,3) int_t^t_k (w - b_g) dt from query times t to keyframes k (body frame, rad), as
        :func:`fgnav.smoother.association.gyro_transport` over the whole log (exact at the scanned times)."""
        t = np.asarray(t, dtype=float)
        dt_k = t_key[k] - t
        return self._cum(t_key[k]) - self._cum(t) - np.asarray(gyro_bias, dtype=float).reshape(3) * dt_k[:, None]


class StreamedImu:
    """The IMU of the run log at ``path`` (uniformly sampled, checked) for keyframes ``t_key``, read in windows of
    about ``window_s`` seconds; despiked at ``despike_sigmas`` = (gyro, accel) noise sigmas times ``despike_k``
    when ``despike_k`` > 0."""

    def __init__(self, path: str | os.PathLike, spec, window_s: float, despike_k: float = 0.0) -> None:
        from fgnav.runlog import log_span

        self.path = os.fspath(path)
        self.spec = spec
        self.despike_k = float(despike_k)
        self.t_first, self.t_last = log_span(path)
        self.dt = 1.0 / float(spec.rate_hz)
        self.n = int(round((self.t_last - self.t_first) / self.dt)) + 1
        self.window_s = max(float(window_s), 10.0)
        self.t_key: np.ndarray | None = None
        self.first: np.ndarray | None = None
        self.gyro = self.accel = self.seg = None
        self._loaded = (0, -1)  # keyframe intervals [lo, hi) held

    # ---- reading ----------------------------------------------------------------------------------
    def _samples(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Despiked samples from the one at or before t0 to t1 (global index of the first), read with a margin that
        gives each kept sample both neighbours."""
        from fgnav.runlog import read_imu_window

        margin = 2.5 * self.dt
        imu = read_imu_window(self.path, (t0 - margin, t1 + margin))
        t, gyro, accel = imu.t, imu.gyro, imu.accel
        if len(t) > 1 and np.max(np.abs(np.diff(t) - self.dt)) > 1e-6 * self.dt:
            k = int(np.argmax(np.abs(np.diff(t) - self.dt)))
            raise FgnavInputError(f"{self.path}: '/imu/t' is not uniformly sampled at {self.spec.rate_hz:g} Hz "
                                  f"(step {t[k + 1] - t[k]!r} s at t = {t[k]!r} s); a long log is read in windows")
        if self.despike_k > 0:
            s = self.spec
            gyro = despike(gyro, s.gyro_noise_sigma, self.despike_k)[0]
            accel = despike(accel, s.accel_noise_sigma, self.despike_k, s.accel_resolution)[0]
        keep = (t >= t0 - (1.0 - 1e-6) * self.dt) & (t <= t1 + 0.5 * self.dt)  # from the sample at or before t0
        i0 = int(round((t[keep][0] - self.t_first) / self.dt))
        return t[keep], gyro[keep], accel[keep], i0

    def _windows(self, t_key: np.ndarray) -> list[tuple[int, int]]:
        """Keyframe ranges [a, b] (b included as the end of the last interval) of about ``window_s`` each."""
        per = max(1, int(round(self.window_s / float(np.median(np.diff(t_key))))))
        ends = list(range(0, len(t_key) - 1, per)) + [len(t_key) - 1]
        return list(zip(ends[:-1], ends[1:], strict=True))

    def _window_segments(self, t: np.ndarray, i0: int, t_key: np.ndarray, a: int, b: int) -> ImuSegments:
        seg = segment_imu(t, t_key[a : b + 1])
        return ImuSegments(t_start=seg.t_start, dt=seg.dt, sample=seg.sample + i0, interval=seg.interval + a,
                           first=seg.first)

    # ---- the pass over the file -------------------------------------------------------------------
    def scan(self, t_key: np.ndarray, query_t: np.ndarray, initial, gravity) -> ScanResult:
        """One pass over the file: segment indices, gyro integrals at ``query_t`` (sorted) and the strapdown
        guess from ``initial`` (``fgnav.ins.propagate`` with its biases, as :meth:`Problem.initial_state`)."""
        from fgnav import ins

        self.t_key = t_key = np.asarray(t_key, dtype=float)
        n_key = len(t_key)
        first = np.zeros(n_key, dtype=int)
        query_t = np.asarray(query_t, dtype=float)
        cum_q = np.zeros((len(query_t), 3))
        r, v, q = np.zeros((n_key, 3)), np.zeros((n_key, 3)), np.zeros((n_key, 4))
        state = ins.InsState(np.ravel(initial.r_eci), np.ravel(initial.v_eci), np.ravel(initial.q_ib))
        bg, ba = np.ravel(initial.gyro_bias), np.ravel(initial.accel_bias)
        seg_offset, cum_offset = 0, np.zeros(3)
        for a, b in self._windows(t_key):
            t, gyro, accel, i0 = self._samples(t_key[a], t_key[b])
            seg = self._window_segments(t, i0, t_key, a, b)
            first[a : b + 1] = seg_offset + seg.first
            seg_offset += int(seg.first[-1])
            # gyro integral: cumulative sum over the window's segments from t_key[a]
            local = seg.sample - i0
            cum = cum_offset + np.concatenate([np.zeros((1, 3)), np.cumsum(gyro[local] * seg.dt[:, None], axis=0)])
            nodes = np.concatenate([seg.t_start, [seg.t_start[-1] + seg.dt[-1]]])
            last = b == n_key - 1
            sel = (query_t >= t_key[a]) & ((query_t <= t_key[b]) if last else (query_t < t_key[b]))
            if a == 0:
                sel |= query_t < t_key[0]
            if last:
                sel |= query_t > t_key[b]
            cum_q[sel] = np.stack([np.interp(query_t[sel], nodes, cum[:, i]) for i in range(3)], axis=1)
            cum_offset = cum[-1]
            # strapdown guess over the window's samples from the state at its first sample
            traj = ins.propagate(state, gyro, accel, self.dt, gravity, gyro_bias=bg, accel_bias=ba,
                                 block=ins.GUESS_BLOCK)
            ks = np.arange(a, n_key if last else b)
            for i in range(3):
                r[ks, i] = np.interp(t_key[ks], t, traj.r_eci[:, i])
                v[ks, i] = np.interp(t_key[ks], t, traj.v_eci[:, i])
            near = np.clip(np.searchsorted(t, t_key[ks] - 0.5 * self.dt), 0, len(t) - 1)
            q[ks] = traj.q_ib[near]
            j = int(np.searchsorted(t, t_key[b] - (1.0 - 1e-6) * self.dt))  # the next window's first sample
            state = ins.InsState(traj.r_eci[j], traj.v_eci[j], traj.q_ib[j])
        self.first = first
        return ScanResult(first, query_t, cum_q, r, v, q)

    # ---- the window the smoother works in ---------------------------------------------------------
    def ensure(self, k_lo: int, k_hi: int) -> None:
        """Hold the samples of keyframe intervals [k_lo, k_hi) (loads a window of about ``window_s`` from k_lo)."""
        lo, hi = self._loaded
        if lo <= k_lo and k_hi <= hi:
            return
        t_key = self.t_key
        per = max(1, int(round(self.window_s / float(np.median(np.diff(t_key))))))
        a, b = k_lo, min(len(t_key) - 1, max(k_hi, k_lo + per))
        t, gyro, accel, i0 = self._samples(t_key[a], t_key[b])
        seg = self._window_segments(t, i0, t_key, a, b)
        j0 = int(self.first[a])
        if not np.array_equal(seg.first + j0, self.first[a : b + 1]):
            raise RuntimeError(f"{self.path}: IMU segments of keyframes {a}..{b} differ from the scan")
        n_seg = int(self.first[-1])
        self.gyro = OffsetArray(gyro, i0, self.n)
        self.accel = OffsetArray(accel, i0, self.n)
        self.seg = ImuSegments(t_start=OffsetArray(seg.t_start, j0, n_seg), dt=OffsetArray(seg.dt, j0, n_seg),
                               sample=OffsetArray(seg.sample, j0, n_seg), interval=OffsetArray(seg.interval, j0, n_seg),
                               first=self.first)
        self._loaded = (a, b)
