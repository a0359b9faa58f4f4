"""What watches the filter run: one observer interface for the monitors, the history, the live viewer and
the progress bar.

The filter loop calls ``on_measurement(record)`` after every measurement (applied, gated or unused), or
``on_measurements(block)`` with the rows of one GNSS epoch at once, and ``on_epoch(e, ekf)`` after every epoch's
feedback; whoever creates an observer closes it (``close()``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from fgnav.baselines.ekf.measurements import MeasMeta
from fgnav.baselines.ekf.model import R_IDX, TH_IDX, V_IDX
from fgnav.estimate import MeasKind, MeasStatus

if TYPE_CHECKING:
    from fgnav.baselines.ekf.engine import ErrorStateEkf

KIND_NAMES = {MeasKind.PSEUDORANGE: "pseudorange", MeasKind.PSEUDORANGE_RATE: "pseudorange_rate",
              MeasKind.STAR: "star", MeasKind.STAR_VECTOR: "star_vector"}
"""Attribute stem of each kind's counts (``n_<stem>_used``, ``n_<stem>_rejected``)."""
_USED_KEY = {kind: f"{stem}_used" for kind, stem in KIND_NAMES.items()}
_REJECTED_KEY = {kind: f"{stem}_rejected" for kind, stem in KIND_NAMES.items()}
_USED, _PSEUDORANGE = MeasStatus.USED, MeasKind.PSEUDORANGE
_REJECTED = (MeasStatus.GATED, MeasStatus.DOWNWEIGHTED)
_STAR_KINDS = (MeasKind.STAR, MeasKind.STAR_VECTOR)


class MeasurementRecord(NamedTuple):
    """One monitor row: identity, status, NIS, residual (the innovation for a scalar, its norm otherwise;
    NaN when unused) and the weight the filter applied (1 used, 0 gated or unused, the Huber weight w of a
    robust update: its variance was R / w)."""

    meta: MeasMeta
    status: MeasStatus
    nis: float
    residual: float
    weight: float


class MeasurementBlock(NamedTuple):
    """The monitor rows of one receive epoch at once (time ``t``; per row ``kind``, ``prn``, ``status`` codes,
    ``nis``, ``residual``, ``weight``, as :class:`MeasurementRecord`): one object per epoch instead of one per
    row, which the filter's scalar GNSS updates yield."""

    t: float
    kind: np.ndarray
    prn: np.ndarray
    status: np.ndarray
    nis: np.ndarray
    residual: np.ndarray
    weight: np.ndarray

    def records(self) -> list[MeasurementRecord]:
        """The rows as :class:`MeasurementRecord`, in order."""
        t = self.t
        return [MeasurementRecord(MeasMeta(t, MeasKind(kind), prn), MeasStatus(status), nis, res, w)
                for kind, prn, status, nis, res, w in zip(self.kind.tolist(), self.prn.tolist(),
                                                          self.status.tolist(), self.nis.tolist(),
                                                          self.residual.tolist(), self.weight.tolist(), strict=True)]


class FilterObserver:
    """Base observer: every hook does nothing."""

    def on_measurement(self, record: MeasurementRecord) -> None:
        """After each measurement of the epoch, in the order the filter took them."""

    def on_measurements(self, block: MeasurementBlock) -> None:
        """After the rows of one receive epoch: each row to :meth:`on_measurement`, in order, where an observer
        takes rows (an observer may take the block whole instead)."""
        if type(self).on_measurement is not FilterObserver.on_measurement:
            for record in block.records():
                self.on_measurement(record)

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        """After the feedback of epoch ``e`` (``ekf``: :class:`fgnav.baselines.ekf.engine.ErrorStateEkf`)."""

    def close(self) -> None:
        """When the run ends (also on error)."""


class EpochTally:
    """Per-epoch counts: pseudoranges used and rejected (``n_gnss_rejected``: GATED or DOWNWEIGHTED, those the
    filter did not use; only a robust loss down-weights), whether any star measurement (quaternion or
    direction) was used, and the NIS of every measurement of the epoch."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.n_gnss_used = 0
        self.n_gnss_rejected = 0
        self.star_used = 0
        self.nis: list[float] = []

    def add(self, rec: MeasurementRecord) -> None:
        self.nis.append(rec.nis)
        kind, status = rec.meta.kind, rec.status
        if kind == _PSEUDORANGE:
            self.n_gnss_used += status == _USED
            self.n_gnss_rejected += status in _REJECTED
        elif kind in _STAR_KINDS and status == _USED:
            self.star_used = 1


class MonitorArrays(FilterObserver):
    """The estimate's monitor arrays (per epoch and per measurement) and the used/rejected counts per kind.

    The rows are only stored while the filter runs (a block as its arrays, single rows as records); the per-epoch
    counts and the counts per kind are reduced from the stored rows once, by :meth:`arrays`, each epoch holding the
    rows that came before its ``on_epoch``."""

    def __init__(self, kinds: tuple[MeasKind, ...]):
        self.kinds = tuple(kinds)
        self.rows: list[MeasurementRecord] = []  # every single row, at the run positions ``_row_at``
        self._row_at: list[int] = []
        self._chunks: list[tuple[np.ndarray, ...]] = []  # every block as arrays, from the run positions ``_chunk_at``
        self._chunk_at: list[int] = []
        self._n_rows = 0
        self.epochs: list[tuple[int, float]] = []  # (rows before the epoch's end, covariance asymmetry)
        self._arrays: dict[str, np.ndarray] | None = None

    def on_measurement(self, record: MeasurementRecord) -> None:
        self.rows.append(record)
        self._row_at.append(self._n_rows)
        self._n_rows += 1
        self._arrays = None

    def on_measurements(self, block: MeasurementBlock) -> None:
        """The epoch's rows as arrays (counted as :meth:`on_measurement`'s rows are)."""
        n = len(block.kind)
        self._chunks.append((np.full(n, block.t, float), np.asarray(block.prn, np.int32),
                             np.asarray(block.kind, np.int8), np.asarray(block.status, np.int8),
                             np.asarray(block.nis, float), np.asarray(block.residual, float),
                             np.asarray(block.weight, float)))
        self._chunk_at.append(self._n_rows)
        self._n_rows += n
        self._arrays = None

    def _row_fields(self) -> tuple[np.ndarray, ...]:
        """The single rows' fields as arrays, in the order of :meth:`arrays`' per-measurement names."""
        rows = self.rows
        return (np.array([r.meta.t for r in rows], float), np.array([r.meta.prn for r in rows], np.int32),
                np.array([r.meta.kind for r in rows], np.int8), np.array([r.status for r in rows], np.int8),
                np.array([r.nis for r in rows], float), np.array([r.residual for r in rows], float),
                np.array([r.weight for r in rows], float))

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        self.epochs.append((self._n_rows, ekf.asymmetry))
        self._arrays = None

    @property
    def counts(self) -> dict[str, int]:
        """Used and rejected (GATED or DOWNWEIGHTED) rows of each kind (``<stem>_used``, ``<stem>_rejected``, stems
        of :data:`KIND_NAMES`): the run's kinds, and any other kind that came."""
        a = self.arrays()
        kind, status = a["meas_kind"], a["meas_status"]
        used, rejected = status == _USED, (status == _REJECTED[0]) | (status == _REJECTED[1])
        present = set(np.unique(kind).tolist())
        out = {}
        for k in [*self.kinds, *sorted(present - set(self.kinds))]:
            of_kind = kind == k
            out[_USED_KEY[k]] = int(np.count_nonzero(used & of_kind))
            out[_REJECTED_KEY[k]] = int(np.count_nonzero(rejected & of_kind))
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """Per epoch ``n_gnss_used``, ``n_gnss_rejected``, ``star_used``, ``cov_asymmetry``; per measurement
        ``meas_t``, ``meas_prn``, ``meas_kind``, ``meas_status``, ``meas_nis``, ``meas_residual``, ``meas_weight``."""
        if self._arrays is not None:
            return self._arrays
        names = ("meas_t", "meas_prn", "meas_kind", "meas_status", "meas_nis", "meas_residual", "meas_weight")
        types = (float, np.int32, np.int8, np.int8, float, float, float)
        chunks = self._chunks
        lengths = np.array([len(c[0]) for c in chunks], np.int64)
        # run position of every block row: its chunk's start plus its place in the chunk
        block_at = np.arange(int(lengths.sum())) + np.repeat(np.array(self._chunk_at, np.int64)
                                                               - (np.cumsum(lengths) - lengths), lengths)
        singles = self._row_fields()
        rows = {}
        for i, (name, dtype) in enumerate(zip(names, types, strict=True)):
            field = np.empty(self._n_rows, dtype)
            if chunks:
                field[block_at] = np.concatenate([c[i] for c in chunks])
            field[self._row_at] = singles[i]
            rows[name] = field
        ends = np.array([x[0] for x in self.epochs], np.int64)
        n_epochs = len(ends)
        in_epochs = int(ends[-1]) if n_epochs else 0  # rows after the last epoch's end belong to no epoch
        kind, status = rows["meas_kind"][:in_epochs], rows["meas_status"][:in_epochs]
        epoch_of_row = np.repeat(np.arange(n_epochs), np.diff(ends, prepend=0))
        used = status == _USED
        pseudorange = kind == _PSEUDORANGE
        rejected = (status == _REJECTED[0]) | (status == _REJECTED[1])
        star = (kind == _STAR_KINDS[0]) | (kind == _STAR_KINDS[1])

        def per_epoch(rows_true: np.ndarray) -> np.ndarray:
            return np.bincount(epoch_of_row[rows_true], minlength=n_epochs)

        self._arrays = {
            "n_gnss_used": per_epoch(used & pseudorange).astype(np.int16),
            "n_gnss_rejected": per_epoch(rejected & pseudorange).astype(np.int16),
            "star_used": (per_epoch(used & star) > 0).astype(np.int8),
            "cov_asymmetry": np.array([x[1] for x in self.epochs], float),
            **rows,
        }
        return self._arrays


class LiveView(FilterObserver):
    """Streams every epoch to a live viewer (``fgnav.evaluate.view.LiveLogger``: ``log_state``,
    ``log_monitor``, ``close``): state, sigmas, the epoch's counts and NIS, covariance health."""

    def __init__(self, live):
        self.live = live
        self._tally = EpochTally()

    def on_measurement(self, record: MeasurementRecord) -> None:
        self._tally.add(record)

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        P, tally = ekf.P, self._tally
        sig = np.sqrt(np.diag(P))
        t = float(ekf.t)
        self.live.log_state(t, ekf.r, ekf.v, ekf.q, sigma_r=sig[R_IDX], sigma_v=sig[V_IDX], sigma_att=sig[TH_IDX])
        d = 1.0 / sig
        ev = np.linalg.eigvalsh(P * d[:, None] * d[None, :])
        self.live.log_monitor(t, n_gnss_used=tally.n_gnss_used, n_gnss_rejected=tally.n_gnss_rejected,
                              star_used=tally.star_used, nis=np.array(tally.nis, float),
                              cov_min_eig=float(np.linalg.eigvalsh(P)[0]), cov_condition=float(ev[-1] / ev[0]))
        tally.reset()

    def close(self) -> None:
        self.live.close()


class ProgressBar(FilterObserver):
    """A tqdm bar over the run's time span, refreshed every 50 epochs."""

    def __init__(self, t0: float, t1: float, n_epochs: int):
        from tqdm import tqdm

        self.t0 = t0
        self.last = n_epochs - 1
        self.bar = tqdm(total=float(t1 - t0), unit="s", desc="ekf", leave=False)

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        if e % 50 == 0 or e == self.last:
            self.bar.n = float(ekf.t - self.t0)
            self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


HEALTH_CHUNK = 4096  # covariances per pass of covariance_health


def on_output_grid(t, step_s: float):
    """Whether the epoch time(s) ``t`` lie on the output grid of ``step_s`` seconds (to 1e-6 of a step)."""
    ratio = np.asarray(t) / step_s
    return np.abs(ratio - np.round(ratio)) < 1e-6


class OutputHealth(FilterObserver):
    """:func:`covariance_health` of the output epochs' covariances (the epochs on the grid of ``output_step_s``),
    computed by the worker ``pool`` while the filter runs (LAPACK needs no interpreter lock), ``HEALTH_CHUNK``
    covariances at a time; :meth:`result` gathers them in epoch order."""

    def __init__(self, output_step_s: float, pool):
        self.step = float(output_step_s)
        self.pool = pool
        self._pending: list[np.ndarray] = []
        self._futures: list = []

    def on_epoch(self, e: int, ekf: ErrorStateEkf) -> None:
        if on_output_grid(ekf.t, self.step):
            self._pending.append(ekf.P)  # the filter replaces P, never writes into it
            if len(self._pending) == HEALTH_CHUNK:
                self._submit()

    def _submit(self) -> None:
        if self._pending:
            self._futures.append(self.pool.submit(covariance_health, np.array(self._pending)))
            self._pending = []

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(smallest eigenvalue, correlation condition number) of every output epoch so far, in order."""
        self._submit()
        return gathered_health(self._futures)


def gathered_health(futures) -> tuple[np.ndarray, np.ndarray]:
    """The :func:`covariance_health` results of ``futures`` (in their order) joined into one pair of arrays."""
    parts = [future.result() for future in futures]
    if not parts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def covariance_health(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per covariance (N,n,n): smallest eigenvalue (SI, mixed units) and the condition number of the
    correlation matrix D^-1/2 P D^-1/2 (the raw condition number mixes units from 1e-14 rad^2/s^2 to 1e6 m^2
    and says nothing). The asymmetry max|P - P^T| / max|P| is measured in the filter before symmetrising.
    Computed ``HEALTH_CHUNK`` covariances at a time: a day's outputs at once held four copies of them (1 GB)."""
    n = len(P)
    min_eig, cond = np.empty(n), np.empty(n)
    for a in range(0, n, HEALTH_CHUNK):
        b = min(a + HEALTH_CHUNK, n)
        Ps = 0.5 * (P[a:b] + np.swapaxes(P[a:b], 1, 2))
        min_eig[a:b] = np.linalg.eigvalsh(Ps)[:, 0]
        d = 1.0 / np.sqrt(np.clip(np.einsum("nii->ni", Ps), 1e-300, None))
        corr = Ps * d[:, :, None] * d[:, None, :]
        ev = np.linalg.eigvalsh(corr)
        cond[a:b] = ev[:, -1] / np.clip(ev[:, 0], 1e-300, None)
    return min_eig, cond
