"""The world acting on the leg, and faults counted where they moved a reading (issue 13).

A real leg is held, pushed and loaded; a detector that takes that for a sensor fault replaces good
readings by the prediction of a free leg. This module builds the trials that test it and computes
their rows, as functions a benchmark (``benchmarks/bench_world.py``) or a report (``softleg ablate``)
can call:

- **held trials**: babbling goes on while the foot is held fixed (:meth:`testbed.plant.Leg.hold`) in
  seeded intervals; scored on the knee RMSE during the holds and the healthy readings flagged there;
- **loaded trials**: babbling goes on while the world applies a knee torque of ``load_fraction`` of
  the largest muscle's moment (:func:`max_muscle_moment`), switched on and off in seeded intervals,
  each interval flexing or extending the knee (:meth:`testbed.plant.Leg.apply_load`);
- **moved faults**: precision and recall of a detector on the readings a fault actually moved
  (:func:`moved_mask`): a Stuck reading that happens to equal its healthy value, or an Intermittent
  sample that did not drop, carries no error to detect.

Held and loaded trials are new babbling of the same leg, seeded from the trial set they belong to
(:func:`world_seeds`): the validation set's for choosing, the test set's for reporting only.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from testbed.collect import hold_mask, load_mask, record
from testbed.experiments.evaluation import SKIP_STEPS
from testbed.experiments.stats import Samples
from testbed.models import ModelSpec, load_model
from testbed.recording import Recording, RecordingError
from testbed.sensors import SensorParams, add_sensors
from testbed.splits import TrialSet

#: Offsets of the held and loaded trials' babbling seeds within a trial set's seed block
#: (``data_seed * 10_000 + offset + k``), apart from every dataset purpose (testbed.datasets).
WORLD_SEED_BASE = {"hold": 6_000, "load": 7_000}
WORLD_KINDS = tuple(WORLD_SEED_BASE)


@dataclass(frozen=True)
class WorldConfig:
    """Held or loaded trials of one leg.

    Attributes:
        model: Leg model.
        kind: ``hold`` (the foot fixed) or ``load`` (a knee torque applied).
        events_per_trial: Holds (or loads) per trial, one in each equal share of the trial.
        event_seconds: (shortest, longest) event [s], drawn uniformly.
        load_fraction: Load torque as a share of :func:`max_muscle_moment` on the knee.
        leg_seed: The physical leg (its sensors).
    """

    model: str = "original"
    kind: str = "hold"
    events_per_trial: int = 2
    event_seconds: tuple[float, float] = (8.0, 15.0)
    load_fraction: float = 0.3
    leg_seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in WORLD_KINDS:
            raise ValueError(f"unknown world trial kind {self.kind!r}; valid: {', '.join(WORLD_KINDS)}")


def max_muscle_moment(spec: ModelSpec | str, joint: str = "knee", points: int = 281) -> float:
    """The largest moment [N m] one muscle can exert on ``joint``: max over muscles of F_MAX x |moment arm|.

    The moment arm is taken at its largest over the joint's range (the other joints at the reference
    posture), on ``points`` angles.
    """
    spec = load_model(spec) if isinstance(spec, str) else spec
    j = spec.joint_names.index(joint)
    best = 0.0
    for q in np.linspace(spec.limits[j, 0], spec.limits[j, 1], points):
        posture = spec.reference_posture.copy()
        posture[j] = q
        best = max(best, float(np.max(spec.muscles.f_max * np.abs(spec.moment_arms(posture)[:, j]))))
    return best


def fitting_events(seconds: float, events_per_trial: int = 2, lengths: tuple[float, float] = (8.0, 15.0)):
    """``lengths`` of the events, shrunk in proportion when ``events_per_trial`` of them do not fit into a
    ``seconds`` trial (a quick 30 s trial holds the foot for 2.4-4.5 s instead of 8-15 s)."""
    share = (seconds - 2 * SKIP_STEPS * 0.1) / events_per_trial
    if share <= 0:
        raise ValueError(
            f"a {seconds:g} s trial is too short for world events (the first {2 * SKIP_STEPS * 0.1:g} s are warm-up)"
        )
    if lengths[1] <= share:
        return lengths
    scale = seconds / 100.0 if lengths[1] * seconds / 100.0 <= share else share / lengths[1]
    return (round(lengths[0] * scale, 1), round(lengths[1] * scale, 1))


def world_seeds(trials: TrialSet, kind: str) -> tuple[int, ...]:
    """Babbling seeds of the held (``hold``) or loaded (``load``) trials that go with ``trials``."""
    if kind not in WORLD_SEED_BASE:
        raise ValueError(f"unknown world trial kind {kind!r}; valid: {', '.join(WORLD_KINDS)}")
    return tuple(trials.data_seed * 10_000 + WORLD_SEED_BASE[kind] + k for k in range(trials.trials))


def draw_events(
    seconds: float, n: int, lengths: tuple[float, float], rng: np.random.Generator
) -> list[tuple[float, float]]:
    """``n`` non-overlapping intervals, one in each equal share of the trial after twice the warm-up,
    with lengths uniform in ``lengths`` (rounded to whole samples)."""
    lead = 2 * SKIP_STEPS * 0.1  # the LSTM has settled before the first event
    share = (seconds - lead) / n
    lo, hi = lengths
    if not 0 < lo <= hi <= share:
        raise ValueError(f"{n} events of {lo:g}-{hi:g} s do not fit into a {seconds:g} s trial")
    out = []
    for i in range(n):
        length = round(float(rng.uniform(lo, hi)), 1)
        start = round(lead + i * share + float(rng.uniform(0.0, share - length)), 1)
        out.append((start, round(start + length, 1)))
    return out


def world_events(cfg: WorldConfig, seconds: float, seed: int) -> dict[str, list]:
    """The ``record`` keywords (``holds`` or ``loads``) of the trial babbled with ``seed``.

    Loads alternate in sign from a random first one, so each trial flexes and extends the knee.
    """
    rng = np.random.default_rng([int(seed), 0x574C44])  # "WLD": apart from the babbling streams
    spans = draw_events(seconds, cfg.events_per_trial, cfg.event_seconds, rng)
    if cfg.kind == "hold":
        return {"holds": spans}
    torque = cfg.load_fraction * max_muscle_moment(cfg.model)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return {"loads": [(a, b, round(sign * (-1) ** i * torque, 3)) for i, (a, b) in enumerate(spans)]}


def world_trials(
    cfg: WorldConfig, trials: TrialSet, cache: str | os.PathLike, *, progress: bool = True
) -> list[Recording]:
    """The held or loaded trials of ``trials`` (same count and length, their own seeds), cached.

    A cached file with other seeds or events is simulated again.
    """
    cache = Path(cache)
    out = []
    seeds = world_seeds(trials, cfg.kind)
    for k, seed in enumerate(tqdm(seeds, desc=f"{cfg.kind} trials", unit="trial", disable=not progress, leave=False)):
        events = world_events(cfg, trials.seconds, seed)
        tag = f"{cfg.load_fraction:g}" if cfg.kind == "load" else ""
        path = cache / f"{cfg.model}_leg{cfg.leg_seed}_{cfg.kind}{tag}_{k}_seed{seed}_{trials.seconds:g}s.npz"
        want = {key: [list(e) for e in v] for key, v in events.items()}
        rec = _load(path)
        if rec is None or rec.meta.get("seed") != seed or any(rec.meta.get(key) != v for key, v in want.items()):
            rec = add_sensors(record(cfg.model, trials.seconds, seed, **events), cfg.leg_seed, noise_seed=seed)
            rec.save(path)
        out.append(rec)
    return out


def _load(path: Path) -> Recording | None:
    if not path.is_file():
        return None
    try:
        return Recording.load(path)
    except RecordingError:
        return None


def event_mask(recording: Recording) -> np.ndarray:
    """(T,) bool: the samples held (:func:`hold_mask`) or loaded (:func:`load_mask`)."""
    return hold_mask(recording) | load_mask(recording)


# ------------------------------------------------------------------------------------ moved faults
def moved_mask(healthy: Recording, faulty: Recording, n_noise: float = 3.0) -> np.ndarray:
    """(T, S) bool: the readings a fault moved by more than ``n_noise`` times the sensor noise.

    The noise is the sensors' own (``SensorParams.noise``, 0.4 % of the resistance), so a reading
    counts as moved when ``|faulty - healthy| > n_noise * 0.004 * healthy``: beyond what the sensor's
    noise alone could have done. Only readings under a fault (``faulty.fault_mask``) can be moved.
    """
    noise = SensorParams().noise
    y0, y1 = np.asarray(healthy.readings), np.asarray(faulty.readings)
    with np.errstate(invalid="ignore"):
        moved = ~(np.abs(y1 - y0) <= n_noise * noise * np.abs(y0))  # NaN and inf readings moved
    return moved & np.asarray(faulty.fault_mask, bool)


def moved_metrics(flagged: np.ndarray, fault_mask: np.ndarray, moved: np.ndarray, skip: int = SKIP_STEPS) -> dict:
    """Precision and recall of ``flagged`` counted on the readings a fault moved.

    Precision: of the flagged readings, the share of those under a fault (a flagged reading of a
    faulty sensor that the fault happened not to move is no false alarm: the sensor is broken).
    Recall: of the moved readings, the share flagged. The first ``skip`` steps are left out.
    """
    f, m, mv = (np.asarray(a, bool)[skip:] for a in (flagged, fault_mask, moved))
    flagged_n, moved_n = int(f.sum()), int(mv.sum())
    return {
        "precision": float((f & m).sum() / flagged_n) if flagged_n else float("nan"),
        "recall": float((f & mv).sum() / moved_n) if moved_n else float("nan"),
        "moved_share": float(moved_n / m.sum()) if m.sum() else float("nan"),
        "false_alarm_rate": float((f & ~m).sum() / (~m).sum()) if (~m).sum() else float("nan"),
    }


def masked_rmse_deg(angles: np.ndarray, truth: np.ndarray, mask: np.ndarray, joint: int = -1) -> float:
    """Knee (``joint``) RMSE [deg] over the samples where ``mask`` holds (NaN if none)."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return float("nan")
    err = np.asarray(angles)[mask, joint] - np.asarray(truth)[mask, joint]
    return float(np.degrees(np.sqrt(np.mean(err**2))))


# ------------------------------------------------------------------------------------------ study
#: Detection options of the default preset before issue 13 (the LSTM's per-sensor test after each
#: muscle's consensus common mode, flagged readings replaced by the LSTM's mu): "today's" detector.
BEFORE_ISSUE_13 = {
    "peer_width": 0.0,
    "posture_prior": 0.0,
    "backoff_gate": 0.0,
    "cusum_limit": 0.0,
    "cusum_alarm": 0.0,
    "range_margin": 0.0,
    "consensus_gate": 1000.0,
    "common_mode": "consensus",
    "consensus_prior": 4.0,
    "replace": "mu",
    "offset_window": 0,  # nor keeps offset sensors (keep_offsets came later in issue 13)
}


#: The paper's rule on a trained estimator: each reading against the LSTM alone (no common mode, no
#: peer test, each step judged alone); ``replace`` is left as configured.
PAPER_RULE = {"consensus_gate": 0.0, "peer_width": 0.0, "cusum_limit": 0.0, "backoff_gate": 0.0}


def study_variants(estimator: Any) -> dict[str, Any]:
    """The estimators a world study compares: as configured, without detection, and the detector before issue 13."""
    return {
        "detection": estimator,
        "without": estimator.with_options(fault_detection=False),
        "before": estimator.with_options(**BEFORE_ISSUE_13),
    }


def scenario_rows(
    variants: dict[str, Any],
    trials: Sequence[Recording],
    scenarios: Sequence[Any],
    fault_seed: int,
    *,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every (variant, scenario, trial): RMSE per joint (and per Consecutive state) and detection counted
    on the readings the fault moved (:func:`moved_metrics`, on what the detector removed).

    The LSTM runs once per trial (its prediction depends on the inputs alone), shared by every variant
    and scenario; the faults of trial ``k`` come from ``trial_fault_seed(fault_seed, k)`` in every scenario.
    """
    from testbed.experiments.evaluation import rmse_deg, trial_fault_seed
    from testbed.faults import apply_faults

    first = next(iter(variants.values()))
    rows = []
    bar = tqdm(total=len(trials) * len(scenarios), desc="scenarios", unit="run", disable=not progress, leave=False)
    for k, trial in enumerate(trials):
        healthy = first.healthy_prediction(trial.u)
        for scenario in scenarios:
            faulty = apply_faults(trial, scenario.schedule, seed=trial_fault_seed(fault_seed, k))
            moved = moved_mask(trial, faulty)
            for name, est in variants.items():
                r = est.estimate(faulty.u, faulty.readings, healthy=healthy)
                row = {"variant": name, "scenario": scenario.name, "kind": scenario.kind, "trial": k}
                row["rmse"] = rmse_deg(r.angles, trial.angles).tolist()
                row |= moved_metrics(r.zeroed, faulty.fault_mask, moved)
                row["segments"] = _segments(scenario, trial, r.angles)
                rows.append(row)
            bar.update()
    bar.close()
    return rows


def _segments(scenario: Any, trial: Recording, angles: np.ndarray) -> dict[str, list[float]]:
    """A Consecutive run's RMSE per joint in each 20 s state (the paper's Table 2 Consecutive column)."""
    if scenario.kind != "consecutive":
        return {}
    from testbed.experiments.evaluation import rmse_deg

    out = {}
    for event, (start, stop) in zip(scenario.schedule.events, scenario.schedule.windows(), strict=True):
        lo = max(SKIP_STEPS, int(round(start / trial.dt)))
        hi = trial.n_steps if not np.isfinite(stop) else min(trial.n_steps, int(round(stop / trial.dt)))
        if hi > lo:
            name = "normal" if event.fault is None else event.fault.name
            out[name] = rmse_deg(angles[lo:hi], trial.angles[lo:hi], skip=0).tolist()
    return out


def world_rows(
    variants: dict[str, Any], trials: Sequence[Recording], case: str, *, progress: bool = True
) -> list[dict[str, Any]]:
    """Knee RMSE and healthy readings flagged or removed during and outside the world's events.

    Args:
        variants: Name -> estimator.
        trials: Held or loaded trials (healthy sensors).
        case: Written into every row (``hold``, ``load``).
        progress: Show a progress bar.

    Returns:
        One row per (variant, trial).
    """
    first = next(iter(variants.values()))
    rows = []
    for k, trial in enumerate(tqdm(trials, desc=case, unit="trial", disable=not progress, leave=False)):
        healthy = first.healthy_prediction(trial.u)
        counted = np.arange(trial.n_steps) >= SKIP_STEPS
        during, outside = event_mask(trial) & counted, ~event_mask(trial) & counted
        for name, est in variants.items():
            r = est.estimate(trial.u, trial.readings, healthy=healthy)
            flagged, removed = np.asarray(r.flagged, float).mean(axis=1), np.asarray(r.zeroed, float).mean(axis=1)
            rows.append(
                {
                    "case": case,
                    "variant": name,
                    "trial": k,
                    "rmse": masked_rmse_deg(r.angles, trial.angles, counted),
                    "rmse_during": masked_rmse_deg(r.angles, trial.angles, during),
                    "rmse_outside": masked_rmse_deg(r.angles, trial.angles, outside),
                    "flagged_during": float(flagged[during].mean()) if during.any() else float("nan"),
                    "removed_during": float(removed[during].mean()) if during.any() else float("nan"),
                    "removed_outside": float(removed[outside].mean()) if outside.any() else float("nan"),
                }
            )
    return rows


def world_samples(rows: Sequence[dict], case: str, variant: str, field: str) -> Samples:
    """Per-trial values of ``field`` (e.g. ``rmse_during``) of one case and detector, for intervals and goals.

    Raises:
        KeyError: If no row has that case and variant (a goal on it is then "not measured").
    """
    vals = {r["trial"]: r[field] for r in rows if r["case"] == case and r["variant"] == variant}
    if not vals:
        raise KeyError(f"{case} trials with {variant}")
    return Samples(vals, f"{case}/{variant}/{field}")


def code_digest() -> str:
    """Digest of the code a world row depends on: the task code (:func:`evaluation.code_digest`) and this module."""
    import hashlib

    from testbed.experiments.evaluation import code_digest as task_digest

    # hashlib, not hash(): bytes' hash() is salted per process, so a cache would never hit.
    return task_digest() + "-" + hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def mean_of(rows: Sequence[dict], field: str, joint: int | None = None, **match: Any) -> float:
    """Mean of ``field`` (element ``joint`` of a per-joint list) over the rows matching ``match`` (NaN if none)."""
    vals = []
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()):
            v = r[field]
            vals.append(v[joint] if joint is not None else v)
    vals = np.asarray(vals, dtype=float)
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if vals.size else float("nan")


def world_report_lines(rows: Sequence[dict], model: str) -> list[str]:
    """Markdown rows for the held and loaded trials (the `softleg ablate` report's world section)."""
    lines = [
        "| case | detector | knee RMSE during | outside | whole trial | healthy flagged during | removed during |",
        "|---|---|---|---|---|---|---|",
    ]
    for case in dict.fromkeys(r["case"] for r in rows):
        for variant in dict.fromkeys(r["variant"] for r in rows):
            m = {"case": case, "variant": variant}
            cells = [f"{mean_of(rows, f, **m):.2f}" for f in ("rmse_during", "rmse_outside", "rmse")]
            cells += [f"{100 * mean_of(rows, f, **m):.1f} %" for f in ("flagged_during", "removed_during")]
            lines.append(f"| {case} | {variant} | " + " | ".join(cells) + " |")
    return lines
