"""The ridge baseline: exact on linear data, streaming equals batch, invalid readings never leak."""

import numpy as np
import pytest
from estimator_helpers import LAYOUT, synthetic_leg

from estimators.baselines import RidgeEstimator


def _linear_data(n: int, seed: int, window: int, w_true: np.ndarray, bias: float, u_cols: int = 4):
    rng = np.random.default_rng(seed)
    y = rng.uniform(30.0, 45.0, (n, LAYOUT.n_sensors))
    u = rng.uniform(0.0, 1.0, (n, u_cols))
    rows = np.concatenate([y, u], axis=1)
    idx = np.clip(np.arange(n)[:, None] - (window - 1) + np.arange(window)[None, :], 0, None)
    q = rows[idx].reshape(n, -1) @ w_true + bias
    return y, u, q[:, None]


def test_recovers_a_linear_map_of_the_window_exactly():
    window = 4
    rng = np.random.default_rng(0)
    w_true = rng.normal(0.0, 0.1, window * (LAYOUT.n_sensors + 4))
    y, u, q = _linear_data(3000, 1, window, w_true, 1.3)
    est = RidgeEstimator.fit(y, q, LAYOUT, u=u, window=window, ridge=0.0, use_inputs=True)
    # Fitted on standardised features: map back to raw-feature weights and compare.
    raw = est.weights[:, 0] / est.feature_std
    np.testing.assert_allclose(raw, w_true, rtol=1e-6, atol=1e-9)
    y2, u2, q2 = _linear_data(500, 2, window, w_true, 1.3)
    # From step window-1 on the window is real data, so the estimate is exact.
    np.testing.assert_allclose(est.estimate(u2, y2).angles[window - 1 :], q2[window - 1 :], atol=1e-8)


def test_ridge_shrinks_the_weights():
    data = synthetic_leg(1500, seed=1)
    small = RidgeEstimator.fit(data.y, data.angles, LAYOUT, u=data.u, window=5, ridge=1e-6)
    large = RidgeEstimator.fit(data.y, data.angles, LAYOUT, u=data.u, window=5, ridge=1.0)
    assert np.linalg.norm(large.weights) < 0.5 * np.linalg.norm(small.weights)


def test_fits_the_synthetic_leg_and_streaming_equals_batch():
    train, test = synthetic_leg(2400, seed=1), synthetic_leg(500, seed=3)
    est = RidgeEstimator.fit(train.y, train.angles, LAYOUT, u=train.u, window=10, angle_limits=[[0.0, 2.44]])
    batch = est.estimate(test.u, test.y)
    rmse = np.degrees(np.sqrt(np.mean((batch.angles[50:] - test.angles[50:]) ** 2)))
    spread = np.degrees(test.angles[50:].std())
    assert rmse < 0.1 * spread, (rmse, spread)
    est.reset()
    stream = np.stack([est.step(u_t, y_t).angles for u_t, y_t in zip(test.u, test.y, strict=True)])
    np.testing.assert_allclose(stream, batch.angles, rtol=0, atol=1e-9)
    est.reset()  # a reset starts from the padded first row again
    np.testing.assert_allclose(est.step(test.u[0], test.y[0]).angles, batch.angles[0], atol=1e-12)


def test_invalid_readings_are_filled_and_reported_never_nan():
    train, test = synthetic_leg(1200, seed=1), synthetic_leg(200, seed=3)
    est = RidgeEstimator.fit(train.y, train.angles, LAYOUT, u=train.u, window=6)
    y = test.y.copy()
    y[50, 3], y[60, 7], y[70, 9] = np.nan, np.inf, -1.0
    out = est.estimate(test.u, y)
    assert np.isfinite(out.angles).all()
    assert out.zeroed.sum() == 3 and out.zeroed[50, 3] and out.zeroed[60, 7] and out.zeroed[70, 9]
    est.reset()
    steps = [est.step(u_t, y_t) for u_t, y_t in zip(test.u, y, strict=True)]
    np.testing.assert_allclose(np.stack([s.angles for s in steps]), out.angles, atol=1e-9)
    assert steps[60].zeroed[7] and not steps[61].zeroed.any()


def test_windows_never_straddle_two_recordings():
    # Two recordings whose angle is a function of the previous step's reading only: fitted as one
    # long recording the seam would leak; as a list it is exact.
    rng = np.random.default_rng(3)
    parts_y, parts_q = [], []
    for level in (30.0, 60.0):
        y = level + rng.uniform(0, 5, (400, LAYOUT.n_sensors))
        q = np.r_[y[0, 0], y[:-1, 0]][:, None] * 0.01
        parts_y.append(y)
        parts_q.append(q)
    est = RidgeEstimator.fit(parts_y, parts_q, LAYOUT, u=[np.zeros((400, 4))] * 2, window=2, ridge=0.0)
    for y, q in zip(parts_y, parts_q, strict=True):
        np.testing.assert_allclose(est.estimate(np.zeros((400, 4)), y).angles[1:], q[1:], atol=1e-8)


def test_bad_input_is_named():
    data = synthetic_leg(300, seed=1)
    with pytest.raises(ValueError, match="use_inputs needs the control inputs"):
        RidgeEstimator.fit(data.y, data.angles, LAYOUT, use_inputs=True)
    with pytest.raises(ValueError, match=r"expected \(T, 40\) readings"):
        RidgeEstimator.fit(data.y[:, :30], data.angles, LAYOUT)
    with pytest.raises(ValueError, match="as long as one window"):
        RidgeEstimator.fit(data.y[:5], data.angles[:5], LAYOUT, window=20)
    est = RidgeEstimator.fit(data.y, data.angles, LAYOUT, u=data.u, window=3)
    with pytest.raises(ValueError, match=r"shapes \(4,\) and \(40,\)"):
        est.step(data.u[0], data.y[0, :39])
    with pytest.raises(ValueError, match="must be finite"):
        est.estimate(np.full_like(data.u, np.nan), data.y)
    with pytest.raises(ValueError, match="only detection options"):
        est.with_options(window=3)
    assert est.with_options(fault_detection=False) is est
