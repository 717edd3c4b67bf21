"""The graceful-degradation framework (numpy + torch only; runs on any robot's logs).

A stochastic LSTM predicts every healthy sensor reading from the control inputs; readings that fall
outside its 3-sigma band are zeroed; a time-delay network with per-muscle convolution and max pooling
estimates the joint angles from the last 20 processed steps (Sugiyama et al., §2.1).

Typical use::

    lstm = train_lstm(u, y, layout, "default")
    tdfnn = train_tdfnn(y400, angles400, layout, "default", masks=bank, normalizer=lstm.normalizer)
    est = GracefulDegradationEstimator(
        lstm.model, tdfnn.model, lstm.normalizer, layout, get_config("default")
    )
    save_artifact("estimator.pt", est, {"data_seed": 1})
    est = load_artifact("estimator.pt", expected_layout=layout)
    result = est.estimate(u_test, y_test)      # or est.step(u_t, y_t) in a control loop
    legs = est.batch(16)                       # 16 legs' streams: legs.step(u (16, M), y (16, S))
"""

from estimators.artifact import FORMAT_VERSION, ArtifactError, load_artifact, save_artifact
from estimators.augmentation import mask_bank_size, paper_mask_bank
from estimators.config import EstimatorConfig, get_config
from estimators.detection import anomaly_coefficient, meta_vote, process_readings
from estimators.framework import Estimate, EstimatorBatch, GracefulDegradationEstimator
from estimators.layout import SensorLayout
from estimators.lstm import StochasticLSTM, stochastic_nll
from estimators.normalization import Normalizer
from estimators.predictor import ExcitationModel, OutputPredictor, PredictedEstimator, PredictorParams
from estimators.tdfnn import TDFNN, window_index
from estimators.training import EpochReport, TrainResult, train_lstm, train_tdfnn

__all__ = [
    "FORMAT_VERSION",
    "TDFNN",
    "ArtifactError",
    "EpochReport",
    "Estimate",
    "EstimatorBatch",
    "EstimatorConfig",
    "ExcitationModel",
    "GracefulDegradationEstimator",
    "Normalizer",
    "OutputPredictor",
    "PredictedEstimator",
    "PredictorParams",
    "SensorLayout",
    "StochasticLSTM",
    "TrainResult",
    "anomaly_coefficient",
    "get_config",
    "load_artifact",
    "mask_bank_size",
    "meta_vote",
    "paper_mask_bank",
    "process_readings",
    "save_artifact",
    "stochastic_nll",
    "train_lstm",
    "train_tdfnn",
    "window_index",
]
