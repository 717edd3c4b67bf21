"""Tracking-env throughput with the estimator in the loop (issue 6): env steps per second, one process.

python benchmarks/bench_env.py [--steps 3000] [--no-write]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from _results import machine, today, update_section
from testbed.envs import KneeTrackingEnv
from testbed.experiments.tracking import shipped_estimator
from testbed.faults import FaultSchedule


def rate(env: KneeTrackingEnv, steps: int) -> float:
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(0, 1, (steps, env.action_space.shape[0])).astype(np.float32)
    start = time.perf_counter()
    for k, a in enumerate(actions):
        env.step(a)
        if (k + 1) % env.episode_steps == 0:
            env.reset(seed=k)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    faults = FaultSchedule([(10.0, "offset", 0.3)])
    with_est = rate(KneeTrackingEnv("original", shipped_estimator("original"), faults=faults), args.steps)
    oracle = rate(KneeTrackingEnv("original", None, faults=faults), args.steps)
    body = "\n".join(
        [
            "## Tracking env throughput (issue 6)",
            "",
            f"- Date: {today()}; machine: {machine()}",
            f"- Command: `python benchmarks/bench_env.py --steps {args.steps}` (one process, 1 torch thread, "
            "random actions, Offset on 30 % from 10 s; resets not counted apart)",
            f"- `softleg/KneeTracking-v0` with the shipped estimator in the loop: **{with_est:.0f} steps/s** "
            f"({with_est / 10:.0f}x real time); oracle mode (plant + sensors only): {oracle:.0f} steps/s.",
            f"- Goal: at least 300 steps/s with the estimator: **{'met' if with_est >= 300 else 'missed'}**.",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("env", body)


if __name__ == "__main__":
    main()
