"""The layering rules, read from the source (every import statement, also those inside functions):

- ``estimators`` imports nothing of ours (it runs on a robot's logs);
- the ``testbed`` core (everything but ``testbed/experiments`` and ``testbed/cli.py``) imports neither
  ``estimators`` nor ``policies`` nor the layer above it;
- ``policies`` imports nothing from ``testbed.experiments`` or ``testbed.cli``;
- the core's modules import each other without a cycle (sensors <- faults <- sensed <- envs).

Static, so an import hidden in a function or behind ``importlib.import_module("...")`` is seen too.
The registry's entry points are strings (``"testbed.experiments.envs:knee_tracking"``) that only
``gym.make`` resolves; they are how the core names the factory above it without importing it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("estimators", "testbed", "policies", "benchmarks")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, module: str | None = None) -> set[str]:
    """Every module ``path`` imports (absolute names; relative imports resolved), wherever the statement is.

    ``module``: the file's module name (default: from its place under the repository).
    """
    package = (module or _module_name(path)).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, node.module] if node.module else base)
            found.add(module)
            found |= {f"{module}.{alias.name}" for alias in node.names}  # "from testbed import experiments"
        elif isinstance(node, ast.Call) and _is_dynamic_import(node.func) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                found.add(arg.value)
    return found


def _is_dynamic_import(func: ast.expr) -> bool:
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
    return name in ("import_module", "__import__")


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _core_files() -> list[Path]:
    above = (ROOT / "testbed" / "experiments", ROOT / "testbed" / "cli.py")
    return [p for p in _files("testbed") if not any(p == a or a in p.parents for a in above)]


def _violations(files: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    out = []
    for path in files:
        for module in sorted(imports_of(path)):
            if any(module == f or module.startswith(f + ".") for f in forbidden):
                out.append(f"{path.relative_to(ROOT)} imports {module}")
    return out


def test_estimators_imports_nothing_of_ours():
    assert not _violations(_files("estimators"), ("testbed", "policies", "benchmarks"))


def test_the_testbed_core_imports_no_estimators_policies_or_experiments():
    assert not _violations(_core_files(), ("estimators", "policies", "testbed.experiments", "testbed.cli"))


def test_policies_import_no_experiments():
    assert not _violations(_files("policies"), ("testbed.experiments", "testbed.cli", "benchmarks"))


def test_the_core_has_no_import_cycle():
    core = {_module_name(p): p for p in _core_files()}
    graph = {
        name: {m for m in imports_of(path) if m in core and m != name and m != "testbed"} for name, path in core.items()
    }
    done: set[str] = set()

    def visit(name: str, trail: tuple[str, ...]) -> None:
        if name in trail:
            pytest.fail(f"import cycle: {' -> '.join(trail[trail.index(name) :] + (name,))}")
        if name in done:
            return
        for dep in sorted(graph[name]):
            visit(dep, (*trail, name))
        done.add(name)

    for name in sorted(graph):
        visit(name, ())


def test_the_checker_sees_imports_inside_functions_and_dynamic_ones(tmp_path):
    # The checks above pass only if the parser can find what they forbid.
    path = tmp_path / "probe.py"
    path.write_text(
        "import importlib\n"
        "def f():\n"
        "    from estimators import SensorLayout\n"
        "    from .experiments import envs\n"
        "    from . import cli\n"
        "    return importlib.import_module('policies.pid')\n"
    )
    found = imports_of(path, "testbed.probe")
    assert {"estimators", "testbed.experiments", "testbed.cli", "policies.pid"} <= found
    assert _violations_of(found, ("estimators", "policies", "testbed.experiments", "testbed.cli")) == 4


def _violations_of(found: set[str], forbidden: tuple[str, ...]) -> int:
    return sum(any(m == f or m.startswith(f + ".") for m in found) for f in forbidden)
