"""The EKF's one measurement update: sequential updates equal one simultaneous (batch) update for a linear
model with block-diagonal noise, and the chi-square gate returns the status with the NIS."""

import numpy as np
import pytest
from scipy.stats import chi2

from fgnav.baselines.ekf.engine import ErrorStateEkf
from fgnav.baselines.ekf.model import N_STATE, TH_IDX, NoiseModel
from fgnav.estimate import MeasStatus
from fgnav.gravity import EstimatorGravity
from fgnav.runlog import InitialState

EPOCH = 1325037600


def _filter(rng: np.random.Generator) -> ErrorStateEkf:
    """A filter on a three-sample IMU grid whose covariance is then set to a random positive-definite P."""
    initial = InitialState(
        r_eci=np.array([6938.0e3, 0.0, 0.0]), v_eci=np.array([0.0, 0.0, 7500.0]), q_ib=np.array([1.0, 0, 0, 0]),
        gyro_bias=np.zeros(3), accel_bias=np.zeros(3), clock_bias=0.0, clock_drift=0.0, sigma_r=np.ones(3),
        sigma_v=np.ones(3), sigma_att=np.ones(3), sigma_gyro_bias=np.ones(3), sigma_accel_bias=np.ones(3),
        sigma_clock_bias=1.0, sigma_clock_drift=1.0)
    noise = NoiseModel(gyro_psd=1e-12, accel_psd=1e-8, gyro_bias_psd=1e-16, accel_bias_psd=1e-14,
                       gyro_bias_tau_s=5400.0, accel_bias_tau_s=5400.0, clock_q_bias=1e-2, clock_q_drift=1e-2,
                       clock_beta=0.0, gravity_psd=1e-8)
    ekf = ErrorStateEkf(initial, np.arange(3) * 0.01, np.zeros((3, 3)), np.zeros((3, 3)), 0.01,
                        EstimatorGravity(EPOCH), noise)
    A = rng.standard_normal((N_STATE, N_STATE))
    ekf.P = A @ A.T + 0.1 * np.eye(N_STATE)
    return ekf


def _embed(H_block: np.ndarray, cols: slice) -> np.ndarray:
    """The full Jacobian (m, n) of a block acting on the state columns ``cols``."""
    H = np.zeros((len(H_block), N_STATE))
    H[:, cols] = H_block
    return H


def test_sequential_updates_equal_one_batch_update():
    """A scalar row on every state, a 3-dof attitude measurement with a full R, a 2-dof one with R = r I and a
    2-dof one on every state, applied one after the other against the accumulated error state, give the
    dx and P of the single update with the stacked H, y and block-diagonal R (linear model, no gate)."""
    rng = np.random.default_rng(7)
    ekf = _filter(rng)
    P0 = ekf.P.copy()
    L = rng.standard_normal((3, 3))
    R3 = L @ L.T + 0.5 * np.eye(3)
    parts = [  # (y, H on the columns cols, R, cols)
        (float(rng.normal()), rng.standard_normal(N_STATE), 0.7, slice(None)),
        (rng.standard_normal(3), np.eye(3), R3, TH_IDX),
        (rng.standard_normal(2), rng.standard_normal((2, 3)), 0.3, TH_IDX),
        (rng.standard_normal(2), rng.standard_normal((2, N_STATE)), np.diag([0.2, 0.9]), slice(None)),
    ]
    for y, H, R, cols in parts:
        status, nis, _ = ekf.update(y, H, R, np.inf, cols)
        assert status == MeasStatus.USED and np.isfinite(nis)
    H_all = np.vstack([_embed(np.atleast_2d(H), cols) for _, H, _, cols in parts])
    y_all = np.concatenate([np.atleast_1d(y) for y, _, _, _ in parts])
    blocks = [np.atleast_2d(R) * np.eye(np.size(y)) if np.ndim(R) == 0 else R for y, _, R, _ in parts]
    R_all = np.zeros((len(y_all), len(y_all)))
    i = 0
    for b in blocks:
        R_all[i:i + len(b), i:i + len(b)] = b
        i += len(b)
    K = P0 @ H_all.T @ np.linalg.inv(H_all @ P0 @ H_all.T + R_all)
    np.testing.assert_allclose(ekf.dx, K @ y_all, rtol=1e-9, atol=1e-12)
    P_batch = (np.eye(N_STATE) - K @ H_all) @ P0
    np.testing.assert_allclose(ekf.P, P_batch, rtol=1e-8, atol=1e-12 * np.max(np.abs(P0)))


@pytest.mark.parametrize("dof", [1, 2, 3])
def test_gate_returns_status_and_nis(dof):
    """A measurement whose NIS nu^T (H P H^T + R)^-1 nu exceeds the chi-square gate is GATED and leaves dx and
    P untouched; one inside it is USED; both report that NIS."""
    rng = np.random.default_rng(dof)
    ekf = _filter(rng)
    gate = float(chi2.ppf(0.99999, dof))
    H = rng.standard_normal(N_STATE) if dof == 1 else rng.standard_normal((dof, N_STATE))
    R = 0.5 if dof == 1 else 0.5 * np.eye(dof)
    Hm = np.atleast_2d(H)
    S = Hm @ ekf.P @ Hm.T + np.atleast_2d(R) * np.eye(dof)
    direction = np.linalg.cholesky(S) @ rng.standard_normal(dof)
    unit = direction / np.sqrt(direction @ np.linalg.solve(S, direction))  # NIS 1
    for scale, expected in ((2.0 * np.sqrt(gate), MeasStatus.GATED), (0.5 * np.sqrt(gate), MeasStatus.USED)):
        y = unit * scale
        y = float(y[0]) if dof == 1 else y
        P_before, dx_before = ekf.P.copy(), ekf.dx.copy()
        status, nis, innovation = ekf.update(y, H, R, gate)
        assert status == expected, f"{dof} dof, NIS {nis:.1f} vs gate {gate:.1f}: {status.name}"
        assert nis == pytest.approx(scale**2, rel=1e-9), f"NIS {nis} for an innovation of {scale:.2f} sigma"
        np.testing.assert_allclose(innovation, y)
        if expected == MeasStatus.GATED:
            assert np.array_equal(ekf.P, P_before) and np.array_equal(ekf.dx, dx_before), "gated update changed P"
        else:
            assert not np.array_equal(ekf.dx, dx_before), "used update left dx unchanged"


@pytest.mark.parametrize("outliers", [(), (0,), (3,), (2, 3, 7), (0, 1, 2, 3, 4, 5, 6, 7, 8, 9)])
def test_an_epoch_of_scalar_rows_at_once_equals_the_rows_one_after_the_other(outliers):
    """Ten uncorrelated scalar rows through ``update_rows`` give each row the status, NIS and innovation of the
    scalar updates taken in order (each against the state the rows before it left) and the same dx and P, with
    outliers gated at the start, in the middle, in a run and everywhere."""
    rng = np.random.default_rng(11)
    one_by_one, at_once = _filter(rng), _filter(np.random.default_rng(11))
    m = 10
    H = rng.standard_normal((m, N_STATE))
    R = rng.uniform(0.2, 2.0, m)
    y = rng.standard_normal(m) * np.sqrt(np.einsum("ij,jk,ik->i", H, at_once.P, H) + R)
    y[list(outliers)] += 1e3 * np.sqrt(np.diag(H @ at_once.P @ H.T) + R)[list(outliers)]
    gate = float(chi2.ppf(0.99999, 1))
    expected = [one_by_one.update(float(y[j]), H[j], float(R[j]), gate) for j in range(m)]
    got = at_once.update_rows(y, H, R, gate)
    assert [int(e.status) for e in expected] == list(got.status)
    np.testing.assert_allclose(got.nis, [e.nis for e in expected], rtol=1e-9)
    np.testing.assert_allclose(got.innovation, [e.innovation for e in expected], rtol=1e-9)
    np.testing.assert_allclose(at_once.dx, one_by_one.dx, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(at_once.P, one_by_one.P, rtol=1e-9, atol=1e-12 * np.max(np.abs(one_by_one.P)))
