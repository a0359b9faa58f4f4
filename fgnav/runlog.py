"""Run log: the HDF5 file between the simulator (or a real-data importer) and the estimators.

Schema (DESIGN.md "Files"), root attributes ``format = "fgnav-runlog"``, ``version = 1``, ``epoch_gps_s``
(int GPS seconds of the run start), optional ``scenario`` (TOML text), ``seed``, ``duration_s``.
Every time dataset ``t`` is float64 seconds since ``epoch_gps_s``. Groups, all optional except ``/initial``:

- ``/imu``: ``t`` (N), ``gyro`` (N,3) rad/s, ``accel`` (N,3) m/s^2 specific force, body frame; attributes
  :class:`ImuSpec`.
- ``/gnss``: ``t`` (M) receive time (GPST), ``prn`` (M), ``pseudorange`` (M) m, ``pseudorange_rate`` (M) m/s,
  simulated logs also ``sat_pos_eci`` (M,3) and ``sat_clock`` (M) m; attributes :class:`GnssSpec`.
  ``/gnss/ephemeris``: one dataset per broadcast parameter; ``/gnss/precise``: SP3 orbit and clock tables.
- ``/obs`` (GNSS observation records, :class:`ObsLog`; real receiver logs and simulated dual-frequency logs):
  one row per epoch and satellite, ``t`` (M) GPS receive time, ``t_tag`` (M) the receiver's time tag,
  ``system`` (M) ASCII system letter, ``prn`` (M); ``/obs/values/<code>`` (M) per observation type, NaN where
  absent (code in m, phase in cycles, Doppler in Hz, SNR in dB-Hz), ``/obs/lli/<code>`` and ``/obs/ssi/<code>``
  (M) int8 loss-of-lock and signal-strength flags; attributes :class:`ObsSpec`. ``/gnss/products``: satellite
  antenna offsets and code biases (:mod:`fgnav.gnss.products`); ``/gnss/clock``: RINEX clock tables.
- ``/star``: ``t`` (S), ``q_ib`` (S,4), optional ``cov`` (S,3,3) rad^2 body frame; attributes :class:`StarSpec`.
- ``/star_vectors`` (star-image tracker, :class:`StarVectorLog`): ``t``, ``frame``, ``body``, ``catalog``,
  ``sigma``, ``hip``.
- ``/initial``: the navigation system's initial estimate at t = 0 and its 1-sigma uncertainty.
- ``/truth``: ``t``, ``r_eci``, ``v_eci``, ``q_ib``, ``w_ib_b``, ``gyro_bias``, ``accel_bias``, ``clock_bias`` (m),
  ``clock_drift`` (m/s); further truth (``Truth.extra``) as datasets or subgroups of columns, e.g. the simulated
  carrier phase's ``phase_arcs``, ``phase_slips``, ``phase_arc`` and ``phase_windup_cycles`` (per /obs row).

Measurements are absent where a sensor is out; nothing marks an outage but the missing rows.

Storage (:func:`fgnav.h5io.storage_options`): the columns of the sensor groups and of ``/truth`` are chunked by
time and compressed losslessly with Blosc (LZ4, bit shuffle; readers need the ``hdf5plugin`` filters, which
``fgnav.h5io`` registers); a quantised accelerometer is stored as int32 counts with the resolution in the
dataset's ``lsb`` attribute (:func:`fgnav.h5io.write_counts`). ``read_runlog(path, window=(t0, t1))`` reads the
rows of one time window only.

Each group is a typed record (:class:`ImuLog`, :class:`GnssLog`, :class:`ObsLog`, :class:`StarLog`,
:class:`StarVectorLog`)
whose ``read`` checks it once (shapes, units, sorted time, complete and bounded sensor specification,
positive-definite covariances), with the file, group and field in the error; estimators trust the records
and never re-check them. Attributes beyond the specification (simulator settings, image statistics) are kept
as the record's ``info``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import h5py
import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.h5io import (
    atomic_h5,
    open_checked,
    read_array,
    read_attrs,
    time_rows,
    write_attrs,
    write_counts,
    write_dataset,
)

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


def _col(shape) -> bool:
    return len(shape) == 1


def _where(path: Path | None, group: str, name: str) -> str:
    return f"{path}: '/{group}' attribute '{name}'"


def _spec_from_attrs(cls, path: Path | None, group: str, attrs: dict):
    """Build a frozen spec dataclass from a group's attributes: every field present, finite and within the
    bound its metadata states (``positive``, ``nonnegative``, ``shape``), else an error naming file, group,
    attribute and value."""
    values = {}
    for f in fields(cls):
        if f.name not in attrs:
            raise FgnavInputError(f"{_where(path, group, f.name)} is missing ({f.metadata.get('doc', f.name)})")
        raw = attrs[f.name]
        kind = f.metadata.get("kind", "float")
        if kind == "str":
            values[f.name] = str(raw)
            continue
        arr = np.asarray(raw, dtype=float) if not isinstance(raw, str) else None
        shape = f.metadata.get("shape", ())
        if arr is None or arr.shape != shape or not np.all(np.isfinite(arr)):
            raise FgnavInputError(f"{_where(path, group, f.name)} is {raw!r}; expected finite values of shape {shape}")
        bound = f.metadata.get("bound")
        raw = raw.tolist() if isinstance(raw, np.ndarray) else raw
        if bound == "positive" and not np.all(arr > 0):
            raise FgnavInputError(f"{_where(path, group, f.name)} is {raw!r}; must be > 0")
        if bound == "nonnegative" and not np.all(arr >= 0):
            raise FgnavInputError(f"{_where(path, group, f.name)} is {raw!r}; must be >= 0")
        if bound == "unit" and abs(float(np.linalg.norm(arr)) - 1.0) > 1e-6:
            raise FgnavInputError(f"{_where(path, group, f.name)} is {raw!r}; must be a unit quaternion")
        values[f.name] = float(arr) if shape == () else arr
    return cls(**values)


def _spec_attrs(spec) -> dict:
    return {f.name: getattr(spec, f.name) for f in fields(spec)}


def _meta(doc: str, bound: str | None = None, shape: tuple = (), kind: str = "float") -> dict:
    return {"doc": doc, "bound": bound, "shape": shape, "kind": kind}


@dataclass(frozen=True)
class ImuSpec:
    """What the navigation system knows of its IMU (SI; white-noise sigmas are per sample)."""

    rate_hz: float = field(metadata=_meta("sample rate, Hz", "positive"))
    gyro_noise_sigma: float = field(metadata=_meta("gyro white noise per sample, rad/s", "positive"))
    accel_noise_sigma: float = field(metadata=_meta("accelerometer white noise per sample, m/s^2", "positive"))
    gyro_bias_sigma: float = field(metadata=_meta("gyro Markov bias stationary sigma, rad/s", "nonnegative"))
    gyro_bias_tau_s: float = field(metadata=_meta("gyro bias correlation time, s", "positive"))
    accel_bias_sigma: float = field(metadata=_meta("accelerometer Markov bias sigma, m/s^2", "nonnegative"))
    accel_bias_tau_s: float = field(metadata=_meta("accelerometer bias correlation time, s", "positive"))
    gyro_range: float = field(metadata=_meta("gyro measurement range, rad/s", "positive"))
    accel_resolution: float = field(metadata=_meta("accelerometer quantisation step, m/s^2 (0: none)",
                                                   "nonnegative"))


@dataclass(frozen=True)
class GnssSpec:
    """What the navigation system knows of its GNSS receiver (SI)."""

    rate_hz: float = field(metadata=_meta("measurement epoch rate, Hz", "positive"))
    pseudorange_sigma: float = field(metadata=_meta("pseudorange noise, m", "positive"))
    pseudorange_rate_sigma: float = field(metadata=_meta("pseudorange-rate noise, m/s", "positive"))
    lever_arm_b: np.ndarray = field(metadata=_meta("antenna phase centre in the body frame, m", shape=(3,)))
    clock_q_bias: float = field(metadata=_meta("clock bias white PSD, m^2/s", "nonnegative"))
    clock_q_drift: float = field(metadata=_meta("clock drift white PSD, m^2/s^3", "nonnegative"))
    clock_beta: float = field(metadata=_meta("clock drift Markov rate (0: random walk), 1/s", "nonnegative"))
    ephemeris_source: str = field(metadata=_meta("where the satellite orbits come from", kind="str"))


@dataclass(frozen=True)
class ObsSpec:
    """What the estimators need to know about a GNSS observation log (``/obs`` attributes)."""

    antenna_offset_b: np.ndarray = field(metadata=_meta(
        "receiver antenna phase centre minus centre of mass, body frame (m)", shape=(3,)))
    attitude_model: str = field(metadata=_meta(
        "body attitude when the log has none: nominal-leading, nominal-trailing, lvlh or file", kind="str"))
    time_tags: str = field(metadata=_meta(
        "what the file's epochs were: 'gps' (GPS time) or 'receiver' (receiver time, corrected into t)",
        kind="str"))
    interval_s: float = field(metadata=_meta("nominal observation interval (s)", "positive"))


ATTITUDE_MODELS = ("nominal-leading", "nominal-trailing", "lvlh", "file")
TIME_TAGS = ("gps", "receiver")


@dataclass(frozen=True)
class StarSpec:
    """What the navigation system knows of its star tracker: sensor-frame noise and mount (SI)."""

    rate_hz: float = field(metadata=_meta("output rate, Hz", "positive"))
    sigma_cross: float = field(metadata=_meta("cross-boresight noise, rad", "positive"))
    sigma_roll: float = field(metadata=_meta("noise about the boresight, rad", "positive"))
    q_bs: np.ndarray = field(metadata=_meta("sensor -> body quaternion [w, x, y, z]", "unit", (4,)))


class _SensorGroup:
    """A sensor's group: its datasets, its specification (``spec``) and descriptive attributes (``info``)."""

    spec: object
    info: dict

    def file_attrs(self) -> dict:
        """Spec and info as one flat dict, the group's attributes in the file."""
        return {**_spec_attrs(self.spec), **self.info}


@dataclass
class ImuLog(_SensorGroup):
    """Strapdown IMU samples in the body frame: ``t`` (N) s, ``gyro`` (N,3) rad/s, ``accel`` (N,3) m/s^2."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    spec: ImuSpec
    info: dict = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path, g: h5py.Group, window: tuple[float, float] | None = None) -> ImuLog:
        """Read and check ``/imu`` (the samples in ``window`` [t0, t1) only, when given): shapes, time sorted,
        the spec complete."""
        rows = time_rows(g["t"], window) if "t" in g else None
        t = _read_time(path, g, "imu", rows)
        n = (len(t), 3)
        attrs = read_attrs(g)
        spec = _spec_from_attrs(ImuSpec, path, "imu", attrs)
        return cls(t=t, gyro=read_array(path, g, "gyro", lambda s: s == n, str(n), rows=rows),
                   accel=read_array(path, g, "accel", lambda s: s == n, str(n), rows=rows), spec=spec,
                   info=_info(attrs, ImuSpec))

    def write(self, g: h5py.Group) -> None:
        """Write ``/imu``, compressed by time; a quantised accelerometer's samples as exact counts of its
        resolution (:func:`fgnav.h5io.write_counts`)."""
        write_attrs(g, self.file_attrs())
        write_dataset(g, "t", self.t, UNITS["t"], compress=True)
        write_dataset(g, "gyro", self.gyro, UNITS["gyro"], compress=True)
        if not write_counts(g, "accel", self.accel, float(self.spec.accel_resolution), UNITS["accel"]):
            write_dataset(g, "accel", self.accel, UNITS["accel"], compress=True)


@dataclass
class GnssLog(_SensorGroup):
    """GPS pseudorange and pseudorange-rate measurements, one row per satellite per epoch, sorted by time."""

    t: np.ndarray
    prn: np.ndarray
    pseudorange: np.ndarray
    pseudorange_rate: np.ndarray
    spec: GnssSpec
    sat_pos_eci: np.ndarray | None = None
    sat_clock: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path, g: h5py.Group, window: tuple[float, float] | None = None) -> GnssLog:
        """Read and check ``/gnss`` (the rows in ``window`` only, when given): one length for every column,
        time sorted, the spec complete."""
        rows = time_rows(g["t"], window)
        t = _read_time(path, g, "gnss", rows)
        m1 = lambda s: s == (len(t),)  # noqa: E731
        attrs = read_attrs(g)
        return cls(
            t=t,
            prn=read_array(path, g, "prn", m1, f"({len(t)},)", rows=rows).astype(np.int64),
            pseudorange=read_array(path, g, "pseudorange", m1, f"({len(t)},)", rows=rows),
            pseudorange_rate=read_array(path, g, "pseudorange_rate", m1, f"({len(t)},)", rows=rows),
            spec=_spec_from_attrs(GnssSpec, path, "gnss", attrs),
            sat_pos_eci=read_array(path, g, "sat_pos_eci", lambda s: s == (len(t), 3), f"({len(t)}, 3)",
                                   required=False, rows=rows),
            sat_clock=read_array(path, g, "sat_clock", m1, f"({len(t)},)", required=False, rows=rows),
            info=_info(attrs, GnssSpec),
        )

    def write(self, g: h5py.Group) -> None:
        write_attrs(g, self.file_attrs())
        for name in ("t", "prn", "pseudorange", "pseudorange_rate", "sat_pos_eci", "sat_clock"):
            value = getattr(self, name)
            if value is not None:
                write_dataset(g, name, value, UNITS[name], compress=True)


OBS_UNITS = {"C": "m", "P": "m", "L": "cycles", "D": "Hz", "S": "dB-Hz"}


def obs_units(code: str) -> str:
    """Units of an observation type by its first letter (RINEX 2 and 3 codes: C1, P2, L1C, D1, S2W, ...)."""
    return OBS_UNITS.get(code[:1], "1")


@dataclass
class ObsLog(_SensorGroup):
    """GNSS observation records, one row per epoch and satellite, sorted by time (then system and PRN).

    ``values``/``lli``/``ssi`` map an observation code as the source names it (RINEX 2 ``C1``, ``P2``, ``L1``;
    RINEX 3 ``C1C``, ``L2W``, ...) to a column of length M; a value absent from the file is NaN, a flag absent
    is 0. ``t`` is GPS receive time; ``t_tag`` the epoch as tagged by the receiver (equal to ``t`` when
    ``spec.time_tags == 'gps'``)."""

    t: np.ndarray
    t_tag: np.ndarray
    system: np.ndarray
    prn: np.ndarray
    values: dict[str, np.ndarray]
    spec: ObsSpec
    lli: dict[str, np.ndarray] = field(default_factory=dict)
    ssi: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.spec.attitude_model not in ATTITUDE_MODELS:
            raise FgnavInputError(f"/obs attribute 'attitude_model' is {self.spec.attitude_model!r}; "
                                  f"expected one of {', '.join(ATTITUDE_MODELS)}")
        if self.spec.time_tags not in TIME_TAGS:
            raise FgnavInputError(f"/obs attribute 'time_tags' is {self.spec.time_tags!r}; "
                                  f"expected one of {', '.join(TIME_TAGS)}")

    def __len__(self) -> int:
        return len(self.t)

    def gps_rows(self) -> np.ndarray:
        """Boolean mask of the GPS rows."""
        return self.system == ord("G")

    @classmethod
    def read(cls, path: Path, g: h5py.Group, window: tuple[float, float] | None = None) -> ObsLog:
        """Read and check ``/obs`` (the rows in ``window`` only, when given): one length for every column,
        time sorted, known attitude model and tags."""
        rows = time_rows(g["t"], window) if "t" in g else None
        t = _read_time(path, g, "obs", rows)
        shape = (len(t),)
        m1 = lambda s: s == shape  # noqa: E731
        attrs = read_attrs(g)
        columns = {}
        for sub in ("values", "lli", "ssi"):
            columns[sub] = {}
            if sub in g:
                for code in g[sub]:
                    # an observation absent from the file is NaN (values); flags are always finite
                    columns[sub][code] = read_array(path, g[sub], code, m1, str(shape), finite=sub != "values",
                                                    rows=rows)
        try:
            return cls(t=t, t_tag=read_array(path, g, "t_tag", m1, str(shape), rows=rows),
                       system=read_array(path, g, "system", m1, str(shape), rows=rows).astype(np.uint8),
                       prn=read_array(path, g, "prn", m1, str(shape), rows=rows).astype(np.int64),
                       values={k: v.astype(float) for k, v in columns["values"].items()},
                       lli={k: v.astype(np.int8) for k, v in columns["lli"].items()},
                       ssi={k: v.astype(np.int8) for k, v in columns["ssi"].items()},
                       spec=_spec_from_attrs(ObsSpec, path, "obs", attrs), info=_info(attrs, ObsSpec))
        except FgnavInputError as exc:
            if str(exc).startswith("/obs"):
                raise FgnavInputError(f"{path}: {exc}") from None
            raise

    def write(self, g: h5py.Group) -> None:
        write_attrs(g, self.file_attrs())
        write_dataset(g, "t", self.t, "s", compress=True)
        write_dataset(g, "t_tag", self.t_tag, "s", compress=True)
        write_dataset(g, "system", self.system.astype(np.uint8), "ASCII", compress=True)
        write_dataset(g, "prn", self.prn.astype(np.int16), "1", compress=True)
        for sub, table in (("values", self.values), ("lli", self.lli), ("ssi", self.ssi)):
            sg = g.create_group(sub)
            for code, column in table.items():
                write_dataset(sg, code, column, obs_units(code) if sub == "values" else "1", compress=True)


def _read_time(path: Path, g: h5py.Group, group: str, rows: slice | None = None) -> np.ndarray:
    """A group's ``t`` (1-D, finite, sorted in time; ``rows`` of it only, when given)."""
    t = read_array(path, g, "t", _col, "(N,)", rows=rows)
    _check_times(path, group, t)
    return t


def _checked_covariances(path: Path | None, where: str, cov: np.ndarray) -> np.ndarray:
    """(S,3,3) covariances symmetrised; each finite and positive definite, else an error naming the row."""
    c = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    bad = ~np.all(np.isfinite(c), axis=(1, 2))
    bad[~bad] = np.linalg.eigvalsh(c[~bad])[:, 0] <= 0
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise FgnavInputError(f"{path}: '{where}' row {j} is not a positive-definite covariance: {cov[j].tolist()}")
    return c


@dataclass
class StarLog(_SensorGroup):
    """Star-tracker attitudes q_ib (body -> J2000), optional per-frame body-frame covariance ``cov`` (S,3,3)
    rad^2 (star-image tracker; symmetric positive definite, checked at read)."""

    t: np.ndarray
    q_ib: np.ndarray
    spec: StarSpec
    cov: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @classmethod
    def read(cls, path: Path, g: h5py.Group, window: tuple[float, float] | None = None) -> StarLog:
        """Read and check ``/star`` (the frames in ``window`` only, when given): shapes, time sorted,
        covariances positive definite, the spec complete."""
        rows = time_rows(g["t"], window) if "t" in g else None
        t = _read_time(path, g, "star", rows)
        cov = read_array(path, g, "cov", lambda s: s == (len(t), 3, 3), f"({len(t)}, 3, 3)", required=False,
                         rows=rows)
        if cov is not None:
            cov = _checked_covariances(path, "/star/cov", cov)
        attrs = read_attrs(g)
        return cls(t=t, q_ib=read_array(path, g, "q_ib", lambda s: s == (len(t), 4), f"({len(t)}, 4)", rows=rows),
                   spec=_spec_from_attrs(StarSpec, path, "star", attrs), cov=cov, info=_info(attrs, StarSpec))

    def write(self, g: h5py.Group) -> None:
        write_attrs(g, self.file_attrs())
        write_dataset(g, "t", self.t, "s", compress=True)
        write_dataset(g, "q_ib", self.q_ib, "1", compress=True)
        if self.cov is not None:
            write_dataset(g, "cov", self.cov, "rad^2", compress=True)


@dataclass
class StarVectorLog:
    """Identified star directions of a star-image tracker, one row per star, sorted by frame time.

    ``t`` (K,) frame time s, ``frame`` (K,) frame index, ``body`` (K,3) measured body-frame unit vectors,
    ``catalog`` (K,3) J2000 catalog unit vectors, ``sigma`` (K,) rad per tangent axis (> 0), ``hip`` (K,)
    catalog numbers (0 when unknown). Body and catalog vectors are normalised at read.
    """

    t: np.ndarray
    frame: np.ndarray
    body: np.ndarray
    catalog: np.ndarray
    sigma: np.ndarray
    hip: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def frame_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct frame times and row bounds: the rows of frame i are ``bounds[i]:bounds[i + 1]``."""
        t_unique, start = np.unique(self.t, return_index=True)
        return t_unique, np.append(start, len(self.t))

    @classmethod
    def from_arrays(cls, path: Path | None, arrays: dict[str, np.ndarray]) -> StarVectorLog:
        """Check and normalise the columns (``frame`` and ``hip`` optional); errors name the file and dataset."""
        for name in ("t", "body", "catalog", "sigma"):
            if name not in arrays:
                raise FgnavInputError(f"{path}: dataset '/star_vectors/{name}' is missing")
        t = np.asarray(arrays["t"], float)
        n = len(t)
        cols = {"t": t}
        for name, shape, dtype in (("body", (n, 3), float), ("catalog", (n, 3), float), ("sigma", (n,), float),
                                   ("frame", (n,), np.int64), ("hip", (n,), np.int64)):
            if name not in arrays:
                cols[name] = (np.unique(t, return_inverse=True)[1] if name == "frame" else np.zeros(n)).astype(dtype)
                continue
            arr = np.asarray(arrays[name])
            if arr.shape != shape:
                raise FgnavInputError(f"{path}: dataset '/star_vectors/{name}' has shape {arr.shape}, expected {shape}")
            cols[name] = arr.astype(dtype)
        if t.ndim != 1:
            raise FgnavInputError(f"{path}: dataset '/star_vectors/t' has shape {t.shape}, expected (K,)")
        _check_times(path, "star_vectors", t)
        sigma = cols["sigma"]
        if n and not np.all(np.isfinite(sigma) & (sigma > 0)):
            j = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)))[0])
            raise FgnavInputError(f"{path}: dataset '/star_vectors/sigma' row {j} is {float(sigma[j])!r}; "
                                  "needs > 0 rad")
        for name in ("body", "catalog"):
            norm = np.linalg.norm(cols[name], axis=1, keepdims=True)
            if n and not np.all(np.isfinite(norm) & (norm > 0)):
                j = int(np.flatnonzero(~(np.isfinite(norm[:, 0]) & (norm[:, 0] > 0)))[0])
                raise FgnavInputError(f"{path}: dataset '/star_vectors/{name}' row {j} is not a direction")
            cols[name] = cols[name] / norm if n else cols[name]
        return cls(**cols)

    def write(self, g: h5py.Group) -> None:
        for name in ("t", "frame", "body", "catalog", "sigma", "hip"):
            write_dataset(g, name, getattr(self, name), UNITS.get(name, "1"), compress=True)


def _info(attrs: dict, spec_cls) -> dict:
    """Descriptive attributes of a group beyond its spec (simulator settings, image statistics)."""
    names = {f.name for f in fields(spec_cls)}
    return {k: v for k, v in attrs.items() if k not in names}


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
    #: Further truth an estimator must recover, by /truth name: an array, or a table (dict of equal-length
    #: columns) written as a subgroup (simulated carrier phase: ``phase_arcs``, ``phase_slips``, ...).
    extra: dict = field(default_factory=dict)


def _extra_units(name: str) -> str:
    """Units of a /truth extra column by its name: times in s (``t``, ``t_*``, ``*_s``), ``*_m`` in m, cycles,
    else 1 (``fault_rows/error`` mixes units by row kind: see fgnav.faults)."""
    if name == "t" or name.startswith("t_") or name.endswith("_s"):
        return "s"
    if name.endswith("_m"):
        return "m"
    return "cycles" if name.endswith("_cycles") or name in ("dn1", "dn2") else "1"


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
    products: dict[str, np.ndarray] | None = None
    clock_tables: dict[str, np.ndarray] | None = None
    obs: ObsLog | None = None
    star: StarLog | None = None
    star_vectors: StarVectorLog | None = None
    truth: Truth | None = None
    attrs: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def duration_s(self) -> float:
        """Run length from the root attribute, else from the latest time in any group."""
        if "duration_s" in self.attrs:
            return float(self.attrs["duration_s"])
        ends = [g.t[-1] for g in (self.imu, self.gnss, self.obs, self.star, self.truth) if g is not None and len(g.t)]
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
            log.imu.write(h5.create_group("imu"))
        if log.obs is not None:
            log.obs.write(h5.create_group("obs"))
        if log.gnss is not None or log.obs is not None:
            g = h5.create_group("gnss")
            if log.gnss is not None:
                log.gnss.write(g)
            if log.ephemeris is not None:
                e = g.create_group("ephemeris")
                write_attrs(e, log.ephemeris_attrs)
                for name, value in log.ephemeris.items():
                    write_dataset(e, name, value, "IS-GPS-200")
            if log.precise_orbit is not None:
                p = g.create_group("precise")
                for name, value in log.precise_orbit.items():
                    write_dataset(p, name, value, "SP3")
            for group_name, table in (("products", log.products), ("clock", log.clock_tables)):
                if table is not None:
                    sub = g.create_group(group_name)
                    for name, value in table.items():
                        write_dataset(sub, name, value, "see fgnav.gnss.products")
        if log.star is not None:
            log.star.write(h5.create_group("star"))
        if log.star_vectors is not None:
            log.star_vectors.write(h5.create_group("star_vectors"))
        if log.truth is not None:
            g = h5.create_group("truth")
            write_dataset(g, "t", log.truth.t, "s", compress=True)
            for name in _TRUTH_FIELDS:
                write_dataset(g, name, getattr(log.truth, name), UNITS[name], compress=True)
            for name, value in log.truth.extra.items():
                if isinstance(value, dict):
                    sub = g.create_group(name)
                    for column, data in value.items():
                        write_dataset(sub, column, data, _extra_units(column), compress=True)
                else:
                    write_dataset(g, name, value, _extra_units(name), compress=True)
    return path


def _check_times(path: Path, group: str, t: np.ndarray) -> None:
    if t.size and np.any(np.diff(t) < 0):
        k = int(np.argmax(np.diff(t) < 0))
        raise FgnavInputError(f"{path}: dataset '/{group}/t' is not sorted in time (row {k + 1}: {t[k + 1]!r})")


def read_runlog(path: str | os.PathLike, load_truth: bool = True,
                window: tuple[float, float] | None = None, imu_samples: bool = True) -> RunLog:
    """Read and check a run log; raises FgnavInputError naming the file and dataset on any defect.

    ``window`` (t0, t1) s: only the rows of the time series (``/imu``, ``/gnss``, ``/obs``, ``/star``,
    ``/star_vectors``, ``/truth``) with t0 <= t < t1 are read from the file (:func:`fgnav.h5io.time_rows`);
    tables without time (ephemeris, products, ``/initial``) whole, and the truth's per-row extras are left out.
    Estimators that stream a long log read it window by window (:func:`log_span`). ``imu_samples=False``: the
    ``/imu`` record holds its specification and no sample (a reader that takes the samples window by window)."""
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
            log.imu = ImuLog.read(path, h5["imu"], window if imu_samples else (-np.inf, -np.inf))
        if "obs" in h5:
            log.obs = ObsLog.read(path, h5["obs"], window)
        if "gnss" in h5:
            g = h5["gnss"]
            if "t" in g:
                log.gnss = GnssLog.read(path, g, window)
            if "ephemeris" in g:
                log.ephemeris = {k: v[()] for k, v in g["ephemeris"].items()}
                log.ephemeris_attrs = read_attrs(g["ephemeris"])
            if "precise" in g:
                log.precise_orbit = {k: v[()] for k, v in g["precise"].items()}
            if "products" in g:
                log.products = {k: v[()] for k, v in g["products"].items()}
            if "clock" in g:
                log.clock_tables = {k: v[()] for k, v in g["clock"].items()}
        if "star" in h5:
            log.star = StarLog.read(path, h5["star"], window)
        if "star_vectors" in h5:
            g = h5["star_vectors"]
            rows = time_rows(g["t"], window) if "t" in g else slice(None)
            log.star_vectors = StarVectorLog.from_arrays(path, {k: v[rows] for k, v in g.items()})
        if load_truth and "truth" in h5:
            g = h5["truth"]
            rows = time_rows(g["t"], window) if "t" in g else None
            t = read_array(path, g, "t", _col, "(N,)", rows=rows)
            fields = {"t": t}
            for name in _TRUTH_FIELDS:
                width = {"q_ib": 4, "clock_bias": 0, "clock_drift": 0}.get(name, 3)
                shape = (len(t),) if width == 0 else (len(t), width)
                fields[name] = read_array(path, g, name, lambda s, shape=shape: s == shape, str(shape), rows=rows)
            extra = {}
            for name in g:
                if name == "t" or name in _TRUTH_FIELDS or window is not None:
                    continue
                item = g[name]
                extra[name] = ({k: v[()] for k, v in item.items()} if isinstance(item, h5py.Group) else item[()])
            log.truth = Truth(**fields, extra=extra)
    return log


def read_imu_window(path: str | os.PathLike, window: tuple[float, float]) -> ImuLog:
    """The ``/imu`` samples of the run log at ``path`` with t0 <= t < t1 only (checked as :meth:`ImuLog.read`)."""
    path = Path(path)
    with open_checked(path, FORMAT, (VERSION,)) as h5:
        if "imu" not in h5:
            raise FgnavInputError(f"{path}: group '/imu' is missing")
        return ImuLog.read(path, h5["imu"], window)


def log_span(path: str | os.PathLike) -> tuple[float, float]:
    """First and last time of the run log's time series (``/imu``, else ``/gnss``, ``/obs``, ``/star``), read from
    the file without loading the series: the span a windowed reader walks."""
    with open_checked(Path(path), FORMAT, (VERSION,)) as h5:
        for group in ("imu", "gnss", "obs", "star"):
            if group in h5 and "t" in h5[group] and len(h5[group]["t"]):
                t = h5[group]["t"]
                return float(t[0]), float(t[-1])
    raise FgnavInputError(f"{path}: no time series (/imu, /gnss, /obs or /star) to read")


def has_group(path: str | os.PathLike, group: str) -> bool:
    """True when the HDF5 file at ``path`` holds ``group`` (cheap check without reading data)."""
    with h5py.File(path, "r") as h5:
        return group in h5
