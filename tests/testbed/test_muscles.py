import math

import numpy as np
import pytest

from testbed.models import load_model
from testbed.muscles import (
    activation_step,
    force_length,
    force_velocity,
    muscle_force,
    passive_force,
)


def test_force_length_gaussian():
    w = np.array(0.5)
    assert force_length(np.array(1.0), w) == 1.0
    assert math.isclose(force_length(np.array(1.25), w), math.exp(-0.25), rel_tol=1e-12)
    assert math.isclose(force_length(np.array(0.75), w), math.exp(-0.25), rel_tol=1e-12)


def test_force_velocity_sigmoid():
    n, k = np.array(1.8), np.array(4.0)
    assert force_velocity(np.array(0.0), n, k) == pytest.approx(1.0)
    v = np.linspace(-3, 3, 61)
    f = force_velocity(v, n, k)
    assert np.all(np.diff(f) > 0)  # more force when lengthening
    assert f[0] < 0.01 and f[-1] == pytest.approx(1.8, abs=1e-3)
    assert force_velocity(np.array(-1.0), n, k) == pytest.approx(1.8 / (1 + 0.8 * math.exp(4)))


def test_passive_spring_only_past_resting_length():
    k = np.array(15.0)
    assert passive_force(np.array([0.5, 0.99, 1.0]), k).tolist() == [0.0, 0.0, 0.0]
    assert passive_force(np.array(1.1), k) == pytest.approx(15.0 * 0.01)


def test_muscle_force_sums_elements_and_never_pushes():
    p = load_model("original").muscles
    l, v, a = p.l_ref * 1.1, np.zeros(4), np.full(4, 0.5)
    expected = p.f_max * (0.5 * np.exp(-((0.1 / p.fl_width) ** 2)) + p.passive_stiffness * 0.01)
    np.testing.assert_allclose(muscle_force(l, v, a, p), expected, rtol=1e-12)
    # Shortening fast with no activation: the damper alone would push; the tendon goes slack.
    assert np.all(muscle_force(p.l_ref * 0.9, -5 * p.v_ref, np.zeros(4), p) == 0.0)


def test_activation_exact_first_order():
    a = activation_step(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 0.3, 0.3, 1.2)
    np.testing.assert_allclose(a, [1 - math.exp(-1), math.exp(-0.25)], rtol=1e-12)
    # Many small steps equal one big one (the solution is exact for held input).
    small = np.array([0.2])
    for _ in range(100):
        small = activation_step(small, np.array([0.9]), 0.01, 0.3, 1.2)
    big = activation_step(np.array([0.2]), np.array([0.9]), 1.0, 0.3, 1.2)
    np.testing.assert_allclose(small, big, rtol=1e-12)
