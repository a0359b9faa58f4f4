"""Run k of a campaign: its simulator seed and its drawn scenario, from the campaign seed and k alone.

``numpy.random.SeedSequence(campaign_seed, spawn_key=(k,))`` is the k-th child that
``SeedSequence(campaign_seed).spawn(n)`` gives for any n > k, so run 37 is the same draw whether the campaign
has 40 runs or 4000, on whatever machine computes it. Its two children seed the simulator (the run's
``[run].seed``) and the dispersion draws (:mod:`fgnav.campaign_table` describes the ``[campaign]`` table).
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from fgnav.campaign_table import CampaignSettings, Dispersion
from fgnav.constants import RADIUS_WGS84
from fgnav.errors import FgnavInputError


def run_seeds(campaign_seed: int, index: int) -> tuple[int, np.random.Generator]:
    """(simulator seed, generator of the dispersion draws) of run ``index``."""
    sim_child, draw_child = np.random.SeedSequence(int(campaign_seed), spawn_key=(int(index),)).spawn(2)
    return int(sim_child.generate_state(1, np.uint64)[0] >> np.uint64(1)), np.random.default_rng(draw_child)


def _schema_default(table: str, key: str):
    from fgnav.config import _BURN_KEYS, _FAULT_COMMON_KEYS, _OUTAGE_KEYS, _SCHEMA, _SLEW_KEYS, FAULT_KEYS

    tables = {"outage": _OUTAGE_KEYS, "slew": _SLEW_KEYS, "burn": _BURN_KEYS,
              "fault": {**_FAULT_COMMON_KEYS, **{k: v for keys in FAULT_KEYS.values() for k, v in keys.items()}}}
    spec = tables[table].get(key) if table in tables else _SCHEMA[table][key]
    return None if spec is None else spec.default


def section_of(raw: dict, table: str) -> dict:
    """The table of section ``table`` (``gnss.observations`` nested in ``gnss``), created when absent."""
    if table == "gnss.observations":
        return raw.setdefault("gnss", {}).setdefault("observations", {})
    return raw.setdefault(table, {})


def _draw_value(d: Dispersion, nominal, rng: np.random.Generator):
    lo, hi = d.params
    if d.distribution == "uniform":
        return float(rng.uniform(lo, hi))
    if d.distribution == "normal":
        return float(rng.normal(lo, hi))
    factor = float(rng.uniform(lo, hi))
    if isinstance(nominal, list):
        return [float(v) * factor for v in nominal]
    return float(nominal) * factor


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` (rad) about the unit vector ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def set_orbit_element(orbit: dict, element: str, value: float) -> None:
    """Rewrite ``orbit["r0_km"]``/``["v0_mps"]`` for a semi-major-axis altitude (km above the WGS-84 equatorial
    radius) or an inclination (deg). Altitude: r0 times k and v0 over sqrt(k), k = a_new / a (vis-viva keeps
    the eccentricity and the angles). Inclination: both rotated about the line of nodes z x h by the change."""
    from fgnav.constants import GM_WGS84

    r = np.asarray(orbit["r0_km"], float) * 1e3
    v = np.asarray(orbit["v0_mps"], float)
    if element == "altitude_km":
        a = 1.0 / (2.0 / np.linalg.norm(r) - (v @ v) / GM_WGS84)
        k = (RADIUS_WGS84 + value * 1e3) / a
        r, v = r * k, v / math.sqrt(k)
    else:
        h = np.cross(r, v)
        node = np.cross([0.0, 0.0, 1.0], h)
        if np.linalg.norm(node) < 1e-9 * np.linalg.norm(h):
            node = r.copy()  # equatorial orbit: any axis in the plane is a line of nodes
        node /= np.linalg.norm(node)
        incl = math.acos(max(-1.0, min(1.0, h[2] / np.linalg.norm(h))))
        rot = _rotation(node, math.radians(value) - incl)
        r, v = rot @ r, rot @ v
    orbit["r0_km"] = [float(x) for x in r / 1e3]
    orbit["v0_mps"] = [float(x) for x in v]


def draw_dispersions(raw: dict, settings: CampaignSettings, rng: np.random.Generator) -> tuple[dict, dict]:
    """``raw`` (a parsed scenario, not modified) with every dispersion drawn, in file order; returns
    (new tables, {target: drawn value}); a fault table drawn absent has the value False and is removed."""
    out = copy.deepcopy(raw)
    drawn: dict = {}
    dropped_faults: list[int] = []
    lengths = []
    for d in settings.dispersions:
        if d.distribution == "probability":
            present = bool(rng.uniform() < d.params[0])
            drawn[d.target] = present
            if not present:
                dropped_faults.append(d.index)
            continue
        if d.index is not None:
            item = out[d.table][d.index]
            if d.table == "outage" and d.key == "length_s":
                value = _draw_value(d, float(item["end_s"]) - float(item["start_s"]), rng)
                lengths.append((item, value))
            else:
                value = _draw_value(d, item.get(d.key, _schema_default(d.table, d.key)), rng)
                item[d.key] = value
        elif d.table == "orbit" and d.key in ("altitude_km", "inclination_deg"):
            value = _draw_value(d, None, rng)
            set_orbit_element(section_of(out, "orbit"), d.key, value)
        else:
            section = section_of(out, d.table)
            value = _draw_value(d, section.get(d.key, _schema_default(d.table, d.key)), rng)
            section[d.key] = value
        drawn[d.target] = value
    for item, length in lengths:  # after every start is drawn
        item["end_s"] = float(item["start_s"]) + length
    if dropped_faults:
        out["fault"] = [f for i, f in enumerate(out["fault"]) if i not in set(dropped_faults)]
        if not out["fault"]:
            out.pop("fault")
    return out, drawn


def read_scenario_tables(path: str | os.PathLike) -> dict:
    """The parsed scenario TOML (FgnavInputError naming the file when it cannot be read)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FgnavInputError(f"{path}: cannot read scenario ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FgnavInputError(f"{path}: not valid TOML ({exc})") from None


def run_scenario_tables(raw: dict, settings: CampaignSettings, campaign_seed: int, index: int,
                        ) -> tuple[dict, int, dict]:
    """(scenario tables of run ``index`` without [campaign], its simulator seed, its draws)."""
    sim_seed, rng = run_seeds(campaign_seed, index)
    tables, drawn = draw_dispersions(raw, settings, rng)
    tables.pop("campaign", None)
    tables.setdefault("run", {})["seed"] = sim_seed
    return tables, sim_seed, drawn


def scenario_text(tables: dict) -> str:
    """TOML text of parsed scenario tables."""
    return tomli_w.dumps(tables)
