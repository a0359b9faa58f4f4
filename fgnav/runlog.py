"""Run log: the HDF5 file between the simulator (or a real-data importer) and the estimators.

Schema (DESIGN.md "Files"), root attributes ``format = "fgnav-runlog"``, ``version = 1``, ``epoch_gps_s``
(int GPS seconds of the run start), optional ``scenario`` (TOML text), ``seed``, ``duration_s``.
Every time dataset ``t`` is float64 seconds since ``epoch_gps_s``. Groups, all optional except ``/initial``:

- ``/imu``: ``t`` (N), ``gyro`` (N,3) rad/s, ``accel`` (N,3) m/s^2 specific force, body frame;
  attributes: rate_hz, gyro_noise_sigma, accel_noise_sigma (per sample), gyro_bias_sigma, gyro_bias_tau_s,
  accel_bias_sigma, accel_bias_tau_s, gyro_range, accel_resolution.
- ``/gnss``: ``t`` (M) receive time (GPST), ``prn`` (M), ``pseudorange`` (M) m, ``pseudorange_rate`` (M) m/s,
  simulated logs also ``sat_pos_eci`` (M,3) and ``sat_clock`` (M) m; attributes pseudorange_sigma,
  pseudorange_rate_sigma, lever_arm_b (3,), clock_q_bias (m^2/s), clock_q_drift (m^2/s^3), clock_beta (1/s),
  ephemeris_source. ``/gnss/ephemeris``: one dataset per broadcast parameter.
- ``/star``: ``t`` (S), ``q_ib`` (S,4), optional ``cov`` (S,3,3) rad^2 body frame; attributes rate_hz,
  sigma_cross, sigma_roll (rad), q_bs (4,) sensor->body.
- ``/star_vectors`` (star-image tracker): ``t``, ``frame``, ``body``, ``catalog``, ``sigma``.
- ``/initial``: the navigation system's initial estimate at t = 0 and its 1-sigma uncertainty.
- ``/truth``: ``t``, ``r_eci``, ``v_eci``, ``q_ib``, ``w_ib_b``, ``gyro_bias``, ``accel_bias``, ``clock_bias`` (m),
  ``clock_drift`` (m/s).

Measurements are absent where a sensor is out; nothing marks an outage but the missing rows.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.h5io import atomic_h5, open_checked, read_array, read_attrs, write_attrs, write_dataset

FORMAT = "fgnav-runlog"
VERSION = 1

UNITS = {
    "t": "s",
    "gyro": "rad/s",
    "accel": "m/s^2",
    "prn": "1",
    "pseudorange": "m",
    "pseudorange_rate": "m/s",
    "sat_pos_eci": "m",
    "sat_clock": "m",
    "q_ib": "1",
    "r_eci": "m",
    "v_eci": "m/s",
    "w_ib_b": "rad/s",
    "gyro_bias": "rad/s",
    "accel_bias": "m/s^2",
    "clock_bias": "m",
    "clock_drift": "m/s",
    "sigma_r": "m",
    "sigma_v": "m/s",
    "sigma_att": "rad",
    "sigma_gyro_bias": "rad/s",
    "sigma_accel_bias": "m/s^2",
    "sigma_clock_bias": "m",
    "sigma_clock_drift": "m/s",
    "frame": "1",
    "body": "1",
    "catalog": "1",
    "sigma": "rad",
}


def _vec(n: int):
    return lambda shape: len(shape) == 2 and shape[1] == n


def _col(shape) -> bool:
    return len(shape) == 1


@dataclass
class ImuLog:
    """Strapdown IMU samples in the body frame."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    attrs: dict = field(default_factory=dict)


@dataclass
class GnssLog:
    """GPS pseudorange and pseudorange-rate measurements, one row per satellite per epoch."""

    t: np.ndarray
    prn: np.ndarray
    pseudorange: np.ndarray
    pseudorange_rate: np.ndarray
    sat_pos_eci: np.ndarray | None = None
    sat_clock: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)


@dataclass
class StarLog:
    """Star-tracker attitude measurements q_ib (body -> J2000)."""

    t: np.ndarray
    q_ib: np.ndarray
    cov: np.ndarray | None = None  # (S,3,3) body-frame attitude covariance per frame (star-image tracker)
    attrs: dict = field(default_factory=dict)


@dataclass
class InitialState:
    """The navigation system's initial estimate at t = 0 and its 1-sigma uncertainty (per axis)."""

    r_eci: np.ndarray
    v_eci: np.ndarray
    q_ib: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    clock_bias: float
    clock_drift: float
    sigma_r: np.ndarray
    sigma_v: np.ndarray
    sigma_att: np.ndarray
    sigma_gyro_bias: np.ndarray
    sigma_accel_bias: np.ndarray
    sigma_clock_bias: float
    sigma_clock_drift: float


@dataclass
class Truth:
    """Reference trajectory and error states, at the IMU rate (simulated logs only)."""

    t: np.ndarray
    r_eci: np.ndarray
    v_eci: np.ndarray
    q_ib: np.ndarray
    w_ib_b: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    clock_bias: np.ndarray
    clock_drift: np.ndarray


@dataclass
class RunLog:
    """Everything an estimator may read from a run log."""

    epoch_gps_s: int
    initial: InitialState
    imu: ImuLog | None = None
    gnss: GnssLog | None = None
    ephemeris: dict[str, np.ndarray] | None = None
    ephemeris_attrs: dict = field(default_factory=dict)
    precise_orbit: dict[str, np.ndarray] | None = None
    star: StarLog | None = None
    star_vectors: dict[str, np.ndarray] | None = None
    truth: Truth | None = None
    attrs: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def duration_s(self) -> float:
        """Run length from the root attribute, else from the latest time in any group."""
        if "duration_s" in self.attrs:
            return float(self.attrs["duration_s"])
        ends = [g.t[-1] for g in (self.imu, self.gnss, self.star, self.truth) if g is not None and len(g.t)]
        return float(max(ends)) if ends else 0.0


_INITIAL_VECTORS = ("r_eci", "v_eci", "gyro_bias", "accel_bias", "sigma_r", "sigma_v", "sigma_att",
                    "sigma_gyro_bias", "sigma_accel_bias")
_INITIAL_SCALARS = ("clock_bias", "clock_drift", "sigma_clock_bias", "sigma_clock_drift")
_TRUTH_FIELDS = ("r_eci", "v_eci", "q_ib", "w_ib_b", "gyro_bias", "accel_bias", "clock_bias", "clock_drift")


def write_runlog(path: str | os.PathLike, log: RunLog) -> Path:
    """Write ``log`` to ``path`` atomically (temporary name, then rename). Returns the path."""
    path = Path(path)
    with atomic_h5(path) as h5:
        h5.attrs["format"] = FORMAT
        h5.attrs["version"] = VERSION
        h5.attrs["epoch_gps_s"] = np.int64(log.epoch_gps_s)
        write_attrs(h5, {k: v for k, v in log.attrs.items() if k not in ("format", "version", "epoch_gps_s")})
        init = h5.create_group("initial")
        for name in _INITIAL_VECTORS + ("q_ib",) + _INITIAL_SCALARS:
            write_dataset(init, name, getattr(log.initial, name), UNITS.get(name, "1"))
        if log.imu is not None:
            g = h5.create_group("imu")
            write_attrs(g, log.imu.attrs)
            for name in ("t", "gyro", "accel"):
                write_dataset(g, name, getattr(log.imu, name), UNITS[name])
        if log.gnss is not None:
            g = h5.create_group("gnss")
            write_attrs(g, log.gnss.attrs)
            for name in ("t", "prn", "pseudorange", "pseudorange_rate", "sat_pos_eci", "sat_clock"):
                value = getattr(log.gnss, name)
                if value is not None:
                    write_dataset(g, name, value, UNITS[name])
            if log.ephemeris is not None:
                e = g.create_group("ephemeris")
                write_attrs(e, log.ephemeris_attrs)
                for name, value in log.ephemeris.items():
                    write_dataset(e, name, value, "IS-GPS-200")
            if log.precise_orbit is not None:
                p = g.create_group("precise")
                for name, value in log.precise_orbit.items():
                    write_dataset(p, name, value, "SP3")
        if log.star is not None:
            g = h5.create_group("star")
            write_attrs(g, log.star.attrs)
            write_dataset(g, "t", log.star.t, "s")
            write_dataset(g, "q_ib", log.star.q_ib, "1")
            if log.star.cov is not None:
                write_dataset(g, "cov", log.star.cov, "rad^2")
        if log.star_vectors is not None:
            g = h5.create_group("star_vectors")
            for name, value in log.star_vectors.items():
                write_dataset(g, name, value, UNITS.get(name, "1"))
        if log.truth is not None:
            g = h5.create_group("truth")
            write_dataset(g, "t", log.truth.t, "s")
            for name in _TRUTH_FIELDS:
                write_dataset(g, name, getattr(log.truth, name), UNITS[name])
    return path


def _check_times(path: Path, group: str, t: np.ndarray) -> None:
    if t.size and np.any(np.diff(t) < 0):
        k = int(np.argmax(np.diff(t) < 0))
        raise FgnavInputError(f"{path}: dataset '/{group}/t' is not sorted in time (row {k + 1}: {t[k + 1]!r})")


def read_runlog(path: str | os.PathLike, load_truth: bool = True) -> RunLog:
    """Read and check a run log; raises FgnavInputError naming the file and dataset on any defect."""
    path = Path(path)
    with open_checked(path, FORMAT, (VERSION,)) as h5:
        attrs = read_attrs(h5)
        epoch = int(attrs.pop("epoch_gps_s"))
        if "initial" not in h5:
            raise FgnavInputError(f"{path}: group '/initial' (the initial estimate and its sigmas) is missing")
        init_g = h5["initial"]
        values = {}
        for name in _INITIAL_VECTORS:
            values[name] = read_array(path, init_g, name, lambda s: s == (3,), "(3,)")
        values["q_ib"] = read_array(path, init_g, "q_ib", lambda s: s == (4,), "(4,)")
        for name in _INITIAL_SCALARS:
            values[name] = float(read_array(path, init_g, name, lambda s: s == (), "a scalar"))
        for name in ("sigma_r", "sigma_v", "sigma_att", "sigma_gyro_bias", "sigma_accel_bias"):
            if np.any(values[name] <= 0):
                raise FgnavInputError(f"{path}: '/initial/{name}' = {values[name]} must be positive")
        for name in ("sigma_clock_bias", "sigma_clock_drift"):
            if values[name] <= 0:
                raise FgnavInputError(f"{path}: '/initial/{name}' = {values[name]} must be positive")
        log = RunLog(epoch_gps_s=epoch, initial=InitialState(**values), attrs=attrs, path=path)

        if "imu" in h5:
            g = h5["imu"]
            t = read_array(path, g, "t", _col, "(N,)")
            n = (len(t), 3)
            log.imu = ImuLog(
                t=t,
                gyro=read_array(path, g, "gyro", lambda s: s == n, str(n)),
                accel=read_array(path, g, "accel", lambda s: s == n, str(n)),
                attrs=read_attrs(g),
            )
            _check_times(path, "imu", t)
        if "gnss" in h5:
            g = h5["gnss"]
            t = read_array(path, g, "t", _col, "(M,)")
            m1 = lambda s: s == (len(t),)  # noqa: E731
            log.gnss = GnssLog(
                t=t,
                prn=read_array(path, g, "prn", m1, f"({len(t)},)").astype(np.int64),
                pseudorange=read_array(path, g, "pseudorange", m1, f"({len(t)},)"),
                pseudorange_rate=read_array(path, g, "pseudorange_rate", m1, f"({len(t)},)"),
                sat_pos_eci=read_array(path, g, "sat_pos_eci", lambda s: s == (len(t), 3), f"({len(t)}, 3)",
                                       required=False),
                sat_clock=read_array(path, g, "sat_clock", m1, f"({len(t)},)", required=False),
                attrs=read_attrs(g),
            )
            _check_times(path, "gnss", t)
            if "ephemeris" in g:
                log.ephemeris = {k: v[()] for k, v in g["ephemeris"].items()}
                log.ephemeris_attrs = read_attrs(g["ephemeris"])
            if "precise" in g:
                log.precise_orbit = {k: v[()] for k, v in g["precise"].items()}
        if "star" in h5:
            g = h5["star"]
            t = read_array(path, g, "t", _col, "(S,)")
            log.star = StarLog(
                t=t,
                q_ib=read_array(path, g, "q_ib", lambda s: s == (len(t), 4), f"({len(t)}, 4)"),
                cov=read_array(path, g, "cov", lambda s: s == (len(t), 3, 3), f"({len(t)}, 3, 3)", required=False),
                attrs=read_attrs(g),
            )
            _check_times(path, "star", t)
        if "star_vectors" in h5:
            log.star_vectors = {k: v[()] for k, v in h5["star_vectors"].items()}
        if load_truth and "truth" in h5:
            g = h5["truth"]
            t = read_array(path, g, "t", _col, "(N,)")
            fields = {"t": t}
            for name in _TRUTH_FIELDS:
                width = {"q_ib": 4, "clock_bias": 0, "clock_drift": 0}.get(name, 3)
                shape = (len(t),) if width == 0 else (len(t), width)
                fields[name] = read_array(path, g, name, lambda s, shape=shape: s == shape, str(shape))
            log.truth = Truth(**fields)
    return log


def has_group(path: str | os.PathLike, group: str) -> bool:
    """True when the HDF5 file at ``path`` holds ``group`` (cheap check without reading data)."""
    with h5py.File(path, "r") as h5:
        return group in h5
