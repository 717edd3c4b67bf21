"""The paper's datasets (2.3, 3.1): proprioception, fault-detection and evaluation recordings.

One physical leg (``leg_seed``: the same sensors everywhere) is babbled in independent runs, each
seeded on its own, so that runs can be simulated in parallel and cached one file per run:

- **proprioception**: 400 s for the TDFNN (its mask augmentation is applied on the fly in training:
  :func:`estimators.paper_mask_bank`, with the model's ``augmentation_sets``);
- **lstm**: 1,600 s for the stochastic LSTM, as four 400 s runs;
- **evaluation**: 5 trials x 100 s with new seeds on the same leg.

Every run is split 3:1 into training and validation by time (:func:`split`). A run already on disk
is loaded instead of simulated, so an interrupted build resumes where it stopped; files are written
atomically, so a killed build never leaves a truncated one.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from testbed.babbling import BabblingParams
from testbed.cache import MISSING, RecordingStore, load, save
from testbed.collect import record
from testbed.models import check_model_name
from testbed.plant import SAMPLE_DT
from testbed.recording import Recording
from testbed.sensors import add_sensors

# Seed offsets of the three purposes: every run of a dataset gets its own babbling seed, and no two
# purposes ever share one.
_PURPOSE_BASE = {
    "proprioception": 1_000,
    "lstm": 2_000,
    "evaluation": 3_000,
    "proprioception_fast": 4_000,
    "lstm_fast": 5_000,
}

# Faster babbling for the closed-loop estimator (not in the paper): ramps and holds of 0.1-1 s move the
# leg at 0.3-1 Hz, close to the sensors' 0.57 Hz resonance, which a controller in the loop excites and
# the paper's slow babbling never shows the networks.
FAST_BABBLING = BabblingParams(ramp=(0.1, 0.8), hold=(0.1, 1.0))


@dataclass(frozen=True)
class DatasetConfig:
    """Sizes and seeds of the paper's datasets (SPEC §3, §5).

    Attributes:
        model: Model name.
        leg_seed: The physical leg: fixes its sensors' individual parameters.
        seed: Base seed of the babbling runs (run k of a purpose uses ``seed * 10_000 + base + k``).
        proprioception_seconds: Duration of the TDFNN set.
        lstm_seconds: Duration of the LSTM set.
        run_seconds: Length of each babbling run the sets are built from.
        eval_trials: Evaluation trials.
        eval_seconds: Duration of each evaluation trial.
        train_fraction: Share of each run used for training (the rest validates): 3:1.
        fast_proprioception_seconds: Extra fast-babbling runs for the TDFNN (0 in the paper).
        fast_lstm_seconds: Extra fast-babbling runs for the LSTM (0 in the paper).
    """

    model: str = "original"
    leg_seed: int = 0
    seed: int = 0
    proprioception_seconds: float = 400.0
    lstm_seconds: float = 1600.0
    run_seconds: float = 400.0
    eval_trials: int = 5
    eval_seconds: float = 100.0
    train_fraction: float = 0.75
    fast_proprioception_seconds: float = 0.0
    fast_lstm_seconds: float = 0.0

    def __post_init__(self) -> None:
        check_model_name(self.model)
        if not 0.0 < self.train_fraction < 1.0:
            raise ValueError(f"train_fraction must lie in (0, 1), got {self.train_fraction}")
        for name in ("proprioception_seconds", "lstm_seconds", "run_seconds", "eval_seconds"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.eval_trials < 1:
            raise ValueError(f"eval_trials must be at least 1, got {self.eval_trials}")

    def runs(self) -> list[Run]:
        """Every babbling run the datasets need, in a fixed order."""
        out = []
        for purpose, total in (
            ("proprioception", self.proprioception_seconds),
            ("lstm", self.lstm_seconds),
            ("proprioception_fast", self.fast_proprioception_seconds),
            ("lstm_fast", self.fast_lstm_seconds),
        ):
            remaining, k = total, 0
            while remaining > 1e-9:
                seconds = min(self.run_seconds, remaining)
                out.append(Run(purpose, k, self._seed(purpose, k), seconds))
                remaining -= seconds
                k += 1
        out += [Run("evaluation", k, self._seed("evaluation", k), self.eval_seconds) for k in range(self.eval_trials)]
        return out

    def _seed(self, purpose: str, k: int) -> int:
        return self.seed * 10_000 + _PURPOSE_BASE[purpose] + k


@dataclass(frozen=True)
class Run:
    """One babbling run: its purpose, index within the purpose, babbling seed and duration."""

    purpose: str
    index: int
    seed: int
    seconds: float

    def filename(self, config: DatasetConfig) -> str:
        return f"{config.model}_leg{config.leg_seed}_{self.purpose}{self.index}_seed{self.seed}_{self.seconds:g}s.npz"


@dataclass
class Datasets:
    """The built datasets: lists of recordings (with sensors) per purpose."""

    config: DatasetConfig
    proprioception: list[Recording] = field(default_factory=list)
    lstm: list[Recording] = field(default_factory=list)
    evaluation: list[Recording] = field(default_factory=list)
    proprioception_fast: list[Recording] = field(default_factory=list)
    lstm_fast: list[Recording] = field(default_factory=list)

    def train_val(self, purpose: str, with_fast: bool = False) -> tuple[list[Recording], list[Recording]]:
        """The 3:1 time split of every run of ``purpose`` (``proprioception`` or ``lstm``), plus its fast
        babbling runs if ``with_fast``."""
        runs = getattr(self, purpose) + (getattr(self, f"{purpose}_fast") if with_fast else [])
        pairs = [split(r, self.config.train_fraction) for r in runs]
        return [a for a, _ in pairs], [b for _, b in pairs]


def split(recording: Recording, train_fraction: float = 0.75) -> tuple[Recording, Recording]:
    """Split a recording by time: the first ``train_fraction`` trains, the rest validates."""
    cut = int(round(recording.n_steps * train_fraction))
    if not 0 < cut < recording.n_steps:
        raise ValueError(f"cannot split {recording.n_steps} samples at {train_fraction}")
    return recording.slice(0, cut), recording.slice(cut, recording.n_steps)


def simulate_run(config: DatasetConfig, run: Run) -> Recording:
    """Babble one run and add the leg's sensors (fresh sensor noise per run, same sensors)."""
    babbling = FAST_BABBLING if run.purpose.endswith("_fast") else None
    rec = record(config.model, run.seconds, run.seed, babbling=babbling)
    rec = add_sensors(rec, config.leg_seed, noise_seed=run.seed)
    return rec.replace(meta={**rec.meta, "purpose": run.purpose, "run": run.index, "leg_seed": config.leg_seed})


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _deferred_sigint():
    """Within the block Ctrl-C sets the yielded event instead of raising (main thread only; elsewhere
    the event is never set and Ctrl-C is left to whoever handles it)."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event
        return
    previous = signal.signal(signal.SIGINT, lambda signum, frame: event.set())
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


def _simulate_to(config: DatasetConfig, run: Run, path: Path) -> Path:
    simulate_run(config, run).save(path)
    return path


def _run_key(config: DatasetConfig, run: Run) -> tuple:
    """What a cached run must have been simulated with: model, seeds and length."""
    return (config.model, run.seed, config.leg_seed, int(round(run.seconds / SAMPLE_DT)), SAMPLE_DT)


#: A babbling run's file; its key from the recording itself (see :func:`_run_key`).
_RUNS = RecordingStore(
    key_of=lambda rec: (rec.model, rec.meta.get("seed"), rec.meta.get("leg_seed"), rec.n_steps, rec.dt)
)


def build_datasets(
    config: DatasetConfig,
    cache_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    progress: bool = True,
    purposes: tuple[str, ...] = ("proprioception", "lstm", "evaluation", "proprioception_fast", "lstm_fast"),
) -> Datasets:
    """Build (or load from ``cache_dir``) every run of ``config``.

    Args:
        config: What to build.
        cache_dir: Folder of the run files; runs found there (same seeds and length) are reused.
        workers: Processes simulating in parallel (default: the CPU count); 1 runs in this process.
        progress: Show a progress bar over the runs.
        purposes: Which datasets to build (training needs no evaluation runs).
    """
    unknown = set(purposes) - set(_PURPOSE_BASE)
    if unknown:
        raise ValueError(f"unknown purpose(s) {sorted(unknown)}; valid: {', '.join(_PURPOSE_BASE)}")
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    runs = [run for run in config.runs() if run.purpose in purposes]
    paths = {run: cache / run.filename(config) for run in runs}
    found = {run: load(paths[run], _run_key(config, run), _RUNS) for run in runs}
    done = {run: rec for run, rec in found.items() if rec is not MISSING}  # the others: simulate (again)
    todo = [run for run in runs if run not in done]
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    bar = tqdm(total=len(runs), initial=len(done), desc=f"datasets {config.model}", unit="run", disable=not progress)
    try:
        if workers == 1:
            for run in todo:
                done[run] = save(paths[run], _run_key(config, run), simulate_run(config, run), _RUNS)
                bar.update()
        else:
            # Workers ignore Ctrl-C: this process decides. On an interrupt it cancels the runs not yet
            # started and waits only for the ones being simulated (each is saved whole, atomically), so
            # Ctrl-C stops the build within one run's time and a rerun resumes from every finished run.
            # Ctrl-C only sets a flag here, read between waits: a KeyboardInterrupt raised at any bytecode
            # could leave one of the pool's locks held, and the shutdown below would wait for it forever.
            pool = cf.ProcessPoolExecutor(max_workers=workers, initializer=_ignore_sigint)
            with _deferred_sigint() as interrupted:
                try:
                    futures = {pool.submit(_simulate_to, config, run, paths[run]): run for run in todo}
                    pending = set(futures)
                    while pending and not interrupted.is_set():
                        finished, pending = cf.wait(pending, timeout=0.1, return_when=cf.FIRST_COMPLETED)
                        for future in finished:
                            done[futures[future]] = Recording.load(future.result())
                            bar.update()
                finally:
                    pool.shutdown(wait=True, cancel_futures=True)
            if interrupted.is_set():
                raise KeyboardInterrupt
    finally:
        bar.close()
    out = Datasets(config)
    for run in runs:
        getattr(out, run.purpose).append(done[run])
    return out
