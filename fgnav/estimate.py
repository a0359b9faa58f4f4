"""Estimate file: what every estimator writes and the evaluation reads (DESIGN.md "Files").

Root attributes ``format = "fgnav-estimate"``, ``version = 1``, ``epoch_gps_s``, ``method``, ``run_log``,
``wall_time_s`` and any estimator-specific extras (gating counts, per-update latency, ...). Datasets ``t``,
``r_eci``, ``v_eci``, ``q_ib``, ``gyro_bias``, ``accel_bias``, ``clock_bias`` (m), ``clock_drift`` (m/s),
1-sigma ``sigma_r`` (N,3) m, ``sigma_v`` (N,3) m/s, ``sigma_att`` (N,3) rad (body-frame dtheta, right
perturbation R_true = R_est Exp(dtheta)); the 3x3 covariance blocks ``cov_r`` (N,3,3) m^2, ``cov_v`` (N,3,3)
(m/s)^2 and ``cov_att`` (N,3,3) rad^2 (the same body-frame dtheta), written by every method so that every
estimate is judged by the same NEES; optionally the full ``cov`` (N,n,n) with attribute ``state_order``.
Group ``/monitor`` (optional): per-epoch and per-measurement status arrays (see ``MONITOR_FIELDS``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

import numpy as np

from fgnav.errors import FgnavInputError
from fgnav.h5io import atomic_h5, open_checked, read_array, read_attrs, write_attrs, write_dataset

FORMAT = "fgnav-estimate"
VERSION = 2

_FIELDS = {
    "r_eci": (3, "m"),
    "v_eci": (3, "m/s"),
    "q_ib": (4, "1"),
    "gyro_bias": (3, "rad/s"),
    "accel_bias": (3, "m/s^2"),
    "clock_bias": (0, "m"),
    "clock_drift": (0, "m/s"),
    "sigma_r": (3, "m"),
    "sigma_v": (3, "m/s"),
    "sigma_att": (3, "rad"),
}
_BLOCKS = {"cov_r": "m^2", "cov_v": "(m/s)^2", "cov_att": "rad^2"}
#: NaN in these means "not estimated" (covariances switched off; no clock without GNSS).
_MAY_BE_NAN = ("sigma_r", "sigma_v", "sigma_att", "clock_bias", "clock_drift")

#: Monitor arrays: per epoch (``t``, ``n_gnss_used``, ``n_gnss_rejected``, ``star_used``, ``cov_min_eig``,
#: ``cov_asymmetry``, ``cov_condition``) and per measurement (``meas_t``, ``meas_prn``, ``meas_kind``
#: (:class:`MeasKind`), ``meas_status`` (:class:`MeasStatus`), ``meas_nis``, ``meas_residual``, ``meas_weight``,
#: and, optional (those of ``OPTIONAL_MONITOR_FIELDS``), ``meas_elevation`` (rad, of the satellite seen from the
#: estimated receiver position, for residuals against elevation) and ``meas_arc`` (the carrier-phase arc of a
#: CARRIER_PHASE row, -1 for other rows).
MONITOR_FIELDS = ("t", "n_gnss_used", "n_gnss_rejected", "star_used", "cov_min_eig", "cov_asymmetry",
                  "cov_condition", "meas_t", "meas_prn", "meas_kind", "meas_status", "meas_nis", "meas_residual",
                  "meas_weight", "meas_elevation", "meas_arc")
#: Monitor fields an estimator may leave out.
OPTIONAL_MONITOR_FIELDS = ("meas_elevation", "meas_arc")


class MeasKind(IntEnum):
    """What a per-measurement monitor row is (``meas_kind``); ``meas_prn`` holds the PRN or the star's number."""

    PSEUDORANGE = 0
    PSEUDORANGE_RATE = 1
    STAR = 2
    STAR_VECTOR = 3
    CARRIER_PHASE = 4


class MeasStatus(IntEnum):
    """What the estimator did with a measurement (``meas_status``), the same for every method.

    USED: in the solution with its full weight, or a robust weight of at least :data:`REJECT_WEIGHT`;
    GATED: refused by a test (innovation gate, screening, fault exclusion); DOWNWEIGHTED: a robust loss
    applied a weight below :data:`REJECT_WEIGHT`; UNUSED: not processed (option off, no state at its time,
    not finite). ``n_gnss_rejected`` counts GATED and DOWNWEIGHTED pseudoranges: those the estimator did not use.
    """

    USED = 0
    GATED = 1
    DOWNWEIGHTED = 2
    UNUSED = 3


#: A measurement down-weighted by a robust loss below this weight (1 = full weight) counts as rejected.
REJECT_WEIGHT = 0.1


@dataclass
class Estimate:
    """An estimated trajectory with its 1-sigma uncertainties."""

    method: str
    epoch_gps_s: int
    t: np.ndarray
    r_eci: np.ndarray
    v_eci: np.ndarray
    q_ib: np.ndarray
    gyro_bias: np.ndarray
    accel_bias: np.ndarray
    clock_bias: np.ndarray
    clock_drift: np.ndarray
    sigma_r: np.ndarray
    sigma_v: np.ndarray
    sigma_att: np.ndarray
    cov_r: np.ndarray
    cov_v: np.ndarray
    cov_att: np.ndarray
    cov: np.ndarray | None = None
    state_order: str | None = None
    run_log: str = ""
    wall_time_s: float = float("nan")
    attrs: dict = field(default_factory=dict)
    monitor: dict[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        for name, (width, _) in _FIELDS.items():
            arr = np.asarray(getattr(self, name), dtype=float)
            expected = (n,) if width == 0 else (n, width)
            if arr.shape != expected:
                raise ValueError(f"Estimate.{name} has shape {arr.shape}, expected {expected}")
            setattr(self, name, arr)
        for name in _BLOCKS:
            block = np.asarray(getattr(self, name), dtype=float)
            if block.shape != (n, 3, 3):
                raise ValueError(f"Estimate.{name} has shape {block.shape}, expected {(n, 3, 3)}")
            setattr(self, name, block)
        self.t = np.asarray(self.t, dtype=float)


def write_estimate(path: str | os.PathLike, est: Estimate) -> Path:
    """Write ``est`` to ``path`` atomically (temporary name, then ``os.replace``)."""
    path = Path(path)
    with atomic_h5(path) as h5:
        h5.attrs["format"] = FORMAT
        h5.attrs["version"] = VERSION
        h5.attrs["epoch_gps_s"] = np.int64(est.epoch_gps_s)
        h5.attrs["method"] = est.method
        h5.attrs["run_log"] = str(est.run_log)
        h5.attrs["wall_time_s"] = float(est.wall_time_s)
        write_attrs(h5, est.attrs)
        write_dataset(h5, "t", est.t, "s")
        for name, (_, units) in _FIELDS.items():
            write_dataset(h5, name, getattr(est, name), units)
        for name, units in _BLOCKS.items():
            write_dataset(h5, name, getattr(est, name), units)
        if est.cov is not None:
            write_dataset(h5, "cov", est.cov, "SI (see state_order)")
            h5["cov"].attrs["state_order"] = est.state_order or ""
        if est.monitor:
            g = h5.create_group("monitor")
            for name, value in est.monitor.items():
                write_dataset(g, name, value, {"t": "s", "meas_t": "s", "meas_elevation": "rad"}.get(name, "1"))
    return path


def read_estimate(path: str | os.PathLike, load_cov: bool = True) -> Estimate:
    """Read and check an estimate file; errors name the file and dataset."""
    path = Path(path)
    with open_checked(path, FORMAT, (VERSION,)) as h5:
        attrs = read_attrs(h5)
        t = read_array(path, h5, "t", lambda s: len(s) == 1, "(N,)")
        if t.size and np.any(np.diff(t) <= 0):
            raise FgnavInputError(f"{path}: dataset '/t' is not strictly increasing")
        values = {}
        for name, (width, _) in _FIELDS.items():
            shape = (len(t),) if width == 0 else (len(t), width)
            values[name] = read_array(path, h5, name, lambda s, shape=shape: s == shape, str(shape),
                                      finite=name not in _MAY_BE_NAN)
        for name in _BLOCKS:
            values[name] = read_array(path, h5, name, lambda s: s == (len(t), 3, 3), f"({len(t)}, 3, 3)",
                                      finite=False)
        cov = state_order = None
        if load_cov and "cov" in h5:
            cov = h5["cov"][()]
            state_order = h5["cov"].attrs.get("state_order")
            if isinstance(state_order, bytes):
                state_order = state_order.decode()
        monitor = {k: v[()] for k, v in h5["monitor"].items()} if "monitor" in h5 else None
        core = ("format", "version", "epoch_gps_s", "method", "run_log", "wall_time_s")
        if "method" not in attrs:
            raise FgnavInputError(f"{path}: root attribute 'method' is missing")
        return Estimate(
            method=str(attrs["method"]),
            epoch_gps_s=int(attrs["epoch_gps_s"]),
            t=t,
            cov=cov,
            state_order=state_order,
            run_log=str(attrs.get("run_log", "")),
            wall_time_s=float(attrs.get("wall_time_s", float("nan"))),
            attrs={k: v for k, v in attrs.items() if k not in core},
            monitor=monitor,
            **values,
        )
