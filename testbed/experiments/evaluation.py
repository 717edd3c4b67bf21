"""Open-loop evaluation of an estimator on faulty recordings: RMSE and fault-detection metrics.

The paper's protocol (3.1-3.3): 5 trials x 100 s of babbling on the same leg; each scenario applies a
fault schedule to a trial's healthy readings; the knee (and hip) RMSE ignores the first 50 steps;
results are mean +- std over trials (the sample std), with and without fault detection. Which trials:
the named sets of :mod:`testbed.splits` (reports score the test sets, choices the validation sets);
:class:`TrialTable` gives a set's per-trial values for intervals and goals
(:mod:`testbed.experiments.stats`).

Beyond the paper, every evaluation also scores the detector against the true fault mask: precision,
recall and F1 of zeroed versus truly faulty readings, the false-alarm rate on healthy readings, and the
detection delay (from a sensor's fault onset to its first zeroing).

The grid (scenarios x trials x with/without detection) is a list of :class:`EvalTask`; each is
self-contained and seeded by its own fields, so :func:`run_task` gives the same numbers in this
process, in a pool worker or on a Ray node (see ``testbed.experiments.executors``).
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.artifacts import SHIPPED_PREFIX, artifact_path  # noqa: F401 - SHIPPED_PREFIX re-exported
from testbed.datasets import DatasetConfig, simulate_run
from testbed.experiments.stats import Samples, mean_std
from testbed.faults import FaultSchedule, apply_faults
from testbed.recording import Recording, RecordingError

SKIP_STEPS = 50  # the paper ignores the first 50 steps (the LSTM's warm-up)
PAPER_FAULTS = ("lost", "stretch", "offset", "deviation")
#: Faults of testbed.faults beyond the paper's four, evaluated the same way (Separate, 30 %).
EXTRA_FAULTS = ("drift", "stuck", "intermittent", "gain_loss", "noise_burst")


@dataclass(frozen=True)
class Scenario:
    """A named fault schedule (Separate ``offset`` at 30 %, Consecutive, a sweep point...)."""

    name: str
    schedule: FaultSchedule
    kind: str = "separate"  # separate, consecutive, sweep

    def spec(self) -> dict[str, Any]:
        """A JSON-able description (name, kind and every event with its fault's parameters)."""
        return {"name": self.name, "kind": self.kind, "events": [e.to_dict() for e in self.schedule.events]}


def paper_scenarios(fraction: float = 0.3, faults: tuple[str, ...] = PAPER_FAULTS) -> list[Scenario]:
    """Normal plus each fault on ``fraction`` of the sensors (Separate), and the Consecutive run."""
    out = [Scenario("normal", FaultSchedule.normal())]
    out += [Scenario(f, FaultSchedule.separate(f, fraction)) for f in faults]
    out.append(Scenario("consecutive", FaultSchedule.consecutive(fraction=fraction), kind="consecutive"))
    return out


def extra_scenarios(fraction: float = 0.3, faults: tuple[str, ...] = EXTRA_FAULTS) -> list[Scenario]:
    """Each fault beyond the paper's on ``fraction`` of the sensors, with its default parameters (Separate)."""
    return [Scenario(f, FaultSchedule.separate(f, fraction)) for f in faults]


def sweep_scenarios(fault: str = "offset", fractions: tuple[float, ...] | None = None) -> list[Scenario]:
    """The paper's sweep: ``fault`` on 0 %, 10 %, ..., 90 % of the sensors."""
    fractions = tuple(i / 10 for i in range(10)) if fractions is None else fractions
    return [Scenario(f"{fault}_{round(100 * f)}", FaultSchedule.separate(fault, f), "sweep") for f in fractions]


@dataclass
class TrialResult:
    """One estimator run on one faulty trial."""

    scenario: str
    trial: int
    fault_detection: bool
    rmse_deg: np.ndarray  # (J,)
    detection: dict[str, float]
    segment_rmse_deg: dict[str, np.ndarray] = field(default_factory=dict)  # Consecutive: per 20 s state
    model: str = ""
    trial_set: str = ""  # the testbed.splits trial set the trial belongs to

    def to_dict(self) -> dict[str, Any]:
        """JSON-able (floats survive a JSON round trip exactly)."""
        return {
            "model": self.model,
            "trial_set": self.trial_set,
            "scenario": self.scenario,
            "trial": self.trial,
            "fault_detection": self.fault_detection,
            "rmse_deg": self.rmse_deg.tolist(),
            "detection": self.detection,
            "segments": {k: v.tolist() for k, v in self.segment_rmse_deg.items()},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialResult:
        return cls(
            d["scenario"],
            int(d["trial"]),
            bool(d["fault_detection"]),
            np.asarray(d["rmse_deg"], dtype=float),
            dict(d["detection"]),
            {k: np.asarray(v, dtype=float) for k, v in d["segments"].items()},
            d.get("model", ""),
            d.get("trial_set", ""),
        )


def rmse_deg(estimate: np.ndarray, truth: np.ndarray, skip: int = SKIP_STEPS) -> np.ndarray:
    """Per-joint RMSE in degrees, ignoring the first ``skip`` steps."""
    err = np.asarray(estimate)[skip:] - np.asarray(truth)[skip:]
    return np.degrees(np.sqrt(np.mean(err**2, axis=0)))


def detection_metrics(zeroed: np.ndarray, faulty: np.ndarray, skip: int = SKIP_STEPS, dt: float = 0.1) -> dict:
    """Precision, recall, F1, false-alarm rate and mean detection delay of a zeroing mask.

    Args:
        zeroed: (T, S) what the detector removed.
        faulty: (T, S) the truth.
        skip: Leading steps ignored (the LSTM's warm-up).
        dt: Sample interval, for the delay in seconds.
    """
    z, f = np.asarray(zeroed, bool)[skip:], np.asarray(faulty, bool)[skip:]
    tp, fp, fn = int((z & f).sum()), int((z & ~f).sum()), int((~z & f).sum())
    healthy = int((~f).sum())
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * precision * recall / (precision + recall) if tp else (float("nan") if tp + fn == 0 else 0.0)
    # Delay: for every fault onset, time to the sensor's first zeroing. A fault already active at the
    # first scored step (a Separate run's faults start at t = 0, inside the LSTM's warm-up) counts from
    # that step: the detector is not judged before it, but how long it then takes still matters (Drift).
    full_f, full_z = np.asarray(faulty, bool), np.asarray(zeroed, bool)
    delays = []
    starts = full_f.copy()
    starts[1:] &= ~full_f[:-1]
    onsets = [(max(int(t0), skip), int(s)) for t0, s in np.argwhere(starts)]
    onsets = [(t0, s) for t0, s in onsets if t0 < len(full_f) and full_f[t0, s]]
    for t0, s in dict.fromkeys(onsets):
        end = t0
        while end < len(full_f) and full_f[end, s]:
            end += 1
        hit = np.nonzero(full_z[t0:end, s])[0]
        if hit.size:
            delays.append(hit[0] * dt)
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "false_alarm_rate": fp / healthy if healthy else float("nan"),
        "detection_delay_s": float(np.mean(delays)) if delays else float("nan"),
        "undetected_onsets": len(dict.fromkeys(onsets)) - len(delays),
    }


def evaluate(
    estimator: Any,
    trials: list[Recording],
    scenarios: list[Scenario],
    *,
    fault_seed: int = 0,
    both: bool = True,
) -> list[TrialResult]:
    """Run ``estimator`` on every (scenario, trial), with and (if ``both``) without fault detection.

    The faults of trial k in every scenario are drawn from ``(fault_seed, k)``, so "with" and "without"
    see the same faulty readings.
    """
    variants = [(True, estimator)]
    if both:
        variants.append((False, estimator.with_options(fault_detection=False)))
    out = []
    for scenario in scenarios:
        for k, trial in enumerate(trials):
            faulty = apply_faults(trial, scenario.schedule, seed=trial_fault_seed(fault_seed, k))
            for fd, est in variants:
                out.append(score(est, trial, faulty, scenario, k, fd))
    return out


def trial_fault_seed(fault_seed: int, trial: int) -> int:
    """The seed of trial ``trial``'s fault draws: the same in every scenario, with and without detection."""
    return fault_seed * 1000 + trial


def score(
    estimator: Any,
    trial: Recording,
    faulty: Recording,
    scenario: Scenario,
    k: int,
    fd: bool,
    model: str = "",
    trial_set: str = "",
) -> TrialResult:
    """Run ``estimator`` on ``faulty`` (trial ``k`` under ``scenario``) and score it against ``trial``."""
    result = estimator.estimate(faulty.u, faulty.readings)
    angles = np.asarray(result.angles)
    seg = {}
    if scenario.kind == "consecutive":
        for ev, (start, stop) in zip(scenario.schedule.events, scenario.schedule.windows(), strict=True):
            lo = max(SKIP_STEPS, int(round(start / trial.dt)))
            hi = trial.n_steps if not np.isfinite(stop) else min(trial.n_steps, int(round(stop / trial.dt)))
            if hi > lo:  # a state that starts after the end of a short trial has no error
                name = "normal" if ev.fault is None else ev.fault.name
                seg[name] = rmse_deg(angles[lo:hi], trial.angles[lo:hi], skip=0)
    return TrialResult(
        scenario.name,
        k,
        fd,
        rmse_deg(angles, trial.angles),
        detection_metrics(result.zeroed, faulty.fault_mask, dt=trial.dt),
        seg,
        model,
        trial_set,
    )


# ------------------------------------------------------------------------------- the grid's tasks
CACHE_VERSION = 2  # bump when a change here alters the numbers, so cached task results are not reused


@dataclass(frozen=True)
class EvalTask:
    """One cell of the evaluation grid: one estimator on one faulty trial, with or without detection.

    Everything the result depends on is a field, so the task runs the same anywhere; the estimator and
    the trial travel as references and are loaded once per worker.

    Attributes:
        model: Leg model.
        estimator: Artifact path, or ``shipped:<model>`` for the artifact inside the installed package
            (resolved on the worker, so a Ray node with softleg installed elsewhere finds it).
        dataset: The evaluation trials' dataset configuration.
        trial: Index of the evaluation trial.
        trial_path: Where the trial is cached; a worker that cannot read it simulates it again from
            ``dataset`` (the same seeds give the same recording).
        scenario: The fault schedule.
        fault_detection: With (True) or without the detector.
        fault_seed: Base seed of the fault draws (see :func:`trial_fault_seed`).
        trial_set: Name of the :mod:`testbed.splits` set the trial belongs to (a label carried into the
            result; the cache key holds the trial's content instead).
    """

    model: str
    estimator: str
    dataset: DatasetConfig
    trial: int
    trial_path: str
    scenario: Scenario
    fault_detection: bool
    fault_seed: int = 0
    trial_set: str = ""

    def spec(self, estimator_digest: str, trial_digest: str) -> dict[str, Any]:
        """What the result depends on, for the cache key: file contents by digest, not by path."""
        return {
            "version": CACHE_VERSION,
            "code": code_digest(),
            "model": self.model,
            "estimator": estimator_digest,
            "trial": self.trial,
            "trial_data": trial_digest,
            "scenario": self.scenario.spec(),
            "fault_detection": self.fault_detection,
            "fault_seed": self.fault_seed,
            "trial_set": self.trial_set,
        }


@functools.cache
def code_digest() -> str:
    """Digest of the source a task result depends on (the estimator library, faults, sensors, scoring).

    Part of every cache key, so a changed detector or fault never reuses results computed before.
    """
    import hashlib

    import estimators
    import testbed

    files = sorted(Path(estimators.__file__).parent.glob("*.py"))
    top = Path(testbed.__file__).parent
    files += [top / "faults.py", top / "sensors.py", top / "recording.py", Path(__file__)]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def resolve_estimator_path(ref: str) -> Path:
    """The artifact path of an :class:`EvalTask` estimator reference (:func:`testbed.artifacts.artifact_path`)."""
    return artifact_path(ref, None, check=False)


_WORKER_ESTIMATORS: dict[tuple[str, str, bool], Any] = {}
_WORKER_TRIALS: dict[str, Recording] = {}


def _worker_estimator(ref: str, model: str, fault_detection: bool) -> Any:
    key = (ref, model, fault_detection)
    if key not in _WORKER_ESTIMATORS:
        if (ref, model, True) not in _WORKER_ESTIMATORS:
            from testbed.experiments.training import load_estimator

            _WORKER_ESTIMATORS[(ref, model, True)] = load_estimator(resolve_estimator_path(ref), model)
        base = _WORKER_ESTIMATORS[(ref, model, True)]
        _WORKER_ESTIMATORS[key] = base if fault_detection else base.with_options(fault_detection=False)
    return _WORKER_ESTIMATORS[key]


def _worker_trial(task: EvalTask) -> Recording:
    if task.trial_path not in _WORKER_TRIALS:
        try:
            rec = Recording.load(task.trial_path)
        except (OSError, RecordingError):
            runs = [r for r in task.dataset.runs() if r.purpose == "evaluation"]
            rec = simulate_run(task.dataset, runs[task.trial])
        if len(_WORKER_TRIALS) >= 16:  # a worker sees a few trials; keep memory bounded
            _WORKER_TRIALS.pop(next(iter(_WORKER_TRIALS)))
        _WORKER_TRIALS[task.trial_path] = rec
    return _WORKER_TRIALS[task.trial_path]


def run_task(task: EvalTask) -> dict[str, Any]:
    """Run one :class:`EvalTask`; the result as :meth:`TrialResult.to_dict`.

    Torch runs on one thread here whatever the process: one thread per task is what a pool of
    single-CPU workers gets, and the same thread count gives the same floating-point sums in every
    backend.
    """
    with one_torch_thread():
        trial = _worker_trial(task)
        faulty = apply_faults(trial, task.scenario.schedule, seed=trial_fault_seed(task.fault_seed, task.trial))
        est = _worker_estimator(task.estimator, task.model, task.fault_detection)
        result = score(est, trial, faulty, task.scenario, task.trial, task.fault_detection, task.model, task.trial_set)
        return result.to_dict()


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch thread, then give the caller its thread count back.

    Small nets gain nothing from a second thread (on shared cores they lose), and the same thread count
    gives the same floating-point sums on every machine and backend.
    """
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def grid_tasks(
    model: str,
    estimator: str,
    dataset: DatasetConfig,
    trial_paths: list[str | os.PathLike],
    scenarios: list[Scenario],
    *,
    fault_seed: int = 0,
    trial_set: str = "",
) -> list[EvalTask]:
    """Every (scenario, trial, with/without detection) of one model, in report order."""
    return [
        EvalTask(model, estimator, dataset, k, str(path), scenario, fd, fault_seed, trial_set)
        for scenario in scenarios
        for k, path in enumerate(trial_paths)
        for fd in (True, False)
    ]


def run_grid(
    tasks: list[EvalTask],
    executor: Any = None,
    cache_dir: str | os.PathLike | list[str | os.PathLike | None] | None = None,
    *,
    progress: bool = True,
    desc: str = "evaluate",
) -> tuple[list[TrialResult], int]:
    """Run the tasks on ``executor`` (default: in this process), caching each result under ``cache_dir``.

    Args:
        tasks: The grid.
        executor: A ``testbed.experiments.executors.Executor``.
        cache_dir: Folder of the cached results (a file per task, named by a digest of everything the
            result depends on: estimator and trial contents, scenario, seeds), or one folder per task.
        progress: Show a progress bar.
        desc: Its label.

    Returns:
        The results in task order, and how many tasks ran (the others came from the cache).
    """
    from testbed.experiments.executors import SerialExecutor, file_digest, run_cached, task_key

    dirs = cache_dir if isinstance(cache_dir, list) else [cache_dir] * len(tasks)
    if len(dirs) != len(tasks):
        raise ValueError(f"{len(dirs)} cache folders for {len(tasks)} tasks")
    digests: dict[str, str] = {}

    def digest(path: str | os.PathLike) -> str:
        key = str(path)
        if key not in digests:
            digests[key] = file_digest(path)
        return digests[key]

    paths = [
        None
        if d is None
        else Path(d) / f"{task_key(t.spec(digest(resolve_estimator_path(t.estimator)), digest(t.trial_path)))}.json"
        for t, d in zip(tasks, dirs, strict=True)
    ]
    rows, ran = run_cached(
        run_task, tasks, executor if executor is not None else SerialExecutor(), paths, desc=desc, progress=progress
    )
    return [TrialResult.from_dict(r) for r in rows], ran


def summarize(results: list[TrialResult], joint: int = -1) -> dict[tuple[str, bool], tuple[float, float]]:
    """(scenario, fault_detection) -> (mean, sample std) of the RMSE of ``joint`` over trials (degrees)."""
    table: dict[tuple[str, bool], list[float]] = {}
    for r in results:
        table.setdefault((r.scenario, r.fault_detection), []).append(float(r.rmse_deg[joint]))
    return {k: mean_std(v) for k, v in table.items()}


DETECTION_METRICS = ("precision", "recall", "f1", "false_alarm_rate", "detection_delay_s")


class TrialTable:
    """One trial set's results as per-trial :class:`~testbed.experiments.stats.Samples`.

    ``table(scenario, fd, metric, joint)`` gives the values of every trial, keyed by trial index, so
    two rows of the same trials compare paired (``table("offset", False) - table("normal", False)``).
    Metrics: ``rmse`` (of ``joint``: a name or index, default the last joint, the knee), ``seg:<state>``
    (the RMSE in one 20 s state of the Consecutive run) and the detector's :data:`DETECTION_METRICS`
    (with fault detection only).

    Raises:
        KeyError: For a scenario, metric or joint the results lack (a goal reads "not measured").
    """

    def __init__(self, results: list[TrialResult], joints: tuple[str, ...] = ("knee",), name: str = "") -> None:
        self.joints = tuple(joints)
        self.name = name or (results[0].trial_set if results else "")
        self._rows: dict[tuple[str, bool], dict[int, TrialResult]] = {}
        for r in results:
            self._rows.setdefault((r.scenario, r.fault_detection), {})[r.trial] = r

    def __call__(self, scenario: str, fd: bool = True, metric: str = "rmse", joint: str | int = -1) -> Samples:
        rows = self._rows.get((scenario, fd))
        if rows is None:
            raise KeyError(f"scenario {scenario} {'with' if fd else 'without'} fault detection")
        j = joint if isinstance(joint, int) else self._joint(joint)
        label = f"{scenario} {'fd' if fd else 'nofd'}"
        if metric == "rmse":
            return Samples({k: r.rmse_deg[j] for k, r in rows.items()}, label)
        if metric.startswith("seg:"):
            state = metric[4:]
            if not any(state in r.segment_rmse_deg for r in rows.values()):
                raise KeyError(f"Consecutive state {state}")
            missing = np.full(len(self.joints), np.nan)  # a state past the end of a short trial
            values = {k: np.asarray(r.segment_rmse_deg.get(state, missing))[j] for k, r in rows.items()}
            return Samples(values, f"{label} {state}")
        if metric in DETECTION_METRICS:
            return Samples({k: r.detection[metric] for k, r in rows.items()}, f"{label} {metric}")
        raise KeyError(f"metric {metric}")

    def _joint(self, name: str) -> int:
        if name not in self.joints:
            raise KeyError(f"joint {name}")
        return self.joints.index(name)

    def has(self, scenario: str, fd: bool = True) -> bool:
        return (scenario, fd) in self._rows

    @property
    def trials(self) -> int:
        return max((len(v) for v in self._rows.values()), default=0)
