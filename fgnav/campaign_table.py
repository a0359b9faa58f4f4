"""The scenario's ``[campaign]`` table: Monte Carlo settings and the dispersions drawn per run.

::

    [campaign]
    seed = 2026          # campaign seed (default: [run].seed); run k's seed and draws come from (seed, k)
    grid_s = 10.0        # time step of the per-run error and sigma series, s

    [[campaign.dispersion]]
    key = "imu.gyro_bias_sigma_deg_per_h"   # the scenario key drawn per run (its own unit)
    uniform = [0.05, 0.15]                   # exactly one of: uniform = [lo, hi], normal = [mean, sigma],
                                             # factor = [lo, hi] (the scenario's value times U(lo, hi)),
                                             # probability = p (a [[fault]] table present in a run or not)

A ``key`` is ``section.key`` of the scenario schema (:func:`fgnav.config.scenario_keys`), an entry of an array
of tables (``outage[0].start_s``, ``fault[1].magnitude_m``, ``burn[0].duration_s``), the length of an outage
(``outage[0].length_s``: its end is its (drawn) start plus the length), a whole fault table (``fault[1]`` with
``probability``), or an orbit element of the initial state: ``orbit.altitude_km`` (semi-major axis minus the
WGS-84 equatorial radius; r0 scaled by k and v0 by 1/sqrt(k), which keeps the orbit's shape) and
``orbit.inclination_deg`` (r0 and v0 rotated about the line of nodes). Every table is checked here, once,
like every other scenario key; a drawn value is checked again when its run's scenario is loaded.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from fgnav.errors import FgnavInputError

#: Orbit elements of the initial state a dispersion may draw (they rewrite [orbit] r0_km and v0_mps).
ORBIT_ELEMENTS = ("altitude_km", "inclination_deg")
#: Distributions of a [[campaign.dispersion]] table and the number of parameters each takes.
DISTRIBUTIONS = {"uniform": 2, "normal": 2, "factor": 2, "probability": 1}
_ARRAY_TABLES = ("outage", "slew", "burn", "fault")
_KEY_PATTERN = re.compile(r"^(?P<table>[a-z_]+)\[(?P<index>\d+)\](?:\.(?P<key>[a-z0-9_]+))?$")


@dataclass(frozen=True)
class Dispersion:
    """One drawn scenario value: ``target`` as written, ``distribution`` (a :data:`DISTRIBUTIONS` name) and its
    parameters; ``table``/``index``/``key`` locate it (``index`` None for a plain ``section.key``)."""

    target: str
    distribution: str
    params: tuple[float, ...]
    table: str
    index: int | None
    key: str | None


@dataclass(frozen=True)
class CampaignSettings:
    """The validated ``[campaign]`` table (``seed`` None: the scenario's [run].seed)."""

    seed: int | None = None
    grid_s: float = 10.0
    dispersions: tuple[Dispersion, ...] = ()


def _fail(path: Path, where: str, value, message: str):
    raise FgnavInputError(f"{path}: {where} = {value!r}: {message}")


def _number(path: Path, where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        _fail(path, where, value, "expected a finite number")
    return float(value)


def _numeric_default(schema_key) -> bool:
    return schema_key.kind in ("float", "int", "vec3")


def _check_target(path: Path, where: str, target, raw: dict, valid: dict, schemas: dict) -> tuple:
    """(table, index, key) of a dispersion's ``key`` after checking that it names a numeric scenario value."""
    if not isinstance(target, str):
        _fail(path, where, target, "expected a string such as 'imu.gyro_bias_sigma_deg_per_h' or 'outage[0].start_s'")
    m = _KEY_PATTERN.match(target)
    if m:
        table, index, key = m["table"], int(m["index"]), m["key"]
        if table not in _ARRAY_TABLES:
            _fail(path, where, target, f"indexed tables are {', '.join(_ARRAY_TABLES)}")
        items = raw.get(table, [])
        if not isinstance(items, list) or index >= len(items):
            _fail(path, where, target, f"the scenario has {len(items) if isinstance(items, list) else 0} "
                                       f"[[{table}]] table(s)")
        if key is None:
            if table != "fault":
                _fail(path, where, target, "a whole table can be drawn for [[fault]] only (with probability)")
            return table, index, None
        if table == "outage" and key == "length_s":
            return table, index, key
        if key not in valid[table]:
            _fail(path, where, target, f"[[{table}]] has no key {key!r} (valid: {', '.join(valid[table])})")
        spec = schemas.get(table, {}).get(key)
        if spec is not None and not _numeric_default(spec):
            _fail(path, where, target, "only numeric keys can be drawn")
        if not isinstance(items[index].get(key, spec.default if spec is not None else None), int | float):
            _fail(path, where, target, f"[[{table}]][{index}] has no numeric value of {key!r} to draw around")
        return table, index, key
    section, dot, key = target.rpartition(".")
    if not dot or section not in schemas:
        _fail(path, where, target, f"expected 'section.key' of a scenario section ({', '.join(schemas)}) or "
                                   "'table[i].key'")
    if section == "orbit" and key in ORBIT_ELEMENTS:
        return section, None, key
    if key not in valid[section]:
        _fail(path, where, target, f"[{section}] has no key {key!r}")
    if section == "run" and key in ("seed", "duration_s", "start_gps", "name"):
        _fail(path, where, target, "the run's seed comes from the campaign seed and the run index; its time span "
                                   "and name are not drawn")
    if not _numeric_default(schemas[section][key]):
        _fail(path, where, target, "only numeric keys can be drawn")
    return section, None, key


def campaign_settings(path: Path, raw: dict, valid: dict, schemas: dict) -> CampaignSettings | None:
    """The ``[campaign]`` table of the parsed scenario ``raw`` checked against the scenario schema (``valid``:
    keys by section, :func:`fgnav.config.scenario_keys`; ``schemas``: the :class:`fgnav.config.Key` specs by
    section); None without one. FgnavInputError names the file, key and value of anything wrong."""
    table = raw.get("campaign")
    if table is None:
        return None
    if not isinstance(table, dict):
        _fail(path, "[campaign]", table, "expected a table")
    allowed = ("seed", "grid_s", "dispersion")
    for key, value in table.items():
        if key not in allowed:
            _fail(path, f"[campaign].{key}", value, f"unknown key (valid: {', '.join(allowed)})")
    seed = table.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        _fail(path, "[campaign].seed", seed, "expected a non-negative integer")
    grid_s = _number(path, "[campaign].grid_s", table.get("grid_s", 10.0))
    if grid_s <= 0:
        _fail(path, "[campaign].grid_s", table["grid_s"], "must be positive")
    items = table.get("dispersion", [])
    if not isinstance(items, list):
        _fail(path, "[[campaign.dispersion]]", items, "expected an array of tables [[campaign.dispersion]]")
    out = []
    for i, item in enumerate(items):
        where = f"[[campaign.dispersion]][{i}]"
        if not isinstance(item, dict):
            _fail(path, where, item, "expected a table")
        for key, value in item.items():
            if key != "key" and key not in DISTRIBUTIONS:
                _fail(path, f"{where}.{key}", value, f"unknown key (valid: key, {', '.join(DISTRIBUTIONS)})")
        if "key" not in item:
            raise FgnavInputError(f"{path}: missing key {where}.key")
        given = [d for d in DISTRIBUTIONS if d in item]
        if len(given) != 1:
            _fail(path, where, sorted(item), f"expected exactly one of {', '.join(DISTRIBUTIONS)}")
        dist = given[0]
        t_table, t_index, t_key = _check_target(path, f"{where}.key", item["key"], raw, valid, schemas)
        if (dist == "probability") != (t_key is None):
            _fail(path, f"{where}.{dist}", item[dist], "probability draws a whole [[fault]] table ('fault[i]'); "
                                                      "a key takes uniform, normal or factor")
        value = item[dist]
        params = (value,) if dist == "probability" else value
        if not isinstance(params, list | tuple) or len(params) != DISTRIBUTIONS[dist]:
            _fail(path, f"{where}.{dist}", value, f"expected {DISTRIBUTIONS[dist]} number(s)")
        params = tuple(_number(path, f"{where}.{dist}", v) for v in params)
        if dist in ("uniform", "factor") and params[1] < params[0]:
            _fail(path, f"{where}.{dist}", value, "expected [lo, hi] with lo <= hi")
        if dist == "factor" and params[0] < 0:
            _fail(path, f"{where}.{dist}", value, "a factor must be non-negative")
        if dist == "normal" and params[1] < 0:
            _fail(path, f"{where}.{dist}", value, "expected [mean, sigma] with sigma >= 0")
        if dist == "probability" and not 0.0 <= params[0] <= 1.0:
            _fail(path, f"{where}.{dist}", value, "expected a probability in [0, 1]")
        if t_table == "orbit" and dist == "factor":
            _fail(path, f"{where}.{dist}", value, "orbit elements take uniform or normal")
        out.append(Dispersion(item["key"], dist, params, t_table, t_index, t_key))
    targets = [d.target for d in out]
    dup = sorted({t for t in targets if targets.count(t) > 1})
    if dup:
        _fail(path, "[[campaign.dispersion]].key", dup[0], "drawn twice")
    return CampaignSettings(seed=seed, grid_s=grid_s, dispersions=tuple(out))
