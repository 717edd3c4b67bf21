import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import Normalizer


def test_scale_is_a_high_percentile_of_healthy_readings_only():
    y = np.tile(np.arange(1.0, 101.0)[:, None], (1, 2))
    y[:10, 1] = 0.0  # zeroed readings do not count
    y[10, 1] = np.nan
    norm = Normalizer.fit(y, percentile=99.0)
    assert norm.y_scale[0] == pytest.approx(np.percentile(np.arange(1.0, 101.0), 99))
    assert norm.y_scale[1] == pytest.approx(np.percentile(np.arange(12.0, 101.0), 99))


def test_inputs_are_standardised():
    u = np.random.default_rng(0).uniform(size=(200, 3))
    norm = Normalizer.fit(np.ones((200, 2)), u)
    z = norm.normalize_u(u)
    assert np.allclose(z.mean(0), 0, atol=1e-5) and np.allclose(z.std(0), 1, atol=1e-4)


def test_sensor_without_healthy_reading_is_refused():
    with pytest.raises(ValueError, match=r"column\(s\) \[1\]"):
        Normalizer.fit(np.array([[1.0, 0.0], [2.0, -1.0]]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(min_value=1e-3, max_value=1e4), min_size=5, max_size=50))
def test_zero_stays_zero_and_healthy_stays_positive(values):
    y = np.asarray(values)[:, None]
    norm = Normalizer.fit(y)
    assert norm.normalize_y(np.zeros((1, 1)))[0, 0] == 0.0
    assert np.all(norm.normalize_y(y) > 0)
    assert np.allclose(norm.denormalize_y(norm.normalize_y(y)), y, rtol=1e-5)
