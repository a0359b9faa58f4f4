"""The EKF on the paper's two 6000 s scenarios (slow: about 30 s of simulation and 10 s of filtering each).

Figures against the paper (Lu, Yang, Zhou 2011: 10 m, 0.2 m/s, 4e-4 rad after 600 s in the continuous mode)
and against DESIGN.md's covariance analysis of the same scenario (filter ~2.2 m, 20 mm/s, 2.4 arcsec per
axis; ~65 m at the end of the 800 s outage). Run with ``pytest -m slow tests/test_ekf_paper.py -s`` to
print the figures.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from fgnav import attitude as att
from fgnav.baselines.ekf import run_ekf
from fgnav.evaluate.consistency import effective_samples
from fgnav.runlog import read_runlog

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
ARCSEC = np.pi / 180 / 3600

pytestmark = pytest.mark.slow


def _run(tmp_path_factory, name):
    from fgnav.sim import simulate_to_file

    path = tmp_path_factory.mktemp(name) / "run.h5"
    simulate_to_file(SCENARIOS / f"{name}.toml", path)
    result = run_ekf(path, rts=True)
    ekf, rts = result["ekf"], result["ekf-rts"]
    log = read_runlog(path)
    out = {}
    for est in (ekf, rts):
        k = np.searchsorted(log.truth.t, est.t - 1e-9)
        dth = att.quat_to_rotvec(att.quat_multiply(att.quat_conjugate(est.q_ib), log.truth.q_ib[k]))
        out[est.method] = (est, est.r_eci - log.truth.r_eci[k], est.v_eci - log.truth.v_eci[k], dth)
    return out


def _nees(e, cov) -> tuple[float, float, float]:
    """Time-averaged NEES (3 dof) and its two-sided 95 % chi-square interval chi2(0.025 / 0.975, 3 N_eff) / N_eff,
    N_eff from the autocorrelation of the NEES series."""
    series = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)
    n_eff = effective_samples(series)
    return float(np.mean(series)), chi2.ppf(0.025, 3 * n_eff) / n_eff, chi2.ppf(0.975, 3 * n_eff) / n_eff


@pytest.fixture(scope="module")
def continuous(tmp_path_factory):
    return _run(tmp_path_factory, "lu2011_continuous")


@pytest.fixture(scope="module")
def outage(tmp_path_factory):
    return _run(tmp_path_factory, "lu2011_outage")


def test_continuous_mode_figures(continuous):
    """After 600 s: RMS within 1.5x DESIGN's analysis, maxima within the paper's bounds, NEES (3x3 blocks) inside
    its 95 % chi-square interval for the effective sample size."""
    est, dr, dv, dth = continuous["ekf"]
    m = est.t >= 600.0
    pos = np.sqrt(np.mean(np.sum(dr[m] ** 2, axis=1)))
    vel = np.sqrt(np.mean(np.sum(dv[m] ** 2, axis=1)))
    att_rms = np.sqrt(np.mean(dth[m] ** 2, axis=0))
    print(f"\ncontinuous ekf: pos RMS {pos:.2f} m max {np.max(np.linalg.norm(dr[m], axis=1)):.2f} m; "
          f"vel RMS {vel * 1e3:.1f} mm/s; att RMS {np.round(att_rms / ARCSEC, 2)} arcsec, "
          f"max {np.max(np.abs(dth[m])) / ARCSEC:.1f} arcsec")
    assert pos < 3.3, f"position RMS {pos:.2f} m, bound 3.3 m (1.5x the 2.2 m of the covariance analysis)"
    assert vel < 0.03, f"velocity RMS {vel:.4f} m/s, bound 0.03"
    assert np.all(att_rms[:2] < 3.6 * ARCSEC), f"cross-boresight attitude RMS {att_rms / ARCSEC} arcsec, bound 3.6"
    assert np.max(np.linalg.norm(dr[m], axis=1)) < 10.0
    assert np.max(np.linalg.norm(dv[m], axis=1)) < 0.2
    assert np.max(np.abs(dth[m])) < 4e-4
    for name, e, cov in (("position", dr, est.cov_r), ("velocity", dv, est.cov_v), ("attitude", dth, est.cov_att)):
        nees, lo, hi = _nees(e[m], cov[m])
        print(f"  NEES {name} {nees:.2f}")
        assert lo < nees < hi, f"{name} NEES {nees:.2f} outside its 95 % chi-square interval [{lo:.2f}, {hi:.2f}]"


def test_outage_mode_growth_and_recovery(outage):
    """At the end of the 800 s outage the filter's error lies within its 3 sigma and its sigma near DESIGN's
    65 m; 60 s after the outage the error is below 10 m; the RTS smoother bridges the outage to < 10 m."""
    est, dr, dv, _ = outage["ekf"]
    i = int(np.flatnonzero(est.t == 4799.0)[0])
    err = np.linalg.norm(dr[i])
    sig = np.linalg.norm(est.sigma_r[i])
    after = est.t >= 4860.0
    print(f"\noutage ekf: error at 4000 s {np.linalg.norm(dr[est.t == 4000.0]):.1f} m, at 4799 s {err:.1f} m "
          f"(3-D sigma {sig:.1f} m); max after 4860 s {np.max(np.linalg.norm(dr[after], axis=1)):.2f} m")
    assert 30.0 < sig < 130.0, f"3-D sigma {sig:.1f} m at the end of the outage, expected ~65 m"
    assert err < 3 * sig, f"error {err:.1f} m beyond 3 sigma ({3 * sig:.1f} m)"
    assert np.max(np.linalg.norm(dr[after], axis=1)) < 10.0
    rts, dr_s, _, _ = outage["ekf-rts"]
    inside = (rts.t >= 4000.0) & (rts.t < 4800.0)
    worst = np.max(np.linalg.norm(dr_s[inside], axis=1))
    print(f"  rts: max error inside the outage {worst:.2f} m")
    assert worst < 10.0, f"RTS error inside the outage {worst:.2f} m, bound 10 m"
