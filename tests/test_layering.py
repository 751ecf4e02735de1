"""The layering of the shipped code: `edge/`, `drivers/` and `services/` import nothing from `tools/` at module
level (the CLI loads tools lazily, inside a function or through its COMMANDS table), hold no benchmark module,
and every command in the CLI's table names a module that imports and has ``configure`` and ``run``."""

from __future__ import annotations

import ast
import importlib
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge.cli.main import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ("edge", "drivers", "services")
FORBIDDEN = "tools"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _absolute(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module name of a ``from X import`` (relative ones resolved against ``module``)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
    return ".".join([*base, *([node.module] if node.module else [])])


def _module_level_imports(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import executed when the module is imported: at top level and under module-level ``if`` (including
    ``if TYPE_CHECKING:``), ``try``, ``with`` and class bodies; not those inside functions."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        else:
            yield from _module_level_imports(node)


def tools_imports(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, imported module) of each module-level import of ``tools`` or ``tools.*`` in ``source``."""
    found: list[tuple[int, str]] = []
    for node in _module_level_imports(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        else:
            target = _absolute(node, module, is_package)
            names = [f"{target}.{alias.name}" if target else alias.name for alias in node.names]
        for name in names:
            if name == FORBIDDEN or name.startswith(FORBIDDEN + "."):
                found.append((node.lineno, name))
    return found


def _shipped_files() -> list[Path]:
    return sorted(p for pkg in SHIPPED for p in (ROOT / pkg).rglob("*.py") if "__pycache__" not in p.parts)


def test_the_checker_sees_module_level_imports_and_ignores_function_level_ones() -> None:
    source = (
        "from __future__ import annotations\n"
        "import os\n"
        "import tools.sim\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from tools.sim.scenario import Scenario\n"
        "try:\n"
        "    import tools as t\n"
        "except ImportError:\n"
        "    from tools import sync\n"
        "class C:\n"
        "    from tools import calibrate\n"
        "def f() -> None:\n"
        "    from tools.sim import play\n"
        "    import tools.sync\n"
        "import toolsmith\n"
    )
    assert tools_imports(source, "edge.x") == [
        (3, "tools.sim"),
        (6, "tools.sim.scenario.Scenario"),
        (8, "tools"),
        (10, "tools.sync"),
        (12, "tools.calibrate"),
    ]


def test_relative_imports_are_resolved_before_checking() -> None:
    assert tools_imports("from . import sim\n", "tools.demo") == [(1, "tools.sim")]
    assert tools_imports("from .. import geometry\n", "edge.cli.main") == []
    assert tools_imports("from .sim import play\n", "tools", is_package=True) == [(1, "tools.sim.play")]


def test_shipped_packages_import_nothing_from_tools_at_module_level() -> None:
    files = _shipped_files()
    assert len(files) > 50, "the walk found too few files"
    offences = [
        f"{path.relative_to(ROOT)}:{line}: imports {name}"
        for path in files
        for line, name in tools_imports(path.read_text(encoding="utf-8"), _module_name(path), path.stem == "__init__")
    ]
    assert not offences, "module-level imports of tools in the shipped packages:\n" + "\n".join(offences)


def test_no_benchmark_module_in_the_shipped_packages() -> None:
    benches = [str(p.relative_to(ROOT)) for pkg in SHIPPED for p in (ROOT / pkg).rglob("bench_*.py")]
    assert not benches, f"benchmark modules belong in tools/bench/: {benches}"


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_module_imports_and_has_configure_and_run(command: str) -> None:
    module = importlib.import_module(COMMANDS[command][0])
    assert callable(getattr(module, "configure", None)), f"{COMMANDS[command][0]} has no configure()"
    assert callable(getattr(module, "run", None)), f"{COMMANDS[command][0]} has no run()"
