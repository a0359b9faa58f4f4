"""Import recipes: one TOML file that names a real receiver log, its products and its reference orbit, so that
``fgnav compare RECIPE.toml -o OUT/`` runs the whole real-data comparison.

Tables: ``[import]`` (``obs``, ``sp3``, optional ``clk``, ``nav``, ``antex``, ``dcb``, ``dcb_p1p2`` paths,
relative to the recipe's folder; ``antenna_offset_m`` [x, y, z] body frame; ``attitude``), optional
``[reference]`` (``file``, optional ``satellite``, ``window``), and any navigation-configuration sections
(``[orbit]``, ``[spp]``, ``[ekf]``, ``[smoother]``: :mod:`fgnav.navconfig`), which configure the estimators
of that comparison. A missing file or a bad key is refused naming the recipe, the key and the value.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from fgnav.config import read_toml, refuse_unknown_key
from fgnav.errors import FgnavInputError
from fgnav.importer import ImportInputs
from fgnav.navconfig import NavConfig, nav_config_from_tables

_FILE_KEYS = ("obs", "sp3", "clk", "nav", "antex", "dcb", "dcb_p1p2")
_IMPORT_KEYS = _FILE_KEYS + ("antenna_offset_m", "attitude")
_REFERENCE_KEYS = ("file", "satellite", "window")


@dataclass(frozen=True)
class ImportRecipe:
    """A parsed recipe: what to import, what to judge against, how to configure the estimators."""

    path: Path
    inputs: ImportInputs
    reference: str | None
    reference_satellite: str | None
    window: str | None
    nav: NavConfig


def is_recipe(path: str | os.PathLike) -> bool:
    """True for a TOML file with an ``[import]`` table."""
    path = Path(path)
    if path.suffix.lower() != ".toml" or not path.is_file():
        return False
    _, raw = read_toml(path, "scenario or import recipe")
    return "import" in raw


def _file(path: Path, where: str, value) -> str:
    if not isinstance(value, str):
        raise FgnavInputError(f"{path}: {where} = {value!r}: expected a file path (string)")
    resolved = (path.parent / value).resolve()
    if not resolved.is_file():
        raise FgnavInputError(f"{path}: {where} = {value!r}: file not found ({resolved})")
    return str(resolved)


def read_recipe(path: str | os.PathLike) -> ImportRecipe:
    """Parse and check an import recipe."""
    path = Path(path)
    _, raw = read_toml(path, "import recipe")
    tables = dict(raw)
    imp = tables.pop("import")
    ref = tables.pop("reference", {})
    for table, keys, name in ((imp, _IMPORT_KEYS, "import"), (ref, _REFERENCE_KEYS, "reference")):
        for key, value in table.items():
            if key not in keys:
                refuse_unknown_key(path, f"[{name}].{key}", value, keys)
    if "obs" not in imp or ("sp3" not in imp and "nav" not in imp):
        raise FgnavInputError(f"{path}: [import] needs obs and sp3 (or nav)")
    files = {k: _file(path, f"[import].{k}", imp[k]) if k in imp else None for k in _FILE_KEYS}
    offset = imp.get("antenna_offset_m", [0.0, 0.0, 0.0])
    if not (isinstance(offset, list) and len(offset) == 3 and all(isinstance(v, (int, float)) for v in offset)):
        raise FgnavInputError(f"{path}: [import].antenna_offset_m = {offset!r}: expected three numbers (m)")
    inputs = ImportInputs(obs=files["obs"], sp3=files["sp3"], clk=files["clk"], nav=files["nav"],
                          antex=files["antex"], p1c1=files["dcb"], p1p2=files["dcb_p1p2"],
                          antenna_offset_b=tuple(float(v) for v in offset), attitude=str(imp.get("attitude", "lvlh")))
    reference = _file(path, "[reference].file", ref["file"]) if "file" in ref else None
    return ImportRecipe(path=path, inputs=inputs, reference=reference, reference_satellite=ref.get("satellite"),
                        window=ref.get("window"), nav=nav_config_from_tables(path, tables))
