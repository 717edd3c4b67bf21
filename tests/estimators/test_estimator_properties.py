"""Whatever the readings (NaN, +-inf, negative, huge, all zero, all faulty), estimates stay finite and in range."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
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
    # The streaming cell's own healthy prediction, so that stream and batch judge every reading alike
    # (nn.LSTM's rounds differently; see test_a_reading_on_the_boundary_is_judged_alike_with_the_streamed_prediction).
    out = EST.estimate(u, y, healthy=EST.healthy_prediction(u, streamed=True))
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


def test_a_reading_on_the_boundary_is_judged_alike_with_the_streamed_prediction():
    # Hypothesis's example: every reading 0.05 kOhm, the excitations constant but one. At step 24 a sensor sits
    # within nn.LSTM's rounding (4e-6) of the 3-sigma boundary, so the default batch prediction removes it one
    # step apart from the stream, and the delay inverse turns that into tenths of a radian.
    u = np.full((30, 4), 0.13065118148052937)
    u[11, 3] = 0.49621098
    y = np.full((30, 40), 0.05)
    EST.reset()
    stream = [EST.step(u[t], y[t]) for t in range(30)]
    streamed = EST.healthy_prediction(u, streamed=True)
    out = EST.estimate(u, y, healthy=streamed)
    np.testing.assert_array_equal(out.mu, np.array([s.mu for s in stream]))
    np.testing.assert_array_equal(out.zeroed, np.array([s.zeroed for s in stream]))
    np.testing.assert_allclose(out.angles, np.array([s.angles for s in stream]), atol=1e-4)
    default = EST.healthy_prediction(u)
    assert 0 < np.abs(default[0] - streamed[0]).max() < 1e-4  # the two predictions differ by rounding only


def test_every_sensor_dead_still_gives_a_finite_estimate():
    out = EST.estimate(np.full((60, 4), 0.3), np.zeros((60, 40)))
    assert np.all(np.isfinite(out.angles)) and np.all((out.angles >= LOW) & (out.angles <= HIGH))


# ---------------------------------------------------------------------------- broader properties
SCALE = float(os.environ.get("SOFTLEG_HYPOTHESIS_SCALE", "1"))
FAST = {"deadline": None, "phases": [Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink]}
VARIANTS = {
    "fd": EST,
    "nofd": EST.with_options(fault_detection=False),
    "voting": EST.with_options(meta_voting=True),
    "paper_rule": EST.with_options(consensus_gate=0.0),
}
SPECIALS = [0.0, -1.0, -1e-30, 1e-30, 1e30, -1e30, 3.4e38, np.nan, np.inf, -np.inf]


@st.composite
def readings(draw, n_steps):
    """Random readings, or whole sensors (or the whole array) stuck at one special value."""
    y = draw(arrays(np.float64, (n_steps, 40), elements=reading))
    kind = draw(st.sampled_from(["random", "dead_sensors", "all_one_value"]))
    if kind == "dead_sensors":
        cols = draw(st.lists(st.integers(0, 39), unique=True, min_size=1, max_size=40))
        y[:, cols] = draw(st.sampled_from(SPECIALS))
    elif kind == "all_one_value":
        y[:] = draw(st.sampled_from(SPECIALS))
    return y


@settings(max_examples=int(60 * SCALE), suppress_health_check=[HealthCheck.too_slow], **FAST)
@given(data=st.data(), n_steps=st.integers(1, 40), variant=st.sampled_from(sorted(VARIANTS)))
def test_every_variant_any_length_any_readings(data, n_steps, variant):
    est = VARIANTS[variant]
    y = data.draw(readings(n_steps))
    u = data.draw(arrays(np.float64, (n_steps, 4), elements=st.floats(0, 1)))
    out = est.estimate(u, y)
    assert out.angles.shape == (n_steps, 1) and np.isfinite(out.angles).all()
    assert np.all((out.angles >= LOW) & (out.angles <= HIGH))
    for name in ("zeroed", "flagged"):
        mask = getattr(out, name)
        assert mask.dtype == bool and mask.shape == (n_steps, 40), name
    assert np.all(out.zeroed[~np.isfinite(y) | (y < 0)])
    assert np.isfinite(out.mu).all() and np.all(out.sigma > 0)
    est.reset()
    for t in range(n_steps):
        step = est.step(u[t], y[t])
        assert step.angles.shape == (1,) and np.isfinite(step.angles).all()
        assert step.zeroed.dtype == bool and step.zeroed.shape == (40,)
        assert LOW <= step.angles[0] <= HIGH
    np.testing.assert_allclose(step.angles, out.angles[-1], atol=1e-4)


def shape_strategy():
    dims = st.integers(0, 50)
    return st.one_of(st.tuples(dims), st.tuples(dims, dims), st.tuples(dims, dims, dims))


@settings(max_examples=int(100 * SCALE), **FAST)
@given(u_shape=shape_strategy(), y_shape=shape_strategy())
def test_wrong_shapes_raise_the_documented_error_naming_the_expected_shape(u_shape, y_shape):
    good = len(u_shape) == 2 and len(y_shape) == 2 and u_shape[1] == 4 and y_shape[1] == 40
    good = good and u_shape[0] == y_shape[0] >= 1
    u, y = np.full(u_shape, 0.5), np.full(y_shape, 40.0)
    if good:
        assert EST.estimate(u, y).angles.shape == (u_shape[0], 1)
        return
    with pytest.raises(ValueError, match=r"\(T, 4\)|\(T, 40\)|empty|has \d+ steps") as info:
        EST.estimate(u, y)
    assert "\n" not in str(info.value)
    good_step = u_shape == (4,) and y_shape == (40,)
    if not good_step:
        with pytest.raises(ValueError, match=r"must have shape \((4|40),\)"):
            EST.step(u, y)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_control_input_is_the_documented_error(value):
    u = np.full((10, 4), 0.5)
    u[3, 2] = value
    with pytest.raises(ValueError, match="non-finite control inputs at 1 step.*first at step 3"):
        EST.estimate(u, np.full((10, 40), 40.0))
    with pytest.raises(ValueError, match="u_t contains non-finite"):
        EST.step(u[3], np.full(40, 40.0))


@pytest.mark.parametrize("value", SPECIALS)
def test_every_sensor_faulty_the_same_way_for_a_long_stream(value):
    EST.reset()
    for _ in range(200):
        out = EST.step(np.full(4, 0.4), np.full(40, value))
        assert np.isfinite(out.angles).all() and LOW <= out.angles[0] <= HIGH
    if not (np.isfinite(value) and value >= 0):
        assert out.zeroed.all()  # nothing invalid reaches the TDFNN
