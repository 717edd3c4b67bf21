"""`softleg ablate`: experiments beyond the paper, on the shipped estimator.

An ablation is a study used for choices, so by default it runs on the **validation** trials of
:mod:`testbed.splits` (``VALIDATION_TRIALS``: data and fault seed 7; every seed it reads goes through
``splits.check_selection``). ``trial_set="test"`` runs the same studies on the held-out ``TEST_TRIALS``
for the committed report (``results/<model>/ablations.md``), which says so: a test-set number there
reports, it never justified a shipped default. The held trials are babbled from the set's data seed
(``data_seed * 10_000 + 6_000 + k``, holds drawn from ``[data_seed, k]``), so they belong to the set too.

Three studies, one report (``results/<model>/ablations.md`` with PNG figures):

1. **Meta-voting with the foot held** (paper §4.2): evaluation trials in which the tibia is held fixed
   (:meth:`testbed.plant.Leg.hold`) for seeded intervals while babbling goes on. The LSTM, which
   predicts the readings from the excitations alone, then expects motion the sensors never see, so it
   flags healthy sensors. Meta-voting cancels the zeroing when more than half of all sensors stay
   flagged for 5 steps. Compared with and without meta-voting: knee RMSE during and outside the holds
   and the share of healthy readings zeroed, alone and with real faults (Offset on 30 % and on a
   majority of the sensors, where meta-voting cancels the zeroing of truly faulty sensors).
2. **Imputation**: flagged readings zeroed (the paper) against replaced by the LSTM's healthy estimate
   mu (``replace="mu"``), same networks, on the paper's scenarios and the Offset sweep.
3. **Data scaling**: the TDFNN retrained on 400, 800, 1,600 and 3,200 s of proprioception babbling
   (the shipped estimator's recipe otherwise, and the shipped LSTM), scored on Normal and the four
   faults on 30 % of the sensors.

Everything is cached in the run folder (recordings, trained networks and their per-epoch
checkpoints, per-study results), so an interrupted run resumes; every file is written atomically.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from testbed import splits
from testbed.cache import JsonStore, RecordingStore, cached
from testbed.collect import hold_mask, record
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import (
    PAPER_FAULTS,
    SKIP_STEPS,
    detection_metrics,
    evaluate,
    paper_scenarios,
    sweep_scenarios,
    trial_fault_seed,
)
from testbed.experiments.stats import Samples, mean_std, t_interval
from testbed.experiments.training import TrainConfig, _fit_tdfnn
from testbed.experiments.world import PAPER_RULE
from testbed.faults import FaultSchedule, apply_faults
from testbed.io import atomic_save, atomic_write_text
from testbed.recording import Recording
from testbed.sensors import add_sensors

# Babbling seeds of the held trials: apart from every dataset purpose (testbed.datasets._PURPOSE_BASE).
HOLD_SEED_BASE = 6_000


@dataclass(frozen=True)
class AblationConfig:
    """One `softleg ablate` run.

    Attributes:
        model: Leg model.
        trial_set: The :mod:`testbed.splits` trial set: ``validation`` (for choosing, the default) or
            ``test`` (the committed report); any named set (``legacy``: the session-2 trials).
        trials: Evaluation trials per study (default: the whole set; its first ones otherwise).
        trial_seconds: Length of each trial (paper: 100 s).
        fault_seed: Base seed of the fault draws (default: the set's; as in `softleg reproduce`).
        holds_per_trial: Hold intervals per held trial.
        hold_seconds: (shortest, longest) hold [s], drawn uniformly.
        vote_faults: (fault, share of the sensors) cases without a hold on which meta-voting is also
            scored: Offset on 30 % (the paper's share) and majorities of real faults, where the vote
            cancels the zeroing of truly faulty sensors.
        scaling_seconds: Proprioception (TDFNN) training seconds of the data-scaling curve.
        train_config: Estimator configuration preset of the retrained TDFNNs (the shipped one's).
        fast_seconds: Fast-babbling seconds added to the TDFNN set (the shipped recipe: 400).
        extra_masks: Random masks added to the paper's mask bank (the shipped recipe: 300).
        threads: Torch threads per training.
        quick: A miniature (2 trials x 30 s, tiny TDFNNs on 20 and 40 s) to check the pipeline.
    """

    model: str = "original"
    trial_set: str = "validation"
    trials: int | None = None
    trial_seconds: float = 100.0
    fault_seed: int | None = None
    holds_per_trial: int = 2
    hold_seconds: tuple[float, float] = (8.0, 15.0)
    vote_faults: tuple[tuple[str, float], ...] = (
        ("offset", 0.3),
        ("offset", 0.6),
        ("offset", 0.8),
        ("stretch", 0.6),
        ("deviation", 0.6),
    )
    scaling_seconds: tuple[float, ...] = (400.0, 800.0, 1600.0, 3200.0)
    train_config: str = "default"
    fast_seconds: float = 400.0
    extra_masks: int = 300
    threads: int = 1
    quick: bool = False

    def __post_init__(self) -> None:
        s = splits.trial_set(self.trial_set)  # an unknown name is a clear error
        if self.trials is not None and not 1 <= self.trials <= s.trials:
            raise ValueError(f"the {s.name} trial set has {s.trials} trials; {self.trials} asked for")

    @property
    def set(self) -> splits.TrialSet:
        return splits.trial_set(self.trial_set)

    @property
    def n_trials(self) -> int:
        return self.set.trials if self.trials is None else self.trials

    @property
    def data_seed(self) -> int:
        """Seed of the trials' babbling (and of the held trials and their holds)."""
        return self.set.data_seed

    @property
    def fault_base(self) -> int:
        return self.set.fault_seed if self.fault_seed is None else self.fault_seed

    @property
    def choosing(self) -> bool:
        """True unless the trials are a test set: the run may inform a choice."""
        return self.set.split != "test"

    def held_seeds(self) -> list[int]:
        return [self.data_seed * 10_000 + HOLD_SEED_BASE + k for k in range(self.n_trials)]

    def check_selection(self) -> None:
        """A run for choosing refuses every test seed it would read (:func:`testbed.splits.check_selection`)."""
        if self.choosing:
            babbling = [s for s in self.eval_dataset().runs() if s.purpose == "evaluation"]
            splits.check_selection(
                data_seeds=[self.data_seed],
                fault_seeds=[self.fault_base],
                babbling_seeds=[r.seed for r in babbling],
                what=f"softleg ablate on the {self.trial_set} trials",
            )

    @classmethod
    def quick_config(cls, model: str = "original", trial_set: str = "validation") -> AblationConfig:
        return cls(
            model,
            trial_set,
            trials=2,
            trial_seconds=30.0,
            holds_per_trial=1,
            hold_seconds=(4.0, 6.0),
            vote_faults=(("offset", 0.3), ("offset", 0.8), ("stretch", 0.6)),
            scaling_seconds=(20.0, 40.0),
            train_config="tiny",
            fast_seconds=0.0,
            extra_masks=20,
            quick=True,
        )

    def eval_dataset(self) -> DatasetConfig:
        return DatasetConfig(
            self.model, seed=self.data_seed, eval_trials=self.n_trials, eval_seconds=self.trial_seconds
        )

    def train_config_for(self, seconds: float) -> TrainConfig:
        """The shipped estimator's training recipe with ``seconds`` of proprioception babbling."""
        return TrainConfig(
            self.model,
            self.train_config,
            threads=self.threads,
            proprioception_seconds=float(seconds),
            fast_seconds=self.fast_seconds,
            extra_masks=self.extra_masks,
        )


# ------------------------------------------------------------------------------------- data scaling
def train_scaling_point(
    cfg: AblationConfig,
    seconds: float,
    base: Any,
    run_dir: str | os.PathLike,
    *,
    progress: bool = True,
) -> tuple[Path | None, dict[str, Any]]:
    """Train a TDFNN on ``seconds`` of proprioception data beside ``base``'s LSTM (cached).

    If ``base`` itself was trained with this recipe (the shipped estimator is the 400 s point), it is
    the point and nothing is trained. Otherwise the TDFNN is trained exactly as `softleg train` trains
    the shipped one (same configuration, mask bank, fast-babbling runs, seeds), with ``base``'s
    normalizer, and joined with ``base``'s LSTM and detection settings. The artifact and its checkpoints live in
    ``<run_dir>/scaling/prop<seconds>s``; the babbling runs are shared in ``<run_dir>/data``.

    Returns:
        The artifact path (None: ``base`` is the point) and the training summary (seconds, epochs,
        validation RMSE).
    """
    import torch

    from testbed.experiments.artifacts import layout_for_model
    from testbed.models import load_model

    tcfg = cfg.train_config_for(seconds)
    if _trained_with(base, tcfg):
        return None, dict(base.metadata.get("summary", {})) | {"base": True}
    run_dir = Path(run_dir)
    point = run_dir / "scaling" / f"prop{seconds:g}s"
    artifact = point / "estimator.pt"
    if artifact.is_file():
        est = _current_point(artifact, cfg.model, tcfg, base)
        if est is not None:
            return artifact, dict(est.metadata.get("summary", {}))
        # Another recipe's or another LSTM's point (and its checkpoint): trained again from scratch.
        shutil.rmtree(point)
    torch.set_num_threads(cfg.threads)
    layout = layout_for_model(cfg.model)
    spec = load_model(cfg.model)
    t0 = time.perf_counter()
    purposes = ("proprioception",) + (("proprioception_fast",) if tcfg.fast_seconds > 0 else ())
    data = build_datasets(tcfg.datasets(), run_dir / "data", progress=progress, purposes=purposes)
    train, val = data.train_val("proprioception", with_fast=tcfg.fast_seconds > 0)
    t1 = time.perf_counter()
    config = tcfg.estimator_config()
    # The shipped recipe's TDFNN fit (the same call `softleg train` makes), on this point's data.
    result = _fit_tdfnn(
        tcfg, config, layout, train, val, base.normalizer, point / "checkpoints" / "tdfnn.ckpt", True, progress
    )
    t2 = time.perf_counter()
    best = result.history[result.best_epoch - 1].extras if result.history else {}
    summary = {
        "proprioception_seconds": float(seconds),
        "seconds_data": round(t1 - t0, 1),
        # Summed over the epochs' own timings, so a training resumed after an interruption counts
        # every epoch once (and the time it was stopped not at all).
        "seconds_tdfnn": round(sum(h.seconds for h in result.history), 1),
        "seconds_this_run": round(t2 - t1, 1),
        "tdfnn_epochs": len(result.history),
        "tdfnn_val_rmse_deg_masked": float(np.degrees(best.get("val_rmse", np.nan))),
        "tdfnn_val_rmse_deg_clean": float(np.degrees(best.get("val_rmse_clean", np.nan))),
    }
    _save_scaling_point(cfg, tcfg, artifact, base, result.model, config, layout, spec, summary)
    return artifact, summary


def _save_scaling_point(
    cfg: AblationConfig, tcfg: TrainConfig, artifact: Path, base: Any, tdfnn, config, layout, spec, summary
) -> None:
    """The retrained TDFNN joined with ``base``'s LSTM and detection settings, saved at ``artifact``."""
    import estimators
    from estimators import GracefulDegradationEstimator, save_artifact

    detection = {f: getattr(base.config, f) for f in estimators.config.DETECTION_FIELDS}
    estimator = GracefulDegradationEstimator(
        base.lstm,
        tdfnn,
        base.normalizer,
        layout,
        config.replace_fields(**detection),
        joint_names=spec.joint_names,
        angle_limits=spec.limits,
    )
    metadata = {
        "model": cfg.model,
        "train_config": dataclasses.asdict(tcfg),
        "lstm": "the base estimator's (softleg ablate data scaling)",
        "base_lstm": lstm_digest(base),
        "summary": summary,
    }
    save_artifact(artifact, estimator, metadata)


#: The TrainConfig fields that decide what a TDFNN learned from (threads and the LSTM's data do not). The
#: closed-loop sources (issue 11) are among them: an estimator trained on loop episodes as well as babbling
#: is not a point of the babbling-only curve.
RECIPE_FIELDS = (
    "model", "config", "leg_seed", "data_seed", "seed", "fast_seconds", "extra_masks", "extra_mask_rate",
    "closed_loop_seconds", "excited_seconds", "kinematic_seconds", "dagger_rounds", "dagger_seconds",
)  # fmt: skip


def _same_recipe(recorded: dict | None, tcfg: TrainConfig, fields: tuple[str, ...] = RECIPE_FIELDS) -> bool:
    """True if a recorded ``train_config`` (artifact metadata) has ``tcfg``'s ``fields`` and no overrides.

    Metadata written before the closed-loop sources existed lacks them: they count as 0 (none).
    """
    if not recorded or recorded.get("overrides"):
        return False
    ours = json.loads(json.dumps(dataclasses.asdict(tcfg)))  # as the metadata reads back
    return all(recorded.get(k, 0 if k in _LOOP_FIELDS else None) == ours[k] for k in fields)


def _trained_with(base: Any, tcfg: TrainConfig) -> bool:
    """True if ``base``'s metadata says its TDFNN was trained with ``tcfg``'s recipe and data."""
    meta = getattr(base, "metadata", {}) or {}
    if meta.get("datasets") != dataclasses.asdict(tcfg.datasets()):
        return False
    return _same_recipe(meta.get("train_config"), tcfg)


_LOOP_FIELDS = ("closed_loop_seconds", "excited_seconds", "kinematic_seconds", "dagger_rounds", "dagger_seconds")


def lstm_digest(estimator: Any) -> str:
    """SHA-256 of an estimator's LSTM weights: a scaling point is joined with one LSTM and belongs to it."""
    import hashlib

    h = hashlib.sha256()
    for name, tensor in sorted(estimator.lstm.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def point_is_current(artifact: Path, model: str, tcfg: TrainConfig, base: Any) -> bool:
    """True if the scaling point at ``artifact`` was trained with ``tcfg``'s recipe beside ``base``'s LSTM.

    A point written by another recipe (or before the recipe was recorded), or joined with another LSTM,
    is stale: a rerun must not score it as this curve's.
    """
    return _current_point(artifact, model, tcfg, base) is not None


def _current_point(artifact: Path, model: str, tcfg: TrainConfig, base: Any) -> Any | None:
    """The scaling point at ``artifact``, loaded once, if :func:`point_is_current`; else None."""
    from testbed.experiments.training import load_estimator

    est = load_estimator(artifact, model)
    meta = est.metadata or {}
    same = _same_recipe(meta.get("train_config"), tcfg, RECIPE_FIELDS + ("proprioception_seconds",))
    return est if same and meta.get("base_lstm") == lstm_digest(base) else None


# ------------------------------------------------------------------------------------ held trials
def draw_holds(cfg: AblationConfig, rng: np.random.Generator) -> list[tuple[float, float]]:
    """``holds_per_trial`` non-overlapping hold intervals, one in each equal share of the trial after
    the skipped warm-up, with lengths uniform in ``hold_seconds`` (rounded to whole samples)."""
    lead = 2 * SKIP_STEPS * 0.1  # twice the skipped warm-up: the LSTM has settled before a hold
    share = (cfg.trial_seconds - lead) / cfg.holds_per_trial
    lo, hi = cfg.hold_seconds
    if hi > share:
        raise ValueError(f"holds of up to {hi:g} s do not fit {cfg.holds_per_trial} times into the trial")
    out = []
    for i in range(cfg.holds_per_trial):
        length = round(float(rng.uniform(lo, hi)), 1)
        start = round(lead + i * share + float(rng.uniform(0.0, share - length)), 1)
        out.append((start, round(start + length, 1)))
    return out


def held_trials(cfg: AblationConfig, cache: str | os.PathLike, *, progress: bool = True) -> list[Recording]:
    """Evaluation trials (new babbling seeds, the same leg) with the foot held in seeded intervals.

    Cached one file per trial in ``cache``; a file with other seeds or holds is simulated again.
    """
    cache = Path(cache)
    out = []
    for k in tqdm(range(cfg.n_trials), desc="held trials", unit="trial", disable=not progress, leave=False):
        seed = cfg.held_seeds()[k]
        holds = draw_holds(cfg, np.random.default_rng([cfg.data_seed, k]))
        path = cache / f"{cfg.model}_leg0_held{k}_seed{seed}_{cfg.trial_seconds:g}s.npz"
        simulate = functools.partial(_held_trial, cfg.model, cfg.trial_seconds, seed, holds)
        out.append(cached(path, (seed, [list(h) for h in holds]), simulate, _HELD))
    return out


def _held_trial(model: str, seconds: float, seed: int, holds: list[tuple[float, float]]) -> Recording:
    return add_sensors(record(model, seconds, seed, holds=holds), 0, noise_seed=seed)


#: A held trial's key: its babbling seed and hold intervals.
_HELD = RecordingStore(key_of=lambda rec: (rec.meta.get("seed"), rec.meta.get("holds")))


# ------------------------------------------------------------------------------------ meta-voting
# Detector variants of the meta-voting study: the shipped detector and the paper's per-sensor rule
# (no peer test, no common mode: issue 13's PAPER_RULE), each without and with meta-voting.
VOTE_VARIANTS = {
    "shipped": {"meta_voting": False},
    "shipped + vote": {"meta_voting": True},
    "paper rule": {**PAPER_RULE, "meta_voting": False},
    "paper rule + vote": {**PAPER_RULE, "meta_voting": True},
    "no detection": {"fault_detection": False},
}


def _masked_rmse(est: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float:
    if not mask.any():
        return float("nan")
    err = np.asarray(est)[mask, -1] - np.asarray(truth)[mask, -1]
    return float(np.degrees(np.sqrt(np.mean(err**2))))


def _share(values: np.ndarray, mask: np.ndarray) -> float:
    return float(values[mask].mean()) if mask.any() else float("nan")


def meta_voting_study(
    cfg: AblationConfig, estimator: Any, held: list[Recording], free: list[Recording], *, progress: bool = True
) -> list[dict[str, Any]]:
    """Knee RMSE and healthy readings zeroed during and outside the holds, per detector variant.

    Cases: the held trials without faults and with Offset on 30 % of the sensors, and the ordinary
    evaluation trials (no hold) with each of ``vote_faults``. One row per (case, variant,
    trial).
    """
    cases = [
        ("hold", held, FaultSchedule.normal()),
        ("hold + offset 30 %", held, FaultSchedule.separate("offset", 0.3)),
    ]
    cases += [(f"{n} {round(100 * f)} %", free, FaultSchedule.separate(n, f)) for n, f in cfg.vote_faults]
    variants = {name: estimator.with_options(**opts) for name, opts in VOTE_VARIANTS.items()}
    rows = []
    total = sum(len(trials) for _, trials, _ in cases)
    with tqdm(total=total, desc="meta-voting", unit="trial", disable=not progress, leave=False) as bar:
        for case, trials, schedule in cases:
            for k, trial in enumerate(trials):
                faulty = apply_faults(trial, schedule, seed=trial_fault_seed(cfg.fault_base, k))
                counted = np.arange(trial.n_steps) >= SKIP_STEPS
                in_hold = hold_mask(trial) & counted
                outside = ~hold_mask(trial) & counted
                healthy = ~faulty.fault_mask
                for name, est in variants.items():
                    r = est.estimate(faulty.u, faulty.readings)
                    zeroed_healthy = (r.zeroed & healthy).sum(axis=1) / np.maximum(healthy.sum(axis=1), 1)
                    det = detection_metrics(r.zeroed, faulty.fault_mask, dt=trial.dt)
                    rows.append(
                        {
                            "case": case,
                            "variant": name,
                            "trial": k,
                            "rmse_hold": _masked_rmse(r.angles, trial.angles, in_hold),
                            "rmse_outside": _masked_rmse(r.angles, trial.angles, outside),
                            "healthy_zeroed_hold": _share(zeroed_healthy, in_hold),
                            "healthy_zeroed_outside": _share(zeroed_healthy, outside),
                            "flagged_hold": _share(np.asarray(r.flagged_fraction), in_hold),
                            "cancelled_hold": _share(np.asarray(r.vote_cancelled, float), in_hold),
                            "cancelled_outside": _share(np.asarray(r.vote_cancelled, float), outside),
                            "recall": det["recall"],
                        }
                    )
                bar.update()
    return rows


# ------------------------------------------------------------------------------------ imputation
def imputation_study(cfg: AblationConfig, estimator: Any, trials: list[Recording]) -> list[dict[str, Any]]:
    """Zeroing against replacing flagged readings by mu, on the paper's scenarios and the Offset sweep."""
    fractions = (0.0, 0.3, 0.6, 0.9) if cfg.quick else tuple(i / 10 for i in range(10))
    # The Consecutive run needs the paper's 100 s (five 20 s states); shorter trials leave it out.
    main = [s for s in paper_scenarios() if s.kind != "consecutive" or cfg.trial_seconds >= 100.0]
    scenarios = main + sweep_scenarios(fractions=fractions)
    rows = []
    for mode, both in (("zero", True), ("mu", False)):
        results = evaluate(
            estimator.with_options(replace=mode), trials, scenarios, fault_seed=cfg.fault_base, both=both
        )
        for r in results:
            rows.append(
                {
                    "scenario": r.scenario,
                    "trial": r.trial,
                    "variant": mode if r.fault_detection else "no detection",
                    "rmse": float(r.rmse_deg[-1]),
                    "f1": r.detection["f1"],
                }
            )
    return rows


# ---------------------------------------------------------------------------------- data scaling
def scaling_study(
    cfg: AblationConfig,
    base: Any,
    trials: list[Recording],
    run_dir: Path,
    *,
    train: bool = True,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Train (or load) every point of the curve and score it on Normal and the four faults at 30 %.

    With ``train=False`` only points already trained are scored; the others are reported with their
    checkpoint's progress.
    """
    from testbed.experiments.training import load_estimator

    scenarios = paper_scenarios()[: 1 + len(PAPER_FAULTS)]  # Normal and the four Separate faults
    rows, info = [], {}
    for seconds in cfg.scaling_seconds:
        tcfg = cfg.train_config_for(seconds)
        point = run_dir / "scaling" / f"prop{seconds:g}s"
        artifact = point / "estimator.pt"
        untrained = not train and not _trained_with(base, tcfg)  # train mode loads no point here
        if untrained and not (artifact.is_file() and point_is_current(artifact, cfg.model, tcfg, base)):
            info[f"{seconds:g}"] = {"trained": False, **_checkpoint_progress(point / "checkpoints" / "tdfnn.ckpt")}
            continue
        path, summary = train_scaling_point(cfg, seconds, base, run_dir, progress=progress)
        # A point trained before the shipped detector changed still scores with the shipped detector.
        est = base if path is None else load_estimator(path, cfg.model).with_options(**_detection(base))
        info[f"{seconds:g}"] = {"trained": True, "shipped": path is None, **summary}
        for r in evaluate(est, trials, scenarios, fault_seed=cfg.fault_base, both=False):
            rows.append(
                {"seconds": float(seconds), "scenario": r.scenario, "trial": r.trial, "rmse": float(r.rmse_deg[-1])}
            )
    if not any(v.get("shipped") for v in info.values()):
        # The base is no point of this babbling-only curve (it learned from closed-loop episodes too):
        # scored beside it as a reference row, so the curve still has the estimator it is read against.
        summary = dict((getattr(base, "metadata", {}) or {}).get("summary", {}))
        info["shipped"] = {"trained": True, "shipped": True, "recipe": recipe_text(base), **summary}
        for r in evaluate(base, trials, scenarios, fault_seed=cfg.fault_base, both=False):
            rows.append({"seconds": "shipped", "scenario": r.scenario, "trial": r.trial, "rmse": float(r.rmse_deg[-1])})
    return rows, info


def recipe_text(estimator: Any) -> str:
    """What an estimator's TDFNN learned from, from its metadata (babbling and any closed-loop sources)."""
    tc = ((getattr(estimator, "metadata", {}) or {}).get("train_config")) or {}
    if not tc:
        return "recipe not recorded"
    prop = tc.get("proprioception_seconds") or 400.0
    parts = [f"{prop:g} s babbling", f"+{tc.get('fast_seconds', 0):g} s fast babbling"]
    sources = {"closed_loop_seconds": "closed-loop PID", "excited_seconds": "excited PID loops",
               "kinematic_seconds": "kinematic episodes"}  # fmt: skip
    parts += [f"+{tc[k]:g} s {label}" for k, label in sources.items() if tc.get(k)]
    if tc.get("dagger_rounds"):
        parts.append(f"{tc['dagger_rounds']} DAgger round(s) of {tc.get('dagger_seconds', 0):g} s")
    return ", ".join(parts)


def _detection(estimator: Any) -> dict[str, Any]:
    """The detection options of ``estimator`` (the fields a trained estimator may change)."""
    from estimators.config import DETECTION_FIELDS

    return {name: getattr(estimator.config, name) for name in DETECTION_FIELDS}


def _checkpoint_progress(path: Path) -> dict[str, Any]:
    """Epochs done and mean seconds per epoch of an unfinished training, from its checkpoint."""
    if not path.is_file():
        return {"epochs_done": 0}
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception:  # noqa: BLE001 - a checkpoint being rewritten; report nothing
        return {"epochs_done": None}
    history = json.loads(ck.get("history", "[]"))
    secs = [h["seconds"] for h in history if h.get("seconds")]
    return {"epochs_done": len(history), "seconds_per_epoch": float(np.mean(secs)) if secs else None}


# ---------------------------------------------------------------------------------------- driver
def _cached(path: Path, key: dict[str, Any], compute) -> Any:
    """``compute()``'s JSON-able result, reused from ``path`` when it was computed for ``key``."""
    return cached(path, key, compute, JsonStore(default=_json_default))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON-able: {type(obj).__name__}")


def run_ablations(
    cfg: AblationConfig,
    estimator: Any,
    out: str | os.PathLike,
    run_dir: str | os.PathLike,
    *,
    estimator_name: str = "shipped",
    estimator_path: str | os.PathLike | None = None,
    train: bool = True,
    progress: bool = True,
) -> Path:
    """Run the three studies (each cached in ``run_dir``) and write ``out/ablations.md`` and figures.

    ``estimator_path``: the artifact ``estimator`` was loaded from, for the report's provenance
    (default: the shipped one of the model). A run for choosing (validation trials) refuses test seeds.
    """
    import torch

    from testbed import DATA_DIR
    from testbed.experiments.provenance import provenance_line

    cfg.check_selection()

    # One thread: on 2 shared cores torch's second thread makes a 1,000-step LSTM pass 10-50x slower.
    torch.set_num_threads(cfg.threads)
    out, run_dir = Path(out), Path(run_dir)
    key = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "threads"} | {"estimator": estimator_name}
    key["detection"] = _detection(estimator)  # a changed detector never reuses old results
    key = json.loads(json.dumps(key))
    trials = build_datasets(
        cfg.eval_dataset(), run_dir / "data", progress=progress, purposes=("evaluation",)
    ).evaluation
    held = held_trials(cfg, run_dir / "data", progress=progress)
    tag = cfg.trial_set  # one cache per trial set: validation and test runs share the folder, not results
    world = _cached(
        run_dir / f"world_{tag}.json", key, lambda: world_study(cfg, estimator, held, run_dir / "data", progress)
    )
    steps = tqdm(total=3, desc="ablations", unit="study", disable=not progress)
    vote = _cached(
        run_dir / f"meta_voting_{tag}.json",
        key,
        lambda: meta_voting_study(cfg, estimator, held, trials, progress=progress),
    )
    steps.update()
    fields = ("model", "trial_set", "trials", "trial_seconds", "fault_seed", "quick", "estimator", "detection")
    impute_key = {k: key[k] for k in fields}
    impute = _cached(run_dir / f"imputation_{tag}.json", impute_key, lambda: imputation_study(cfg, estimator, trials))
    steps.update()
    # Scaling points are cached by their own artifacts; only scored points' rows are stored here.
    scaling, info = scaling_study(cfg, estimator, trials, run_dir, train=train, progress=progress)
    steps.update()
    steps.close()
    atomic_write_text(out / "ablations.json", json.dumps({"config": key, "meta_voting": vote, "imputation": impute,
                                                          "scaling": scaling, "scaling_points": info}, indent=1,
                                                         default=_json_default))  # fmt: skip
    extra = _hold_figure(cfg, estimator, held[0], out)
    artifact = Path(estimator_path) if estimator_path is not None else DATA_DIR / f"estimator_{cfg.model}.pt"
    label = "the shipped estimator" if estimator_name == "shipped" else f"`{estimator_name}`"
    return write_report(
        cfg,
        vote,
        impute,
        scaling,
        info,
        out,
        held,
        extra_figures=(extra,),
        detector=detector_text(estimator),
        provenance=provenance_line([artifact]),
        estimator_label=label,
        train=train,
        world=world,
    )


def _hold_figure(cfg: AblationConfig, estimator: Any, trial: Recording, out: Path) -> Path:
    """One held trial over time, as the paper's Fig. 9: the estimates and what the detector removed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    held = hold_mask(trial)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    a1.plot(trial.time, np.degrees(trial.angles[:, -1]), "k", lw=1.5, label="true knee")
    for name in ("shipped", "shipped + vote", "no detection"):
        r = estimator.with_options(**VOTE_VARIANTS[name]).estimate(trial.u, trial.readings)
        a1.plot(trial.time, np.degrees(r.angles[:, -1]), lw=1, label=name)
        if name != "no detection":
            a2.plot(trial.time, 100 * np.asarray(r.zeroed_fraction), lw=1, label=f"zeroed, {name}")
        if name == "shipped":
            a2.plot(trial.time, 100 * np.asarray(r.flagged_fraction), "k:", lw=1, label="flagged")
    a2.axhline(100 * estimator.config.vote_fraction, color="grey", lw=0.5)
    for ax in (a1, a2):
        ax.fill_between(trial.time, 0, 1, where=held, color="tab:red", alpha=0.12, transform=ax.get_xaxis_transform())
    a1.set_ylabel("knee [deg]")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title(f"{cfg.model}: foot held (shaded) while babbling goes on, shipped detector (as the paper's Fig. 9)")
    a2.set_ylabel("sensors [%]")
    a2.set_xlabel("time [s]")
    a2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = _save(fig, out / "ablation_hold_trial.png")
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------- report
def _ms(values: list[float], scale: float = 1.0, digits: int = 2, unit: str = "") -> str:
    """``mean ± sample std`` of the finite values."""
    iv = t_interval(values)
    return iv.fmt_std(digits, scale, unit)


def _mean(values: list[float]) -> float:
    return mean_std(values)[0]


def _std(values: list[float]) -> float:
    """Sample std (0 for a single value, so a figure's error bar is just absent)."""
    v = mean_std(values)[1]
    return 0.0 if np.isnan(v) else v


def _pick(rows: list[dict], field: str, **match: Any) -> list[float]:
    return [r[field] for r in rows if all(r[k] == v for k, v in match.items())]


def _by_trial(rows: list[dict], field: str, **match: Any) -> Samples:
    return Samples({r["trial"]: r[field] for r in rows if all(r[k] == v for k, v in match.items())})


def _ordered(values) -> list:
    return list(dict.fromkeys(values))


def detector_text(estimator: Any) -> str:
    """The estimator's detection options as a report states them (from its configuration, never typed)."""
    c = estimator.config
    if not c.fault_detection:
        return "fault detection off"
    parts = [f"`n_sigma` {c.n_sigma:g}"]
    if c.consensus_gate > 0:
        parts += [f"`common_mode` {c.common_mode}", f"`consensus_gate` {c.consensus_gate:g}"]
        if c.common_mode == "consensus":
            parts.append(f"`consensus_prior` {c.consensus_prior:g}")
    else:
        parts.append("`consensus_gate` 0 (the paper's per-sensor test)")
    if c.peer_width > 0 and getattr(estimator, "calibration", None) is not None:  # issue 13's checks
        parts += [f"the peer test (`peer_width` {c.peer_width:g}, `peer_prior` {c.peer_prior:g}, `peer_cap` "
                  f"{c.peer_cap:g}, `posture_prior` {c.posture_prior:g}, `backoff_gate` {c.backoff_gate:g})",
                  f"CUSUM (`cusum_limit` {c.cusum_limit:g}, `cusum_alarm` {c.cusum_alarm:g})"]  # fmt: skip
    parts += [f"`meta_voting` {c.meta_voting}", f"`replace` {c.replace}"]
    return ", ".join(parts)


def _set_text(cfg: AblationConfig) -> str:
    s = cfg.set
    first = f", the first of its {s.trials}" if cfg.n_trials < s.trials else ""
    use = (
        "A test set: these numbers report; no shipped default was chosen on them (choices run `--set validation`)."
        if not cfg.choosing
        else f"A {s.split} set: for choosing."
    )
    return (
        f"Trials: the `{s.name}` set of `testbed/splits.py` ({cfg.n_trials} trials x {cfg.trial_seconds:g} s{first}; "
        f"babbling from data seed {cfg.data_seed}, faults from seed {cfg.fault_base}, the held trials from the same "
        f"data seed). {use}"
    )


def _header_lines(cfg: AblationConfig, provenance: str, estimator_label: str, train: bool = True) -> list[str]:
    flags = f" --set {cfg.trial_set}" if cfg.trial_set != "validation" else ""
    flags += (" --quick" if cfg.quick else "") + ("" if train else " --no-train")
    return [
        f"# Ablations beyond the paper: {cfg.model}",
        "",
        provenance,
        "",
        _set_text(cfg),
        "",
        f"Estimator: {estimator_label}, on the leg it was trained on; knee RMSE in degrees, first {SKIP_STEPS} "
        f"steps ignored, mean ± sample std over trials. Command: `softleg ablate --model {cfg.model}{flags}` "
        "(cached and resumable in `runs/ablations/<model>`).",
    ]


def _vote_lines(cfg: AblationConfig, vote: list[dict], held: list[Recording], detector: str) -> list[str]:
    hold_s = [b - a for r in held for a, b in r.meta.get("holds", [])]
    lines = [
        "## 1. Meta-voting with the foot held (paper §4.2)",
        "",
        f"The foot is held fixed ({cfg.holds_per_trial} holds per trial, {min(hold_s):.1f}-{max(hold_s):.1f} s, "
        f"{100 * np.mean([hold_mask(r)[SKIP_STEPS:].mean() for r in held]):.0f} % of the time; seeded) by a "
        "PyBullet fixed constraint on the tibia (`Leg.hold`) while the babbling goes on: the muscles pull "
        "against the hold, the sensors see no motion, the LSTM expects motion from the excitations. "
        "Meta-voting cancels the zeroing while more than 50 % of all sensors have been flagged for 5 steps. "
        f"*shipped*: the estimator's own detector ({detector}); *paper rule*: the paper's per-sensor 3σ test "
        "(`consensus_gate` 0), the rest unchanged. "
        "Healthy zeroed: share of the truly healthy readings removed. Cancelled: share of steps on which "
        "the vote cancelled the zeroing. Recall: share of truly faulty readings removed.",
        "",
        "| case | detector | RMSE during hold | RMSE outside hold | healthy zeroed, hold | healthy zeroed, "
        "outside | cancelled, hold | cancelled, outside | recall |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for case in _ordered(r["case"] for r in vote):
        for variant in VOTE_VARIANTS:
            m = {"case": case, "variant": variant}
            cells = [
                _ms(_pick(vote, "rmse_hold", **m)),
                _ms(_pick(vote, "rmse_outside", **m)),
                _ms(_pick(vote, "healthy_zeroed_hold", **m), 100, 1, " %"),
                _ms(_pick(vote, "healthy_zeroed_outside", **m), 100, 1, " %"),
                _ms(_pick(vote, "cancelled_hold", **m), 100, 1, " %"),
                _ms(_pick(vote, "cancelled_outside", **m), 100, 1, " %"),
                _ms(_pick(vote, "recall", **m), 1, 3),
            ]
            lines.append(f"| {case} | {variant} | " + " | ".join(cells) + " |")
    return lines + ["", 'Without a hold, "outside hold" is the whole trial.', "", *_vote_findings(vote)]


def _impute_lines(impute: list[dict]) -> list[str]:
    lines = [
        "## 2. Imputation: zeroing flagged readings against replacing them by the LSTM's μ̂",
        "",
        "Same networks; only `replace` changes (`zero`: the paper; `mu`: the LSTM's healthy estimate). "
        "The TDFNN was trained on zeroed readings (mask augmentation), never on imputed ones. "
        "μ̂ − zeroed: paired by trial, mean [95 % t-interval].",
        "",
        "| scenario | zeroed (paper) | replaced by μ̂ | μ̂ − zeroed | without detection |",
        "|---|---|---|---|---|",
    ]
    for scen in _ordered(r["scenario"] for r in impute):
        z, mu, nofd = (_pick(impute, "rmse", scenario=scen, variant=v) for v in ("zero", "mu", "no detection"))
        diff = _by_trial(impute, "rmse", scenario=scen, variant="mu") - _by_trial(
            impute, "rmse", scenario=scen, variant="zero"
        )
        lines.append(f"| {scen} | {_ms(z)} | {_ms(mu)} | {diff.interval().fmt()} | {_ms(nofd)} |")
    return lines + ["", *_impute_findings(impute)]


def _scaling_lines(cfg: AblationConfig, scaling: list[dict], info: dict[str, dict]) -> list[str]:
    scen_names = ["normal", *PAPER_FAULTS]
    lines = [
        "## 3. Data scaling: TDFNN training data",
        "",
        f"The TDFNN retrained on {', '.join(f'{s:g}' for s in cfg.scaling_seconds)} s of proprioception babbling "
        f"(3:1 split by time), the shipped recipe otherwise (`{cfg.train_config}` configuration, "
        f"+{cfg.fast_seconds:g} s of fast babbling, the paper's mask bank + {cfg.extra_masks} random masks, seed 0, "
        f"{cfg.threads} torch thread), beside the shipped LSTM and its normalization. Scenarios at 30 % of the "
        "sensors, with fault detection. Val RMSE: on each point's own validation split (the last quarter of "
        "its runs). TDFNN training: the epochs' wall times summed, on whatever machine load the run had (the "
        "shipped estimator's on its own training run). The curve is babbling only: an estimator that also "
        "learned from closed-loop episodes (issue 11's recipe) is no point of it and is scored as a reference row.",
        "",
        "| proprioception data [s] | " + " | ".join(scen_names) + " | mean | val RMSE, clean | TDFNN training |",
        "|---|" + "---|" * (len(scen_names) + 3),
    ]
    for seconds in cfg.scaling_seconds:
        meta = info.get(f"{seconds:g}", {})
        if not meta.get("trained"):
            done, per = meta.get("epochs_done"), meta.get("seconds_per_epoch")
            note = f"not trained in this run folder: {done} epochs done" + (f", {per:.1f} s per epoch" if per else "")
            lines.append(f"| {seconds:g} | " + " | ".join(["—"] * (len(scen_names) + 2)) + f" | {note} |")
            continue
        cells = [_ms(_pick(scaling, "rmse", seconds=float(seconds), scenario=n)) for n in scen_names]
        overall = _mean([_mean(_pick(scaling, "rmse", seconds=float(seconds), scenario=n)) for n in scen_names])
        train_s = meta.get("seconds_tdfnn")
        what = f"{train_s:.0f} s, {meta.get('tdfnn_epochs')} epochs" if train_s is not None else "—"
        if meta.get("shipped"):
            what += " (the shipped estimator)"
        val = meta.get("tdfnn_val_rmse_deg_clean")
        lines.append(f"| {seconds:g} | " + " | ".join(cells) + f" | {overall:.2f} | {_num(val)} | {what} |")
    ref = info.get("shipped")
    if ref:
        cells = [_ms(_pick(scaling, "rmse", seconds="shipped", scenario=n)) for n in scen_names]
        overall = _mean([_mean(_pick(scaling, "rmse", seconds="shipped", scenario=n)) for n in scen_names])
        train_s = ref.get("seconds_tdfnn")
        what = f"{train_s:.0f} s, {ref.get('tdfnn_epochs')} epochs" if train_s is not None else "—"
        lines.append(
            f"| shipped estimator (reference: {ref['recipe']}) | " + " | ".join(cells)
            + f" | {overall:.2f} | {_num(ref.get('tdfnn_val_rmse_deg_clean'))} (its own split) | {what} |"
        )  # fmt: skip
    return lines + _scaling_findings(cfg, scaling, info)


def _scaling_findings(cfg: AblationConfig, scaling: list[dict], info: dict[str, dict]) -> list[str]:
    scen_names = ["normal", *PAPER_FAULTS]
    done = [s for s in cfg.scaling_seconds if info.get(f"{s:g}", {}).get("trained")]
    lines = []
    if len(done) >= 2:
        lo, hi = done[0], done[-1]
        parts = [
            f"{n} {_mean(_pick(scaling, 'rmse', seconds=float(lo), scenario=n)):.2f} -> "
            f"{_mean(_pick(scaling, 'rmse', seconds=float(hi), scenario=n)):.2f}"
            for n in scen_names
        ]
        lines += ["", f"- From {lo:g} s to {hi:g} s of data (deg): " + "; ".join(parts) + "."]
    missing = [s for s in cfg.scaling_seconds if s not in done]
    if missing:
        lines += [
            "",
            f"- Not re-run on these trials: {', '.join(f'{s:g} s' for s in missing)} (no trained point in the run "
            "folder, and `--no-train` trains none; `softleg ablate` without `--no-train` trains them, resuming "
            "from their checkpoints). Their session-2 scores, on the legacy "
            "trials, are in the git history of this report and of `benchmarks/RESULTS.md`.",
        ]
    return lines


def write_report(
    cfg: AblationConfig,
    vote: list[dict],
    impute: list[dict],
    scaling: list[dict],
    info: dict[str, dict],
    out: Path,
    held: list[Recording],
    extra_figures: tuple[Path, ...] = (),
    *,
    detector: str = "",
    provenance: str = "",
    estimator_label: str = "the shipped estimator",
    train: bool = True,
    world: list[dict] | None = None,
) -> Path:
    """Write ``out/ablations.md`` with its three figures from the studies' rows (and the world rows).

    ``detector`` names the estimator's detection options (:func:`detector_text`), ``provenance`` is the
    report's provenance line (:func:`testbed.experiments.provenance.provenance_line`).
    """
    lines = _header_lines(cfg, provenance, estimator_label, train) + [""]
    lines += _vote_lines(cfg, vote, held, detector or "see the estimator's configuration") + [""]
    lines += _impute_lines(impute) + [""]
    lines += _scaling_lines(cfg, scaling, info)
    lines += _world_section(cfg, world) if world else []
    figures = [*extra_figures, *_figures(cfg, vote, impute, scaling, info, out)]
    lines += [""] + [f"![{p.stem}]({p.name})" for p in figures]
    report = out / "ablations.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report


# ------------------------------------------------------------------------ the world (issue 13)
def world_study(cfg: AblationConfig, estimator: Any, held: list[Recording], cache: Path, progress: bool) -> list[dict]:
    """Holds (this study's held trials) and knee loads (as many trials, seeded like the holds) with the
    shipped detector, without detection, the detector before issue 13 and the paper's rule + vote."""
    from testbed.experiments import world as W
    from testbed.splits import TrialSet

    variants = W.study_variants(estimator) | {
        "paper + vote": estimator.with_options(**VOTE_VARIANTS["paper rule + vote"])
    }
    # The loaded trials are seeded from the held trials' data seed (testbed.experiments.world.world_seeds).
    trials = TrialSet("ablate", cfg.set.split, cfg.data_seed, cfg.fault_base, cfg.n_trials, cfg.trial_seconds)
    lengths = (min(cfg.hold_seconds), max(cfg.hold_seconds))
    wcfg = W.WorldConfig(cfg.model, "load", events_per_trial=cfg.holds_per_trial, event_seconds=lengths)
    loaded = W.world_trials(wcfg, trials, cache, progress=progress)
    return W.world_rows(variants, held, "hold", progress=progress) + W.world_rows(
        variants, loaded, "load", progress=progress
    )


def _world_section(cfg: AblationConfig, world: list[dict]) -> list[str]:
    from testbed.experiments.world import max_muscle_moment, world_report_lines

    torque = 0.3 * max_muscle_moment(cfg.model)
    return [
        "",
        "## 4. The world acting on the leg (issue 13)",
        "",
        f"The held trials above, and as many trials with a knee load of ±{torque:.1f} N m (30 % of the largest "
        f"muscle's moment, `Leg.apply_load`) switched on {cfg.holds_per_trial} times per trial for "
        f"{min(cfg.hold_seconds):g}-{max(cfg.hold_seconds):g} s. *detection*: shipped (the peer test); *without*: no "
        "detection; *before*: the detector before issue 13 (LSTM test after each muscle's consensus, flagged "
        "readings replaced by mu). Knee RMSE [deg]; healthy readings flagged / removed during the events.",
        "",
        *world_report_lines(world, cfg.model),
    ]


def _vote_findings(vote: list[dict]) -> list[str]:
    """Sentences computed from the meta-voting rows."""
    out = []
    m = lambda field, **k: _mean(_pick(vote, field, **k))  # noqa: E731
    for det in ("shipped", "paper rule"):
        a, b = {"case": "hold", "variant": det}, {"case": "hold", "variant": f"{det} + vote"}
        out.append(
            f"- Foot held, {det} detector: meta-voting takes the knee RMSE during the holds from "
            f"{m('rmse_hold', **a):.1f} to {m('rmse_hold', **b):.1f} deg and outside them from "
            f"{m('rmse_outside', **a):.1f} to {m('rmse_outside', **b):.1f} deg; healthy readings zeroed during "
            f"the holds {100 * m('healthy_zeroed_hold', **a):.0f} % -> {100 * m('healthy_zeroed_hold', **b):.0f} %. "
            f"Without detection: {m('rmse_hold', case='hold', variant='no detection'):.1f} deg during the holds."
        )
    for case in _ordered(r["case"] for r in vote):
        if case.startswith("hold"):
            continue
        a, b = {"case": case, "variant": "shipped"}, {"case": case, "variant": "shipped + vote"}
        out.append(
            f"- {case}, no hold, shipped detector: {m('rmse_outside', **a):.1f} -> {m('rmse_outside', **b):.1f} deg "
            f"with the vote, which cancels the zeroing on {100 * m('cancelled_outside', **b):.0f} % of the steps; "
            f"the share of truly faulty readings removed goes from {m('recall', **a):.2f} to {m('recall', **b):.2f}."
        )
    out.append(
        "- By the rule, the vote acts only after 5 consecutive steps with a majority flagged, so the first "
        "0.5 s of every such episode stay zeroed, and a single step at or below 50 % restarts the count "
        "(see the held-trial figure: the estimate jumps to a stop at each onset)."
    )
    return out


def _impute_findings(impute: list[dict]) -> list[str]:
    """How often μ̂ beats zeroing, counted on the paired intervals (not on the means alone)."""
    scen = _ordered(r["scenario"] for r in impute)
    diff = {
        s: (
            _by_trial(impute, "rmse", scenario=s, variant="mu") - _by_trial(impute, "rmse", scenario=s, variant="zero")
        ).interval()
        for s in scen
    }
    better = [s for s, iv in diff.items() if iv.hi < 0]
    worse = [s for s, iv in diff.items() if iv.lo > 0]
    worst = max(diff, key=lambda s: diff[s].mean)
    best = min(diff, key=lambda s: diff[s].mean)
    return [
        f"- Replacing by μ̂ lowers the RMSE in {len(better)} of {len(scen)} scenarios with the whole 95 % interval "
        f"of the paired difference below 0, raises it in {len(worse)}"
        + (f" ({', '.join(worse)})" if worse else "")
        + f", and the rest are undecided; the largest gain is {-diff[best].mean:.2f} deg ({best}), the least "
        f"favourable change {diff[worst].mean:+.2f} deg ({worst})."
    ]


def _num(value: Any) -> str:
    return "—" if value is None or not np.isfinite(value) else f"{value:.2f}"


def _save(fig, path: Path) -> Path:
    atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    return path


def _figures(cfg, vote, impute, scaling, info, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    # Meta-voting: RMSE and healthy readings zeroed, per case part and detector.
    groups = []
    for case in _ordered(r["case"] for r in vote):
        if case.startswith("hold"):
            groups += [(f"{case}\nduring", case, "hold"), (f"{case}\noutside", case, "outside")]
        else:
            groups.append((case, case, "outside"))
    fig, axes = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    x = np.arange(len(groups))
    width = 0.8 / len(VOTE_VARIANTS)
    for i, variant in enumerate(VOTE_VARIANTS):
        for ax, field, scale in ((axes[0], "rmse", 1.0), (axes[1], "healthy_zeroed", 100.0)):
            vals = [_pick(vote, f"{field}_{part}", case=case, variant=variant) for _, case, part in groups]
            m = [scale * _mean(v) for v in vals]
            e = [scale * _std(v) for v in vals]
            ax.bar(x + (i - (len(VOTE_VARIANTS) - 1) / 2) * width, m, width, yerr=e, capsize=2, label=variant)
    axes[0].set_ylabel("knee RMSE [deg]")
    axes[1].set_ylabel("healthy readings zeroed [%]")
    axes[1].set_xticks(x, [g[0] for g in groups], fontsize=8)
    axes[0].legend(fontsize=8, ncol=len(VOTE_VARIANTS))
    axes[0].set_title(f"{cfg.model}: meta-voting with the foot held, and with real faults")
    fig.tight_layout()
    paths.append(_save(fig, out / "ablation_meta_voting.png"))
    plt.close(fig)

    # Imputation: zero vs mu per scenario and sweep point.
    scen = _ordered(r["scenario"] for r in impute)
    fig, ax = plt.subplots(figsize=(12, 4))
    x = np.arange(len(scen))
    for i, (variant, label) in enumerate(
        (("zero", "zeroed (paper)"), ("mu", "replaced by mu"), ("no detection", "without detection"))
    ):
        vals = [_pick(impute, "rmse", scenario=s, variant=variant) for s in scen]
        ax.bar(x + (i - 1) * 0.27, [_mean(v) for v in vals], 0.27, yerr=[_std(v) for v in vals], capsize=2, label=label)
    ax.set_xticks(x, scen, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("knee RMSE [deg]")
    ax.set_title(f"{cfg.model}: flagged readings zeroed or replaced by the LSTM's mu")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out / "ablation_imputation.png"))
    plt.close(fig)

    # Data scaling: RMSE against the TDFNN's training seconds.
    fig, ax = plt.subplots(figsize=(7, 4))
    done = [s for s in cfg.scaling_seconds if info.get(f"{s:g}", {}).get("trained")]
    for name in ["normal", *PAPER_FAULTS]:
        vals = [_pick(scaling, "rmse", seconds=float(s), scenario=name) for s in done]
        ax.errorbar(done, [_mean(v) for v in vals], yerr=[_std(v) for v in vals], marker="o", capsize=3, label=name)
    if info.get("shipped"):
        ref = [_mean(_pick(scaling, "rmse", seconds="shipped", scenario=n)) for n in ["normal", *PAPER_FAULTS]]
        ax.axhline(_mean(ref), color="grey", ls="--", lw=1, label="shipped estimator (with loop data), mean")
    if done:  # a log axis of no point is an error (a run with --no-train and no trained points)
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(cfg.scaling_seconds), [f"{s:g}" for s in cfg.scaling_seconds])
    else:
        ax.text(0.5, 0.5, "no data-scaling point trained\n(softleg ablate without --no-train trains them)",
                ha="center", va="center", transform=ax.transAxes)  # fmt: skip
    ax.set_xlabel("proprioception training data [s]")
    ax.set_ylabel("knee RMSE [deg]")
    ax.set_title(f"{cfg.model}: TDFNN data scaling (30 % faults, with detection)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(_save(fig, out / "ablation_scaling.png"))
    plt.close(fig)
    return paths
