import numpy as np
import pytest
from estimator_helpers import offset_fault

from estimators import (
    GracefulDegradationEstimator,
    Normalizer,
)

FIELDS = ("angles", "zeroed", "anomaly", "mu", "sigma", "flagged", "flagged_fraction", "zeroed_fraction",
          "vote_cancelled")  # fmt: skip


def _faulty(test):
    y = offset_fault(test, np.arange(0, 40, 4))
    y[100:140, :30] *= 1.6  # most sensors off at once: exercises meta-voting
    y[200, 3], y[201, 7], y[202, 9] = np.nan, np.inf, -5.0
    return y


def _stream(est, u, y):
    est.reset()
    steps = [est.step(u_t, y_t) for u_t, y_t in zip(u, y, strict=True)]
    return {f: np.stack([np.asarray(getattr(s, f)) for s in steps]) for f in FIELDS}


@pytest.mark.parametrize(
    "options",
    [{}, {"meta_voting": True}, {"replace": "mu"}, {"fault_detection": False}],
    ids=["default", "meta_voting", "replace_mu", "no_detection"],
)
def test_estimate_equals_repeated_step(trained, options):
    est = trained.estimator.with_options(**options)
    test = trained.test
    y = _faulty(test)
    batch = est.estimate(test.u, y)
    stream = _stream(est, test.u, y)
    for f in ("zeroed", "flagged", "vote_cancelled"):
        assert np.array_equal(getattr(batch, f), stream[f]), f
    for f in ("angles", "mu", "sigma", "anomaly", "flagged_fraction", "zeroed_fraction"):
        np.testing.assert_allclose(getattr(batch, f), stream[f], rtol=1e-5, atol=1e-5, err_msg=f)
    if options.get("meta_voting"):
        assert batch.vote_cancelled.any()


def test_state_is_kept_across_steps_until_reset(trained):
    est, test = trained.estimator, trained.test
    est.reset()
    first = [est.step(test.u[t], test.y[t]).angles for t in range(30)]
    cont = est.step(test.u[30], test.y[30]).angles
    est.reset()
    again = [est.step(test.u[t], test.y[t]).angles for t in range(30)]
    np.testing.assert_array_equal(np.stack(first), np.stack(again))
    fresh = est.step(test.u[30], test.y[30]).angles  # continues: equals the uninterrupted step 30
    np.testing.assert_array_equal(cont, fresh)
    est.reset()
    restarted = est.step(test.u[30], test.y[30]).angles
    assert not np.allclose(restarted, cont)


def test_estimate_does_not_touch_the_streaming_state(trained):
    est, test = trained.estimator, trained.test
    est.reset()
    for t in range(10):
        est.step(test.u[t], test.y[t])
    est.estimate(test.u, test.y)
    after = est.step(test.u[10], test.y[10]).angles
    np.testing.assert_allclose(after, est.estimate(test.u[:11], test.y[:11]).angles[10], atol=1e-5)


def test_outputs_are_in_reading_units_and_named(trained):
    est, test = trained.estimator, trained.test
    out = est.estimate(test.u, test.y)
    assert est.joint_names == ("knee",) and est.layout.n_sensors == 40
    assert out.angles.shape == (500, 1) and out.zeroed.shape == out.mu.shape == (500, 40)
    assert out.zeroed.dtype == bool and out.flagged_fraction.shape == (500,)
    # mu tracks the readings in kOhm after the warm-up; sigma is a small fraction of them.
    assert np.median(np.abs(out.mu[50:] - test.y[50:])) < 2.0
    assert 0 < np.median(out.sigma) < 0.1 * np.median(test.y)


def test_nan_and_inf_readings_are_zeroed_and_estimates_stay_finite(trained):
    est, test = trained.estimator, trained.test
    y = test.y.copy()
    y[:, 0] = np.nan
    y[::3, 5] = np.inf
    y[::2, 17] = -np.inf
    y[50:60, :] = np.nan  # a burst where every reading is missing
    out = est.estimate(test.u, y)
    assert np.isfinite(out.angles).all() and np.isfinite(out.mu).all()
    assert out.zeroed[:, 0].all() and out.zeroed[::3, 5].all() and out.zeroed[::2, 17].all()
    assert out.zeroed[50:60].all()
    est.reset()
    for t in range(60):
        step = est.step(test.u[t], y[t])
        assert np.isfinite(step.angles).all()


@pytest.mark.parametrize(
    ("u_shape", "y_shape", "message"),
    [
        ((10, 3), (10, 40), r"u must have shape \(T, 4\)"),
        ((10, 4), (10, 39), r"y must have shape \(T, 40\)"),
        ((10, 4), (9, 40), r"expected y of shape \(10, 40\)"),
        ((40,), (10, 40), r"u must have shape \(T, 4\)"),
        ((0, 4), (0, 40), "T >= 1"),
    ],
)
def test_wrong_shapes_name_the_expected_shape(trained, u_shape, y_shape, message):
    with pytest.raises(ValueError, match=message):
        trained.estimator.estimate(np.zeros(u_shape), np.ones(y_shape))


def test_wrong_step_shapes_and_nan_inputs_are_refused(trained):
    est = trained.estimator
    with pytest.raises(ValueError, match=r"u_t must have shape \(4,\)"):
        est.step(np.zeros((1, 4)), np.ones(40))
    with pytest.raises(ValueError, match=r"y_t must have shape \(40,\)"):
        est.step(np.zeros(4), np.ones(41))
    with pytest.raises(ValueError, match="u_t contains non-finite"):
        est.step(np.array([0.1, np.nan, 0.2, 0.3]), np.ones(40))
    u = np.zeros((20, 4))
    u[7, 2] = np.inf
    with pytest.raises(ValueError, match="first at step 7"):
        est.estimate(u, np.ones((20, 40)))


def test_with_options_only_changes_detection(trained):
    est = trained.estimator
    assert est.with_options(n_sigma=4.0).config.n_sigma == 4.0
    with pytest.raises(ValueError, match="only detection options"):
        est.with_options(window=10)


def test_a_normalizer_other_than_the_trained_one_is_refused(trained):
    est = trained.estimator
    other = Normalizer(est.normalizer.y_scale * 1.1, est.normalizer.u_mean, est.normalizer.u_std)
    with pytest.raises(ValueError, match="other reading scales"):
        GracefulDegradationEstimator(est.lstm, est.tdfnn, other, est.layout, est.config)
