"""Whatever the readings (NaN, +-inf, negative, huge, all zero, all faulty), estimates stay finite and in range."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from estimators import load_artifact

EST = load_artifact("testbed/data/estimator_original.pt")
LOW, HIGH = EST.angle_limits[0]

reading = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(0.0, 200.0, width=32),
    st.sampled_from([0.0, -1.0, 1e30, -1e30, np.nan, np.inf, -np.inf]),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(y=arrays(np.float64, (30, 40), elements=reading), u=arrays(np.float64, (30, 4), elements=st.floats(0, 1)))
def test_any_readings_give_finite_angles_in_range(y, u):
    out = EST.estimate(u, y)
    assert out.angles.shape == (30, 1) and np.all(np.isfinite(out.angles))
    assert np.all(out.angles >= LOW) and np.all(out.angles <= HIGH)
    assert out.zeroed.dtype == bool and out.zeroed.shape == (30, 40)
    invalid = ~np.isfinite(y) | (y < 0)
    assert np.all(out.zeroed[invalid])  # invalid readings are always removed
    EST.reset()
    last = None
    for t in range(30):
        last = EST.step(u[t], y[t])
    np.testing.assert_allclose(last.angles, out.angles[-1], atol=1e-4)


def test_every_sensor_dead_still_gives_a_finite_estimate():
    out = EST.estimate(np.full((60, 4), 0.3), np.zeros((60, 40)))
    assert np.all(np.isfinite(out.angles)) and np.all((out.angles >= LOW) & (out.angles <= HIGH))
