"""The hard rule: ``estimators`` depends on numpy, torch and tqdm only, so it runs on a robot's logs.

numba may make it faster (``softleg[fast]``), from one module that falls back to numpy without it.
"""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "estimators"
ALLOWED = {"numpy", "torch", "tqdm", "estimators"}
OPTIONAL = {"detection_jit.py": {"numba"}}  # imported inside a function, ImportError -> the numpy path


def test_estimators_imports_only_numpy_torch_tqdm_and_the_standard_library():
    for path in PACKAGE.rglob("*.py"):
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split(".")[0])
        third_party = found - set(sys.stdlib_module_names) - {"__future__"}
        allowed = ALLOWED | OPTIONAL.get(path.name, set())
        assert third_party <= allowed, (path.name, third_party - allowed)


def test_without_numba_a_streaming_step_runs_the_numpy_path():
    code = (
        "import sys; sys.modules['numba'] = None\n"  # import numba now raises ImportError
        "import numpy as np\n"
        "from estimators import detection_jit\n"
        "from estimators.calibration import PeerCalibration\n"
        "from estimators.detection import peer_test\n"
        "assert not detection_jit.available()\n"
        "cal = PeerCalibration(np.zeros(4), np.ones(4), -np.ones(4), np.ones(4), np.full((4, 3), 1e-2),\n"
        "                      np.zeros((1, 2)), 0.1)\n"
        "y = np.array([[0.0, 0.01, 0.5, 0.52]], np.float32)\n"
        "r = peer_test(y, y, np.full_like(y, 0.1), cal, [slice(0, 2), slice(2, 4)], width=4.0, prior=2.0,\n"
        "              cap=3.0, min_count=2, n_sigma=3.0)\n"
        "assert r.trusted.all() and np.isfinite(r.ratio).all(), r\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent)


def test_importing_estimators_loads_no_simulator_module():
    code = (
        "import sys, estimators\n"
        "sim = ('pybullet', 'testbed', 'policies', 'gymnasium')\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in sim]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent)
