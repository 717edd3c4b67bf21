"""Training of the stochastic LSTM and the TDFNN (a library; the CLI lives in ``testbed``).

Both trainers take one recording's arrays or a list of them (one per recording; windows and sequences
never straddle two recordings), validate every epoch, stop early after ``patience`` epochs without
improvement, keep the best weights, and can write a checkpoint file every epoch and resume from it.

Seeding: the weights are initialised under ``torch.manual_seed(seed)`` and each epoch's randomness
(sequence order, masks, sensor dropout) comes from ``numpy.random.default_rng([seed, epoch])`` and
``torch.manual_seed`` derived from (seed, epoch), inside ``torch.random.fork_rng`` so the caller's
global random state is untouched. So the same seed gives the same weights on CPU, and a run resumed
from a checkpoint ends with the same weights as an uninterrupted one.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from estimators.artifact import ArtifactError, atomic_write, read_torch_file
from estimators.augmentation import check_mask_bank
from estimators.config import RUNTIME_FIELDS, EstimatorConfig, resolve_config
from estimators.delay import delay_model
from estimators.detection import invalid_readings
from estimators.layout import SensorLayout
from estimators.lstm import StochasticLSTM, stochastic_nll
from estimators.normalization import ArrayList, Normalizer, as_list
from estimators.tdfnn import TDFNN

CHECKPOINT_FORMAT = "softleg-estimators-checkpoint"
CHECKPOINT_VERSION = 1
_EVAL_CHUNK = 4096


@dataclass(frozen=True)
class EpochReport:
    """One epoch of training.

    Attributes:
        epoch: Epochs completed (1 after the first).
        train_loss: Mean training loss over the epoch's batches.
        val_loss: Validation loss (what early stopping watches).
        lr: Learning rate used in the epoch.
        seconds: Wall time of the epoch.
        improved: True if ``val_loss`` is the best so far.
        extras: Further validation numbers (for the TDFNN: RMSE with and without masks, angle units).
    """

    epoch: int
    train_loss: float
    val_loss: float
    lr: float
    seconds: float
    improved: bool
    extras: dict[str, float] = field(default_factory=dict)


@dataclass
class TrainResult:
    """A finished training run.

    Attributes:
        model: The network with the best validation weights loaded, in eval mode.
        normalizer: The normalisation used (pass it on to the other trainer and the estimator).
        history: One report per epoch, including epochs before a resume.
        best_epoch: The epoch (count) whose weights were kept.
        best_val_loss: Its validation loss.
        stopped_early: True if patience (or the callback) ended training before the last epoch.
        initial_val_loss: Validation loss of the network before the first epoch.
    """

    model: nn.Module
    normalizer: Normalizer
    history: list[EpochReport]
    best_epoch: int
    best_val_loss: float
    stopped_early: bool
    initial_val_loss: float


Callback = Callable[[EpochReport, nn.Module], bool | None]


# ------------------------------------------------------------------------------------------ helpers
def _split(arrays: list[list[np.ndarray]], fraction: float) -> tuple[list[list[np.ndarray]], list[list[np.ndarray]]]:
    """Hold out the tail ``fraction`` of every recording (arrays are parallel lists)."""
    train: list[list[np.ndarray]] = [[] for _ in arrays]
    val: list[list[np.ndarray]] = [[] for _ in arrays]
    for parts in zip(*arrays, strict=True):
        n = parts[0].shape[0]
        cut = n - int(round(n * fraction))
        for k, a in enumerate(parts):
            train[k].append(a[:cut])
            val[k].append(a[cut:])
    return train, val


def _check_lengths(named: dict[str, list[np.ndarray]]) -> None:
    lists = list(named.items())
    n = len(lists[0][1])
    for name, arrs in lists[1:]:
        if len(arrs) != n:
            raise ValueError(f"{lists[0][0]} has {n} recordings but {name} has {len(arrs)}")
    for i in range(n):
        lengths = {name: arrs[i].shape[0] for name, arrs in lists}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"recording {i}: step counts differ: {lengths}")


def _check_columns(arrs: list[np.ndarray], n: int, what: str, name: str) -> None:
    for i, a in enumerate(arrs):
        if a.shape[1] != n:
            raise ValueError(f"{name}[{i}] must have shape (T, {n}) ({what}), got {a.shape}")


def _training_identity(fp_json: Any) -> Any:
    """What makes two runs the same training: the fingerprint without the detection options.

    Runtime fields (``RUNTIME_FIELDS``: the anomaly test, common mode, meta-voting, the output filter,
    ...) only change how a trained estimator processes readings, so changing them (or adding a new one)
    must not orphan a checkpoint; they are dropped from both sides before comparing.
    """
    try:
        fp = json.loads(fp_json)
        for name in RUNTIME_FIELDS:
            fp["config"].pop(name, None)
        return json.dumps(fp, sort_keys=True)
    except (TypeError, ValueError, KeyError, AttributeError):
        return fp_json


def _fingerprint(*arrays: list[np.ndarray]) -> str:
    h = hashlib.sha1()
    for arrs in arrays:
        for a in arrs:
            h.update(str(a.shape).encode())
            h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    return h.hexdigest()


def _concat(arrs: list[np.ndarray]) -> tuple[torch.Tensor, list[tuple[int, int]]]:
    """Concatenate recordings into one float32 tensor; return (tensor, [(offset, length), ...])."""
    spans, off = [], 0
    for a in arrs:
        spans.append((off, a.shape[0]))
        off += a.shape[0]
    return torch.from_numpy(np.concatenate(arrs, axis=0).astype(np.float32)), spans


def _lr(base: float, epoch: int, epochs: int, schedule: str, min_ratio: float) -> float:
    if schedule == "constant" or epochs <= 1:
        return base
    return base * (min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * epoch / (epochs - 1))))


def _epoch_seed(seed: int, epoch: int) -> int:
    return (int(seed) * 1_000_003 + int(epoch) + 1) % (2**63)


def _seeded_build(seed: int, build: Callable[[], nn.Module]) -> nn.Module:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        return build()


def _fit(
    kind: str,
    model: nn.Module,
    normalizer: Normalizer,
    *,
    epochs: int,
    lr: float,
    weight_decay: float,
    schedule: str,
    min_lr_ratio: float,
    patience: int,
    seed: int,
    fingerprint: dict[str, Any],
    run_epoch: Callable[[torch.optim.Optimizer, np.random.Generator], float],
    validate: Callable[[], tuple[float, dict[str, float]]],
    checkpoint: str | os.PathLike | None,
    resume: bool,
    callback: Callback | None,
    progress: bool,
) -> TrainResult:
    """The loop both trainers share: epochs, validation, early stopping, checkpoints, resume."""
    if int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    start, best_val, best_epoch, bad, done, initial_val = 0, math.inf, 0, 0, False, math.nan
    best_state = copy.deepcopy(model.state_dict())
    history: list[EpochReport] = []
    fp_json = json.dumps(fingerprint, sort_keys=True)
    ck_path = Path(checkpoint) if checkpoint is not None else None

    if ck_path is not None and resume and ck_path.exists():
        ck = read_torch_file(ck_path, "softleg training checkpoint")
        if ck.get("format") != CHECKPOINT_FORMAT or ck.get("format_version") != CHECKPOINT_VERSION:
            raise ArtifactError(f"{ck_path}: not a softleg training checkpoint of version {CHECKPOINT_VERSION}")
        if ck.get("kind") != kind:
            raise ArtifactError(f"{ck_path}: checkpoint is for the {ck.get('kind')} trainer, not the {kind} trainer")
        if _training_identity(ck.get("fingerprint")) != _training_identity(fp_json):
            raise ArtifactError(
                f"{ck_path}: checkpoint belongs to another run (configuration, seed or data differ); "
                "delete it or pass resume=False to start over"
            )
        try:
            model.load_state_dict(ck["model"])
            optimizer.load_state_dict(ck["optimizer"])
            best_state = ck["best_state"]
            start, best_val, best_epoch = int(ck["epoch"]), float(ck["best_val"]), int(ck["best_epoch"])
            bad, done = int(ck["bad_epochs"]), bool(ck["done"])
            initial_val = float(ck["initial_val"])
            history = [EpochReport(**r) for r in json.loads(ck["history"])]
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise ArtifactError(
                f"{ck_path}: checkpoint contents do not fit this model ({type(exc).__name__})"
            ) from None

    def save(epoch: int, finished: bool) -> None:
        if ck_path is None:
            return
        payload = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "kind": kind,
            "fingerprint": fp_json,
            "epoch": epoch,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "best_state": best_state,
            "best_val": best_val,
            "best_epoch": best_epoch,
            "bad_epochs": bad,
            "done": finished,
            "initial_val": initial_val,
            "history": json.dumps([dataclasses.asdict(r) for r in history]),
            "normalizer": normalizer.to_state(),
        }
        atomic_write(ck_path, lambda fh: torch.save(payload, fh))

    stopped_early = done and start < epochs
    if start == 0:
        model.eval()
        with torch.no_grad():
            initial_val = validate()[0]
        if epochs == 0:
            best_val = initial_val
    bar = tqdm(total=epochs, initial=start, desc=f"train {kind}", unit="epoch", disable=not progress, leave=False)
    try:
        epoch = start
        while not done and epoch < epochs:
            t0 = time.perf_counter()
            epoch_lr = _lr(lr, epoch, epochs, schedule, min_lr_ratio)
            for group in optimizer.param_groups:
                group["lr"] = epoch_lr
            rng = np.random.default_rng([int(seed), epoch])
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(_epoch_seed(seed, epoch))
                model.train()
                train_loss = run_epoch(optimizer, rng)
            model.eval()
            with torch.no_grad():
                val_loss, extras = validate()
            epoch += 1
            improved = val_loss < best_val
            if improved:
                best_val, best_epoch, bad = val_loss, epoch, 0
                best_state = copy.deepcopy(model.state_dict())
            else:
                bad += 1
            report = EpochReport(epoch, train_loss, val_loss, epoch_lr, time.perf_counter() - t0, improved, extras)
            history.append(report)
            stop = patience > 0 and bad >= patience
            done = stop or epoch >= epochs
            save(epoch, done)
            bar.update(1)
            bar.set_postfix(train=f"{train_loss:.4g}", val=f"{val_loss:.4g}", best=best_epoch)
            if callback is not None and callback(report, model):
                stop = True
            if stop:
                stopped_early = epoch < epochs
                break
    finally:
        bar.close()
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model, normalizer, history, best_epoch, best_val, stopped_early, initial_val)


def _resolve_normalizer(
    normalizer: Normalizer | None, y: list[np.ndarray], u: list[np.ndarray] | None, config: EstimatorConfig
) -> Normalizer:
    if normalizer is None:
        return Normalizer.fit(y, u, percentile=config.scale_percentile)
    if normalizer.n_sensors != y[0].shape[1]:
        raise ValueError(f"normalizer has {normalizer.n_sensors} sensor scales, the data {y[0].shape[1]} sensors")
    if u is not None and normalizer.n_inputs == 0:
        return normalizer.with_inputs(u)
    if u is not None and normalizer.n_inputs != u[0].shape[1]:
        raise ValueError(f"normalizer has {normalizer.n_inputs} input statistics, the data {u[0].shape[1]} inputs")
    return normalizer


def _clean_readings(normalizer: Normalizer, y: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Normalised readings with invalid entries set to 0, and the validity masks."""
    out, valid = [], []
    for a in y:
        bad = invalid_readings(a)
        out.append(np.where(bad, 0.0, normalizer.normalize_y(np.where(bad, 0.0, a))).astype(np.float32))
        valid.append(~bad)
    return out, valid


# --------------------------------------------------------------------------------------------- LSTM
def train_lstm(
    u: ArrayList,
    y: ArrayList,
    layout: object,
    config: EstimatorConfig | str | None = None,
    *,
    val_u: ArrayList | None = None,
    val_y: ArrayList | None = None,
    normalizer: Normalizer | None = None,
    model: StochasticLSTM | None = None,
    seed: int = 0,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = True,
    callback: Callback | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train the stochastic LSTM on healthy recordings with the loss of eq. 3.

    Each epoch cuts every training recording into ``seq_len``-step sequences starting every
    ``lstm_stride`` steps (from a random phase), shuffles them into batches of ``lstm_batch``, and counts
    the loss only at t >= ``warmup`` of each sequence. Validation uses non-overlapping sequences.
    Readings that are not finite or not positive are left out of the loss.

    Args:
        u: (T, M) control inputs, or a list (one per recording).
        y: (T, S) healthy readings in reading units, or a list.
        layout: The sensor layout (S must match).
        config: Configuration or preset name (default ``default``).
        val_u: Validation control inputs; if None (with ``val_y``), the last ``val_fraction`` of every
            training recording is held out instead.
        val_y: Validation readings.
        normalizer: Normalisation to use; None fits one on the training data (readings and inputs).
        model: A network to continue training (fine-tuning); None builds one from ``config``.
        seed: Seed for initialisation and every epoch's shuffling.
        checkpoint: File written after every epoch; with ``resume`` an existing one is continued.
        resume: Continue from ``checkpoint`` if it exists (it must come from the same run).
        callback: Called after every epoch with the report and the model; returning True stops.
        progress: Show a tqdm progress bar.

    Returns:
        The trained network (best validation weights) with its normaliser and history.

    Raises:
        ValueError: On inconsistent shapes or recordings too short for one sequence.
        ArtifactError: If the checkpoint is unreadable or belongs to another run.
    """
    cfg = resolve_config(config)
    layout = SensorLayout.coerce(layout)
    us, ys = as_list(u, "u"), as_list(y, "y")
    if not us:
        raise ValueError("no training recordings")
    _check_lengths({"u": us, "y": ys})
    _check_columns(ys, layout.n_sensors, "readings per sensor", "y")
    m = us[0].shape[1]
    _check_columns(us, m, "control inputs", "u")
    if any(not np.isfinite(a).all() for a in us):
        raise ValueError("control inputs u contain non-finite values")
    if val_u is None and val_y is None:
        (us, ys), (vus, vys) = _split([us, ys], cfg.val_fraction)
    elif val_u is None or val_y is None:
        raise ValueError("give both val_u and val_y, or neither")
    else:
        vus, vys = as_list(val_u, "val_u"), as_list(val_y, "val_y")
        _check_lengths({"val_u": vus, "val_y": vys})
        _check_columns(vys, layout.n_sensors, "readings per sensor", "val_y")
        _check_columns(vus, m, "control inputs", "val_u")
    L, warm = cfg.seq_len, cfg.warmup
    if not any(a.shape[0] >= L for a in us):
        raise ValueError(f"no training recording is as long as one sequence (seq_len={L} steps)")
    if not any(a.shape[0] > warm for a in vus):
        raise ValueError(f"no validation recording is longer than the warm-up ({warm} steps)")

    norm = _resolve_normalizer(normalizer, ys, us, cfg)
    yn, valid = _clean_readings(norm, ys)
    vyn, vvalid = _clean_readings(norm, vys)
    # A healthy resistive sensor never reads 0 either: zeros (ruptures, masked logs) are not targets.
    valid = [v & (a > 0) for v, a in zip(valid, yn, strict=True)]
    vvalid = [v & (a > 0) for v, a in zip(vvalid, vyn, strict=True)]
    U, spans = _concat([norm.normalize_u(a) for a in us])
    Y, _ = _concat(yn)
    V = torch.from_numpy(np.concatenate(valid))

    if model is None:
        model = _seeded_build(
            seed,
            lambda: StochasticLSTM(
                m, layout.n_sensors, cfg.lstm_hidden, cfg.lstm_layers, cfg.logvar_min, cfg.logvar_max
            ),
        )
        vals = np.where(np.concatenate(valid), np.concatenate(yn), np.nan)
        mean, std = np.nanmean(vals, axis=0), np.nanstd(vals, axis=0)
        model.set_output_stats(torch.from_numpy(np.nan_to_num(mean)), torch.from_numpy(np.nan_to_num(std, nan=1.0)))
        model.trained_y_scale.copy_(torch.from_numpy(norm.y_scale.copy()))
        model.trained_u_mean.copy_(torch.from_numpy(norm.u_mean.copy()))
        model.trained_u_std.copy_(torch.from_numpy(norm.u_std.copy()))
    elif model.n_sensors != layout.n_sensors or model.n_inputs != m:
        raise ValueError(
            f"model expects {model.n_inputs} inputs and {model.n_sensors} sensors, data has {m} and {layout.n_sensors}"
        )

    # Validation: non-overlapping full sequences; shorter recordings (or tails) as one piece each.
    val_batches: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
    chunks_u, chunks_y, chunks_v = [], [], []
    for a_u, a_y, a_v in zip(vus, vyn, vvalid, strict=True):
        a_u = norm.normalize_u(a_u)
        n_full = a_u.shape[0] // L
        for k in range(n_full):
            sl = slice(k * L, (k + 1) * L)
            chunks_u.append(a_u[sl])
            chunks_y.append(a_y[sl])
            chunks_v.append(a_v[sl])
        rest = a_u.shape[0] - n_full * L
        if rest > warm and n_full == 0:
            val_batches.append((torch.from_numpy(a_u)[None], torch.from_numpy(a_y)[None], torch.from_numpy(a_v)[None]))
    for i in range(0, len(chunks_u), 64):
        val_batches.append(
            tuple(torch.from_numpy(np.stack(c[i : i + 64])) for c in (chunks_u, chunks_y, chunks_v))  # type: ignore[misc]
        )

    def validate() -> tuple[float, dict[str, float]]:
        total, weight = 0.0, 0.0
        for bu, by, bv in val_batches:
            mu, logvar, _ = model(bu)
            n = float(bv[:, warm:].sum())
            total += float(stochastic_nll(mu, logvar, by, warm, bv)) * n
            weight += n
        return total / max(weight, 1.0), {}

    offsets = torch.arange(L)

    def run_epoch(optimizer: torch.optim.Optimizer, rng: np.random.Generator) -> float:
        starts = []
        for off, n in spans:
            phase = int(rng.integers(cfg.lstm_stride)) if cfg.lstm_stride > 1 else 0
            if n - L < phase:
                phase = 0
            starts.append(off + np.arange(phase, n - L + 1, cfg.lstm_stride))
        order = rng.permutation(np.concatenate(starts))
        total, count = 0.0, 0
        for i in range(0, len(order), cfg.lstm_batch):
            idx = torch.from_numpy(order[i : i + cfg.lstm_batch])[:, None] + offsets
            mu, logvar, _ = model(U[idx])
            loss = stochastic_nll(mu, logvar, Y[idx], warm, V[idx])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.lstm_grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.lstm_grad_clip)
            optimizer.step()
            total += loss.item() * len(idx)
            count += len(idx)
        return total / max(count, 1)

    fingerprint = {
        "config": cfg.to_dict() | {"extra": None},
        "seed": int(seed),
        "layout": layout.to_dict(),
        "data": _fingerprint(us, ys, vus, vys),
        "model": model.init_kwargs(),
    }
    return _fit(
        "lstm",
        model,
        norm,
        epochs=cfg.lstm_epochs,
        lr=cfg.lstm_lr,
        weight_decay=cfg.lstm_weight_decay,
        schedule=cfg.lstm_schedule,
        min_lr_ratio=cfg.min_lr_ratio,
        patience=cfg.lstm_patience,
        seed=seed,
        fingerprint=fingerprint,
        run_epoch=run_epoch,
        validate=validate,
        checkpoint=checkpoint,
        resume=resume,
        callback=callback,
        progress=progress,
    )


# -------------------------------------------------------------------------------------------- TDFNN
def train_tdfnn(
    y: ArrayList,
    angles: ArrayList,
    layout: object,
    config: EstimatorConfig | str | None = None,
    *,
    masks: np.ndarray | None = None,
    val_y: ArrayList | None = None,
    val_angles: ArrayList | None = None,
    normalizer: Normalizer | None = None,
    model: TDFNN | None = None,
    seed: int = 0,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = True,
    callback: Callback | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train the TDFNN to map windows of processed readings to joint angles.

    Every training window (``window`` steps ending at t, within one recording) is one sample with
    target ``angles[t]``. With a mask bank, each sample of each batch gets a random mask from the bank
    (True = sensor zeroed for the whole window), except a fraction ``unmasked_fraction`` left clean;
    the masks are drawn afresh every pass, ``tdfnn_repeats`` passes per epoch. The validation windows
    get masks the same way but fixed across epochs; early stopping watches that masked loss (the clean
    one when no bank is given). The loss is the mean squared error in units of each joint's training
    standard deviation. Invalid readings (non-finite, negative) are zeroed, as the estimator does.

    Args:
        y: (T, S) readings in reading units, or a list (one per recording).
        angles: (T, J) joint angles (any units; estimates come back in them), or a list.
        layout: The sensor layout.
        config: Configuration or preset name (default ``default``).
        masks: (n_masks, S) bool mask bank, True = zeroed; None trains on clean windows only (use
            ``sensor_dropout`` in the configuration for the dropout alternative).
        val_y: Validation readings; if None (with ``val_angles``) the last ``val_fraction`` of every
            recording is held out.
        val_angles: Validation angles.
        normalizer: The normalisation (pass the LSTM trainer's so both nets share it); None fits one.
        model: A network to continue training; None builds one from ``config``.
        seed: Seed for initialisation, shuffling, masks and dropout.
        checkpoint: File written after every epoch; with ``resume`` an existing one is continued.
        resume: Continue from ``checkpoint`` if it exists (it must come from the same run).
        callback: Called after every epoch with the report and the model; returning True stops.
        progress: Show a tqdm progress bar.

    With ``delay_inverse`` in the configuration, the targets (training and validation) are the angles
    passed through the sensors' nominal delay (:func:`estimators.delay.delay_model`), each recording
    from rest at its first sample; the estimator built on the net inverts that delay.

    Returns:
        The trained network (best validation weights) with its normaliser and history; the history's
        extras hold ``val_rmse`` (masked) and ``val_rmse_clean`` in angle units (all joints pooled; of
        the delayed angle with ``delay_inverse``).

    Raises:
        ValueError: On inconsistent shapes, a bad mask bank or recordings shorter than one window.
        ArtifactError: If the checkpoint is unreadable or belongs to another run.
    """
    cfg = resolve_config(config)
    layout = SensorLayout.coerce(layout)
    ys, angs = as_list(y, "y"), as_list(angles, "angles")
    if not ys:
        raise ValueError("no training recordings")
    _check_lengths({"y": ys, "angles": angs})
    _check_columns(ys, layout.n_sensors, "readings per sensor", "y")
    j = angs[0].shape[1]
    _check_columns(angs, j, "joint angles", "angles")
    if any(not np.isfinite(a).all() for a in angs):
        raise ValueError("training angles contain non-finite values")
    if val_y is None and val_angles is None:
        (ys, angs), (vys, vangs) = _split([ys, angs], cfg.val_fraction)
    elif val_y is None or val_angles is None:
        raise ValueError("give both val_y and val_angles, or neither")
    else:
        vys, vangs = as_list(val_y, "val_y"), as_list(val_angles, "val_angles")
        _check_lengths({"val_y": vys, "val_angles": vangs})
        _check_columns(vys, layout.n_sensors, "readings per sensor", "val_y")
        _check_columns(vangs, j, "joint angles", "val_angles")
    if cfg.delay_inverse:
        # The net learns the angle as the sensors' nominal delay shows it; the estimator inverts it.
        delay = delay_model(cfg).delay()
        angs, vangs = [delay.filter(a) for a in angs], [delay.filter(a) for a in vangs]
    bank = None if masks is None else torch.from_numpy(check_mask_bank(masks, layout.n_sensors))
    w = cfg.window if model is None else model.window

    norm = _resolve_normalizer(normalizer, ys, None, cfg)
    Y, spans = _concat(_clean_readings(norm, ys)[0])
    A, _ = _concat(angs)
    VY, vspans = _concat(_clean_readings(norm, vys)[0])
    VA, _ = _concat(vangs)

    def window_ends(sp: list[tuple[int, int]]) -> np.ndarray:
        ends = [off + np.arange(w - 1, n) for off, n in sp if n >= w]
        return np.concatenate(ends) if ends else np.zeros(0, dtype=np.int64)

    ends, vends = window_ends(spans), window_ends(vspans)
    if len(ends) < 2:
        raise ValueError(f"training recordings hold fewer than 2 windows of {w} steps")
    if len(vends) < 1:
        raise ValueError(f"validation recordings are shorter than one window ({w} steps)")

    if model is None:
        model = _seeded_build(
            seed,
            lambda: TDFNN(
                layout,
                j,
                window=cfg.window,
                hidden=cfg.hidden,
                conv_channels=cfg.conv_channels,
                kernel_size=cfg.kernel_size,
                pool_size=cfg.pool_size,
                sensor_dropout=cfg.sensor_dropout,
                linear_skip=cfg.linear_skip,
            ),
        )
        model.set_output_stats(A.mean(dim=0), A.std(dim=0, unbiased=False))
        model.trained_y_scale.copy_(torch.from_numpy(norm.y_scale.copy()))
    elif model.layout != layout or model.n_outputs != j:
        raise ValueError(f"model is for layout [{model.layout}] with {model.n_outputs} outputs; data: [{layout}], {j}")

    offsets = torch.arange(w) - (w - 1)

    def draw_masks(n: int, rng: np.random.Generator) -> torch.Tensor | None:
        if bank is None:
            return None
        keep = ~bank[torch.from_numpy(rng.integers(len(bank), size=n))]
        if cfg.unmasked_fraction > 0:
            keep[torch.from_numpy(rng.random(n) < cfg.unmasked_fraction)] = True
        return keep

    def batch(
        data: torch.Tensor, e: np.ndarray, keep: torch.Tensor | None, rng: np.random.Generator | None = None
    ) -> torch.Tensor:
        x = data[torch.from_numpy(e)[:, None] + offsets]  # (B, W, S)
        if keep is None:
            return x
        keep3 = keep[:, None, :].expand(-1, w, -1).clone()
        if rng is not None and cfg.mask_onset_fraction > 0:
            # A fault that began inside the window: readings before the onset step are untouched.
            late = np.nonzero(rng.random(len(e)) < cfg.mask_onset_fraction)[0]
            onset = rng.integers(1, w, size=len(late))
            before = torch.from_numpy(np.arange(w)[None, :] < onset[:, None])  # (L, W)
            keep3[torch.from_numpy(late)] |= before[:, :, None]
        if rng is not None and cfg.flicker_rate > 0:
            keep3 &= torch.from_numpy(rng.random(keep3.shape) >= cfg.flicker_rate)
        return x * keep3.to(x.dtype)

    val_keep = draw_masks(len(vends), np.random.default_rng([int(seed), 2**31 - 1]))
    val_target = VA[torch.from_numpy(vends)]

    # The rate term compares consecutive estimates: windows ending at e and e - 1 of one recording.
    firsts = np.array([off + w - 1 for off, n in spans if n >= w])
    vconsecutive = torch.from_numpy(np.diff(vends) == 1)
    val_rate_target = torch.diff(val_target, dim=0)[vconsecutive]

    def val_rmse_and_loss(keep: torch.Tensor | None) -> tuple[float, float, float]:
        """RMSE, position loss and rate loss (the rate over consecutive windows of one recording)."""
        preds = []
        for i in range(0, len(vends), _EVAL_CHUNK):
            k = None if keep is None else keep[i : i + _EVAL_CHUNK]
            preds.append(model(batch(VY, vends[i : i + _EVAL_CHUNK], k)))
        pred = torch.cat(preds)
        err = pred - val_target
        rate = 0.0
        if cfg.tdfnn_rate_weight > 0 and len(val_rate_target):
            rate_err = torch.diff(pred, dim=0)[vconsecutive] - val_rate_target
            rate = float(((rate_err / model.out_std) ** 2).mean())
        return float(torch.sqrt((err**2).mean())), float(((err / model.out_std) ** 2).mean()), rate

    def validate() -> tuple[float, dict[str, float]]:
        clean_rmse, clean_loss, clean_rate = val_rmse_and_loss(None)
        rate = cfg.tdfnn_rate_weight * clean_rate  # masks differ between validation windows: clean rate only
        if val_keep is None:
            return clean_loss + rate, {"val_rmse": clean_rmse, "val_rmse_clean": clean_rmse}
        rmse, loss, _ = val_rmse_and_loss(val_keep)
        return loss + rate, {"val_rmse": rmse, "val_rmse_clean": clean_rmse}

    def run_epoch(optimizer: torch.optim.Optimizer, rng: np.random.Generator) -> float:
        order = np.concatenate([rng.permutation(ends) for _ in range(cfg.tdfnn_repeats)])
        keep_all = draw_masks(len(order), rng)
        total, count = 0.0, 0
        bs = cfg.tdfnn_batch
        for i in range(0, len(order), bs):
            e = order[i : i + bs]
            if len(e) < 2:  # batch norm needs two samples
                continue
            keep = None if keep_all is None else keep_all[i : i + bs]
            if cfg.tdfnn_rate_weight > 0:
                # The same windows one step earlier, same masks: the estimate's change per step is scored too.
                prev = ~np.isin(e, firsts)
                x = batch(Y, e, keep, rng)
                xp = batch(Y, e[prev] - 1, None if keep is None else keep[torch.from_numpy(prev)])
                out = model(torch.cat([x, xp]))
                pred, pred_prev = out[: len(e)], out[len(e) :]
                loss = (((pred - A[torch.from_numpy(e)]) / model.out_std) ** 2).mean()
                if len(pred_prev):
                    et = torch.from_numpy(e[prev])
                    rate_err = (pred[torch.from_numpy(prev)] - pred_prev) - (A[et] - A[et - 1])
                    loss = loss + cfg.tdfnn_rate_weight * ((rate_err / model.out_std) ** 2).mean()
            else:
                pred = model(batch(Y, e, keep, rng))
                loss = (((pred - A[torch.from_numpy(e)]) / model.out_std) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * len(e)
            count += len(e)
        return total / max(count, 1)

    fingerprint = {
        "config": cfg.to_dict() | {"extra": None},
        "seed": int(seed),
        "layout": layout.to_dict(),
        "data": _fingerprint(ys, angs, vys, vangs, [] if bank is None else [bank.numpy()]),
        "normalizer": _fingerprint([norm.y_scale[None]]),
        "model": model.init_kwargs(),
    }
    return _fit(
        "tdfnn",
        model,
        norm,
        epochs=cfg.tdfnn_epochs,
        lr=cfg.tdfnn_lr,
        weight_decay=cfg.tdfnn_weight_decay,
        schedule=cfg.tdfnn_schedule,
        min_lr_ratio=cfg.min_lr_ratio,
        patience=cfg.tdfnn_patience,
        seed=seed,
        fingerprint=fingerprint,
        run_epoch=run_epoch,
        validate=validate,
        checkpoint=checkpoint,
        resume=resume,
        callback=callback,
        progress=progress,
    )
