"""The package layout's rules (docs/architecture.md), read from the source with ``ast``.

Every ``import`` counts, the ones inside functions included, so that no cycle or wrong-way
dependency hides behind a lazy import:

- the units are the core (``nerfhub``: errors, atomic writes), ``nerfhub.cli``,
  ``nerfhub.cache``, ``nerfhub.server`` and each stage of ``nerfhub.offline``;
- the direction is ``offline → cache ← server``, everything → core, and only the CLI (and
  ``python -m nerfhub``) may import the CLI;
- neither the units' import graph nor the modules' has a cycle.
"""

from __future__ import annotations

import ast
import graphlib
import tomllib
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: folder → import name (pyproject.toml ``package-dir``)
FOLDERS = {
    "core": "nerfhub",
    "cli": "nerfhub.cli",
    "offline": "nerfhub.offline",
    "cache": "nerfhub.cache",
    "server": "nerfhub.server",
}
#: what each top-level unit may import besides itself and the core
ALLOWED = {
    "nerfhub": set(),
    "nerfhub.cache": set(),
    "nerfhub.server": {"nerfhub.cache"},
    "nerfhub.offline": {"nerfhub.cache"},
    "nerfhub.cli": {"nerfhub.offline", "nerfhub.cache", "nerfhub.server"},
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    parts = [FOLDERS[rel.parts[0]], *rel.with_suffix("").parts[1:]]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    found = {}
    for folder in FOLDERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            found[_module_name(path)] = path
    return found


def _imports(path: Path, module: str) -> set[str]:
    """Every nerfhub module ``path`` imports, at any depth of its code."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("nerfhub"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            if base.startswith("nerfhub"):
                out.add(base)
                out.update(f"{base}.{a.name}" for a in node.names)
    return out


def _unit(module: str) -> str:
    """The layout unit a module belongs to: a top-level package, or an offline stage."""
    parts = module.split(".")
    if len(parts) >= 3 and parts[1] == "offline":
        return ".".join(parts[:3])
    if len(parts) >= 2 and parts[1] in ("cli", "offline", "cache", "server"):
        return ".".join(parts[:2])
    return "nerfhub"


def _top(unit: str) -> str:
    return ".".join(unit.split(".")[:2]) if unit != "nerfhub" else unit


def _graph() -> dict[str, set[str]]:
    sources = _sources()
    graph: dict[str, set[str]] = defaultdict(set)
    for module, path in sources.items():
        if module == "nerfhub.__main__":  # ``python -m nerfhub``: the console script itself
            continue
        unit = _unit(module)
        graph[unit]
        for target in _imports(path, module):
            # ``from nerfhub.offline.train import field`` names a module; a name that is not
            # one is an attribute of the package imported just before it
            while target not in sources and "." in target:
                target = target.rpartition(".")[0]
            if _unit(target) != unit:
                graph[unit].add(_unit(target))
    return graph


def test_the_sources_are_found() -> None:
    units = set(_graph())
    assert {"nerfhub", "nerfhub.cli", "nerfhub.cache", "nerfhub.server"} <= units
    stages = {u.rpartition(".")[2] for u in units if u.startswith("nerfhub.offline.")}
    assert {"data", "scene", "render", "train", "encode", "profile", "publish"} <= stages


@pytest.mark.parametrize("unit", sorted(ALLOWED))
def test_dependencies_point_the_documented_way(unit: str) -> None:
    wrong = {
        (source, target)
        for source, targets in _graph().items()
        if _top(source) == unit
        for target in targets
        if _top(target) not in ALLOWED[unit] | {"nerfhub", unit}
    }
    assert not wrong, f"{unit} must not import these: {sorted(wrong)}"


def test_no_import_cycle_between_packages_or_stages() -> None:
    try:
        tuple(graphlib.TopologicalSorter(_graph()).static_order())
    except graphlib.CycleError as cycle:
        pytest.fail(f"import cycle: {' -> '.join(cycle.args[1])}")


def test_no_import_cycle_between_modules() -> None:
    sources = _sources()
    graph: dict[str, set[str]] = {}
    for module, path in sources.items():
        if module == "nerfhub.__main__":
            continue
        targets = set()
        for target in _imports(path, module):
            while target not in sources and "." in target:
                target = target.rpartition(".")[0]
            # a package's __init__ is a docstring (or a re-export of its entry point)
            if target != module and sources[target].name != "__init__.py":
                targets.add(target)
        graph[module] = targets
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as cycle:
        pytest.fail(f"import cycle: {' -> '.join(cycle.args[1])}")


def test_every_package_is_installed() -> None:
    """A wheel holds exactly the packages pyproject.toml lists: each folder must be there."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setuptools["package-dir"] == {name: folder for folder, name in FOLDERS.items()}
    packages = {m for m, path in _sources().items() if path.name == "__init__.py"}
    assert packages == set(setuptools["packages"])


def test_the_checker_sees_function_level_imports(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from nerfhub.offline.train import field\n")
    assert "nerfhub.offline.train.field" in _imports(source, "nerfhub.offline.data.m")
