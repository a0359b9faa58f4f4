"""The robust measurement updates of the reference EKF: one block per GNSS epoch (RAIM/FDE, iterated and Huber
weighted) and the iterated star-tracker quaternion.

A GNSS epoch's pseudoranges are screened as a set (:func:`fgnav.baselines.ekf.fde.raim_fde` with ``raim``, else
each row against the one-row gate on its standardised innovation nu_i^2 / S_ii), the rows kept enter one
block update (:func:`fgnav.baselines.ekf.engine.iterated_update`: ``iterations`` relinearisations at the
updated state, Huber weights with ``robust = "huber"``); then the epoch's pseudorange rates the same way, those
of satellites whose pseudorange was excluded left out first. With ``raim`` the exclusion is per satellite
both ways: the rates are screened on the prior first, and a satellite whose rate fails loses its pseudorange
too (a satellite clock's ramp of 1 m/s is 5 rate sigmas at once, but 15 m of range only after 15 s).

Without RAIM, iterations or a robust loss the block of rows is the sequence of scalar updates of
:func:`fgnav.baselines.ekf.engine.gated_joseph_update` (the same posterior; only the gate sees the rows at once
instead of one after the other), so the plain filter keeps its scalar path.

Monitors: an excluded or gated row is GATED (weight 0), a row whose Huber weight fell below
:data:`fgnav.estimate.REJECT_WEIGHT` DOWNWEIGHTED, every other row used USED with the weight applied.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from fgnav.baselines.ekf.engine import iterated_update
from fgnav.baselines.ekf.fde import raim_fde
from fgnav.baselines.ekf.measurements import GnssMeasurements, MeasMeta, Measurement, gnss_rows
from fgnav.baselines.ekf.model import CB_IDX, TH_IDX
from fgnav.baselines.ekf.observers import MeasurementRecord
from fgnav.estimate import REJECT_WEIGHT, MeasKind, MeasStatus

if TYPE_CHECKING:
    from fgnav.baselines.ekf.engine import ErrorStateEkf


class EkfOptions(Protocol):
    """The options these updates read (:class:`fgnav.baselines.ekf.filter.EkfOptions` has them)."""

    raim: bool
    raim_false_alarm: float
    raim_min_sats: int
    iterations: int
    robust: str | None
    robust_k: float
    use_pseudorange: bool
    use_pseudorange_rate: bool
    light_time_block_s: float


def _screen(nu: np.ndarray, S: np.ndarray, candidate: np.ndarray, options: EkfOptions, row_gate: float) -> np.ndarray:
    """Rows kept among ``candidate``: RAIM/FDE with ``options.raim`` (and the one-row gate on what is left
    when exclusion cannot make the epoch pass), else the one-row gate on nu_i^2 / S_ii."""
    keep = candidate.copy()
    if options.raim and keep.any():
        screening = raim_fde(nu, S, options.raim_false_alarm, row_gate, options.raim_min_sats, keep)
        keep = screening.keep
        if screening.passed:
            return keep
    return keep & (nu * nu / np.diag(S) <= row_gate)


def _block(ekf: ErrorStateEkf, y: np.ndarray, H: np.ndarray, var: float, usable: np.ndarray, excluded: np.ndarray,
           relinearise, options: EkfOptions, row_gate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                       np.ndarray, np.ndarray]:
    """Screen and update one set of rows (``usable``: finite and switched on; ``excluded``: left out beforehand,
    GATED); returns (kept, innovation, nis, weight, status) per row."""
    m = len(y)
    nu = np.where(usable, y - H @ ekf.dx, 0.0)
    S = H @ ekf.P @ H.T + var * np.eye(m)
    keep = _screen(nu, S, usable & ~excluded, options, row_gate)
    nis = nu * nu / np.diag(S)
    weight = np.zeros(m)
    status = np.where(usable, int(MeasStatus.GATED), int(MeasStatus.UNUSED))
    if keep.any():
        idx = np.flatnonzero(keep)

        def linearise(eta):
            if eta is None:
                return y[idx], H[idx]
            y_i, H_i = relinearise(eta)
            return y_i[idx], H_i[idx]

        huber_k = options.robust_k if options.robust == "huber" else None
        res = iterated_update(ekf.P, ekf.dx, linearise, np.full(len(idx), var), options.iterations, huber_k)
        ekf.set_update(res.dx, res.P)
        nu[idx], nis[idx], weight[idx] = res.innovation, res.nis, res.weight
        status[idx] = np.where(res.weight < REJECT_WEIGHT, int(MeasStatus.DOWNWEIGHTED), int(MeasStatus.USED))
    return keep, nu, nis, weight, status


def _records(t: float, kind: MeasKind, prn: np.ndarray, nu, nis, weight, status) -> list[MeasurementRecord]:
    unused = status == int(MeasStatus.UNUSED)
    return [MeasurementRecord(MeasMeta(t, kind, int(prn[j])), MeasStatus(int(status[j])),
                              np.nan if unused[j] else float(nis[j]), np.nan if unused[j] else float(nu[j]),
                              float(weight[j])) for j in range(len(prn))]


def gnss_block_update(ekf: ErrorStateEkf, gnss: GnssMeasurements, gi: int, options: EkfOptions,
                      row_gate: float) -> list[MeasurementRecord]:
    """Update the filter with receive epoch ``gi`` (module docstring); the monitor rows, pseudoranges first."""
    block_s = options.light_time_block_s
    rows = gnss_rows(ekf, gnss, gi, block_s)

    def relinearise_rho(eta):
        r = gnss_rows(ekf.nominal(eta), gnss, gi, block_s)
        return r.y_rho, r.H_rho

    def relinearise_rate(eta):
        r = gnss_rows(ekf.nominal(eta), gnss, gi, block_s)
        return r.y_rate, r.H_rate

    usable_rho = np.isfinite(rows.y_rho) & options.use_pseudorange
    usable_rate = np.isfinite(rows.y_rate) & options.use_pseudorange_rate
    suspect = np.zeros(len(rows.prn), bool)
    if options.raim and usable_rate.any():
        # satellite-level: a rate that fails on the prior (a clock failure's ramp shows there first) takes out
        # its satellite's pseudorange too
        nu = np.where(usable_rate, rows.y_rate - rows.H_rate @ ekf.dx, 0.0)
        S = rows.H_rate @ ekf.P @ rows.H_rate.T + gnss.var_rate * np.eye(len(nu))
        suspect = usable_rate & ~_screen(nu, S, usable_rate, options, row_gate)
    keep_rho, *rho_out = _block(ekf, rows.y_rho, rows.H_rho, gnss.var_rho, usable_rho, suspect, relinearise_rho,
                                options, row_gate)
    excluded_rate = suspect | (usable_rho & ~keep_rho)  # and the rate of a satellite whose pseudorange is out
    rate_out = _block(ekf, rows.y_rate, rows.H_rate, gnss.var_rate, usable_rate, excluded_rate, relinearise_rate,
                      options, row_gate)[1:]
    return (_records(rows.t, MeasKind.PSEUDORANGE, rows.prn, *rho_out)
            + _records(rows.t, MeasKind.PSEUDORANGE_RATE, rows.prn, *rate_out))


def innovation_clock_jump(ekf: ErrorStateEkf, gnss: GnssMeasurements, gi: int, block_s: float,
                          threshold_m: float = 1000.0, min_sats: int = 3) -> tuple[float, float] | None:
    """A receiver clock jump seen in the pseudorange innovations of epoch ``gi`` (the first after a gap, where
    the log's detector, :func:`fgnav.gnss.clock_jumps.detect_clock_jumps`, compares no epochs): when the median
    innovation exceeds ``threshold_m`` and five sigmas of the predicted clock bias (a step the prior already
    allows, such as the first epoch's, is the update's business), and at least ``min_sats`` satellites agree
    with it within a quarter of ``threshold_m``, the jump is their mean (sigma: their scatter over sqrt(n));
    else None. The filter's prediction stands in for the previous epoch, so the state error after the gap
    (tens of metres) must stay well below the threshold."""
    rows = gnss_rows(ekf, gnss, gi, block_s)
    nu = rows.y_rho - rows.H_rho @ ekf.dx
    nu = nu[np.isfinite(nu)]
    if len(nu) < min_sats:
        return None
    med = float(np.median(nu))
    close = nu[np.abs(nu - med) < threshold_m / 4.0]
    if abs(med) < max(threshold_m, 5.0 * np.sqrt(ekf.P[CB_IDX, CB_IDX])) or len(close) < min_sats:
        return None
    return float(np.mean(close)), float(np.std(close) / np.sqrt(len(close)))


def iterated_star_update(ekf: ErrorStateEkf, meas: Measurement, relinearise, iterations: int,
                         gate: float) -> MeasurementRecord:
    """The star quaternion (3 dof, H = I on dtheta) through the 3-dof gate, then ``iterations`` updates with the
    Log-map residual at the updated attitude (``relinearise(state) -> Measurement``, e.g. ``star_quaternion``
    at :meth:`ErrorStateEkf.nominal`)."""
    n = ekf.n_state
    H = np.zeros((3, n))
    H[:, TH_IDX] = np.eye(3)
    R = np.asarray(meas.R, float) * (np.eye(3) if np.ndim(meas.R) == 0 else 1.0)
    nu = meas.y - ekf.dx[TH_IDX]
    nis = float(nu @ np.linalg.solve(ekf.P[TH_IDX, TH_IDX] + R, nu))
    if not nis <= gate:
        return MeasurementRecord(meas.meta, MeasStatus.GATED, nis, float(np.linalg.norm(nu)), 0.0)

    def linearise(eta):
        return (meas.y if eta is None else relinearise(ekf.nominal(eta)).y), H

    res = iterated_update(ekf.P, ekf.dx, linearise, R, iterations)
    ekf.set_update(res.dx, res.P)
    return MeasurementRecord(meas.meta, MeasStatus.USED, nis, float(np.linalg.norm(res.innovation)), 1.0)
