"""Measurements of a run log assigned to the smoother's keyframes, as frozen arrays.

Keyframes every ``keyframe_interval_s`` from the first IMU sample to the last, through outages
(:class:`KeyframeGrid`). GNSS rows are used at the keyframe they coincide with (|t - t_k| < 1 ms; the
default scenarios have GPS and keyframes at integer seconds); others are kept and marked not used
(:class:`GnssRows`). Star-tracker attitudes at any time within ``star_max_offset_s`` of a keyframe are
transported to it with the gyro-integrated rotation (:func:`gyro_transport`):

    R_ib(t_k) = R_meas(t) Exp(int_t^t_k (w - b_g) dt)                  (coning neglected: < 1e-10 rad at the
                                                                        orbit's body rates, star noise 1e-4 rad)

(:class:`StarRows`). Star directions of ``/star_vectors`` are transported the same way, b(t_k) =
Exp(dtheta)^T b(t) (frames on a keyframe are used as they are), and each frame is screened first: the star
with the largest normalised residual against the frame's own Wahba solution is removed while that residual
fails the 2-dof chi-square gate, so a misidentified star is dropped alone (:class:`StarVectorRows`; a
smoother has no innovation gate of its own: one such star pulls a frame by arcminutes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgnav.attitude import quat_to_rotmat, rotmat_to_rotvec
from fgnav.errors import FgnavInputError
from fgnav.runlog import GnssLog, StarLog, StarVectorLog
from fgnav.sensors.startracker import star_tracker_covariance_body
from fgnav.smoother.preintegration import ImuSegments, rotvec_to_rotmat

__all__ = ["KeyframeGrid", "ClockModel", "GnssRows", "StarRows", "StarVectorRows", "gyro_transport",
           "associate_gnss", "associate_star", "associate_star_vectors", "screen_star_neighbours"]

GNSS_ON_KEYFRAME_S = 1e-3  # a GNSS epoch this close to a keyframe is taken at it


def _frozen(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


@dataclass(frozen=True)
class KeyframeGrid:
    """Keyframe times t (K,) s, evenly spaced by ``interval_s``."""

    t: np.ndarray
    interval_s: float

    @classmethod
    def over(cls, t_imu: np.ndarray, interval_s: float, source: str) -> KeyframeGrid:
        """Keyframes from the first IMU sample every ``interval_s`` up to the last sample (``source``: the
        file named in errors)."""
        if not interval_s > 0:
            raise FgnavInputError(f"keyframe_interval_s must be > 0, got {interval_s}")
        n_key = int(np.floor((t_imu[-1] - t_imu[0]) / interval_s + 1e-9)) + 1
        if n_key < 2:
            raise FgnavInputError(f"{source}: /imu spans less than one keyframe interval")
        t = t_imu[0] + interval_s * np.arange(n_key)
        _frozen(t)
        return cls(t, float(interval_s))

    def __len__(self) -> int:
        return len(self.t)

    def nearest(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest keyframe (clipped to the grid) and the offset t - t_k (s) of each time."""
        k = np.rint((t - self.t[0]) / self.interval_s).astype(int)
        k = np.clip(k, 0, len(self.t) - 1)
        return k, t - self.t[k]

    def rows_by_keyframe(self, k: np.ndarray, select: np.ndarray | None = None) -> list[np.ndarray]:
        """For every keyframe, the indices i (ascending) with k[i] == keyframe (and ``select[i]``)."""
        idx = np.arange(len(k)) if select is None else np.flatnonzero(select)
        order = idx[np.argsort(k[idx], kind="stable")]
        return np.split(order, np.searchsorted(k[order], np.arange(1, len(self.t))))


@dataclass(frozen=True)
class ClockModel:
    """Receiver clock process (paper eq. 2): drift decay ``beta`` 1/s, white-noise densities of the bias
    ``q_bias`` m^2/s and of the drift ``q_drift`` m^2/s^3."""

    beta: float
    q_bias: float
    q_drift: float


@dataclass(frozen=True)
class GnssRows:
    """Every /gnss row with its keyframe: t s, prn, pseudorange m, pseudorange_rate m/s, keyframe ``k``,
    ``used`` (on a keyframe and finite); the receiver's sigmas (m, m/s), lever arm (body, m) and clock."""

    t: np.ndarray
    prn: np.ndarray
    pseudorange: np.ndarray
    pseudorange_rate: np.ndarray
    k: np.ndarray
    used: np.ndarray
    pseudorange_sigma: float
    pseudorange_rate_sigma: float
    lever_arm_b: np.ndarray
    clock: ClockModel

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class StarRows:
    """Star-tracker attitudes at their keyframes: t s, keyframe ``k``, ``used`` (within the offset bound and
    kept by the neighbour screening), ``rot`` (S,3,3) the measured R_ib transported to t_k, ``cov_body`` the
    body-frame covariance rad^2, (S,3,3) per frame or (3,3) for all; ``gated`` removed by the screening."""

    t: np.ndarray
    k: np.ndarray
    used: np.ndarray
    rot: np.ndarray
    cov_body: np.ndarray
    gated: np.ndarray | None = None

    @property
    def per_frame_cov(self) -> bool:
        return self.cov_body.ndim == 3


@dataclass(frozen=True)
class StarVectorRows:
    """Star directions at their keyframes: t s, keyframe ``k``, ``used`` (near a keyframe and kept by the
    frame screening), ``gated`` (removed by it), ``body`` (n,3) unit direction at t_k, ``catalog`` (n,3) unit
    J2000 direction, ``sigma`` (n,) rad, ``hip`` catalogue number."""

    t: np.ndarray
    k: np.ndarray
    used: np.ndarray
    gated: np.ndarray
    body: np.ndarray
    catalog: np.ndarray
    sigma: np.ndarray
    hip: np.ndarray


def gyro_transport(gyro: np.ndarray, seg: ImuSegments, t_key: np.ndarray, gyro_bias: np.ndarray,
                   t: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Rotation vectors (N,3) int_t^t_k (w - b_g) dt from measurement times t to keyframes k (body frame, rad):
    the cumulative sum of the gyro over the IMU segments, interpolated, with the constant bias ``gyro_bias``."""
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(gyro[seg.sample] * seg.dt[:, None], axis=0)])
    t_nodes = np.concatenate([seg.t_start, [seg.t_start[-1] + seg.dt[-1]]])
    integ = np.stack([np.interp(t, t_nodes, cum[:, i]) for i in range(3)], axis=1)
    integ_k = np.stack([np.interp(t_key[k], t_nodes, cum[:, i]) for i in range(3)], axis=1)
    return integ_k - integ - np.asarray(gyro_bias, dtype=float).reshape(3) * (t_key[k] - t)[:, None]


def associate_gnss(gnss: GnssLog | None, grid: KeyframeGrid) -> GnssRows | None:
    """GNSS rows of a run log at their keyframes; None when the log has no GNSS rows."""
    if gnss is None or len(gnss.t) == 0:
        return None
    spec = gnss.spec
    t = np.asarray(gnss.t, dtype=float)
    rho = np.asarray(gnss.pseudorange, dtype=float)
    k, offset = grid.nearest(t)
    used = (np.abs(offset) < GNSS_ON_KEYFRAME_S) & np.isfinite(rho)
    rows = GnssRows(
        t=t, prn=np.asarray(gnss.prn, dtype=int), pseudorange=rho,
        pseudorange_rate=np.asarray(gnss.pseudorange_rate, dtype=float), k=k, used=used,
        pseudorange_sigma=float(spec.pseudorange_sigma), pseudorange_rate_sigma=float(spec.pseudorange_rate_sigma),
        lever_arm_b=np.asarray(spec.lever_arm_b, dtype=float).reshape(3),
        clock=ClockModel(float(spec.clock_beta), float(spec.clock_q_bias), float(spec.clock_q_drift)),
    )
    _frozen(rows.t, rows.prn, rows.pseudorange, rows.pseudorange_rate, rows.k, rows.used, rows.lever_arm_b)
    return rows


def screen_star_neighbours(rot: np.ndarray, cov_body: np.ndarray, k: np.ndarray, t_key: np.ndarray, transport,
                           bias_sigma: float, gate: float) -> np.ndarray:
    """Frames (rows of ``rot`` (S,3,3) at keyframes ``k``, in time order) that disagree with both neighbours.

    Consecutive frames i, j are compared through the gyro alone, e_ij = Log((R_i Exp(theta_ij))^T R_j) with
    theta_ij = int_{t_ki}^{t_kj} (w - b_g) dt (``transport``), chi-square with 3 dof under
    C_i + C_j + (bias_sigma dt)^2 I (the gyro-bias error over the gap). A frame off by degrees (a misidentified
    star pattern) fails against both neighbours; its good neighbours pass against their other one, so it is
    flagged alone. The test never looks at the estimate or the initial attitude, so a cold start keeps every
    frame. A frame with one neighbour is flagged only with a neighbour that itself fails on its other side.
    Returns the flagged mask (S,)."""
    n = len(k)
    flagged = np.zeros(n, dtype=bool)
    if n < 2:
        return flagged
    theta = transport(t_key[k[:-1]], k[1:])
    pred = np.einsum("nij,njk->nik", rot[:-1], rotvec_to_rotmat(theta))
    e = rotmat_to_rotvec(np.einsum("nji,njk->nik", pred, rot[1:]))
    cov = cov_body if cov_body.ndim == 3 else np.broadcast_to(cov_body, (n, 3, 3))
    dt = t_key[k[1:]] - t_key[k[:-1]]
    c = cov[:-1] + cov[1:] + ((bias_sigma * dt) ** 2)[:, None, None] * np.eye(3)
    nis = np.einsum("ni,ni->n", e, np.linalg.solve(c, e[..., None])[..., 0])
    bad_pair = nis > gate  # pair (i, i+1)
    before = np.r_[False, bad_pair]  # frame i against i-1
    after = np.r_[bad_pair, False]  # frame i against i+1
    flagged[1:-1] = before[1:-1] & after[1:-1]
    # an end frame: flagged when its only pair fails and the neighbour passes on its other side
    if n >= 3:
        flagged[0] = after[0] and not after[1]
        flagged[-1] = before[-1] and not before[-2]
    return flagged


def associate_star(star: StarLog | None, grid: KeyframeGrid, max_offset_s: float, transport,
                   use_cov: bool, gate_probability: float | None = None,
                   bias_sigma: float = 0.0) -> StarRows | None:
    """Star-tracker attitudes at their keyframes; None without /star rows. ``transport(t, k)``: the gyro
    rotation vectors of :func:`gyro_transport`; ``use_cov``: the per-frame /star/cov when the log has one;
    ``gate_probability``: chi-square (3 dof) acceptance probability of :func:`screen_star_neighbours` (None:
    no screening) with the gyro-bias uncertainty ``bias_sigma`` rad/s."""
    if star is None or len(star.t) == 0:
        return None
    t = np.asarray(star.t, dtype=float)
    k, offset = grid.nearest(t)
    used = np.abs(offset) <= max_offset_s
    rot = np.einsum("nij,njk->nik", quat_to_rotmat(np.asarray(star.q_ib, dtype=float).reshape(-1, 4)),
                    rotvec_to_rotmat(transport(t, k)))
    cov = star.cov
    if use_cov and cov is not None:
        cov_body = np.asarray(cov, dtype=float)  # per-frame covariance of the star-image tracker (body, rad^2)
    else:
        spec = star.spec
        cov_body = star_tracker_covariance_body(spec.q_bs, spec.sigma_cross, spec.sigma_roll)
    gated = np.zeros(len(t), dtype=bool)
    if gate_probability is not None:
        near = np.flatnonzero(used)
        near = near[np.argsort(t[near], kind="stable")]
        cov_near = cov_body[near] if cov_body.ndim == 3 else cov_body
        gated[near] = screen_star_neighbours(rot[near], cov_near, k[near], grid.t, transport, bias_sigma,
                                             float(chi2.ppf(gate_probability, 3)))
    rows = StarRows(t=t, k=k, used=used & ~gated, rot=rot, cov_body=cov_body, gated=gated)
    _frozen(rows.t, rows.k, rows.used, rows.rot, rows.cov_body, rows.gated)
    return rows


def associate_star_vectors(vec: StarVectorLog | None, grid: KeyframeGrid, max_offset_s: float, transport,
                           gate_probability: float) -> StarVectorRows | None:
    """Star directions of /star_vectors at their keyframes after frame screening; None without rows."""
    if vec is None or len(vec.t) == 0:
        return None
    from fgnav.attitude_determination import screen_star_frame

    t = np.asarray(vec.t, dtype=float)
    body = np.array(vec.body, dtype=float)
    catalog = np.asarray(vec.catalog, dtype=float)
    sigma = np.asarray(vec.sigma, dtype=float)
    k, offset = grid.nearest(t)
    near = np.abs(offset) <= max_offset_s
    moved = np.flatnonzero(near & (offset != 0.0))
    if len(moved):
        # R_ib(t_k) = R_ib(t) Exp(dtheta), so b(t_k) = Exp(dtheta)^T b(t)
        body[moved] = np.einsum("nji,nj->ni", rotvec_to_rotmat(transport(t[moved], k[moved])), body[moved])
    gate = float(chi2.ppf(gate_probability, 2))
    frame = np.asarray(vec.frame, dtype=np.int64)
    gated = np.zeros(len(t), dtype=bool)
    order = np.argsort(frame, kind="stable")
    starts = np.flatnonzero(np.r_[True, frame[order][1:] != frame[order][:-1]])
    for a, b in zip(starts, np.r_[starts[1:], len(t)], strict=True):
        rows = order[a:b]
        gated[rows] = ~screen_star_frame(body[rows], catalog[rows], sigma[rows], gate)
    out = StarVectorRows(t=t, k=k, used=near & ~gated, gated=gated, body=body, catalog=catalog, sigma=sigma,
                         hip=np.asarray(vec.hip, dtype=np.int64))
    _frozen(out.t, out.k, out.used, out.gated, out.body, out.catalog, out.sigma, out.hip)
    return out
