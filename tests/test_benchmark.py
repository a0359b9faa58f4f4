"""The benchmark's arithmetic: the power-law fit of time against run length and the ratios to the anchor."""

import numpy as np
import pytest

from fgnav.benchmark import ANCHOR_GOALS, anchor_ratios, power_fit, run_scaling
from fgnav.errors import FgnavInputError


def test_power_fit_recovers_an_exact_power_law_and_measures_departure_from_it():
    d = np.array([1500.0, 6000.0, 24000.0])
    fit = power_fit(d, 0.004 * d**1.0)
    assert fit["exponent"] == pytest.approx(1.0, abs=1e-12)
    assert fit["coefficient"] == pytest.approx(0.004, rel=1e-12)
    assert fit["max_rel_residual"] < 1e-12
    quad = power_fit(d, 2e-7 * d**2 + 5.0)  # a constant part bends the log-log line below 2
    assert 1.0 < quad["exponent"] < 2.0 and quad["max_rel_residual"] > 0.01


def test_power_fit_skips_failed_points_and_needs_two():
    assert power_fit([1.0, 2.0, 4.0], [3.0, np.nan, 12.0])["exponent"] == pytest.approx(1.0)
    assert power_fit([1.0, 2.0], [3.0, np.nan]) == {}


def test_anchor_ratios_divide_by_the_mean_build_plus_qr_of_the_two_anchor_runs():
    parts = {"batch": {"wall_time_s": 20.0, "peak_rss_mb": 1.0, "batch": {"wall_time_s": 9.0}},
             "ekf-rts": {"wall_time_s": 9.0, "ekf": {"wall_time_s": 6.0}, "ekf-rts": {"wall_time_s": 7.0}}}
    anchors = [{"build_s": 5.0, "lm_qr_s": 3.0}, {"build_s": 6.0, "lm_qr_s": 4.0}]
    r = anchor_ratios(parts, anchors)
    assert r["anchor_build_plus_qr_s"] == pytest.approx(9.0)
    assert r["batch"] == {"ratio": pytest.approx(1.0), "goal": ANCHOR_GOALS["batch"], "met": True}
    assert r["ekf-rts"]["ratio"] == pytest.approx(7.0 / 9.0) and r["ekf-rts"]["met"] is False
    assert r["ekf"] == {"ratio": pytest.approx(6.0 / 9.0)}
    assert anchor_ratios(parts, [{"error": ["failed"]}]) == {}


def test_scaling_refuses_bad_durations_and_parts():
    with pytest.raises(FgnavInputError, match="durations"):
        run_scaling([1500.0, -1.0])
    with pytest.raises(FgnavInputError, match="valid parts"):
        run_scaling([1500.0], ["batch", "nope"])


def test_a_scenario_of_another_duration_keeps_the_outages_inside_it(tmp_path):
    from fgnav.benchmark import SCENARIO, scenario_of_duration
    from fgnav.config import load_scenario

    for d, expect in ((1500.0, [(0.0, 600.0)]), (4400.0, [(0.0, 600.0), (4000.0, 4400.0)]),
                      (24000.0, [(0.0, 600.0), (4000.0, 4800.0)])):
        path = tmp_path / f"s{int(d)}.toml"
        path.write_text(scenario_of_duration(SCENARIO, d), encoding="utf-8")
        sc = load_scenario(path)
        assert sc.run.duration_s == d
        assert sc.outage_windows("gnss") == expect
