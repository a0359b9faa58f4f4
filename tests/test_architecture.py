"""The direction of imports is the direction of the data (docs/architecture.md): every module of fgnav and of
the reference filter is parsed with ``ast`` (imports inside functions included) and each import of the project's
own code is checked against the layer rules below. A failure names the module, the line, the import and the rule.

The reference filter lives in the folder ``baselines/ekf`` and is installed as ``fgnav.baselines.ekf``
(pyproject.toml maps the folder): it is imported under that name only, never as a top-level ``baselines``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Source folder -> the dotted name its files are imported under.
PACKAGE_DIRS = {ROOT / "fgnav": "fgnav", ROOT / "baselines": "fgnav.baselines"}
#: Folders of the source tree that are not part of the installed package: the package never imports them.
SOURCE_TREE_ONLY = ("tools", "tests", "scenarios")

#: Layer -> the module prefixes it holds (the longest matching prefix decides).
LAYERS: dict[str, tuple[str, ...]] = {
    "foundation": ("fgnav.errors", "fgnav.atomic", "fgnav.h5io", "fgnav.threads"),  # and the package itself, ``fgnav``
    "shared models": ("fgnav.constants", "fgnav.timescales", "fgnav.frames", "fgnav.gravity", "fgnav.orbit",
                      "fgnav.attitude", "fgnav.ephemerides", "fgnav.attitude_determination", "fgnav.gnss",
                      "fgnav.ins", "fgnav.strapdown_spans", "fgnav.orbitdet", "fgnav.attitude_profiles", "fgnav.thrust",
                      "fgnav.imu_spikes", "fgnav.gravity_error"),
    "scenario configuration": ("fgnav.config", "fgnav.campaign_table"),
    "file formats": ("fgnav.runlog", "fgnav.estimate"),
    "measurement preparation": ("fgnav.gnssobs",),
    "simulation": ("fgnav.sim", "fgnav.faults", "fgnav.sensors", "fgnav.starimage"),
    "reference filter": ("fgnav.baselines",),
    "smoother": ("fgnav.smoother",),
    "navigation configuration": ("fgnav.navconfig",),
    "evaluation": ("fgnav.evaluate",),
    "file tools": ("fgnav.export", "fgnav.fileinfo"),
    "method registry": ("fgnav.methods",),
    "orchestration": ("fgnav.pipeline", "fgnav.benchmark", "fgnav.importer", "fgnav.recipe", "fgnav.campaign"),
    "command line": ("fgnav.cli", "fgnav.__main__"),
}

_BELOW_ESTIMATORS = {"foundation", "shared models", "file formats", "measurement preparation"}
_ESTIMATOR_RULE = ("an estimator reads a run log and writes an estimate with shared models only (no simulator, "
                   "sensor simulation, star-image pipeline, evaluation or other estimator)")
#: Layer -> (the layers it may import, why the others are refused).
RULES: dict[str, tuple[set[str], str]] = {
    "foundation": (set(), "errors, atomic writes, HDF5 helpers and BLAS thread limits import nothing of the project"),
    "shared models": ({"foundation"}, "shared models are imported by every stage and import no stage"),
    "scenario configuration": ({"foundation", "shared models"}, "a scenario is read before any stage runs"),
    "file formats": ({"foundation", "shared models"}, "file formats know no stage that writes or reads them"),
    "measurement preparation": ({"foundation", "shared models", "file formats"},
                                "observation rows, screening and single-point fixes serve every estimator alike"),
    "simulation": ({"foundation", "shared models", "scenario configuration", "file formats"},
                   "the simulator knows nothing of estimators, evaluation or orchestration"),
    "reference filter": (_BELOW_ESTIMATORS, _ESTIMATOR_RULE),
    "smoother": (_BELOW_ESTIMATORS, _ESTIMATOR_RULE),
    "navigation configuration": (_BELOW_ESTIMATORS | {"scenario configuration", "reference filter", "smoother"},
                                 "the navigation configuration maps TOML onto the estimators' option classes"),
    "evaluation": (_BELOW_ESTIMATORS, "the evaluation reads files (run log, estimate) with shared models only"),
    "file tools": (_BELOW_ESTIMATORS | {"evaluation"}, "export and info read files; they run no stage"),
    "method registry": (_BELOW_ESTIMATORS | {"reference filter", "smoother", "navigation configuration"},
                        "the registry names estimators; it runs no simulation or evaluation"),
    "orchestration": (set(LAYERS) - {"command line"}, "orchestration sits under the command line only"),
    "command line": (set(LAYERS), ""),
}


def canonical(name: str) -> str:
    """The dotted name of an import (the project's modules are all under ``fgnav``)."""
    return name


#: Estimators may use the sensor error models of ``fgnav.sensors`` (a star tracker's covariance), imported by
#: name, but never its simulation functions (names starting with this).
SENSOR_MODELS, SIMULATION_PREFIX = "fgnav.sensors", "simulate"


def layer_of(module: str) -> str | None:
    """The layer holding ``module`` (longest matching prefix), None if it belongs to none."""
    if module == "fgnav":
        return "foundation"
    best, best_len = None, -1
    for layer, prefixes in LAYERS.items():
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = layer, len(prefix)
    return best


def project_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    out = {}
    for folder, dotted in PACKAGE_DIRS.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join((dotted, *parts))] = path
    return out


def imports_of(source: str, module: str, is_package: bool, known: set[str]) -> list[tuple[int, str, str | None]]:
    """(line, imported module, imported name or None) of every import in ``source``, at any depth (functions,
    ``if``, ``try``).

    Relative imports are resolved against ``module``; ``from a import b`` is module ``a.b`` (name None) when
    that is a module of the project, else module ``a`` and name ``b``. Names are canonical (see :func:`canonical`).
    """
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, canonical(alias.name), None) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[:len(base) - (node.level - 1)]
                parent = ".".join(base + ([node.module] if node.module else []))
            else:
                parent = canonical(node.module or "")
            for alias in node.names:
                child = f"{parent}.{alias.name}"
                found.append((node.lineno, child, None) if child in known else (node.lineno, parent, alias.name))
    return found


def violations(module: str, source: str, is_package: bool, known: set[str]) -> list[str]:
    """Every import of ``module`` against the layer rules, as one line each."""
    own = layer_of(module)
    allowed, why = RULES[own]
    out = []
    for line, name, symbol in sorted(set(imports_of(source, module, is_package, known)),
                                     key=lambda item: (item[0], item[1], item[2] or "")):
        top = name.split(".")[0]
        if top == "baselines":
            out.append(f"{module}:{line} imports {name}: the reference filter is installed as fgnav.baselines; "
                       "a top-level 'baselines' is another distribution's name")
            continue
        if top in SOURCE_TREE_ONLY or (top != "fgnav" and (ROOT / "tools" / f"{top}.py").exists()):
            out.append(f"{module}:{line} imports {name}: the package never imports the source tree's "
                       f"{', '.join(SOURCE_TREE_ONLY)} (they are not installed)")
            continue
        if top != "fgnav":
            continue
        target = layer_of(name)
        if target is None or target == own or target in allowed:
            continue
        if (own in ("reference filter", "smoother") and name.startswith(SENSOR_MODELS + ".") and symbol
                and not symbol.startswith(SIMULATION_PREFIX)):
            continue
        if symbol and symbol.startswith(SIMULATION_PREFIX):
            name = f"{name}.{symbol}"
        out.append(f"{module}:{line} imports {name} ({target}): rule of {own}: {why}")
    return out


MODULES = project_modules()


def test_every_module_has_a_layer():
    """A new module must be placed in the architecture (docs/architecture.md and LAYERS here) before it lands."""
    homeless = [m for m in MODULES if layer_of(m) is None]
    assert not homeless, f"modules in no layer of docs/architecture.md: {homeless}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_data(module):
    path = MODULES[module]
    found = violations(module, path.read_text(encoding="utf-8"), path.name == "__init__.py", set(MODULES))
    assert not found, "imports against the architecture:\n" + "\n".join(found)


@pytest.mark.parametrize(("module", "source", "expected"), [
    ("fgnav.evaluate.report", "def f():\n    from fgnav.smoother import run_batch\n", "fgnav.smoother (smoother)"),
    ("fgnav.evaluate.report", "import fgnav.baselines.ekf\n", "fgnav.baselines.ekf (reference filter)"),
    ("fgnav.evaluate.report", "from fgnav.baselines import ekf\n", "fgnav.baselines.ekf (reference filter)"),
    ("fgnav.smoother.graph", "try:\n    from fgnav.starimage import camera\nexcept ImportError:\n    pass\n",
     "fgnav.starimage.camera (simulation)"),
    ("fgnav.baselines.ekf.filter", "from ...smoother import factors\n", "fgnav.smoother.factors (smoother)"),
    ("fgnav.sim", "if True:\n    from fgnav import methods\n", "fgnav.methods (method registry)"),
    ("fgnav.frames", "from fgnav.config import load_scenario\n", "fgnav.config (scenario configuration)"),
    ("fgnav.smoother.association", "from fgnav.sensors.imu import simulate_imu\n",
     "fgnav.sensors.imu.simulate_imu (simulation)"),
    ("fgnav.baselines.ekf.filter", "import fgnav.sensors.startracker\n", "fgnav.sensors.startracker (simulation)"),
    ("fgnav.export", "from fgnav.smoother.batch import run_batch\n", "(smoother): rule of file tools"),
    ("fgnav.benchmark", "import bench_star\n", "the package never imports the source tree"),
])
def test_rules_catch_imports_against_the_data(module, source, expected):
    """The checker itself: imports hidden in functions, ``try`` and ``if`` blocks, relative imports and both
    spellings of the reference filter are all seen and refused."""
    known = set(MODULES) | {"fgnav.smoother.factors", "fgnav.baselines.ekf", "fgnav.starimage.camera"}
    found = violations(module, source, False, known)
    assert len(found) == 1 and expected in found[0], found


def test_rules_accept_the_allowed_direction():
    known = set(MODULES)
    source = ("from fgnav.runlog import read_runlog\nfrom fgnav import attitude\nfrom fgnav.estimate import Estimate\n"
              "import numpy as np\n")
    for module in ("fgnav.smoother.graph", "fgnav.baselines.ekf.filter", "fgnav.evaluate.metrics"):
        assert violations(module, source, False, known) == [], module
    model = "from fgnav.sensors.startracker import star_tracker_covariance_body\n"
    assert violations("fgnav.smoother.association", model, False, known) == [], "a sensor error model is shared"


def import_graph() -> dict[str, dict[str, int]]:
    """Module -> {imported project module: first line}, imports at any depth included."""
    known = set(MODULES)
    graph: dict[str, dict[str, int]] = {}
    for module, path in MODULES.items():
        edges: dict[str, int] = {}
        for line, name, _ in imports_of(path.read_text(encoding="utf-8"), module, path.name == "__init__.py", known):
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != module:
                edges.setdefault(name, line)
        graph[module] = edges
    return graph


def import_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan 1972): each is an import cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph.get(node, {}):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return cycles


def test_no_import_cycles():
    """Two modules that import each other (even inside a function) are one model split in two: merge them or
    move the shared part down a layer. A package's ``__init__`` re-exporting its own modules is not a cycle."""
    graph = import_graph()
    for module, edges in graph.items():
        for name in list(edges):
            if name.startswith(module + "."):  # a package re-exporting one of its own modules
                del edges[name]
    found = [" <-> ".join(f"{m} (imports {', '.join(f'{n}:{graph[m][n]}' for n in graph[m] if n in c)})" for m in c)
             for c in import_cycles(graph)]
    assert not found, "import cycles:\n" + "\n".join(found)


def test_no_module_aliased_as_f_or_p():
    """F and P mean the dynamics matrix and the covariance everywhere in the project: no module is imported as
    ``F`` or ``P``."""
    found = []
    for module, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                found += [f"{module}:{node.lineno} imports {a.name} as {a.asname}" for a in node.names
                          if a.asname in ("F", "P")]
    assert not found, "\n".join(found)


def test_tests_and_tools_import_the_reference_filter_under_its_installed_name():
    found = []
    for path in sorted((ROOT / "tests").glob("*.py")) + sorted((ROOT / "tools").glob("*.py")):
        for line, name, _ in imports_of(path.read_text(), path.stem, False, set(MODULES)):
            if name.split(".")[0] == "baselines":
                found.append(f"{path.name}:{line} imports {name}")
    assert not found, f"use fgnav.baselines: {found}"


def test_every_package_is_installed():
    """pyproject.toml lists the packages explicitly (the reference filter's folder is mapped): a package folder
    missing from the list would be absent from a wheel."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {name for name, path in MODULES.items() if path.name == "__init__.py"}
    assert listed == found, f"missing from pyproject.toml: {sorted(found - listed)}; extra: {sorted(listed - found)}"
