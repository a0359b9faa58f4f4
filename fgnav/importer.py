"""``fgnav import``: a receiver's RINEX observation file and its products -> a run log the estimators read.

What goes in (DESIGN.md "Real logs"): the observation records (``/obs``: every type per satellite and epoch,
with loss-of-lock and signal-strength flags), the orbits and clocks (SP3 ``/gnss/precise`` and/or broadcast
``/gnss/ephemeris``; RINEX clocks ``/gnss/clock`` when given), the satellite antenna offsets and code biases
(``/gnss/products``), the receiver antenna offset and attitude model (``/obs`` attributes), and ``/initial``
from a single-point fix of the first epochs.

Receive times. RINEX epochs are the receiver's time tags. A single-point solution of every epoch gives the
receiver clock b (m); the GPS receive time of each row is t = t_tag - b / c (GRACE-B's BlackJack tags are
already GPS time to 0.2 ns; a free-running receiver's are off by up to a millisecond, 7.6 m of orbit). The
code values are kept as recorded: they still carry b, which the estimators estimate.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgnav.attitude import orbit_frame_attitude, rotmat_to_quat
from fgnav.constants import SPEED_OF_LIGHT
from fgnav.errors import FgnavInputError
from fgnav.gnss.antex import read_antex
from fgnav.gnss.dcb import read_dcb
from fgnav.gnss.ephemeris import BroadcastEphemeris
from fgnav.gnss.products import SatelliteProducts
from fgnav.gnss.rinex import read_rinex_nav
from fgnav.gnss.rinex_clock import read_rinex_clock
from fgnav.gnss.rinex_obs import RinexObs, read_rinex_obs
from fgnav.gnss.sp3 import read_sp3
from fgnav.gnssobs.prepared import initial_orbit, prepare_code
from fgnav.runlog import ATTITUDE_MODELS, InitialState, ObsLog, ObsSpec, RunLog, write_runlog

log = logging.getLogger(__name__)

#: A receiver clock beyond this (s) means the file's epochs were receiver time, not GPS time.
RECEIVER_TIME_THRESHOLD_S = 1.0e-6


@dataclass(frozen=True)
class ImportInputs:
    """The files and vehicle facts of one import (paths as given; None: not used)."""

    obs: str
    sp3: str | None = None
    clk: str | None = None
    nav: str | None = None
    antex: str | None = None
    p1c1: str | None = None
    p1p2: str | None = None
    antenna_offset_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude: str = "lvlh"


def parse_vector(text: str, what: str) -> tuple[float, float, float]:
    """'X,Y,Z' -> three floats; FgnavInputError naming ``what`` otherwise."""
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)):
        raise FgnavInputError(f"{what} = {text!r}: expected three numbers X,Y,Z (m)")
    return values  # type: ignore[return-value]


def _obs_log(rinex: RinexObs, t: np.ndarray, spec: ObsSpec, source: str) -> ObsLog:
    header = rinex.header
    info = {"source_file": source, "rinex_version": float(rinex.version),
            "marker": str(header.get("marker") or ""), "receiver": str(header.get("receiver") or ""),
            "antenna": str(header.get("antenna") or ""),
            "rows_by_system": ",".join(f"{k}:{v}" for k, v in sorted(rinex.counts.items()) if len(k) == 1)}
    return ObsLog(t=t, t_tag=rinex.t_tag.copy(), system=rinex.system, prn=rinex.prn.astype(np.int64),
                  values=rinex.values, lli=rinex.lli, ssi=rinex.ssi, spec=spec, info=info)


def _products(inputs: ImportInputs, prns: np.ndarray, epoch_gps_s: int) -> dict[str, np.ndarray]:
    antex = read_antex(inputs.antex) if inputs.antex else None
    p1c1 = read_dcb(inputs.p1c1) if inputs.p1c1 else None
    p1p2 = read_dcb(inputs.p1p2) if inputs.p1p2 else None
    for dcb, kind, flag in ((p1c1, "P1-C1", "--dcb"), (p1p2, "P1-P2", "--dcb-p1p2")):
        if dcb is not None and dcb.kind != kind:
            raise FgnavInputError(f"{dcb.path}: {flag} expects a {kind} bias file, this one holds {dcb.kind}")
    return SatelliteProducts.build(prns, epoch_gps_s, antex=antex, p1c1=p1c1, p1p2=p1p2).to_datasets()


def _initial(prepared) -> InitialState:
    """``/initial``: the single-point state of the first epochs (:func:`fgnav.gnssobs.prepared.initial_orbit`),
    the nominal attitude, zero biases, and generous sigmas (the free-fall estimators start from their own fix)."""
    first, r, v = initial_orbit(prepared)
    q = rotmat_to_quat(orbit_frame_attitude(prepared.attitude_model, r[None], v[None]))[0]
    return InitialState(r_eci=r, v_eci=v, q_ib=q, gyro_bias=np.zeros(3), accel_bias=np.zeros(3),
                        clock_bias=float(prepared.spp.clock[first]), clock_drift=0.0, sigma_r=np.full(3, 10.0),
                        sigma_v=np.full(3, 0.5), sigma_att=np.full(3, 0.1), sigma_gyro_bias=np.full(3, 1e-5),
                        sigma_accel_bias=np.full(3, 1e-4), sigma_clock_bias=1e3, sigma_clock_drift=10.0)


def build_runlog(inputs: ImportInputs) -> RunLog:
    """The run log of an import (module docstring); nothing is written."""
    if inputs.attitude not in ATTITUDE_MODELS or inputs.attitude == "file":
        raise FgnavInputError(f"--attitude {inputs.attitude!r}: expected one of nominal-leading, nominal-trailing, "
                              f"lvlh (attitude files are not read yet)")
    if inputs.sp3 is None and inputs.nav is None:
        raise FgnavInputError("import: give the satellite orbits with --sp3 and/or --nav")
    rinex = read_rinex_obs(inputs.obs)
    epoch = int(rinex.epoch_gps_s)
    epochs = np.unique(rinex.t_tag)
    interval = rinex.header.get("interval") or (float(np.median(np.diff(epochs))) if epochs.size > 1 else 1.0)
    spec = ObsSpec(antenna_offset_b=np.asarray(inputs.antenna_offset_b, dtype=float),
                   attitude_model=inputs.attitude, time_tags="gps", interval_s=float(interval))
    out = RunLog(epoch_gps_s=epoch, initial=None, attrs={"source": "fgnav import", "obs_file": str(inputs.obs)})
    if inputs.sp3:
        out.precise_orbit = read_sp3(inputs.sp3).to_datasets()
        out.attrs["sp3_file"] = str(inputs.sp3)
    if inputs.nav:
        out.ephemeris = BroadcastEphemeris(read_rinex_nav(inputs.nav)).to_datasets()
        out.attrs["nav_file"] = str(inputs.nav)
    if inputs.clk:
        out.clock_tables = read_rinex_clock(inputs.clk).to_datasets()
        out.attrs["clock_file"] = str(inputs.clk)
    gps_prns = np.unique(rinex.prn[rinex.system == ord("G")])
    out.products = _products(inputs, gps_prns, epoch)
    out.obs = _obs_log(rinex, rinex.t_tag.copy(), spec, Path(inputs.obs).name)

    prepared = prepare_code(out)
    clock_s = prepared.spp.clock / SPEED_OF_LIGHT
    ok = np.isfinite(clock_s)
    if not ok.any():
        raise FgnavInputError(f"{inputs.obs}: no epoch has a single-point solution (four satellites with orbits, "
                              f"clocks and two-frequency code)")
    clock_at_tags = np.interp(rinex.t_tag, prepared.epochs[ok], clock_s[ok])
    if np.max(np.abs(clock_s[ok])) > RECEIVER_TIME_THRESHOLD_S:
        out.obs = _obs_log(rinex, rinex.t_tag - clock_at_tags, ObsSpec(
            antenna_offset_b=spec.antenna_offset_b, attitude_model=spec.attitude_model, time_tags="receiver",
            interval_s=spec.interval_s), Path(inputs.obs).name)
        prepared = prepare_code(out)
    out.obs.info["spp_clock_max_abs_s"] = float(np.max(np.abs(clock_s[ok])))
    out.initial = _initial(prepared)
    out.attrs["duration_s"] = float(out.obs.t.max() if len(out.obs) else 0.0)
    return out


def import_obs(inputs: ImportInputs, output: str | os.PathLike) -> Path:
    """Build the run log of ``inputs`` and write it atomically to ``output``."""
    return write_runlog(output, build_runlog(inputs))
