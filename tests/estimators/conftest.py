"""Fixtures for the estimator tests: a tiny estimator trained once on the synthetic leg."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from estimator_helpers import LAYOUT, Synthetic, synthetic_leg

from estimators import GracefulDegradationEstimator, get_config, paper_mask_bank, train_lstm, train_tdfnn

torch.set_num_threads(1)  # the machines have 2 shared cores; one thread is also the fastest for tiny nets


@dataclass(frozen=True)
class Trained:
    estimator: GracefulDegradationEstimator
    lstm_result: object
    tdfnn_result: object
    test: Synthetic


@pytest.fixture(scope="session")
def trained() -> Trained:
    """A ``tiny`` estimator trained for a few seconds on the synthetic leg (shared by several tests)."""
    cfg = get_config("tiny").replace_fields(lstm_epochs=8, tdfnn_epochs=8)
    train, val = synthetic_leg(2400, seed=1), synthetic_leg(600, seed=2)
    lstm = train_lstm(train.u, train.y, LAYOUT, cfg, val_u=val.u, val_y=val.y, seed=0, progress=False)
    bank = paper_mask_bank(LAYOUT, np.random.default_rng(0))
    tdfnn = train_tdfnn(
        train.y,
        train.angles,
        LAYOUT,
        cfg,
        masks=bank,
        val_y=val.y,
        val_angles=val.angles,
        normalizer=lstm.normalizer,
        seed=0,
        progress=False,
    )
    est = GracefulDegradationEstimator(lstm.model, tdfnn.model, lstm.normalizer, LAYOUT, cfg, joint_names=("knee",))
    return Trained(est, lstm, tdfnn, synthetic_leg(500, seed=3))
