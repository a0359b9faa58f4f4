"""Fixed-lag smoother: marginalising the old end of the window changes nothing.

Without relinearisation the smoother's factors are linear about fixed points, so marginalising keyframes
(a Schur complement) leaves the estimate and covariance of the remaining ones exactly as they are. The
fixed-lag read-out must therefore equal the same read-out from a window that never marginalises (the
full-information solution of the data up to each read-out time) to rounding."""

from __future__ import annotations

import numpy as np
import pytest
from test_smoother_synthetic import GRAVITY, make_run

from fgnav.smoother.graph import Problem
from fgnav.smoother.incremental import run_fixedlag
from fgnav.smoother.options import FixedLagOptions, SmootherOptions

OUTAGE = (120.0, 180.0)


@pytest.fixture(scope="module")
def runs():
    log, _, model = make_run(duration_s=240.0, gps_outage=OUTAGE, star_outage=OUTAGE, seed=5)

    def problem():
        return Problem(log, SmootherOptions(), gravity=GRAVITY, gnss_model=model)

    return (run_fixedlag(problem(), fixedlag=FixedLagOptions(lag_s=20.0))["fixedlag"],
            run_fixedlag(problem(), fixedlag=FixedLagOptions(lag_s=20.0, marginalise=False))["fixedlag"])


def test_marginalised_window_equals_full_window(runs):
    lag, full = runs
    d = np.linalg.norm(lag.r_eci - full.r_eci, axis=1)
    assert d.max() < 1e-6, f"fixed-lag position differs from the full-window read-out by {d.max():.2e} m (bound 1e-6)"
    rel = np.abs(lag.sigma_r / full.sigma_r - 1.0)
    assert rel.max() < 1e-8, f"fixed-lag sigma_r off the full-window one by {rel.max():.1e} (bound 1e-8)"
    dv = np.linalg.norm(lag.v_eci - full.v_eci, axis=1)
    assert dv.max() < 1e-8, f"fixed-lag velocity differs by {dv.max():.2e} m/s (bound 1e-8)"
