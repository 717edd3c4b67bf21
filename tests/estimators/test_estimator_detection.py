import numpy as np
from estimator_helpers import LAYOUT, constant_estimator
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import anomaly_coefficient, meta_vote, process_readings

S = LAYOUT.n_sensors
MU, SIGMA = 30.0, 0.5  # kOhm


def _readings(values):
    y = np.full((len(values), S), MU, dtype=np.float32)
    y[:, 0] = values
    return y


def test_anomaly_coefficient_is_eq1():
    a = anomaly_coefficient(np.array([[4.0, -2.0]]), np.array([[1.0, 1.0]]), np.array([[0.5, 2.0]]))
    assert np.allclose(a, [[3.0 / 1.5, 3.0 / 6.0]])


def test_zeroing_rule_just_below_and_just_above_one():
    band = 3 * SIGMA
    est = constant_estimator(np.full(S, MU), np.full(S, SIGMA))
    values = [MU + band * (1 - 1e-4), MU + band * (1 + 1e-4), MU - band * (1 - 1e-4), MU - band * (1 + 1e-4)]
    out = est.estimate(np.zeros((4, 4)), _readings(values))
    assert np.allclose(out.mu, MU) and np.allclose(out.sigma, SIGMA)
    assert out.anomaly[0, 0] < 1 < out.anomaly[1, 0] and out.anomaly[2, 0] < 1 < out.anomaly[3, 0]
    assert out.zeroed[:, 0].tolist() == [False, True, False, True]
    assert not out.zeroed[:, 1:].any()


def test_n_sigma_is_configurable():
    est = constant_estimator(np.full(S, MU), np.full(S, SIGMA), n_sigma=2.0)
    out = est.estimate(np.zeros((2, 4)), _readings([MU + 2.1 * SIGMA, MU + 1.9 * SIGMA]))
    assert out.zeroed[:, 0].tolist() == [True, False]


def test_invalid_readings_are_always_zeroed_and_the_estimate_stays_finite():
    for detection in (True, False):
        est = constant_estimator(np.full(S, MU), np.full(S, SIGMA), fault_detection=detection)
        out = est.estimate(np.zeros((4, 4)), _readings([np.nan, np.inf, -np.inf, -1.0]))
        assert out.zeroed[:, 0].all() and out.flagged[:, 0].all()
        assert np.isfinite(out.angles).all()
        assert np.isinf(out.anomaly[:3, 0]).all() and not np.isnan(out.anomaly).any()


def test_without_fault_detection_outliers_pass_through():
    est = constant_estimator(np.full(S, MU), np.full(S, SIGMA), fault_detection=False)
    out = est.estimate(np.zeros((1, 4)), _readings([MU * 2]))
    assert out.flagged[0, 0] and not out.zeroed.any()


def test_replace_mu_imputes_the_lstm_estimate():
    y = np.array([[10.0, 1.0, np.nan]], dtype=np.float32)
    mu, sigma = np.ones((1, 3), np.float32), np.full((1, 3), 0.1, np.float32)
    zero = process_readings(y, mu, sigma, replace="zero")
    imputed = process_readings(y, mu, sigma, replace="mu")
    assert zero.rows.tolist() == [[0.0, 1.0, 0.0]]
    assert imputed.rows.tolist() == [[1.0, 1.0, 1.0]]
    assert zero.zeroed.tolist() == imputed.zeroed.tolist() == [[True, False, True]]


def test_meta_vote_needs_the_full_window_of_majorities():
    cancel, run = meta_vote(np.array([0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.5, 0.9]), 0.5, 5)
    assert cancel.tolist() == [False, False, False, False, True, True, False, False]
    assert run == 1
    cancel, run = meta_vote(np.array([0.6]), 0.5, 5, run=4)  # streaming continuation
    assert cancel.tolist() == [True] and run == 5


def test_meta_voting_cancels_zeroing_but_not_of_invalid_readings():
    est = constant_estimator(np.full(S, MU), np.full(S, SIGMA), meta_voting=True)
    y = np.full((8, S), MU + 10.0, dtype=np.float32)  # every sensor deviates: the leg is disturbed
    y[:, 0] = np.nan
    out = est.estimate(np.zeros((8, 4)), y)
    assert out.flagged.all()
    assert out.vote_cancelled.tolist() == [False] * 4 + [True] * 4
    assert out.zeroed[:4].all() and out.zeroed[4:, 0].all() and not out.zeroed[4:, 1:].any()
    off = est.with_options(meta_voting=False).estimate(np.zeros((8, 4)), y)
    assert off.zeroed.all() and not off.vote_cancelled.any()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=4, max_size=4))
def test_processed_rows_are_always_finite(values):
    y = np.asarray(values, dtype=np.float32)[None]
    for replace in ("zero", "mu"):
        for detection in (True, False):
            p = process_readings(y, np.ones((1, 4), np.float32), np.ones((1, 4), np.float32),
                                 fault_detection=detection, replace=replace)  # fmt: skip
            assert np.isfinite(p.rows).all() and not np.isnan(p.anomaly).any()
            assert (p.rows >= 0).all()
