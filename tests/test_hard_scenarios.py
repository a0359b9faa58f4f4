"""The hard-case scenarios (scenarios/hard) are what their comments say they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgnav import attitude as att
from fgnav.config import load_scenario
from fgnav.sim import build_runlog

HARD = Path(__file__).resolve().parents[1] / "scenarios" / "hard"


@pytest.mark.parametrize("path", sorted(p for p in HARD.glob("*.toml") if not p.name.startswith("nav_")),
                         ids=lambda p: p.stem)
def test_every_hard_scenario_loads(path):
    assert load_scenario(path).run.duration_s > 0


def test_the_hard_estimator_configurations_load_and_say_what_they_promise():
    from fgnav.navconfig import as_nav_config

    main = as_nav_config(HARD / "nav_hard.toml")
    assert main.options("smoother").robust == "gnc"
    incremental = as_nav_config(HARD / "nav_hard_incremental.toml")
    assert incremental.options("isam2").reject_sigma > 0 and incremental.options("fixedlag").reject_sigma > 0


def test_cold_start_starts_10_km_10_mps_10_deg_off_per_axis_and_stars_from_300_s():
    sc = load_scenario(HARD / "cold_start.toml")
    log, _ = build_runlog(sc)
    ini, tr = log.initial, log.truth
    np.testing.assert_allclose(np.abs(ini.r_eci - tr.r_eci[0]), 10_000.0, rtol=1e-9)
    np.testing.assert_allclose(np.abs(ini.v_eci - tr.v_eci[0]), 10.0, rtol=1e-9)
    np.testing.assert_allclose(np.abs(att.attitude_error_body(tr.q_ib[0], ini.q_ib)), np.radians(10.0), rtol=1e-6)
    assert log.star.t.min() == pytest.approx(300.0)


def test_burn_in_the_dark_burns_inside_the_outage_between_two_slews():
    sc = load_scenario(HARD / "burn_in_the_dark.toml")
    log, _ = build_runlog(sc)
    burns, slews = log.truth.extra["burns"], log.truth.extra["slews"]
    (outage,) = sc.outage_windows("gnss")
    assert outage[1] - outage[0] == 800.0
    assert burns["end_s"][0] - burns["start_s"][0] == 120.0
    assert outage[0] < slews["end_s"][0] < burns["start_s"][0] < burns["end_s"][0] < slews["start_s"][1] < outage[1]
    assert burns["delta_v_mps"][0] == pytest.approx(6.0, rel=0.05)
    # no GNSS and no star frame from the outage's start to its end; both before and after it
    for t in (np.unique(log.gnss.t), log.star.t):
        assert not np.any((t >= outage[0]) & (t < outage[1]))
        assert np.any(t < outage[0]) and np.any(t >= outage[1])


def test_faulty_sky_fault_truth():
    sc = load_scenario(HARD / "faulty_sky.toml")
    log, _ = build_runlog(sc)
    rows, jumps = log.truth.extra["fault_rows"], log.truth.extra["clock_jumps"]
    g = log.gnss
    # the failing satellite is tracked through its whole failure window
    t7 = np.unique(g.t[g.prn == 7])
    assert t7.min() <= 600.0 and t7.max() >= 1199.0
    np.testing.assert_allclose(jumps["t"], [400.0, 1300.0])
    # about 5 % of the pseudoranges are 150 m outliers (binomial 5 sigma), the rest of the rows are other faults
    outlier = (rows["fault"] == 0) & (rows["kind"] == 0)
    n = g.t.size
    assert abs(outlier.sum() - 0.05 * n) < 5 * np.sqrt(n * 0.05 * 0.95)
    np.testing.assert_allclose(np.abs(rows["error"][outlier]), 150.0)
    star = rows["fault"] == 4
    assert abs(star.sum() - 0.02 * log.star.t.size) < 5 * np.sqrt(log.star.t.size * 0.02 * 0.98)
