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
        excited_seconds: Episodes of a PID on the true angle with a multisine on its command
            (:func:`testbed.experiments.loop_data.excited_loop_episode`, 30 s each), added to both
            training sets: the motion a controller makes (0: none).
        kinematic_seconds: The sensors on synthetic joint trajectories up to 2 Hz
            (:func:`testbed.experiments.loop_data.kinematic_episode`, 60 s each), added to the TDFNN's
            set only (their excitations mean nothing; 0: none).
        dagger_rounds: After training, this many rounds of: put the estimator in the PID loop (the
            estimate's gains and the oracle's stiff gains in turn), record ``dagger_seconds`` of it
            labelled with the true angle, add it to both sets and fine-tune both nets for
            ``dagger_epochs`` epochs (DAgger; 0: none).
        dagger_seconds: Seconds of loop episodes (30 s each) per DAgger round.
        dagger_epochs: Fine-tuning epochs per DAgger round (learning rates a third of the configuration's).
        dagger_faults: Share (0-1) of each DAgger round's episodes run with one of the paper's faults on
            30 % of the sensors from mid-episode (:func:`testbed.experiments.loop_data.dagger_fault`),
            recorded with the sensors' healthy readings: the motion the loop makes when a fault hits.
        short_window: Also train, with this same recipe and the TDFNN's window set to this many steps, a
            short-window TDFNN and ship it beside the main one (``GracefulDegradationEstimator.short_tdfnn``:
            the estimate is the short net's, handed over to the main net's where the detector backs off or
            switches; benchmarks/RESULTS.md `handover`). It trains in ``<run_dir>/short`` and costs a second
            training. 0: the main TDFNN alone.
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
    excited_seconds: float = 0.0
    kinematic_seconds: float = 0.0
    dagger_rounds: int = 0
    dagger_seconds: float = 0.0
    dagger_epochs: int = 10
    dagger_faults: float = 0.0
    short_window: int = 0

    def __post_init__(self) -> None:
        for name in ("excited_seconds", "kinematic_seconds", "dagger_seconds", "closed_loop_seconds"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.dagger_rounds < 0 or self.dagger_epochs < 1:
            raise ValueError(
                f"dagger_rounds must be >= 0 and dagger_epochs >= 1, got {self.dagger_rounds}, {self.dagger_epochs}"
            )
        if isinstance(self.short_window, bool) or not isinstance(self.short_window, int) or self.short_window < 0:
            raise ValueError(f"short_window must be a whole number of steps >= 0 (0: none), got {self.short_window!r}")
        if not 0.0 <= self.dagger_faults <= 1.0:
            raise ValueError(f"dagger_faults is a share of episodes, in [0, 1], got {self.dagger_faults}")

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


# Offsets into splits.TRAIN_EPISODES of each loop-data source (no two share an episode seed).
_LOOP_SEED_OFFSET = {"excited": 0, "kinematic": 3000, "dagger": 5000}


def loop_training_data(cfg: TrainConfig, data_dir: Path, progress: bool = False) -> tuple[list[Episode], list[Episode]]:
    """The excited-loop and kinematic episodes of ``cfg`` (cached under ``data_dir``), split 3:1 each.

    Returns:
        (excited pairs, kinematic pairs): lists of (train, validation) :class:`Episode` halves.
    """
    from testbed.experiments.loop_data import (
        cached_episodes,
        excited_loop_episode,
        kinematic_episode,
        loop_seeds,
    )

    out = []
    for kind, seconds, length, make in (
        ("excited", cfg.excited_seconds, 30.0, excited_loop_episode),
        ("kinematic", cfg.kinematic_seconds, 60.0, kinematic_episode),
    ):
        n = int(round(seconds / length))
        if n == 0:
            out.append([])
            continue
        seeds = loop_seeds(_LOOP_SEED_OFFSET[kind] + 1000 * cfg.data_seed, n)
        name = f"{cfg.model}_leg{cfg.leg_seed}_{kind}_seed{seeds[0]}_{n}x{length:g}s.npz"
        eps = cached_episodes(
            data_dir / name,
            lambda make=make, seeds=seeds, length=length: [
                make(cfg.model, s, seconds=length, leg_seed=cfg.leg_seed) for s in seeds
            ],
        )
        out.append([e.split(0.75) for e in eps])
    return out[0], out[1]


def dagger_episodes(cfg: TrainConfig, estimator: Any, round_index: int) -> list[Episode]:
    """One DAgger round's loop episodes: the PID on ``estimator``, the estimate's and the oracle's gains in turn."""
    from policies.pid import GAINS_FILE, load_gains
    from testbed.experiments.loop_data import dagger_fault, estimator_loop_episode, loop_seeds

    # Frozen gains (policies/dagger_gains.toml), not the live ones: tune_pid retunes those for the
    # trained estimator, and the recipe must not change with them.
    frozen = GAINS_FILE.with_name("dagger_gains.toml")
    gains = [load_gains(cfg.model, "estimate", frozen), load_gains(cfg.model, "oracle", frozen)]
    n = int(round(cfg.dagger_seconds / 30.0))
    seeds = loop_seeds(_LOOP_SEED_OFFSET["dagger"] + 1000 * cfg.data_seed + 100 * round_index, n)
    # The faulted episodes are spread evenly over the pairs (estimate gains, oracle gains), so both
    # gains meet faults; a pair p is faulted when floor((p + 1) share) > floor(p share).
    share = cfg.dagger_faults
    return [
        estimator_loop_episode(
            cfg.model,
            estimator,
            gains[k % 2],
            s,
            seconds=30.0,
            leg_seed=cfg.leg_seed,
            faults=dagger_fault(s) if np.floor((k // 2 + 1) * share) > np.floor(k // 2 * share) else None,
        )
        for k, s in enumerate(seeds)
    ]


def _fit_lstm(
    cfg, est_config, layout, train, val, checkpoint: Path, resume: bool, progress: bool, model=None, normalizer=None
):
    return estimators.train_lstm(
        _arrays(train, "u"),
        _arrays(train, "readings"),
        layout,
        est_config,
        val_u=_arrays(val, "u"),
        val_y=_arrays(val, "readings"),
        normalizer=normalizer,
        seed=cfg.seed,
        model=model,
        checkpoint=checkpoint,
        resume=resume,
        progress=progress,
    )


def _fit_tdfnn(
    cfg, est_config, layout, train, val, normalizer, checkpoint: Path, resume: bool, progress: bool, model=None
):
    return estimators.train_tdfnn(
        _arrays(train, "readings"),
        _arrays(train, "angles"),
        layout,
        est_config,
        masks=training_masks(cfg, layout),
        val_y=_arrays(val, "readings"),
        val_angles=_arrays(val, "angles"),
        normalizer=normalizer,
        seed=cfg.seed,
        model=model,
        checkpoint=checkpoint,
        resume=resume,
        progress=progress,
    )


def _training_sets(cfg: TrainConfig, data_dir: Path, progress: bool) -> tuple[dict[str, list], float]:
    """The LSTM's and the TDFNN's (train, validation) recordings and episodes, and the seconds it took."""
    t0 = time.perf_counter()
    fast = cfg.fast_seconds > 0
    purposes = ("proprioception", "lstm") + (("proprioception_fast", "lstm_fast") if fast else ())
    data = build_datasets(cfg.datasets(), data_dir, progress=progress, purposes=purposes)
    lstm_train, lstm_val = data.train_val("lstm", with_fast=fast)
    prop_train, prop_val = data.train_val("proprioception", with_fast=fast)
    extra = []
    if cfg.closed_loop_seconds > 0:
        extra += [
            e.split(0.75) for e in collect_closed_loop(cfg.model, cfg.closed_loop_seconds, cfg.data_seed, cfg.leg_seed)
        ]
    excited, kinematic = loop_training_data(cfg, data_dir, progress)
    extra += excited  # physical motion: both nets
    lstm_train, lstm_val = lstm_train + [a for a, _ in extra], lstm_val + [b for _, b in extra]
    extra += kinematic  # no physical excitations: the TDFNN only
    prop_train, prop_val = prop_train + [a for a, _ in extra], prop_val + [b for _, b in extra]
    sets = {"lstm": (lstm_train, lstm_val), "tdfnn": (prop_train, prop_val)}
    return sets, time.perf_counter() - t0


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
    sets, t_data = _training_sets(cfg, data_dir, progress)

    t1 = time.perf_counter()
    lstm = _fit_lstm(cfg, est_config, layout, *sets["lstm"], checkpoints / "lstm.ckpt", resume, progress)
    t_lstm = time.perf_counter() - t1
    t2 = time.perf_counter()
    tdfnn = _fit_tdfnn(
        cfg, est_config, layout, *sets["tdfnn"], lstm.normalizer, checkpoints / "tdfnn.ckpt", resume, progress
    )
    t_tdfnn = time.perf_counter() - t2

    def build(lstm_model, tdfnn_model):
        return GracefulDegradationEstimator(
            lstm_model,
            tdfnn_model,
            lstm.normalizer,
            layout,
            est_config,
            joint_names=spec.joint_names,
            angle_limits=spec.limits,
        )

    estimator = build(lstm.model, tdfnn.model)
    t3 = time.perf_counter()
    estimator, lstm, tdfnn = _dagger(
        cfg, est_config, layout, sets, estimator, lstm, tdfnn, build, checkpoints, resume, progress
    )
    t_dagger = time.perf_counter() - t3
    summary = _summary(t_data, t_lstm, t_tdfnn, t_dagger, lstm, tdfnn)
    if cfg.short_window:
        # The whole recipe again with the short window (its own DAgger round puts the short net in the loop):
        # the nets RESULTS.md `handover` measured were trained so. Its LSTM is discarded.
        short_cfg = dataclasses.replace(cfg, short_window=0, overrides={**cfg.overrides, "window": cfg.short_window})
        short_path, short_summary = train_estimator(
            short_cfg, run_dir / "short", data_dir=data_dir, resume=resume, progress=progress
        )
        estimator = estimator.with_short_tdfnn(estimators.load_artifact(short_path).tdfnn)
        summary["short"] = short_summary
    # The peer test's calibration (issue 13): healthy statistics of the babbling both nets trained on
    # (the same readings `softleg calibrate` fits an older artifact on), the posture scale on their
    # validation split.
    estimator = estimator.calibrated(*calibration_readings(cfg.datasets(), data_dir, progress=progress))
    return _save_estimator(cfg, run_dir / "estimator.pt", estimator, summary), summary


def _summary(t_data: float, t_lstm: float, t_tdfnn: float, t_dagger: float, lstm, tdfnn) -> dict[str, Any]:
    """Timings and validation numbers of one training (stored in the artifact's metadata)."""
    last = tdfnn.history[tdfnn.best_epoch - 1].extras if tdfnn.history else {}
    return {
        "seconds_data": round(t_data, 1),
        "seconds_lstm": round(t_lstm, 1),
        "seconds_tdfnn": round(t_tdfnn, 1),
        "seconds_dagger": round(t_dagger, 1),
        "lstm_best_val_loss": lstm.best_val_loss,
        "lstm_epochs": len(lstm.history),
        "tdfnn_best_val_loss": tdfnn.best_val_loss,
        "tdfnn_epochs": len(tdfnn.history),
        "tdfnn_val_rmse_deg_masked": float(np.degrees(last.get("val_rmse", float("nan")))),
        "tdfnn_val_rmse_deg_clean": float(np.degrees(last.get("val_rmse_clean", float("nan")))),
    }


def _save_estimator(cfg: TrainConfig, path: Path, estimator, summary: dict[str, Any]) -> Path:
    """The trained estimator as one artifact at ``path``, with what made it."""
    metadata = {
        "model": cfg.model,
        "train_config": {**dataclasses.asdict(cfg)},
        "datasets": dataclasses.asdict(cfg.datasets()),
        "softleg_version": __version__,
        "python": platform.python_version(),
        "summary": summary,
    }
    return Path(save_artifact(path, estimator, metadata))


def _dagger(cfg, est_config, layout, sets, estimator, lstm, tdfnn, build, checkpoints: Path, resume, progress):
    """``cfg.dagger_rounds`` rounds: record the estimator in the loop, add it to both sets, fine-tune both nets.

    The fine-tuning continues from the current weights (the normalisation and output scales stay the
    first training's) with a third of the learning rates, ``cfg.dagger_epochs`` epochs, early stopping on
    the grown validation sets.
    """
    tune = est_config.replace_fields(
        lstm_epochs=cfg.dagger_epochs,
        tdfnn_epochs=cfg.dagger_epochs,
        lstm_lr=est_config.lstm_lr / 3,
        tdfnn_lr=est_config.tdfnn_lr / 3,
    )
    for r in range(cfg.dagger_rounds):
        pairs = [e.split(0.75) for e in dagger_episodes(cfg, estimator, r)]
        for net in ("lstm", "tdfnn"):
            train, val = sets[net]
            sets[net] = (train + [a for a, _ in pairs], val + [b for _, b in pairs])
        lstm = _fit_lstm(
            cfg,
            tune,
            layout,
            *sets["lstm"],
            checkpoints / f"lstm_dagger{r + 1}.ckpt",
            resume,
            progress,
            model=lstm.model,
            normalizer=lstm.normalizer,
        )
        tdfnn = _fit_tdfnn(
            cfg,
            tune,
            layout,
            *sets["tdfnn"],
            lstm.normalizer,
            checkpoints / f"tdfnn_dagger{r + 1}.ckpt",
            resume,
            progress,
            model=tdfnn.model,
        )
        estimator = build(lstm.model, tdfnn.model)
    return estimator, lstm, tdfnn


def calibration_readings(
    datasets: DatasetConfig, data_dir: str | os.PathLike, *, progress: bool = False
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The healthy readings the peer calibration is fitted on: every training run of both nets.

    Returns:
        The training split of every LSTM and proprioception run (with their fast-babbling runs), and
        their validation split (held out, for the posture scale).
    """
    fast = datasets.fast_lstm_seconds > 0 or datasets.fast_proprioception_seconds > 0
    purposes = ("proprioception", "lstm") + (("proprioception_fast", "lstm_fast") if fast else ())
    data = build_datasets(datasets, data_dir, progress=progress, purposes=purposes)
    train, held_out = [], []
    for purpose in ("lstm", "proprioception"):
        tr, va = data.train_val(purpose, with_fast=fast)
        train += _arrays(tr, "readings")
        held_out += _arrays(va, "readings")
    return train, held_out


def calibrate_estimator(
    estimator: GracefulDegradationEstimator, data_dir: str | os.PathLike, *, progress: bool = False
) -> GracefulDegradationEstimator:
    """``estimator`` with its peer calibration fitted on the datasets it was trained on (issue 13).

    The datasets come from the artifact's own metadata (``datasets``: the seeds and sizes `softleg
    train` used), rebuilt or read from ``data_dir``; so the calibration can be added to any artifact
    trained before it existed, without retraining a network.

    Raises:
        ValueError: If the estimator's metadata does not say which datasets it was trained on.
    """
    spec = (estimator.metadata or {}).get("datasets")
    if not spec:
        raise ValueError("the estimator's metadata names no training datasets; fit with estimator.calibrated(...)")
    train, held_out = calibration_readings(DatasetConfig(**spec), data_dir, progress=progress)
    return estimator.calibrated(train, held_out)


def load_estimator(path: str | os.PathLike, model: str) -> GracefulDegradationEstimator:
    """Load an artifact for ``model``; a layout other than the model's sensors is a clear error.

    The same as :func:`testbed.experiments.artifacts.load_estimator` (``path`` may be ``"shipped"``).
    """
    return artifacts.load_estimator(path, model)
