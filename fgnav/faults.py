"""Injected measurement faults: the scenario's [[fault]] tables applied to the simulated sensor outputs.

The tables are declared and checked in :mod:`fgnav.config` (``FAULT_KEYS``); this module corrupts the clean
measurements after each sensor stage of the simulator and writes what it did to the truth (never to the
measurement groups: a real log carries no trace of its faults). Every window is [start_s, end_s) in run time
(receive time for GNSS rows). Each table draws from its own generator (:func:`fault_generators`), so adding a
table never changes the draws of another, and a run without faults is the run of before, bit for bit.

Types (codes: the index in :data:`FAULT_TYPES`):

- ``pseudorange_outlier``: each /gnss row of ``prn`` (0: every satellite) in the window is hit with probability
  ``rate``; a hit adds exactly s * size_sigma * sigma_rho with a random sign s = +-1 (equal odds).
- ``satellite_clock``: the GPS SPS Performance Standard's clock failure of a satellite still flagged healthy:
  its pseudoranges grow by jump_m + ramp_mps (t - start_s), its pseudorange rates by ramp_mps.
- ``ephemeris``: the broadcast orbit of ``prn`` is off by ``error_ric_m`` = broadcast - true (radial, in-track,
  cross-track of the satellite's own r, v); the logged satellite position stays the broadcast one, the signal
  leaves the true one, so the pseudorange changes by -u . dr_J2000 with u the unit line of sight from the
  true receiver position to the logged satellite position (first order; the second order,
  |dr|^2 / (2 rho), is 0.25 mm for a 100 m error).
- ``receiver_clock_jump``: at ``start_s`` the receiver clock steps by ``size_m`` (default 1 ms of light
  travel): the truth clock bias includes it, so every later pseudorange grows by it and the rates do not.
  Listed in ``/truth/clock_jumps``, not in ``/truth/fault_rows`` (the measurements stay true to the truth).
- ``star_misidentification``: each frame in the window is hit with probability ``rate``; a hit turns the
  measured attitude by ``angle_deg`` about an axis uniform on the sphere: q' = q Exp(angle a) (body frame).
- ``star_bias``: ``bias_arcsec`` in the star tracker's sensor frame (z the boresight) on every frame in the
  window: q' = q Exp(R(q_bs) b).
- ``imu_spike``: each sample in the window is hit with probability ``rate``; a hit adds a gyro spike of norm
  ``gyro_deg_per_s`` and an accelerometer spike of norm ``accel_mps2``, each along its own axis uniform on the
  sphere (added to the output word as it is, beyond the sensor's range if so).
- ``imu_saturation``: in the window the gyro and accelerometer outputs clip at +-range per axis (0: no clip).
- ``gap``: no /gnss or /star rows in the window (like [[outage]]); the rows are removed after every other
  fault, so the others' draws do not depend on the gap. Only in ``/truth/fault_windows``.

Truth tables (``Truth.extra``, present only when the scenario has faults): ``fault_rows`` one row per corrupted
measurement: ``t``, ``prn`` (0 for star and IMU rows), ``kind`` (:class:`fgnav.estimate.MeasKind` code; IMU
rows -1, one row per triad hit, gyro first), ``fault`` (table index), ``error`` (the error added: m, m/s for a
pseudorange rate, rad for a frame (the rotation angle), rad/s or m/s^2 for the norm of an IMU triad's change);
``fault_windows`` (``fault``, ``type``, ``start_s``, ``end_s``, ``prn``); ``clock_jumps`` (``t``, ``size_m``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fgnav import attitude as att
from fgnav.config import FAULT_KEYS, Fault

#: The fault types; a type's int code (``/truth/fault_windows/type``) is its index here.
FAULT_TYPES: tuple[str, ...] = tuple(FAULT_KEYS)

# fgnav.estimate.MeasKind codes of the corrupted measurements (file formats sit beside the simulator, so the
# values are repeated here and checked by the tests); IMU rows have no measurement kind.
KIND_PSEUDORANGE, KIND_PSEUDORANGE_RATE, KIND_STAR, KIND_IMU = 0, 1, 2, -1

#: Per-row arrays of the receiver model's output (fgnav.gnss.receiver.simulate_gnss) that a gap removes.
_GNSS_ROW_KEYS = ("t", "prn", "pseudorange", "pseudorange_rate", "sat_pos_eci", "sat_vel_eci", "sat_clock",
                  "sat_clock_rate", "clock_bias_at_t", "clock_drift_at_t")


@dataclass
class FaultRows:
    """Rows of ``/truth/fault_rows``: the measurements a fault changed and by how much."""

    t: np.ndarray
    prn: np.ndarray
    kind: np.ndarray
    fault: np.ndarray
    error: np.ndarray

    @classmethod
    def make(cls, t, prn, kind: int, fault: int, error) -> FaultRows:
        t = np.asarray(t, dtype=np.float64)
        return cls(t, np.broadcast_to(np.asarray(prn, dtype=np.int64), t.shape).copy(),
                   np.full(t.shape, kind, dtype=np.int64), np.full(t.shape, fault, dtype=np.int64),
                   np.broadcast_to(np.asarray(error, dtype=np.float64), t.shape).copy())

    @classmethod
    def concat(cls, parts: list[FaultRows]) -> FaultRows:
        """All parts in one table, sorted by time, then table, then kind and PRN."""
        if not parts:
            return cls.make(np.zeros(0), 0, 0, 0, 0.0)
        cols = {name: np.concatenate([getattr(p, name) for p in parts]) for name in ("t", "prn", "kind", "fault",
                                                                                     "error")}
        order = np.lexsort((cols["prn"], cols["kind"], cols["fault"], cols["t"]))
        return cls(**{k: v[order] for k, v in cols.items()})

    def select(self, keep: np.ndarray) -> FaultRows:
        return FaultRows(self.t[keep], self.prn[keep], self.kind[keep], self.fault[keep], self.error[keep])


def fault_generators(seed: np.random.SeedSequence, faults: tuple[Fault, ...]) -> dict[int, np.random.Generator]:
    """One generator per [[fault]] table, table i on child i of ``seed`` (children are prefix-stable)."""
    return {f.index: np.random.default_rng(child) for f, child in zip(faults, seed.spawn(len(faults)), strict=True)}


def _window(fault: Fault, t: np.ndarray) -> np.ndarray:
    return (t >= fault.start_s) & (t < fault.end_s)


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    """n directions uniform on the unit sphere (normalised Gaussian triples)."""
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _of(faults: tuple[Fault, ...], *types: str) -> list[Fault]:
    return [f for f in faults if f.type in types]


def _gap_mask(faults: tuple[Fault, ...], sensor: str, t: np.ndarray) -> np.ndarray:
    """True where a ``gap`` table of ``sensor`` removes the row at time t."""
    out = np.zeros(t.shape, dtype=bool)
    for f in _of(faults, "gap"):
        if sensor in f.values["sensors"]:
            out |= _window(f, t)
    return out


def corrupt_imu(faults: tuple[Fault, ...], t: np.ndarray, imu, rngs: dict[int, np.random.Generator]):
    """The IMU output (``fgnav.sensors.imu.ImuOutput``) with the spike and saturation tables applied in table
    order; returns (new output, list of FaultRows)."""
    chosen = _of(faults, "imu_spike", "imu_saturation")
    if not chosen:
        return imu, []
    gyro, accel = imu.gyro.copy(), imu.accel.copy()
    rows = []
    for f in chosen:
        inside = np.flatnonzero(_window(f, t))
        if f.type == "imu_spike":
            hit = inside[rngs[f.index].random(inside.size) < f.values["rate"]]
            for data, size in ((gyro, f.values["gyro"]), (accel, f.values["accel"])):
                axes = _unit_vectors(rngs[f.index], hit.size)
                if size > 0:
                    data[hit] += size * axes
                    rows.append(FaultRows.make(t[hit], 0, KIND_IMU, f.index, size))
        else:
            for data, limit in ((gyro, f.values["gyro_range"]), (accel, f.values["accel_range"])):
                if limit <= 0:
                    continue
                before = data[inside]
                clipped = np.clip(before, -limit, limit)
                changed = np.any(clipped != before, axis=1)
                data[inside] = clipped
                rows.append(FaultRows.make(t[inside[changed]], 0, KIND_IMU, f.index,
                                           np.linalg.norm((before - clipped)[changed], axis=1)))
    return replace(imu, gyro=gyro, accel=accel), rows


def corrupt_star(faults: tuple[Fault, ...], t: np.ndarray, q_ib: np.ndarray, q_bs: np.ndarray,
                 rngs: dict[int, np.random.Generator]):
    """Star-tracker frames (t (S,), q_ib (S,4)) with misidentifications and biases applied (body-frame right
    perturbation q Exp(phi)) and gap frames removed; returns (t, q_ib, list of FaultRows)."""
    chosen = _of(faults, "star_misidentification", "star_bias")
    rows = []
    q = q_ib
    for f in chosen:
        inside = np.flatnonzero(_window(f, t))
        if f.type == "star_misidentification":
            hit = inside[rngs[f.index].random(inside.size) < f.values["rate"]]
            step = f.values["angle"] * _unit_vectors(rngs[f.index], hit.size)
            q = _turn(q, hit, step)
            rows.append(FaultRows.make(t[hit], 0, KIND_STAR, f.index, f.values["angle"]))
        else:
            bias_b = att.quat_rotate(np.asarray(q_bs, dtype=np.float64), np.asarray(f.values["bias_s"]))
            q = _turn(q, inside, np.broadcast_to(bias_b, (inside.size, 3)))
            rows.append(FaultRows.make(t[inside], 0, KIND_STAR, f.index, np.linalg.norm(bias_b)))
    keep = ~_gap_mask(faults, "star_tracker", t)
    if keep.all():
        return t, q, rows
    return t[keep], q[keep], [r.select(~_gap_mask(faults, "star_tracker", r.t)) for r in rows]


def _turn(q: np.ndarray, rows: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """q with q[rows] replaced by q[rows] Exp(phi) (phi body-frame rotation vectors, rad)."""
    out = q.copy()
    out[rows] = att.quat_normalize(att.quat_multiply(q[rows], att.quat_from_rotvec(phi)))
    return out


def with_clock_jumps(faults: tuple[Fault, ...], t: np.ndarray, clock_bias: np.ndarray) -> np.ndarray:
    """The truth clock bias (m) at times t plus every receiver clock jump at or before t (unchanged without)."""
    out = clock_bias
    for f in _of(faults, "receiver_clock_jump"):
        out = out + np.where(np.asarray(t) >= f.start_s, f.values["size_m"], 0.0)
    return out


def corrupt_gnss(faults: tuple[Fault, ...], out: dict, pseudorange_sigma: float, t_truth: np.ndarray,
                 r_truth: np.ndarray, rngs: dict[int, np.random.Generator]):
    """The receiver model's output dict with the pseudorange faults applied and gap rows removed.

    ``t_truth``, ``r_truth`` (N,3) J2000: the truth trajectory (receiver position of the ephemeris fault's line
    of sight, at the row's receive time). Returns (new dict, list of FaultRows).
    """
    chosen = _of(faults, "pseudorange_outlier", "satellite_clock", "ephemeris", "receiver_clock_jump")
    gap = _gap_mask(faults, "gnss", out["t"])
    if not chosen and not gap.any():
        return out, []
    out = dict(out)
    t, prn = out["t"], out["prn"]
    rho, rate = out["pseudorange"].copy(), out["pseudorange_rate"].copy()
    rows = []
    for f in chosen:
        mine = _window(f, t) if f.type != "receiver_clock_jump" else t >= f.start_s
        if f.prn:
            mine &= prn == f.prn
        sel = np.flatnonzero(mine)
        v = f.values
        if f.type == "pseudorange_outlier":
            rng = rngs[f.index]
            hit = rng.random(sel.size) < v["rate"]
            sign = np.where(rng.random(sel.size) < 0.5, -1.0, 1.0)
            sel, err = sel[hit], (sign * v["size_sigma"] * pseudorange_sigma)[hit]
        elif f.type == "satellite_clock":
            err = v["jump_m"] + v["ramp_mps"] * (t[sel] - f.start_s)
            if v["ramp_mps"]:
                rate[sel] += v["ramp_mps"]
                rows.append(FaultRows.make(t[sel], prn[sel], KIND_PSEUDORANGE_RATE, f.index, v["ramp_mps"]))
        elif f.type == "ephemeris":
            err = ephemeris_range_error(out["sat_pos_eci"][sel], out["sat_vel_eci"][sel],
                                        _truth_at(t_truth, r_truth, t[sel]), np.asarray(v["error_ric"]))
        else:  # receiver clock jump: the truth clock carries it, so the rows are not faulty
            rho[sel] += v["size_m"]
            continue
        rho[sel] += err
        rows.append(FaultRows.make(t[sel], prn[sel], KIND_PSEUDORANGE, f.index, err))
    out["pseudorange"], out["pseudorange_rate"] = rho, rate
    if gap.any():
        for key in _GNSS_ROW_KEYS:
            if key in out:
                out[key] = out[key][~gap]
        rows = [r.select(~_gap_mask(faults, "gnss", r.t)) for r in rows]
    return out, rows


def _truth_at(t_truth: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of the truth rows x (N,3) at times t (exact on the truth grid)."""
    return np.column_stack([np.interp(t, t_truth, x[:, i]) for i in range(3)])


def ric_to_eci(r_sat: np.ndarray, v_sat: np.ndarray, e_ric: np.ndarray) -> np.ndarray:
    """Radial / in-track / cross-track vectors (3,) or (M,3) to J2000: R = r/|r|, C = r x v/|r x v|, I = C x R."""
    radial = r_sat / np.linalg.norm(r_sat, axis=-1, keepdims=True)
    h = np.cross(r_sat, v_sat)
    cross = h / np.linalg.norm(h, axis=-1, keepdims=True)
    along = np.cross(cross, radial)
    e = np.broadcast_to(e_ric, r_sat.shape)
    return e[..., :1] * radial + e[..., 1:2] * along + e[..., 2:] * cross


def ephemeris_range_error(r_sat: np.ndarray, v_sat: np.ndarray, r_rx: np.ndarray, error_ric: np.ndarray) -> np.ndarray:
    """Pseudorange change (m) when the broadcast orbit is off by ``error_ric`` (broadcast - true, RIC, m):
    -u . dr with u the unit vector from the receiver r_rx to the broadcast satellite position r_sat (M,3)."""
    los = r_sat - r_rx
    u = los / np.linalg.norm(los, axis=1, keepdims=True)
    return -np.einsum("ij,ij->i", u, ric_to_eci(r_sat, v_sat, error_ric))


def truth_tables(faults: tuple[Fault, ...], rows: list[FaultRows]) -> dict[str, dict[str, np.ndarray]]:
    """``/truth`` tables of the faults (empty without [[fault]] tables, so a clean run log keeps its layout)."""
    if not faults:
        return {}
    table = FaultRows.concat(rows)
    jumps = _of(faults, "receiver_clock_jump")
    return {
        "fault_rows": {"t": table.t, "prn": table.prn, "kind": table.kind, "fault": table.fault,
                       "error": table.error},
        "fault_windows": {"fault": np.array([f.index for f in faults], dtype=np.int64),
                          "type": np.array([FAULT_TYPES.index(f.type) for f in faults], dtype=np.int64),
                          "start_s": np.array([f.start_s for f in faults], dtype=np.float64),
                          "end_s": np.array([f.end_s for f in faults], dtype=np.float64),
                          "prn": np.array([f.prn for f in faults], dtype=np.int64)},
        "clock_jumps": {"t": np.array([f.start_s for f in jumps], dtype=np.float64),
                        "size_m": np.array([f.values["size_m"] for f in jumps], dtype=np.float64)},
    }
