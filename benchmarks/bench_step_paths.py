"""The streaming step of each shipped estimator with the detector compiled (numba) and on its numpy path.

The peer test (``estimators.detection_jit.peer_rows``) and keeping offset sensors
(``estimators.detection_jit.keep_rows``, the ``offset_window`` option `rflb` and `six_muscle` ship with) run
compiled when numba imports, else as numpy; both give the same numbers (``tests/estimators/
test_detection_jit.py``). This measures what each costs a step: CPU time of ``step`` on one core, one
torch thread, over the first validation trial of each model (1,000 steps), the paths interleaved trial by
trial, median and 99th percentile.

    python benchmarks/bench_step_paths.py [--models original,rflb,six_muscle] [--rounds 3] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from _results import machine, today, update_section
from estimators import detection
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.training import load_estimator
from testbed.splits import trial_set

PATHS = ("compiled", "numpy")


def _numpy(on: bool) -> dict:
    """Force (or release) the detector's numpy path; returns what to restore."""
    saved = {"_compiled_rows": detection._compiled_rows, "_keep_compiled": detection._keep_compiled}
    if on:
        detection._compiled_rows = lambda *a, **k: None
        detection._keep_compiled = lambda: False
    return saved


def measure(model: str, rounds: int, data: Path) -> dict[str, np.ndarray]:
    ts = trial_set("validation")
    cfg = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trial = build_datasets(cfg, data / model, workers=1, progress=False, purposes=("evaluation",)).evaluation[0]
    est = load_estimator(DATA_DIR / f"estimator_{model}.pt", model)
    times: dict[str, list[float]] = {p: [] for p in PATHS}
    for _ in range(rounds):
        for path in PATHS:
            saved = _numpy(path == "numpy")
            try:
                est.reset()
                for t in range(len(trial.u)):
                    t0 = time.process_time_ns()
                    est.step(trial.u[t], trial.readings[t])
                    times[path].append((time.process_time_ns() - t0) / 1e6)
            finally:
                for name, fn in saved.items():
                    setattr(detection, name, fn)
    return {p: np.array(v) for p, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="original,rflb,six_muscle")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--data", default="runs/data", help="dataset cache root (one folder per model)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = args.models.split(",")
    load = os.getloadavg()[0]
    rows = []
    for model in models:
        est = load_estimator(DATA_DIR / f"estimator_{model}.pt", model)
        res = measure(model, args.rounds, Path(args.data))
        cells = [f"{np.median(res[p]):.3f} / {np.percentile(res[p], 99):.3f}" for p in PATHS]
        rows.append(f"| `{model}` | {est.config.offset_window or 'off'} | {cells[0]} | {cells[1]} |")
    body = "\n".join(
        [
            "## The streaming step, the detector compiled and on its numpy path (issue 13)",
            "",
            f"- Date: {today()}; machine: {machine()}; load average before: {load:.1f}",
            f"- Command: `python benchmarks/bench_step_paths.py --models {args.models} --rounds {args.rounds}`",
            "- CPU time of the shipped estimator's `step` [ms], median / p99 over the first validation trial (1,000 "
            f"steps) x {args.rounds} rounds, the two paths interleaved; one core, one torch thread. Compiled: the "
            "peer test and `offset_window`'s offsets by numba (the same numbers); numpy: both forced onto numpy.",
            "",
            "| model | `offset_window` | compiled | numpy |",
            "|---|---|---|---|",
            *rows,
        ]
    )
    print(body)
    if not args.no_write:
        update_section("step-paths", body)


if __name__ == "__main__":
    main()
