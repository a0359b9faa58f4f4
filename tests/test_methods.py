"""The method registry: which runs produce which estimates, options refused where they do not apply."""

import json

import pytest
import test_live

from fgnav.errors import FgnavInputError
from fgnav.methods import DEFAULT_METHODS, REGISTRY, SHARED_RUNS, method_spec, plan_runs, run_method, with_option
from fgnav.navconfig import NavConfig, section_keys

#: A simulated 40 s run log (the live-logger tests' fixture).
short_log = test_live.short_log


def test_every_run_yields_its_own_method_and_every_method_has_a_run():
    for group, spec in SHARED_RUNS.items():  # every method a shared run yields is a method, with its sections
        assert spec.run_only and spec.name not in REGISTRY and set(spec.yields) == {
            m for run in group for m in REGISTRY[run].yields}
        for method in spec.yields:
            assert set(REGISTRY[method].sections) <= set(spec.sections)
    for name, spec in REGISTRY.items():
        producer = REGISTRY[spec.produced_by]
        assert name in producer.yields, f"{name}: run {spec.produced_by} yields {producer.yields}"
        assert producer.runner is spec.runner and producer.sections == spec.sections
        for section in spec.sections:
            assert section_keys(section), section


def test_plan_runs_shares_runs_and_starts_the_longest_first():
    assert plan_runs(list(DEFAULT_METHODS)) == {"isam2": ["isam2", "isam2-online"], "fixedlag": ["fixedlag"],
                                                "batch": ["batch"], "ekf-rts": ["ekf", "ekf-rts"]}
    assert plan_runs(["ekf"]) == {"ekf": ["ekf"]}
    assert plan_runs(["isam2-online"]) == {"isam2": ["isam2-online"]}
    assert plan_runs(["ekf-starvec", "ekf"]) == {"ekf-starvec": ["ekf-starvec"], "ekf": ["ekf"]}


def test_plan_runs_shares_a_pass_where_the_options_allow():
    """With a configuration, isam2 and fixedlag come from one pass (fgnav.smoother.incremental_pair) unless an
    option makes one of them relinearise; the shared run is no method of its own."""
    assert plan_runs(list(DEFAULT_METHODS), NavConfig()) == {
        "isam2+fixedlag": ["isam2", "isam2-online", "fixedlag"], "batch": ["batch"], "ekf-rts": ["ekf", "ekf-rts"]}
    assert plan_runs(["isam2"], NavConfig()) == {"isam2": ["isam2"]}
    robust = NavConfig().with_values("smoother", {"robust": "huber"}, "robust")
    assert plan_runs(["isam2", "fixedlag"], robust) == {"isam2": ["isam2"], "fixedlag": ["fixedlag"]}
    with pytest.raises(FgnavInputError, match="unknown method 'isam2\\+fixedlag'"):
        method_spec("isam2+fixedlag")


def test_unknown_method_lists_the_valid_ones():
    with pytest.raises(FgnavInputError, match="unknown method 'kalman'; valid: ekf, ekf-rts"):
        method_spec("kalman")


@pytest.mark.parametrize("method, option, label, owner", [
    ("batch", "lag_s", "--lag", r"\[fixedlag\]"),
    ("ekf", "keyframe_interval_s", "--keyframe-interval", r"\[smoother\]"),
    ("fixedlag", "gate_probability", "gate_probability", r"\[ekf\]"),
])
def test_options_that_do_not_apply_are_refused_naming_option_and_method(method, option, label, owner):
    with pytest.raises(FgnavInputError, match=rf"^{label} does not apply to method {method} .*{owner}"):
        with_option(method, NavConfig(), option, 1.0, label)


def test_an_option_set_for_a_method_lands_in_its_section():
    cfg = with_option("fixedlag", NavConfig(), "lag_s", 30, "--lag")
    assert cfg.options("fixedlag").lag_s == 30.0
    cfg = with_option("isam2", cfg, "keyframe_interval_s", 2.0)
    assert cfg.options("smoother").keyframe_interval_s == 2.0


def test_no_option_name_is_in_two_sections_of_one_method():
    """A command-line override lands in exactly one section of a method (else it would have to be refused as
    ambiguous); a shared run is no method, it takes each of its methods' options."""
    for spec in (s for s in REGISTRY.values() if not s.run_only):
        seen: dict[str, str] = {}
        for section in spec.sections:
            for key in section_keys(section):
                assert key not in seen, f"{spec.name}: {key} is in [{seen[key]}] and [{section}]"
                seen[key] = section


def test_the_configured_options_reach_the_filter_and_are_written_into_the_estimate(short_log, tmp_path):
    from fgnav.estimate import read_estimate

    config = tmp_path / "nav.toml"
    config.write_text("[ekf]\ngate_probability = 0.999\ncov_step_s = 0.5\n")
    path = run_method("ekf", short_log, tmp_path / "ekf.h5", config=config, empirical_accel_tau_s=200.0)
    est = read_estimate(path)
    # the filter's own attributes say what it ran with
    assert est.attrs["gate_probability"] == 0.999 and est.attrs["cov_step_s"] == 0.5
    assert est.attrs["empirical_accel_tau_s"] == 200.0
    used = json.loads(est.attrs["options"])
    assert set(used) == {"ekf"} and used["ekf"]["gate_probability"] == 0.999
    assert est.attrs["nav_config"] == str(config)


def test_star_vector_variant_runs_with_star_vectors(short_log):
    from fgnav.methods import run_estimates

    ests = run_estimates("ekf-starvec", short_log)
    assert set(ests) == {"ekf-starvec"} and ests["ekf-starvec"].method == "ekf-starvec"
    assert json.loads(ests["ekf-starvec"].attrs["options"])["ekf"]["use_star_vectors"] is True
