"""The hard rule: ``estimators`` depends on numpy, torch and tqdm only, so it runs on a robot's logs."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "estimators"
ALLOWED = {"numpy", "torch", "tqdm", "estimators"}


def test_estimators_imports_only_numpy_torch_tqdm_and_the_standard_library():
    found = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
    third_party = found - set(sys.stdlib_module_names) - {"__future__"}
    assert third_party <= ALLOWED, third_party - ALLOWED


def test_importing_estimators_loads_no_simulator_module():
    code = (
        "import sys, estimators\n"
        "sim = ('pybullet', 'testbed', 'policies', 'gymnasium')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in sim]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent)
