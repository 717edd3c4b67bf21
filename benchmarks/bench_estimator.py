"""The estimator's speed and its detector's false alarms (issues 4, 15).

- streaming `step` latency (both nets, one core): median and 99th percentile over 4,000 steps in 20 blocks,
  each after a fixed pure-Python loop that times the host (a VM's speed changes 2x under a constant load
  average); the goal is judged on the blocks at the run's best host speed, and all steps are reported too;
- `estimate` over one 100 s trial (1,000 steps x 40 sensors);
- the detector's false-alarm rate on the healthy (Normal) trials of the held-out test set
  (``splits.TEST_TRIALS``, 20 x 100 s), and the Normal RMSE with and without fault detection, each with
  its 95 % t-interval (the difference paired by trial) and a computed verdict; another artifact
  (``--artifact``) is a candidate and is scored on the validation set instead;
- the training time recorded in the artifact.

The Normal runs share `softleg reproduce`'s task cache (``<data>/reproduce/tasks``).

    python benchmarks/bench_estimator.py [--artifact testbed/data/estimator_original.pt] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from _results import machine, scored_artifact, today, update_section
from testbed.experiments.evaluation import TrialTable, run_grid
from testbed.experiments.provenance import display_path, provenance_line
from testbed.experiments.reproduce import ReproduceConfig, estimator_ref, set_tasks
from testbed.experiments.stats import Goal, check
from testbed.experiments.training import load_estimator

GOALS = (
    Goal("Healthy-sensor false alarms on the Normal trials", lambda t: t("normal", True, "false_alarm_rate"), "<=",
         0.01, issue=4, unit="%", scale=100),
    Goal("Normal knee RMSE, with minus without fault detection", lambda t: t("normal") - t("normal", False), "<=",
         0.3, issue=5),
)  # fmt: skip


REFERENCE_LOOP = 200_000
BLOCKS, BLOCK_STEPS = 20, 200  # step latency: 4,000 steps in blocks, the host timed before each
FULL_SPEED = 1.25  # a block counts as at the run's best host speed if its reference loop is within this of the fastest


def reference_loop_ms() -> float:
    """Milliseconds of a fixed pure-Python loop, best of three: how fast the host runs Python right now."""
    best = np.inf
    for _ in range(3):
        t, acc = time.perf_counter(), 0
        for k in range(REFERENCE_LOOP):
            acc += k
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--artifact", default=None)
    parser.add_argument("--split", choices=("test", "validation"), default=None)
    parser.add_argument("--data", default=None, help="trial cache (default runs/data/<model>, as softleg reproduce)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    artifact, split = scored_artifact(args.model, args.artifact, args.split)
    data_dir = Path(args.data or f"runs/data/{args.model}")
    torch.set_num_threads(1)
    est = load_estimator(artifact, args.model)
    ref = estimator_ref(args.model, None if args.artifact is None else artifact)
    heldout = set_tasks(ReproduceConfig(args.model, split=split), ref, data_dir, progress=False)["heldout"]
    trial = heldout.trials[0]

    load = os.getloadavg()[0]
    est.reset()
    for k in range(100):  # warm up (compiled detector, caches)
        est.step(trial.u[k], trial.readings[k])
    blocks = []  # (the host's reference-loop time, this block's step latencies [ms])
    for b in range(BLOCKS):
        ref_ms, lat = reference_loop_ms(), []
        for k in range(b * BLOCK_STEPS, (b + 1) * BLOCK_STEPS):
            t = time.perf_counter()
            est.step(trial.u[k % trial.n_steps], trial.readings[k % trial.n_steps])
            lat.append(time.perf_counter() - t)
        blocks.append((ref_ms, 1e3 * np.array(lat)))
    batch = []  # (seconds, the host's reference-loop time before)
    for _ in range(5):
        ref_ms = reference_loop_ms()
        t = time.perf_counter()
        est.estimate(trial.u, trial.readings)
        batch.append((time.perf_counter() - t, ref_ms))
    batch_s, batch_ref = min(batch)
    batch_ms = 1e3 * batch_s
    lat = np.concatenate([b[1] for b in blocks])
    fastest = min(b[0] for b in blocks)
    full = [b for b in blocks if b[0] <= FULL_SPEED * fastest]  # the blocks at the run's best host speed
    full_lat = np.concatenate([b[1] for b in full])

    normal = [t for t in heldout.tasks if t.scenario.name == "normal"]
    results, _ = run_grid(normal, None, data_dir / "reproduce" / "tasks", progress=False)
    table = TrialTable(results)
    fa, fd, nofd = (table("normal", True, "false_alarm_rate"), table("normal", True), table("normal", False))
    verdicts = {r.goal.text: r for r in check(GOALS, table)}
    diff = (fd - nofd).interval()
    meta = dict(getattr(est, "metadata", {}) or {})
    summary = meta.get("summary", {})
    # DAgger rounds (the closed-loop recipe) train both nets again: they count as training time.
    train_s = sum(summary.get(k, 0.0) for k in ("seconds_lstm", "seconds_tdfnn", "seconds_dagger"))
    p99, p50 = np.percentile(lat, 99), np.median(lat)
    f99, f50 = np.percentile(full_lat, 99), np.median(full_lat)
    refs = sorted(b[0] for b in blocks)
    # A latency tail measured while other jobs hold the cores says more about them than about the estimator.
    busy = load > (os.cpu_count() or 1)

    def speed(ok: bool) -> str:
        return f"not judged: load average {load:.1f} on {os.cpu_count()} cores" if busy else ("met" if ok else "missed")

    body = "\n".join(
        [
            "## Estimator speed and false alarms (issue 4)",
            "",
            f"- Date: {today()}; machine: {machine()}",
            f"- Command: `python benchmarks/bench_estimator.py --model {args.model}"
            + ("" if args.artifact is None else f" --artifact {display_path(artifact)}")
            + (f" --split {args.split}" if args.split else "")
            + f"` (configuration `{meta.get('train_config', {}).get('config', '?')}`)",
            f"- {provenance_line([artifact])}",
            f"- Streaming `step` (both nets, 1 torch thread; load average {load:.1f}), {len(lat)} steps in {BLOCKS} "
            f"blocks, each after a fixed pure-Python loop ({REFERENCE_LOOP:,} additions) that times the host: "
            f"{refs[0]:.1f}-{refs[-1]:.1f} ms (a VM's neighbours change it 2x at a constant load average, and the "
            "step, mostly Python and small numpy calls, with it).",
            f"  - the {len(full)} blocks at the run's best host speed (loop within {FULL_SPEED:g}x of its fastest; "
            f"{len(full_lat)} steps): median {f50:.3f} ms, p99 {f99:.3f} ms (goal p99 < 1 ms: **{speed(f99 < 1)}**);",
            f"  - all steps: median {p50:.3f} ms, p99 {p99:.3f} ms.",
            f"- `estimate` over a 100 s trial ({trial.n_steps} steps x {trial.n_sensors} sensors): {batch_ms:.1f} ms, "
            f"best of 5, the reference loop {batch_ref:.1f} ms before it (goal < 50 ms: **{speed(batch_ms < 50)}**).",
            f"- Training on 2 cores: LSTM {summary.get('seconds_lstm', float('nan')):.0f} s + TDFNN "
            f"{summary.get('seconds_tdfnn', float('nan')):.0f} s + DAgger {summary.get('seconds_dagger', 0.0):.0f} s "
            f"= {train_s:.0f} s "
            f"(goal < 10 min: **{'met' if train_s < 600 else 'missed'}**); dataset simulation "
            f"{summary.get('seconds_data', float('nan')):.0f} s on top (cached after the first run).",
            f"- Healthy-sensor false-alarm rate on the Normal trials of the held-out `{heldout.trial_set.name}` set "
            f"({len(normal) // 2} x 100 s, steps >= 50): {fa.interval().fmt(2, 100, ' %')} of readings, mean "
            f"[95 % t-interval] (goal < 1 %: **{verdicts[GOALS[0].text].verdict}**).",
            f"- Normal knee RMSE on the same trials: {fd.interval().fmt()} deg with fault detection, "
            f"{nofd.interval().fmt()} deg without; the detector's cost, paired by trial: {diff.fmt()} deg "
            f"(goal at most +0.3: **{verdicts[GOALS[1].text].verdict}**).",
        ]
    )
    print(body)
    if not args.no_write and split == "test":
        update_section("estimator", body)


if __name__ == "__main__":
    main()
