"""Train the graceful-degradation estimator on the simulator's datasets (`softleg train`).

This sits on top of both packages: it builds (or reuses) the paper's datasets for one leg with
:mod:`testbed.datasets`, and trains the two networks of :mod:`estimators` on them:

- the stochastic LSTM on the 1,600 s set (3:1 split by time within each run);
- the TDFNN on the 400 s set, with the paper's mask bank applied on the fly, sharing the LSTM's
  normalization.

Each network checkpoints every epoch under ``<run>/checkpoints``; ``resume=True`` continues from
there. The result is one artifact holding both nets, the normalization, the layout, the configuration,
the data's seeds and the library versions.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import estimators
from estimators import (
    GracefulDegradationEstimator,
    SensorLayout,
    get_config,
    paper_mask_bank,
    save_artifact,
)
from testbed import __version__
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import artifacts
from testbed.experiments.artifacts import layout_for_model
from testbed.models import load_model


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """What `softleg train` does.

    Attributes:
        model: Leg model.
        config: Estimator configuration preset (``default``, ``paper``, ``tiny``).
        leg_seed: The physical leg whose sensors are learned.
        data_seed: Base seed of the babbling runs (see :class:`testbed.datasets.DatasetConfig`).
        seed: Seed of network initialisation, shuffling and masks.
        threads: Torch threads (the machines this is tuned for have 2 cores).
        lstm_seconds: Override of the LSTM set's duration (None: the paper's 1,600 s).
        proprioception_seconds: Override of the TDFNN set's duration (None: the paper's 400 s).
        overrides: Estimator configuration fields to change (for quick runs and ablations).
        fast_seconds: Fast-babbling seconds added to each training set, for an estimator that runs in a
            closed loop (0 is the paper's protocol; see :data:`testbed.datasets.FAST_BABBLING`). The LSTM
            gets twice this.
        extra_masks: Random masks added to the paper's bank: each zeroes a uniformly random share (up
            to ``extra_mask_rate``) of all sensors, the pattern a random 30 % fault leaves (0: the paper's bank).
        extra_mask_rate: Largest share of sensors an extra mask zeroes.
        closed_loop_seconds: Closed-loop PID data (see :func:`collect_closed_loop`) added to both
            training sets (0: none).
    """

    model: str = "original"
    config: str = "default"
    leg_seed: int = 0
    data_seed: int = 0
    seed: int = 0
    threads: int = 2
    lstm_seconds: float | None = None
    proprioception_seconds: float | None = None
    overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    fast_seconds: float = 0.0
    extra_masks: int = 0
    extra_mask_rate: float = 0.6
    closed_loop_seconds: float = 0.0

    def datasets(self) -> DatasetConfig:
        extra = {"fast_proprioception_seconds": self.fast_seconds, "fast_lstm_seconds": 2 * self.fast_seconds}
        if self.lstm_seconds is not None:
            extra["lstm_seconds"] = self.lstm_seconds
        if self.proprioception_seconds is not None:
            extra["proprioception_seconds"] = self.proprioception_seconds
        return DatasetConfig(self.model, leg_seed=self.leg_seed, seed=self.data_seed, **extra)

    def estimator_config(self):
        base = get_config(self.config)
        return base.replace_fields(**self.overrides) if self.overrides else base


@dataclasses.dataclass(frozen=True)
class Episode:
    """The arrays of one closed-loop data episode (what the trainers need of a recording)."""

    u: np.ndarray
    readings: np.ndarray
    angles: np.ndarray

    def split(self, fraction: float) -> tuple[Episode, Episode]:
        cut = int(round(len(self.u) * fraction))
        return (
            Episode(self.u[:cut], self.readings[:cut], self.angles[:cut]),
            Episode(self.u[cut:], self.readings[cut:], self.angles[cut:]),
        )


def collect_closed_loop(model: str, seconds: float, seed: int, leg_seed: int = 0) -> list[Episode]:
    """Sensor data from the closed loop itself: a PID with random gains tracks random targets (with the
    true angle, so the data do not depend on an estimator) and exploration noise on its excitations.

    What a controller in the loop does to the leg (agonist-antagonist patterns, corrections every step,
    oscillation) is what an estimator meant for the loop must have seen; babbling shows none of it.
    """
    from policies.pid import PIDController, PIDGains
    from testbed.envs import TARGET_KINDS, KneeTrackingEnv
    from testbed.experiments.rollout import rollout

    rng = np.random.default_rng([seed, 77])
    episodes, n_episodes = [], max(1, int(round(seconds / 30.0)))
    J = len(load_model(model).joints)
    for k in range(n_episodes):
        env = KneeTrackingEnv(model, None, target=TARGET_KINDS[k % 3], episode_seconds=30.0, leg_seed=leg_seed)
        gains = PIDGains(
            tuple(rng.uniform(1.0, 8.0, J)),
            tuple(rng.uniform(0.0, 2.0, J)),
            tuple(rng.uniform(0.0, 1.5, J)),
            float(rng.uniform(0.1, 0.4)),
        )
        explore = _Exploring(PIDController(model, gains), rng, noise=rng.uniform(0.0, 0.15))
        try:
            r = rollout(env, explore, seed=int(rng.integers(2**31)), fields=("readings", "true_angles"))
        finally:
            env.close()
        episodes.append(Episode(r.action, r["readings"], r.true))
    return episodes


class _Exploring:
    """A PID whose excitations get Gaussian exploration noise (drawn from ``rng`` after each action)."""

    def __init__(self, pid: Any, rng: np.random.Generator, noise: float) -> None:
        self.pid, self.rng, self.noise = pid, rng, float(noise)

    def reset(self) -> None:
        self.pid.reset()

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        u = self.pid.act(obs) + self.rng.normal(0.0, self.noise, self.pid.n_muscles)
        return np.clip(u, 0.0, 1.0), state


def _arrays(recordings, name: str) -> list[np.ndarray]:
    return [np.asarray(getattr(r, name), dtype=np.float64) for r in recordings]


def training_masks(cfg: TrainConfig, layout: SensorLayout) -> np.ndarray:
    """The TDFNN's mask bank for ``cfg``: the paper's bank plus ``cfg.extra_masks`` random masks (seeded)."""
    spec = load_model(cfg.model)
    masks = paper_mask_bank(layout, np.random.default_rng([cfg.seed, 7]), sets=spec.augmentation_sets)
    if cfg.extra_masks:
        rng = np.random.default_rng([cfg.seed, 8])
        rates = rng.uniform(0.0, cfg.extra_mask_rate, size=cfg.extra_masks)
        masks = np.concatenate([masks, rng.random((cfg.extra_masks, layout.n_sensors)) < rates[:, None]])
    return masks


def train_estimator(
    cfg: TrainConfig,
    run_dir: str | os.PathLike,
    *,
    data_dir: str | os.PathLike | None = None,
    resume: bool = True,
    progress: bool = True,
) -> tuple[Path, dict[str, Any]]:
    """Train both networks and write ``<run_dir>/estimator.pt``.

    Returns:
        The artifact path and a summary (timings, validation numbers) also stored in its metadata.
    """
    run_dir = Path(run_dir)
    data_dir = Path(data_dir) if data_dir is not None else run_dir / "data"
    checkpoints = run_dir / "checkpoints"
    checkpoints.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    spec = load_model(cfg.model)
    layout = layout_for_model(cfg.model)
    est_config = cfg.estimator_config()

    t0 = time.perf_counter()
    purposes = ("proprioception", "lstm") + (("proprioception_fast", "lstm_fast") if cfg.fast_seconds > 0 else ())
    data = build_datasets(cfg.datasets(), data_dir, progress=progress, purposes=purposes)
    t_data = time.perf_counter() - t0

    fast = cfg.fast_seconds > 0
    lstm_train, lstm_val = data.train_val("lstm", with_fast=fast)
    if cfg.closed_loop_seconds > 0:
        pairs = [
            e.split(0.75) for e in collect_closed_loop(cfg.model, cfg.closed_loop_seconds, cfg.data_seed, cfg.leg_seed)
        ]
        loop_train, loop_val = [a for a, _ in pairs], [b for _, b in pairs]
        lstm_train, lstm_val = lstm_train + loop_train, lstm_val + loop_val
    t1 = time.perf_counter()
    lstm = estimators.train_lstm(
        _arrays(lstm_train, "u"),
        _arrays(lstm_train, "readings"),
        layout,
        est_config,
        val_u=_arrays(lstm_val, "u"),
        val_y=_arrays(lstm_val, "readings"),
        seed=cfg.seed,
        checkpoint=checkpoints / "lstm.ckpt",
        resume=resume,
        progress=progress,
    )
    t_lstm = time.perf_counter() - t1

    prop_train, prop_val = data.train_val("proprioception", with_fast=fast)
    if cfg.closed_loop_seconds > 0:
        prop_train, prop_val = prop_train + loop_train, prop_val + loop_val
    masks = training_masks(cfg, layout)
    t2 = time.perf_counter()
    tdfnn = estimators.train_tdfnn(
        _arrays(prop_train, "readings"),
        _arrays(prop_train, "angles"),
        layout,
        est_config,
        masks=masks,
        val_y=_arrays(prop_val, "readings"),
        val_angles=_arrays(prop_val, "angles"),
        normalizer=lstm.normalizer,
        seed=cfg.seed,
        checkpoint=checkpoints / "tdfnn.ckpt",
        resume=resume,
        progress=progress,
    )
    t_tdfnn = time.perf_counter() - t2

    summary = _summary(t_data, t_lstm, t_tdfnn, lstm, tdfnn)
    path = _save_estimator(cfg, run_dir / "estimator.pt", lstm, tdfnn, spec, layout, est_config, summary)
    return path, summary


def _summary(t_data: float, t_lstm: float, t_tdfnn: float, lstm, tdfnn) -> dict[str, Any]:
    """Timings and validation numbers of one training (stored in the artifact's metadata)."""
    last = tdfnn.history[tdfnn.best_epoch - 1].extras if tdfnn.history else {}
    return {
        "seconds_data": round(t_data, 1),
        "seconds_lstm": round(t_lstm, 1),
        "seconds_tdfnn": round(t_tdfnn, 1),
        "lstm_best_val_loss": lstm.best_val_loss,
        "lstm_epochs": len(lstm.history),
        "tdfnn_best_val_loss": tdfnn.best_val_loss,
        "tdfnn_epochs": len(tdfnn.history),
        "tdfnn_val_rmse_deg_masked": float(np.degrees(last.get("val_rmse", float("nan")))),
        "tdfnn_val_rmse_deg_clean": float(np.degrees(last.get("val_rmse_clean", float("nan")))),
    }


def _save_estimator(
    cfg: TrainConfig, path: Path, lstm, tdfnn, spec, layout, est_config, summary: dict[str, Any]
) -> Path:
    """The trained networks as one estimator artifact at ``path``, with what made them."""
    estimator = GracefulDegradationEstimator(
        lstm.model,
        tdfnn.model,
        lstm.normalizer,
        layout,
        est_config,
        joint_names=spec.joint_names,
        angle_limits=spec.limits,
    )
    metadata = {
        "model": cfg.model,
        "train_config": {**dataclasses.asdict(cfg)},
        "datasets": dataclasses.asdict(cfg.datasets()),
        "softleg_version": __version__,
        "python": platform.python_version(),
        "summary": summary,
    }
    return Path(save_artifact(path, estimator, metadata))


def load_estimator(path: str | os.PathLike, model: str) -> GracefulDegradationEstimator:
    """Load an artifact for ``model``; a layout other than the model's sensors is a clear error.

    The same as :func:`testbed.experiments.artifacts.load_estimator` (``path`` may be ``"shipped"``).
    """
    return artifacts.load_estimator(path, model)
