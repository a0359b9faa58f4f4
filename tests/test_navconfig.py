"""Estimator configuration files: the shipped defaults, and one-line errors naming file, section and key."""

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

from fgnav.errors import FgnavInputError
from fgnav.navconfig import BOUNDS, SECTION_CLASSES, NavConfig, load_nav_config, section_class

NAV_DEFAULT = Path(__file__).resolve().parents[1] / "scenarios" / "nav_default.toml"
EXAMPLE = "# example: unset by default"


def _commented_options() -> dict[str, dict[str, str]]:
    """{section: {key: the commented line}} of nav_default.toml."""
    out: dict[str, dict[str, str]] = {}
    section = None
    for line in NAV_DEFAULT.read_text().splitlines():
        if m := re.match(r"\[(\w+)\]$", line):
            section = m.group(1)
            out[section] = {}
        elif (m := re.match(r"# (\w+) = ", line)) and section:
            out[section][m.group(1)] = line
    return out


def test_nav_default_lists_every_option_of_every_section():
    listed = _commented_options()
    assert set(listed) == set(SECTION_CLASSES)
    for section in SECTION_CLASSES:
        fields = [f.name for f in dataclasses.fields(section_class(section))]
        assert sorted(listed[section]) == sorted(fields), f"[{section}] lists {sorted(listed[section])}"


def test_nav_default_values_are_the_dataclass_defaults(tmp_path):
    """Uncommenting every line that states a default gives exactly the dataclasses' defaults."""
    listed = _commented_options()
    text = ""
    for section, lines in listed.items():
        defaults = section_class(section)()
        text += f"[{section}]\n"
        for key, line in lines.items():
            value = tomllib.loads(line[2:].split("  #")[0])[key]
            if line.endswith(EXAMPLE):
                field = next(f for f in dataclasses.fields(defaults) if f.name == key)
                assert field.default is None, f"[{section}].{key} is marked unset but defaults to {field.default!r}"
                continue
            assert value == getattr(defaults, key), f"[{section}].{key} = {value!r}, default {getattr(defaults, key)!r}"
            text += line[2:] + "\n"
    path = tmp_path / "uncommented.toml"
    path.write_text(text)
    loaded, commented = load_nav_config(path), load_nav_config(NAV_DEFAULT)
    for section in SECTION_CLASSES:
        assert loaded.options(section) == section_class(section)(), section
        assert commented.options(section) == section_class(section)(), section


def test_bounds_name_only_existing_fields():
    for section, keys in BOUNDS.items():
        fields = {f.name for f in dataclasses.fields(section_class(section))}
        assert set(keys) <= fields, f"[{section}] bounds for missing fields {set(keys) - fields}"


def test_values_reach_the_dataclass_and_ints_become_floats(tmp_path):
    path = tmp_path / "nav.toml"
    path.write_text('[smoother]\nkeyframe_interval_s = 2\nrobust = "cauchy"\n[fixedlag]\nlag_s = 30\n')
    cfg = load_nav_config(path)
    smoother = cfg.options("smoother")
    assert smoother.keyframe_interval_s == 2.0 and isinstance(smoother.keyframe_interval_s, float)
    assert smoother.robust == "cauchy" and cfg.options("fixedlag").lag_s == 30.0
    assert cfg.options("ekf") == section_class("ekf")(), "an absent section keeps every default"


@pytest.mark.parametrize("text, expected", [
    ("[smoother]\nkeyframe_intervl_s = 2.0\n", r"nav\.toml: unknown key \[smoother\]\.keyframe_intervl_s = 2\.0; "
                                               r"did you mean 'keyframe_interval_s'\?"),
    ("[smoothr]\nkeyframe_interval_s = 2.0\n", r"nav\.toml: unknown key \[smoothr\] = .*did you mean 'smoother'"),
    ("[ekf]\ngate_probability = 1.5\n", r"nav\.toml: \[ekf\]\.gate_probability = 1\.5: must be at most 1"),
    ("[fixedlag]\nlag_s = -3.0\n", r"nav\.toml: \[fixedlag\]\.lag_s = -3\.0: must be positive"),
    ("[isam2]\nrefresh_every = 2.5\n", r"nav\.toml: \[isam2\]\.refresh_every = 2\.5: expected an integer"),
    ("[ekf]\nuse_star = 1\n", r"nav\.toml: \[ekf\]\.use_star = 1: expected true or false"),
    ('[smoother]\nrobust = "tukey"\n', r"nav\.toml: \[smoother\]\.robust = 'tukey': expected one of huber, cauchy"),
    ("[ekf]\ngravity_degree = 9\n", r"\[ekf\]\.gravity_degree = 9: must be at most 6"),
    ("ekf = 3\n", r"nav\.toml: unknown key \[ekf\] = 3|\[ekf\] = 3: expected a table"),
    ("[ekf\n", r"nav\.toml: not valid TOML"),
])
def test_bad_configuration_is_one_line_naming_file_section_and_key(tmp_path, text, expected):
    path = tmp_path / "nav.toml"
    path.write_text(text)
    with pytest.raises(FgnavInputError, match=expected) as info:
        load_nav_config(path)
    assert "\n" not in str(info.value)


def test_resolved_json_holds_the_values_used(tmp_path):
    import json

    cfg = NavConfig().with_values("smoother", {"keyframe_interval_s": 5.0}, "test")
    doc = json.loads(cfg.resolved_json(("smoother", "isam2")))
    assert doc["smoother"]["keyframe_interval_s"] == 5.0
    assert doc["smoother"]["imu_rebuild_m"] == 10_000.0, "derived defaults are written as resolved"
    assert set(doc) == {"smoother", "isam2"}
