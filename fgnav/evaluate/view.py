"""Rerun visualisation of a run and its estimates (rerun-sdk), saved as an .rrd file or streamed live.

Scene (J2000 axes, kilometres so that the Earth and the GPS orbits fit in float32 comfortably):

- ``world/earth``: the WGS84 ellipsoid (static);
- ``world/truth/orbit`` (static line) and ``world/truth/spacecraft`` (point per time);
- ``world/body``: the true body frame (translation, rotation q_ib) with its x/y/z axes as arrows (red, green,
  blue), so the LVLH hold can be seen;
- ``world/estimates/<method>/position`` per time and ``.../orbit`` (static line);
- ``world/gps/satellites`` and ``world/gps/lines_of_sight``: the satellites tracked at each GNSS epoch (the run
  log's ``/gnss/sat_pos_eci`` when present, else computed from ``/gnss/ephemeris`` with the shared light-time
  model) and the lines from the antenna to each;
- ``errors/<method>/{pos,vel,att}/...``: error time series (x, y, z, 3-D norm and the 3-sigma 3-D bound);
- ``monitor/<method>/...``: the estimate file's monitor arrays (satellites used / rejected, NIS, covariance).

Everything is on one timeline ``time`` (seconds since the run's ``epoch_gps_s``), decimated to ``rate_hz``
(scene 1 Hz, time series 0.2 Hz by default) so that a 6000 s run with six estimators stays a few megabytes.
Columns are sent with ``send_columns`` (one call per entity), not one ``log`` call per sample.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import rerun as rr

from fgnav.constants import POLAR_RADIUS_WGS84, RADIUS_WGS84
from fgnav.estimate import Estimate, read_estimate
from fgnav.runlog import RunLog, read_runlog

KM = 1e-3
TIMELINE = "time"
_RGB = {"ekf": (31, 119, 180), "ekf-rts": (23, 190, 207), "batch": (214, 39, 40), "isam2": (44, 160, 44),
        "isam2-online": (148, 103, 189), "fixedlag": (255, 127, 14)}
_WGS84_A_KM = RADIUS_WGS84 / 1e3
_WGS84_B_KM = POLAR_RADIUS_WGS84 / 1e3
BODY_AXIS_KM = 1200.0


def _rgb(method: str) -> tuple[int, int, int]:
    return _RGB.get(method, (127, 127, 127))


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _decimate(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of ``t`` keeping at most one sample per 1/rate_hz seconds (the first of each bin)."""
    if t.size == 0 or rate_hz <= 0:
        return np.arange(t.size)
    bins = np.floor((t - t[0]) * rate_hz + 1e-9).astype(np.int64)
    return np.flatnonzero(np.concatenate([[True], np.diff(bins) > 0]))


def _times(t: np.ndarray) -> list:
    return [rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=float))]


def _scalar_series(rec: rr.RecordingStream, path: str, t: np.ndarray, values: np.ndarray, names: list[str],
                   colors: list[tuple[int, int, int]], widths: list[float] | None = None) -> None:
    """Several scalar series sharing one entity and one time column (values (N,) or (N,k))."""
    v = np.asarray(values, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    rec.log(path, rr.SeriesLines(colors=colors, names=names, widths=widths or [1.0] * v.shape[1]), static=True)
    ok = np.all(np.isfinite(v), axis=1)
    if ok.any():
        rec.send_columns(path, indexes=_times(t[ok]), columns=rr.Scalars.columns(scalars=v[ok]))


def _log_scene_static(rec: rr.RecordingStream) -> None:
    rec.log("world/earth", rr.Ellipsoids3D(half_sizes=[[_WGS84_A_KM, _WGS84_A_KM, _WGS84_B_KM]],
                                           colors=[(70, 110, 190)], fill_mode="majorwireframe"), static=True)
    rec.log("world/body/axes", rr.Arrows3D(vectors=np.eye(3) * BODY_AXIS_KM,
                                           colors=[(230, 40, 40), (40, 200, 40), (40, 80, 230)],
                                           labels=["x body", "y body", "z body"]), static=True)


def _log_truth(rec: rr.RecordingStream, log: RunLog, rate_hz: float) -> None:
    tr = log.truth
    k = _decimate(tr.t, rate_hz)
    r_km = tr.r_eci[k] * KM
    rec.log("world/truth/orbit", rr.LineStrips3D([r_km[:: max(1, len(k) // 2000)]], colors=[(20, 20, 20)],
                                                 radii=[8.0]), static=True)
    rec.send_columns("world/truth/spacecraft", indexes=_times(tr.t[k]),
                     columns=rr.Points3D.columns(positions=r_km))
    rec.log("world/truth/spacecraft", rr.Points3D.from_fields(radii=[60.0], colors=[(20, 20, 20)]), static=True)
    rec.send_columns("world/body", indexes=_times(tr.t[k]),
                     columns=rr.Transform3D.columns(translation=r_km, quaternion=_xyzw(tr.q_ib[k])))


def _gnss_sat_positions(log: RunLog) -> np.ndarray | None:
    """Satellite J2000 positions (M,3) m of the GNSS rows: logged, else from the ephemeris (light time solved
    at the true or initial receiver position)."""
    g = log.gnss
    if g.sat_pos_eci is not None:
        return g.sat_pos_eci
    if not log.ephemeris:
        return None
    from fgnav.frames import EarthOrientation
    from fgnav.gnss.ephemeris import BroadcastEphemeris
    from fgnav.gnss.geometry import transmit_states_eci

    if log.truth is not None:
        k = np.clip(np.searchsorted(log.truth.t, g.t), 0, log.truth.t.size - 1)
        r_rx = log.truth.r_eci[k]
    else:
        r_rx = np.broadcast_to(log.initial.r_eci, (g.t.size, 3))
    earth = EarthOrientation(log.epoch_gps_s, float(g.t[0]) - 1.0, float(g.t[-1]) + 1.0)
    sats = transmit_states_eci(BroadcastEphemeris.from_datasets(log.ephemeris), earth, log.epoch_gps_s, g.t,
                               g.prn, r_rx)
    return sats.sat_pos_eci


def _log_gnss(rec: rr.RecordingStream, log: RunLog, rate_hz: float) -> None:
    g = log.gnss
    if g is None or g.t.size == 0:
        return
    sat = _gnss_sat_positions(log)
    if sat is None:
        return
    epochs, starts = np.unique(g.t, return_index=True)
    keep = _decimate(epochs, rate_hz)
    ends = np.append(starts[1:], g.t.size)
    rows = np.concatenate([np.arange(starts[k], ends[k]) for k in keep])
    counts = (ends - starts)[keep]
    ok = np.isfinite(sat[rows, 0])
    rows = rows[ok]
    counts = np.add.reduceat(ok.astype(np.int64), np.concatenate([[0], np.cumsum(counts)[:-1]]))
    sat_km = sat[rows] * KM
    if log.truth is not None:
        k = np.clip(np.searchsorted(log.truth.t, g.t[rows]), 0, log.truth.t.size - 1)
        rx_km = log.truth.r_eci[k] * KM
    else:
        rx_km = np.broadcast_to(log.initial.r_eci * KM, sat_km.shape)
    labels = [f"G{int(p):02d}" for p in g.prn[rows]]
    rec.send_columns("world/gps/satellites", indexes=_times(epochs[keep]),
                     columns=rr.Points3D.columns(positions=sat_km, labels=labels,
                                                 radii=np.full(len(rows), 250.0)).partition(counts))
    strips = np.stack([rx_km, sat_km], axis=1)
    rec.send_columns("world/gps/lines_of_sight", indexes=_times(epochs[keep]),
                     columns=rr.LineStrips3D.columns(strips=list(strips),
                                                     radii=np.full(len(rows), 6.0)).partition(counts))
    rec.log("world/gps/lines_of_sight", rr.LineStrips3D.from_fields(colors=[(250, 190, 40)]), static=True)


def _log_estimate(rec: rr.RecordingStream, log: RunLog, est: Estimate, rate_hz: float,
                  series_rate_hz: float) -> None:
    from fgnav.evaluate.metrics import navigation_errors

    m = est.method
    color = _rgb(m)
    k = _decimate(est.t, rate_hz)
    r_km = est.r_eci[k] * KM
    base = f"world/estimates/{m}"
    rec.log(f"{base}/orbit", rr.LineStrips3D([r_km[:: max(1, len(k) // 2000)]], colors=[color], radii=[5.0]),
            static=True)
    rec.send_columns(f"{base}/position", indexes=_times(est.t[k]),
                     columns=rr.Points3D.columns(positions=r_km))
    rec.log(f"{base}/position", rr.Points3D.from_fields(colors=[color], radii=[45.0], labels=[m]), static=True)
    if log.truth is not None:
        err = navigation_errors(log, est, str(log.path or ""), m)
        j = _decimate(err.t, series_rate_hz)
        t = err.t[j]
        for key, e, sig, unit in (("pos", err.dr_eci, err.sigma_r, "m"), ("vel", err.dv_eci, err.sigma_v, "m/s"),
                                  ("att", err.datt, err.sigma_att, "rad")):
            names = ("roll", "pitch", "yaw") if key == "att" else ("x", "y", "z")
            values = np.column_stack([e[j], np.linalg.norm(e[j], axis=1), 3 * np.linalg.norm(sig[j], axis=1)])
            labels = [f"{m} {key} {n} [{unit}]" for n in names] + [f"{m} |{key}| [{unit}]",
                                                                   f"{m} 3 sigma |{key}| [{unit}]"]
            shades = [tuple(int(c * (0.45 + 0.25 * a)) for c in color) for a in range(3)] + [color, color]
            _scalar_series(rec, f"errors/{m}/{key}", t, values, labels, shades, [1.0, 1.0, 1.0, 2.0, 0.5])
    mon = est.monitor or {}
    if "t" in mon and len(mon["t"]):
        tm = np.asarray(mon["t"], dtype=float)
        j = _decimate(tm, series_rate_hz)
        keys = [k for k in ("n_gnss_used", "n_gnss_rejected", "star_used") if k in mon]
        if keys:
            _scalar_series(rec, f"monitor/{m}/sensors", tm[j], np.column_stack([mon[k][j] for k in keys]),
                           [f"{m} {k}" for k in keys], [color] * len(keys))
        keys = [k for k in ("cov_min_eig", "cov_condition", "cov_asymmetry") if k in mon]
        for key in keys:
            _scalar_series(rec, f"monitor/{m}/{key}", tm[j], np.asarray(mon[key], dtype=float)[j], [f"{m} {key}"],
                           [color])
    if "meas_nis" in mon and len(mon["meas_nis"]):
        tm = np.asarray(mon["meas_t"], dtype=float)
        kind = np.asarray(mon.get("meas_kind", np.zeros(tm.size)))
        sel = np.flatnonzero(kind == 0)
        if sel.size:
            # mean pseudorange NIS per epoch (one value per time keeps the series light)
            ep, inv = np.unique(tm[sel], return_inverse=True)
            nis = np.bincount(inv, weights=np.asarray(mon["meas_nis"], dtype=float)[sel]) / np.bincount(inv)
            j = _decimate(ep, series_rate_hz)
            _scalar_series(rec, f"monitor/{m}/pseudorange_nis_mean", ep[j], nis[j], [f"{m} mean NIS"], [color])


def write_recording(runlog_path: str | os.PathLike, estimate_paths: list[str | os.PathLike] | tuple = (),
                    out_rrd: str | os.PathLike = "recording.rrd", spawn: bool = False,
                    rate_hz: float = 1.0, series_rate_hz: float = 0.2) -> Path:
    """Write a rerun recording of the run log (and estimate files) to ``out_rrd`` atomically; returns the path.

    The 3-D scene is sampled at ``rate_hz``, the error and monitor time series at ``series_rate_hz``.
    ``spawn=True`` also streams the same recording to a newly spawned rerun viewer.
    """
    log = read_runlog(runlog_path)
    ests = [read_estimate(p) for p in estimate_paths]
    out = Path(out_rrd)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    rec = rr.RecordingStream("fgnav", recording_id=f"fgnav-{log.epoch_gps_s}-{out.stem}")
    try:
        sinks = [rr.FileSink(tmp)]
        if spawn:
            try:
                rec.spawn(connect=False)
                sinks.append(rr.GrpcSink())
            except Exception as exc:  # no viewer binary or display: keep the file
                warnings.warn(f"rerun viewer could not be spawned ({exc}); writing {out} only", stacklevel=2)
        rec.set_sinks(*sinks)
        _log_scene_static(rec)
        if log.truth is not None:
            _log_truth(rec, log, rate_hz)
        _log_gnss(rec, log, rate_hz)
        for est in ests:
            _log_estimate(rec, log, est, rate_hz, series_rate_hz)
        rec.flush()
        rec.disconnect()
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return out


class LiveLogger:
    """Streams a running estimator's state and monitors to a rerun viewer (``fgnav estimate --live``).

    An estimator calls ``log_state`` after each update and ``log_monitor`` with whatever status it has;
    calls closer than ``min_interval_s`` in run time to the previous one are dropped (the viewer does not
    need 100 Hz). With truth in the run log, position / attitude errors are streamed too. ``close`` flushes.
    """

    def __init__(self, runlog_path: str | os.PathLike | None = None, method: str = "estimate", spawn: bool = True,
                 save_path: str | os.PathLike | None = None, min_interval_s: float = 1.0) -> None:
        self.method = method
        self.min_interval_s = float(min_interval_s)
        self._last_state = -np.inf
        self._last_monitor = -np.inf
        self.rec = rr.RecordingStream("fgnav-live", recording_id=f"fgnav-live-{method}")
        self._closed = False
        sinks = []
        if spawn:
            try:
                self.rec.spawn(connect=False)
                sinks.append(rr.GrpcSink())
            except Exception as exc:
                warnings.warn(f"rerun viewer could not be spawned ({exc})", stacklevel=2)
                save_path = save_path or f"live_{method}.rrd"
        if save_path:
            sinks.append(rr.FileSink(str(save_path)))
        if not sinks:
            sinks.append(rr.FileSink(f"live_{method}.rrd"))
        self.rec.set_sinks(*sinks)
        self.truth = None
        _log_scene_static(self.rec)
        if runlog_path is not None:
            log = read_runlog(runlog_path)
            self.truth = log.truth
            if log.truth is not None:
                k = _decimate(log.truth.t, 0.1)
                self.rec.log("world/truth/orbit", rr.LineStrips3D([log.truth.r_eci[k] * KM], colors=[(20, 20, 20)]),
                             static=True)
        self._color = _rgb(method)

    def log_state(self, t: float, r_eci, v_eci=None, q_ib=None, sigma_r=None, sigma_v=None, sigma_att=None,
                  **extra) -> None:
        """One estimated state at run time ``t`` (s since epoch): position (m), velocity, q_ib, 1-sigma."""
        if t - self._last_state < self.min_interval_s:
            return
        self._last_state = t
        rec, m = self.rec, self.method
        rec.set_time(TIMELINE, duration=float(t))
        r = np.asarray(r_eci, dtype=float).reshape(3)
        rec.log(f"world/estimates/{m}/position", rr.Points3D([r * KM], colors=[self._color], radii=[45.0]))
        if q_ib is not None:
            rec.log("world/body", rr.Transform3D(translation=r * KM, quaternion=_xyzw(np.asarray(q_ib, float))))
        if sigma_r is not None:
            rec.log(f"errors/{m}/pos/sigma3_norm", rr.Scalars(3 * float(np.linalg.norm(sigma_r))))
        if sigma_att is not None:
            rec.log(f"errors/{m}/att/sigma3_norm", rr.Scalars(3 * float(np.linalg.norm(sigma_att))))
        if self.truth is not None:
            k = int(np.clip(np.searchsorted(self.truth.t, t), 0, self.truth.t.size - 1))
            if abs(self.truth.t[k] - t) < 1e-6:
                rec.log(f"errors/{m}/pos/norm", rr.Scalars(float(np.linalg.norm(r - self.truth.r_eci[k]))))
                if v_eci is not None:
                    dv = np.asarray(v_eci, float).reshape(3) - self.truth.v_eci[k]
                    rec.log(f"errors/{m}/vel/norm", rr.Scalars(float(np.linalg.norm(dv))))
                if q_ib is not None:
                    from fgnav.attitude import attitude_error_body

                    d = attitude_error_body(self.truth.q_ib[k][None], np.asarray(q_ib, float)[None])[0]
                    rec.log(f"errors/{m}/att/norm", rr.Scalars(float(np.linalg.norm(d))))
        for key, value in extra.items():
            if np.isscalar(value):
                rec.log(f"state/{m}/{key}", rr.Scalars(float(value)))

    def log_monitor(self, t: float, n_gnss_used=None, n_gnss_rejected=None, star_used=None, nis=None,
                    cov_min_eig=None, cov_condition=None, **extra) -> None:
        """Status at run time ``t``: satellites used / rejected, star used, NIS (scalar or array: its mean is
        logged), covariance health; any further scalar keyword is logged under ``monitor/<method>/<name>``."""
        if t - self._last_monitor < self.min_interval_s:
            return
        self._last_monitor = t
        self.rec.set_time(TIMELINE, duration=float(t))
        values = {"n_gnss_used": n_gnss_used, "n_gnss_rejected": n_gnss_rejected, "star_used": star_used,
                  "cov_min_eig": cov_min_eig, "cov_condition": cov_condition, **extra}
        if nis is not None:
            arr = np.asarray(nis, dtype=float)
            values["nis_mean"] = float(np.mean(arr)) if arr.size else None
        for key, value in values.items():
            if value is not None and np.isscalar(value) and np.isfinite(float(value)):
                self.rec.log(f"monitor/{self.method}/{key}", rr.Scalars(float(value)))

    def close(self) -> None:
        """Flush and disconnect the stream; later calls do nothing (the estimator and the CLI both close it)."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()


def live_logger(runlog_path: str | os.PathLike | None = None, method: str = "estimate", spawn: bool = True,
                save_path: str | os.PathLike | None = None, min_interval_s: float = 1.0) -> LiveLogger:
    """A :class:`LiveLogger` for ``method`` (the CLI's ``--live`` hook)."""
    return LiveLogger(runlog_path, method=method, spawn=spawn, save_path=save_path, min_interval_s=min_interval_s)
