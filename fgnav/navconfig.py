"""Estimator configuration TOML (the navigation system's beliefs) -> the estimators' options dataclasses.

A navigation configuration is a separate file from the truth scenario: the scenario says what the world and
the sensors do, this file says what the estimators assume and how they solve. Sections map onto dataclasses
by field name: ``[ekf]`` -> :class:`fgnav.baselines.ekf.filter.EkfOptions` (``[ekf_robust]``: the same options
with the robust defaults, :class:`~fgnav.baselines.ekf.filter.EkfRobustOptions`), ``[smoother]`` ->
:class:`fgnav.smoother.options.SmootherOptions` (every smoother), ``[isam2]`` ->
:class:`~fgnav.smoother.options.Isam2Options`, ``[fixedlag]`` -> :class:`~fgnav.smoother.options.FixedLagOptions`.
Every key is optional (a missing key keeps the dataclass default; TOML has no null, so an option whose
default is "unset" is set by writing it and unset by leaving it out). Errors are the scenario file's: an
unknown section or key with the closest valid name, a wrong type, a value out of bounds, each one line
naming the file, the section and the key. ``scenarios/nav_default.toml`` lists every option at its default.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import typing
from dataclasses import dataclass, field
from pathlib import Path

from fgnav.config import Key, convert_value, read_toml, refuse_unknown_key
from fgnav.errors import FgnavInputError

#: Section name -> (module, dataclass) of the options it holds; imported only when a section is resolved.
SECTION_CLASSES: dict[str, tuple[str, str]] = {
    "ekf": ("fgnav.baselines.ekf.filter", "EkfOptions"),
    "ekf_robust": ("fgnav.baselines.ekf.filter", "EkfRobustOptions"),
    "smoother": ("fgnav.smoother.options", "SmootherOptions"),
    "isam2": ("fgnav.smoother.options", "Isam2Options"),
    "fixedlag": ("fgnav.smoother.options", "FixedLagOptions"),
    "orbit": ("fgnav.gnssobs.options", "OrbitOptions"),
    "spp": ("fgnav.gnssobs.spp", "SppOptions"),
    "phase": ("fgnav.gnssobs.options", "PhaseOptions"),
    "arcs": ("fgnav.gnssobs.arcs", "ArcOptions"),
}

_PROBABILITY = Key("float", positive=True, max=1.0)
_POSITIVE = Key("float", positive=True)
_NON_NEGATIVE = Key("float", min=0.0)
_COUNT = Key("int", min=1)
_GRAVITY_DEGREE = Key("int", min=2, max=6)  # fgnav.gravity.EstimatorGravity: zonal J2..J6

#: Bounds and choices beyond the field's type; a field not listed here is checked for its type only.
BOUNDS: dict[str, dict[str, Key]] = {
    "ekf": {
        "gravity_degree": _GRAVITY_DEGREE, "gravity_psd": _NON_NEGATIVE, "gate_probability": _PROBABILITY,
        "cov_step_s": _POSITIVE, "output_step_s": _POSITIVE, "pseudorange_sigma": _POSITIVE,
        "pseudorange_rate_sigma": _POSITIVE, "light_time_block_s": _POSITIVE,
        "empirical_accel_sigma": _NON_NEGATIVE, "empirical_accel_tau_s": _POSITIVE,
        "raim_false_alarm": _PROBABILITY, "raim_min_sats": _COUNT, "iterations": _COUNT,
        "robust": Key("str", choices=("huber",)), "robust_k": _POSITIVE, "imu_despike_sigma": _NON_NEGATIVE,
        "star_lockout_reset_s": _NON_NEGATIVE,
        "gyro_scale_sigma": _NON_NEGATIVE, "gyro_misalignment_sigma": _NON_NEGATIVE,
    },
    "smoother": {
        "keyframe_interval_s": _POSITIVE, "outer_iterations": _COUNT, "outer_tol_m": _NON_NEGATIVE,
        "robust": Key("str", choices=("huber", "cauchy", "gnc")), "robust_k": _POSITIVE,
        "star_robust": Key("str", choices=("huber", "cauchy")), "star_robust_k": _POSITIVE,
        "clock_jump_threshold_m": _POSITIVE, "imu_despike_sigma": _NON_NEGATIVE,
        "gravity_degree": _GRAVITY_DEGREE,
        "gravity_mode": Key("str", choices=("variation", "midpoint", "start", "zero")),
        "accel_extra_psd": _NON_NEGATIVE, "gravity_error_sigma": _NON_NEGATIVE, "gravity_error_tau_s": _POSITIVE,
        "star_max_offset_s": _NON_NEGATIVE, "star_gate_probability": _PROBABILITY, "lm_max_iterations": _COUNT,
        "imu_rebuild_m": _POSITIVE,
    },
    "isam2": {"refresh_every": _COUNT, "running_rebuild_m": _POSITIVE, "correction_check_m": _POSITIVE},
    "fixedlag": {"lag_s": _POSITIVE, "refresh_every": _COUNT, "running_rebuild_m": _POSITIVE,
                 "correction_check_m": _POSITIVE},
    "orbit": {
        "geopotential_degree": Key("int", min=2, max=90), "gradient_degree": Key("int", min=0, max=90),
        "drag_cd_area_over_mass": _NON_NEGATIVE, "srp_cr_area_over_mass": _NON_NEGATIVE,
        "empirical_sigma_radial": _NON_NEGATIVE, "empirical_sigma_along": _NON_NEGATIVE,
        "empirical_sigma_cross": _NON_NEGATIVE, "empirical_tau_s": _POSITIVE,
        "clock_model": Key("str", choices=("white", "random-walk")), "clock_sigma_m": _POSITIVE,
        "clock_psd": _POSITIVE, "code_pair": Key("str", choices=("auto", "P1P2", "C1P2")),
        "code_gate_sigma": _POSITIVE, "code_huber_k": _POSITIVE, "code_correlation_s": _NON_NEGATIVE,
        "initial_sigma_r": _POSITIVE, "antenna_offset_sigma_m": _POSITIVE,
        "initial_sigma_v": _POSITIVE,
    },
    "spp": {
        "sigma_floor": _POSITIVE, "sigma_horizon": _POSITIVE, "fde_probability": _PROBABILITY,
        "min_satellites_fde": Key("int", min=5), "max_exclusions": Key("int", min=0), "arc_gap_s": _POSITIVE,
        "arc_bias_sigma": _POSITIVE, "arc_min_rows": _COUNT,
    },
    "phase": {
        "use": Key("str", choices=("auto", "on", "off")), "phase_sigma_floor": _POSITIVE,
        "phase_sigma_horizon": _NON_NEGATIVE,
        "correlation_s": _NON_NEGATIVE, "gate_sigma": _POSITIVE, "huber_k": _POSITIVE,
        "ambiguity_sigma_m": _POSITIVE,
    },
    "arcs": {
        "max_gap_s": _POSITIVE, "gf_threshold_m": _POSITIVE, "gf_sigma_factor": _NON_NEGATIVE, "gf_window": _COUNT,
        "gf_degree": Key("int", min=0), "gf_scatter_epochs": _COUNT, "mw_threshold_cycles": _POSITIVE,
        "mw_sigma_factor": _NON_NEGATIVE, "min_arc_epochs": _COUNT,
    },
}


BOUNDS["ekf_robust"] = BOUNDS["ekf"]  # the same options with other defaults


def section_class(section: str) -> type:
    """The options dataclass of a configuration section (``"smoother"`` -> ``SmootherOptions``)."""
    module, name = SECTION_CLASSES[section]
    return getattr(importlib.import_module(module), name)


def _field_key(section: str, f: dataclasses.Field, hints: dict) -> Key:
    """The check of one dataclass field: its bound from BOUNDS, else its kind from the type annotation."""
    if f.name in BOUNDS[section]:
        return BOUNDS[section][f.name]
    kinds = [a for a in typing.get_args(hints[f.name]) if a is not type(None)] or [hints[f.name]]
    kind = {float: "float", int: "int", bool: "bool", str: "str"}[kinds[0]]
    return Key(kind)


def section_keys(section: str) -> dict[str, Key]:
    """Every key of a section with its check, in the dataclass's field order."""
    cls = section_class(section)
    hints = typing.get_type_hints(cls)
    return {f.name: _field_key(section, f, hints) for f in dataclasses.fields(cls)}


def _section_values(path: Path, section: str, raw) -> dict:
    if not isinstance(raw, dict):
        raise FgnavInputError(f"{path}: [{section}] = {raw!r}: expected a table")
    keys = section_keys(section)
    values = {}
    for key, value in raw.items():
        where = f"[{section}].{key}"
        if key not in keys:
            refuse_unknown_key(path, where, value, keys)
        values[key] = convert_value(path, where, keys[key], value)
    return values


@dataclass(frozen=True)
class NavConfig:
    """The estimators' options as loaded from a navigation TOML: the keys each section sets.

    ``source`` names where the values came from (a file path, or ``"defaults"``). Only the keys written in
    the file are held: :meth:`options` builds the section's dataclass from them, so every other field keeps
    its default (including defaults derived from other fields in ``__post_init__``)."""

    source: str = "defaults"
    sections: dict[str, dict] = field(default_factory=dict)

    def options(self, section: str):
        """The options dataclass of ``section`` with this configuration's values."""
        return section_class(section)(**self.sections.get(section, {}))

    def with_values(self, section: str, values: dict, origin: str) -> NavConfig:
        """A copy with ``values`` set in ``section`` (checked like file keys; ``origin`` names them in errors)."""
        checked = _section_values(Path(origin), section, values)
        merged = {**self.sections, section: {**self.sections.get(section, {}), **checked}}
        return NavConfig(self.source, merged)

    def resolved_json(self, sections: tuple[str, ...]) -> str:
        """The options actually used by a method that reads ``sections``, as JSON (for the estimate's attrs)."""
        return json.dumps({s: dataclasses.asdict(self.options(s)) for s in sections}, sort_keys=True)


def load_nav_config(path: str | os.PathLike) -> NavConfig:
    """Load and check a navigation configuration TOML; FgnavInputError names the file, section and key."""
    path = Path(path)
    _, raw = read_toml(path, "navigation configuration")
    # An import recipe (fgnav.recipe) is a configuration too: its navigation sections, without the import.
    return nav_config_from_tables(path, {k: v for k, v in raw.items() if k not in RECIPE_TABLES})


#: Tables of an import recipe that are not navigation sections.
RECIPE_TABLES = ("import", "reference")


def nav_config_from_tables(path: Path, raw: dict) -> NavConfig:
    """A NavConfig from the parsed tables of a TOML file (``path`` names it in errors), every section checked."""
    for name, value in raw.items():
        if name not in SECTION_CLASSES:
            refuse_unknown_key(path, f"[{name}]", value, SECTION_CLASSES)
    return NavConfig(str(path), {name: _section_values(path, name, value) for name, value in raw.items()})


def as_nav_config(config: NavConfig | str | os.PathLike | None) -> NavConfig:
    """A NavConfig from a loaded configuration, a TOML path, or None (every default)."""
    if config is None:
        return NavConfig()
    if isinstance(config, NavConfig):
        return config
    return load_nav_config(config)
