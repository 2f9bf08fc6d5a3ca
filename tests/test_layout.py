"""The rooms' boundaries and sizes, read from the source with `ast`: imports point down the layout only,
the executive names no plugin, and no module, class or function outgrows what one reader holds in mind."""

from __future__ import annotations

import ast
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("executive", "estimators", "hal")
PLUGIN_GROUPS = ("executive.backends", "executive.estimators", "executive.controllers", "executive.commands")
MAX_FILE_LINES, MAX_CLASS_LINES, MAX_FUNCTION_LINES = 600, 250, 60


def sources(*rooms: str) -> list[Path]:
    return sorted(p for room in rooms for p in (ROOT / room).rglob("*.py"))


def imports(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions count too)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
    return found


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def plugin_packages() -> set[str]:
    """The package of every registered plugin: `hal.sim`, `estimators.ptam`, `executive.control`, ..."""
    packages = set()
    for group in PLUGIN_GROUPS:
        for ep in metadata.entry_points(group=group):
            packages.add(".".join(ep.value.split(":")[0].split(".")[:2]))
    return packages


def _under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


@pytest.mark.parametrize("room, forbidden", [("hal", ("executive", "estimators")), ("estimators", ("executive",))])
def test_imports_point_down_the_layout(room, forbidden):
    wrong = [f"{module_name(p)} imports {m}" for p in sources(room) for m in imports(p)
             if any(_under(m, f) for f in forbidden)]
    assert not wrong


def test_the_executive_names_no_plugin_package():
    plugins = plugin_packages()
    assert {"hal.sim", "hal.asctec", "hal.mavlink", "estimators.ptam", "estimators.mocap"} <= plugins
    wrong = []
    for path in sources("executive"):
        own = [p for p in plugins if _under(module_name(path), p)]
        wrong += [f"{module_name(path)} imports {m}" for m in imports(path)
                  if any(_under(m, p) for p in plugins if p not in own)]
    assert not wrong


def _sizes(path: Path) -> list[str]:
    text = path.read_text()
    out = []
    if len(text.splitlines()) > MAX_FILE_LINES:
        out.append(f"{path.relative_to(ROOT)}: {len(text.splitlines())} lines")
    for node in ast.walk(ast.parse(text, str(path))):
        limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES if isinstance(
            node, (ast.FunctionDef, ast.AsyncFunctionDef)) else None
        if limit is not None and node.end_lineno - node.lineno + 1 > limit:
            out.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {node.end_lineno - node.lineno + 1} lines")
    return out


def test_no_module_class_or_function_outgrows_its_limit():
    too_big = [problem for path in sources(*ROOMS, "benchmarks") for problem in _sizes(path)]
    assert not too_big
