"""The output predictor (estimators.predictor): the excitation model's fit, the Kalman filter's analytic
behaviour on a known system, the wrapped estimator's stream against its batch, its artifact, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from estimators import (
    ArtifactError,
    ExcitationModel,
    GracefulDegradationEstimator,
    OutputPredictor,
    PredictedEstimator,
    PredictorParams,
    load_artifact,
    save_artifact,
)
from estimators.delay import DelayInverse

DELAY = DelayInverse(0.3087, 3.587, 0.08, 0.2, 0.1, 3.0).delay()  # the shipped sensors' H
LOWPASS = DelayInverse(0.3087, 3.587, 0.08, 0.2, 0.1, 3.0).lowpass()  # what the inverse makes of H: L


def _known_system(n: int, seed: int, drift: float = 0.0, onset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """q_k = 1.6 q_{k-1} - 0.7 q_{k-2} + 0.05 u_k (+ drift from step ``onset``): second order, stable, inside
    the features' span."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0, 1, (n // 10 + 1, 1)), 10, axis=0)[:n]
    q = np.zeros(n)
    for k in range(2, n):
        q[k] = 1.6 * q[k - 1] - 0.7 * q[k - 2] + 0.05 * u[k, 0] + (drift if k >= onset else 0.0)
    return q[:, None], u


def test_the_excitation_model_recovers_a_known_system():
    model = ExcitationModel.fit([_known_system(3000, 0)], ridge=1e-12)
    q, u = _known_system(400, 1)
    k = np.arange(3, 400)
    pred = model.predict(0, np.stack([q[k - 1 - i, 0] for i in range(3)], 1), np.stack([u[k - j] for j in range(3)], 1))
    np.testing.assert_allclose(pred, q[k, 0], atol=1e-8)
    assert model.residual[0] < 1e-8 and (model.n_joints, model.n_muscles) == (1, 1)


def _run(model: ExcitationModel, q: np.ndarray, u: np.ndarray, params: PredictorParams, filt=DELAY) -> np.ndarray:
    kf = OutputPredictor(model, 0, filt.b, filt.a, params)
    z = filt.filter(q)[:, 0]  # the measurement, exact
    return np.array([kf.step(np.stack([u[max(k - j, 0)] for j in range(model.nu)]), z[k]) for k in range(len(q))])


@pytest.mark.parametrize("filt", [DELAY, LOWPASS], ids=["delayed angle (H)", "inverse's output (L)"])
def test_with_a_right_model_the_predictor_undoes_what_the_measurement_lags(filt):
    model = ExcitationModel.fit([_known_system(3000, 0)], ridge=1e-12)
    q, u = _known_system(600, 2)
    est = _run(model, q, u, PredictorParams(0.01, 0.01, 0.01), filt)
    lagged = filt.filter(q)[:, 0]
    late = slice(100, None)
    assert np.abs(est[late] - q[late, 0]).max() < 1e-3  # the angle itself, no lag left
    assert np.abs(lagged[late] - q[late, 0]).max() > 0.005  # what the measurement alone reads


def test_the_bias_absorbs_what_the_model_does_not_know():
    """A push the model never saw switched on mid-run (the world loading the leg): no error left in the steady
    state, where a filter whose bias may not move keeps trusting the model."""
    model = ExcitationModel.fit([_known_system(3000, 0)], ridge=1e-12)
    q, u = _known_system(1500, 3, drift=0.002, onset=500)
    late = slice(-200, None)
    free = _run(model, q, u, PredictorParams(0.001, 0.5, 0.3))
    stuck = _run(model, q, u, PredictorParams(0.001, 0.5, 1e-6))
    assert np.abs(free[late] - q[late, 0]).max() < 1e-4 * np.ptp(q)
    assert np.abs(stuck[late] - q[late, 0]).max() > 0.005 * np.ptp(q)


def test_a_wrapped_estimator_streams_what_it_estimates_in_batch(trained):
    base = trained.estimator
    test = trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    model = ExcitationModel.fit([(test.angles, test.u)])
    pred = PredictedEstimator(est, model)
    batch = pred.estimate(test.u, test.y)
    pred.reset()
    stream = np.stack([pred.step(a, b).angles for a, b in zip(test.u, test.y, strict=True)])
    np.testing.assert_allclose(stream, batch.angles, atol=1e-4)  # the nets' float32 rounding, batch vs stream
    # the detector's output is the wrapped estimator's
    np.testing.assert_array_equal(batch.zeroed, est.estimate(test.u, test.y).zeroed)
    assert not pred.with_options(fault_detection=False).base.config.fault_detection
    # measuring the estimator's own output: its detector, its inverse, then the filter on L
    on_inverse = PredictedEstimator(est, model, PredictorParams(measurement="inverse"))
    assert on_inverse.delayed.config.delay_inverse and on_inverse.delayed is not est
    out = on_inverse.estimate(test.u, test.y)
    np.testing.assert_array_equal(out.zeroed, est.estimate(test.u, test.y).zeroed)
    assert np.isfinite(out.angles).all() and not np.allclose(out.angles, batch.angles)
    with pytest.raises(ValueError, match="1 joints and 1 excitations"):
        PredictedEstimator(est, ExcitationModel.fit([_known_system(100, 0)]))
    with pytest.raises(ValueError, match="delayed angle"):
        PredictedEstimator(base, model)  # base has no delay inverse


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="no recordings"):
        ExcitationModel.fit([])
    with pytest.raises(ValueError, match="recording 0: angles"):
        ExcitationModel.fit([(np.zeros(10), np.zeros((9, 2)))])
    with pytest.raises(ValueError, match="non-finite"):
        ExcitationModel.fit([(np.full(10, np.nan), np.zeros((10, 2)))])
    with pytest.raises(ValueError, match="recording 1 has 1 joints and 3 excitations"):
        ExcitationModel.fit([(np.zeros(10), np.zeros((10, 2))), (np.zeros(10), np.zeros((10, 3)))])
    with pytest.raises(ValueError, match="process_deg must be a positive number"):
        PredictorParams(process_deg=0.0)
    with pytest.raises(ValueError, match="unknown measurement 'raw'; valid: delayed, inverse"):
        PredictorParams(measurement="raw")


def test_an_artifact_keeps_the_predictor(trained, tmp_path):
    base = trained.estimator
    test = trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    pred = PredictedEstimator(
        est, ExcitationModel.fit([(test.angles, test.u)]), PredictorParams(2.0, 1.5, 0.2, "inverse")
    )
    path = save_artifact(tmp_path / "predicted.pt", pred, {"note": "x"})
    back = load_artifact(path)
    assert isinstance(back, PredictedEstimator) and back.params == pred.params and back.metadata["note"] == "x"
    np.testing.assert_array_equal(back.estimate(test.u, test.y).angles, pred.estimate(test.u, test.y).angles)
    # what builds a new estimator from it keeps the predictor
    assert isinstance(back.with_options(n_sigma=4.0), PredictedEstimator)
    assert isinstance(back.with_calibration(None), PredictedEstimator)
    # a plain estimator's artifact loads as one
    assert not isinstance(load_artifact(save_artifact(tmp_path / "plain.pt", est)), PredictedEstimator)
    # a damaged predictor entry is named
    payload = torch.load(path, weights_only=True)
    payload["predictor"]["coef"] = payload["predictor"]["coef"][:, :-1]
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ArtifactError, match="output predictor does not fit.*coef has shape"):
        load_artifact(tmp_path / "bad.pt")
    del payload["predictor"]
    torch.save(payload, tmp_path / "missing.pt")
    with pytest.raises(ArtifactError, match="output predictor does not fit"):
        load_artifact(tmp_path / "missing.pt")
