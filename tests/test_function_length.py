"""The contract's "no function over 80 lines in testbed/", measured with ast over every module."""

from __future__ import annotations

import ast
from pathlib import Path

TESTBED = Path(__file__).resolve().parents[1] / "testbed"
LIMIT = 80


def long_functions(root: Path, limit: int = LIMIT) -> list[str]:
    """``file:line name (N lines)`` for each function or method in ``root`` longer than ``limit`` lines
    (decorators excluded, the docstring included)."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    found.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({lines} lines)")
    return found


def test_no_function_in_testbed_is_over_80_lines():
    assert long_functions(TESTBED) == []


def test_the_measure_finds_a_long_function(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(LIMIT))  # def line + 80 = 81 lines
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(f"def short():\n    pass\n\n\nclass C:\n    def long(self):\n{body}\n")
    assert long_functions(tmp_path / "pkg") == [f"pkg/m.py:6 long ({LIMIT + 1} lines)"]
    assert long_functions(tmp_path / "pkg", limit=LIMIT + 1) == []
