"""The numba-compiled inner loop: the generated kernel's numbers bit for bit, chosen only where numba imports."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from testbed import kernel_jit, plant
from testbed.babbling import babble
from testbed.kernel import build_kernel
from testbed.models import load_model
from testbed.plant import Leg, LegBatch

pytest.importorskip("numba")

HOLD, LOAD = range(6, 11), (13, 0.6)  # steps with the foot held; from step 13 on a 0.6 N m load


def _run_leg(model: str, kernel: str, steps: int = 24) -> dict[str, np.ndarray]:
    spec = load_model(model)
    u = babble(spec.muscles.n_muscles, steps, np.random.default_rng(21))
    rows = {"q": [], "w": [], "fine": [], "a": []}
    with Leg(model, kernel=kernel) as leg:
        leg.reset(seed=3)
        for k in range(steps):
            leg.hold() if k in HOLD else leg.release()
            if k == LOAD[0]:
                leg.apply_load(LOAD[1])
            leg.step(u[k])
            rows["q"].append(leg.joint_angles())
            rows["w"].append(leg.joint_velocities())
            rows["fine"].append(leg.lengths_fine.copy())
            rows["a"].append(leg.activations())
    return {key: np.array(v) for key, v in rows.items()}


@pytest.mark.parametrize("model", ["original", "rflb", "six_muscle"])
def test_jit_kernel_equals_the_generated_one_bit_for_bit(model):
    jit, gen = _run_leg(model, "jit"), _run_leg(model, "generated")
    for key in gen:
        assert np.array_equal(jit[key], gen[key]), key
    assert np.ptp(gen["q"]) > 0.1 and np.ptp(gen["fine"][..., 0]) > 1e-3  # the leg really moved


def test_jit_batch_equals_the_generated_batch_with_subsets_holds_and_loads():
    n, steps = 5, 20
    u = np.stack([babble(4, steps, np.random.default_rng(40 + i)) for i in range(n)], 1)
    out = {}
    for kernel in ("jit", "generated"):
        fine, q = [], []
        with LegBatch("original", n, legs_per_world=4, kernel=kernel) as legs:  # worlds of 4 legs and of 1
            legs.reset(seed=list(range(n)))
            for k in range(steps):
                legs.hold([0, 4]) if k in HOLD else legs.release([0, 4])
                if k == LOAD[0]:
                    legs.apply_load(LOAD[1], index=[2])
                active = [i for i in range(n) if not (i == 1 and 3 <= k < 6)]
                legs.step(u[k, active], index=active)
                fine.append(legs.lengths_fine.copy())
                q.append(legs.joint_angles())
        out[kernel] = np.array(fine), np.array(q)
    assert np.array_equal(out["jit"][0], out["generated"][0])
    assert np.array_equal(out["jit"][1], out["generated"][1])


def test_kernel_names_are_checked_and_compiled_prefers_the_jit(monkeypatch):
    with pytest.raises(ValueError, match="unknown kernel 'fast'; valid: compiled, jit, generated, reference"):
        Leg("original", kernel="fast")
    with pytest.raises(ValueError, match="unknown kernel"):
        LegBatch("original", 2, kernel="fast")
    with pytest.raises(ValueError, match="reference kernel steps one leg per world"):
        LegBatch("original", 2, kernel="reference")
    assert plant._kernel_builder("compiled") is kernel_jit.build_jit_kernel
    monkeypatch.setattr(kernel_jit, "available", lambda: False)  # an install without numba
    assert plant._kernel_builder("compiled") is build_kernel
    assert plant._kernel_builder("jit") is kernel_jit.build_jit_kernel  # asked for by name: its own error


def test_without_numba_available_says_so_once_and_compiled_runs_the_generated_kernel(monkeypatch):
    monkeypatch.setattr(kernel_jit, "_JIT", {})
    monkeypatch.setattr(kernel_jit, "_TRIED", False)
    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` raises ImportError
    assert kernel_jit.available() is False and kernel_jit._JIT == {}
    assert plant._kernel_builder("compiled") is build_kernel
    with pytest.raises(ImportError):
        kernel_jit._compiled()  # asked for by name: numba's own error
    monkeypatch.delitem(sys.modules, "numba")
    assert kernel_jit.available() is False  # tried once per process, not at every leg


def test_jit_kernel_refuses_a_nan_angle_and_a_strided_output():
    spec = load_model("original")
    jp, _mp, _tab = kernel_jit._params(spec)
    kernel_jit._compiled()
    with pytest.raises(ValueError, match="joint angle is NaN"):
        kernel_jit._locate(float("nan"), jp, 0)
    assert kernel_jit._locate(float(jp[kernel_jit._J_START, 0]), jp, 0) == (0, 0.0)
    with Leg("original", kernel="jit") as leg:
        strided = np.zeros((plant.FINE_STEPS, 8))[:, ::2]
        with pytest.raises(ValueError, match="C-contiguous float64"):
            leg._kernel(leg._body, leg._client, leg._joint_ids, [0.5] * 4, [0.9] * 4, [0.0] * 4, strided)
