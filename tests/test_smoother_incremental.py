"""iSAM2 and fixed-lag smoothers on the short synthetic run: the final iSAM2 solution equals the batch
solution, the online and fixed-lag estimates stay within their own sigmas, latency is recorded."""

from __future__ import annotations

import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run, nees_with_bounds

from fgnav.smoother.batch import run_batch
from fgnav.smoother.graph import Problem
from fgnav.smoother.incremental import run_fixedlag, run_isam2
from fgnav.smoother.options import FixedLagOptions, SmootherOptions

OUTAGE = (120.0, 200.0)


@pytest.fixture(scope="module")
def run():
    log, truth, model = make_run(duration_s=300.0, gps_outage=OUTAGE, star_outage=OUTAGE, seed=4)

    def problem():
        return Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)

    batch = run_batch(problem())["batch"]
    isam2 = run_isam2(problem())
    lag = run_fixedlag(problem(), fixedlag=FixedLagOptions(lag_s=30.0))["fixedlag"]
    final, online = isam2["isam2"], isam2["isam2-online"]
    return truth, batch, final, online, lag


def test_isam2_final_equals_batch(run):
    """Same factors, same data: the final iSAM2 trajectory agrees with batch LM to a tenth of its sigma."""
    _, batch, final, _, _ = run
    d = np.abs(final.r_eci - batch.r_eci) / batch.sigma_r
    assert d.max() < 0.1, f"iSAM2 final differs from batch by {d.max():.3f} sigma (bound 0.1)"
    np.testing.assert_allclose(final.sigma_r, batch.sigma_r, rtol=0.02)


@pytest.mark.parametrize("which", ["online", "fixedlag"])
def test_incremental_errors_within_own_sigmas(run, which):
    """Position errors per axis inside 4 sigma at > 99 % of keyframes; the time-averaged position NEES with
    the full 3x3 blocks inside the two-sided 99.8 % chi-square interval of the effective sample size."""
    truth, _, _, online, lag = run
    est = online if which == "online" else lag
    e = est.r_eci - truth.r
    frac = np.mean(np.all(np.abs(e) < 4 * est.sigma_r, axis=1))
    assert frac > 0.99, f"{which}: {frac:.3f} of keyframes inside 4 sigma (bound 0.99)"
    nees, lo, hi, dof = nees_with_bounds(e, est.cov_r)
    assert lo < nees < hi, f"{which}: position NEES {nees:.2f} outside [{lo:.2f}, {hi:.2f}] ({dof:.0f} effective dof)"


def test_smoothed_sigma_never_exceeds_online_sigma(run):
    """A smoother conditions on a superset of the filter's data, so its marginal sigma is never larger
    (1e-3 relative slack); inside the outage it is much smaller (the online one grows, dead reckoning)."""
    _, batch, _, online, _ = run
    assert np.all(batch.sigma_r <= online.sigma_r * 1.001 + 1e-9), "smoothed sigma above the online sigma"
    inside = (batch.t >= OUTAGE[0]) & (batch.t < OUTAGE[1])
    ratio = np.max(np.linalg.norm(online.sigma_r[inside], axis=1) / np.linalg.norm(batch.sigma_r[inside], axis=1))
    assert ratio > 1.5, f"online/smoothed sigma ratio in the outage {ratio:.2f}, expected > 1.5"


def test_latency_recorded(run):
    _, _, final, online, lag = run
    for est in (final, online, lag):
        for name in ("latency_median_ms", "latency_p99_ms", "latency_max_ms"):
            assert np.isfinite(est.attrs[name]) and est.attrs[name] > 0
        assert est.attrs["latency_median_ms"] <= est.attrs["latency_p99_ms"] <= est.attrs["latency_max_ms"]
