"""Is the loop's error the estimator's, or the loop ringing through it? (issue 11; validation episodes)

For each model, the PID with its estimate gains (``policies/pid_gains.toml``, ``[<model>.estimate]``) runs
healthy waypoint episodes three ways: fed the estimate (the loop as shipped), fed the true angle with the same
gains (``feedback="truth"``: the estimator still runs and is scored, but nothing it says reaches the
controller), and the oracle gains on the true angle. If the estimate is accurate on the motion of the
truth-fed loop but not on that of its own loop, the estimator's dynamics and the controller ring together:
the error belongs to the closed loop, not to the estimator's fit. Tracking and estimate RMSE after 10 s,
mean over the episodes.

    python benchmarks/diagnose_loop_feedback.py [--models original,rflb,six_muscle] [--seeds 5] [--first 100]
        [--no-write]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from tqdm import tqdm

from _results import machine, today, update_section
from testbed.envs import KneeTrackingEnv
from testbed.experiments import tracking as T
from testbed.experiments.rollout import rollout
from testbed.models import check_model_name, load_model
from testbed.splits import check_validation_episodes

WAYS = (("estimate", "estimate"), ("estimate", "truth"), ("oracle", "truth"))  # (gains, feedback)
LABEL = {
    ("estimate", "estimate"): "estimate gains, fed the estimate (shipped loop)",
    ("estimate", "truth"): "estimate gains, fed the true angle",
    ("oracle", "truth"): "oracle gains, fed the true angle",
}
START = 10.0  # s: after the approach, as the grid's errors after the onset


def episode(model: str, estimator, gains: str, feedback: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Tracking and estimate RMSE per joint [deg] after ``START`` of one healthy waypoint episode."""
    env = KneeTrackingEnv(model, estimator, target="waypoints", episode_seconds=30.0, feedback=feedback)
    try:
        r = rollout(env, T.load_controller("pid", model, source=gains), seed=seed, fields=T._EPISODE_FIELDS)
    finally:
        env.close()
    keep = r.time > START
    rms = lambda a, b: np.degrees(np.sqrt(np.mean((a[keep] - b[keep]) ** 2, axis=0)))  # noqa: E731
    return rms(r.true, r.target), rms(r.estimate, r.true)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="original,rflb,six_muscle")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first", type=int, default=100, help="first validation episode seed")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    models = [m.strip() for m in args.models.split(",")]
    for m in models:
        check_model_name(m)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    seeds = tuple(range(args.first, args.first + args.seeds))
    check_validation_episodes(seeds, "diagnose_loop_feedback")
    torch.set_num_threads(1)
    start = time.perf_counter()
    results: dict = {}
    bar = tqdm(total=len(models) * len(WAYS) * len(seeds), desc="episodes", unit="episode")
    for model in models:
        est = T.shipped_estimator(model)
        for way in WAYS:
            runs = []
            for s in seeds:
                runs.append(episode(model, est, *way, s))
                bar.update()
            results[model, way] = tuple(np.mean([r[i] for r in runs], axis=0) for i in (0, 1))
    bar.close()
    lines = []
    for model in models:
        joints = [j.name for j in load_model(model).joints]
        fmt = lambda v: " / ".join(f"{x:.2f}" for x in v)  # noqa: E731
        lines += [f"| {model} ({' / '.join(joints)}) | {LABEL[way]} | {fmt(results[model, way][0])} | "
                  f"{fmt(results[model, way][1])} |" for way in WAYS]  # fmt: skip
    body = "\n".join(
        [
            "## Loop or estimator: the PID fed the estimate against the same gains fed the true angle (issue 11)",
            "",
            f"- Date: {today()}; machine: {machine()}; 1 torch thread; {(time.perf_counter() - start) / 60:.1f} min",
            f"- Command: `python benchmarks/diagnose_loop_feedback.py --models {','.join(models)} --seeds {args.seeds} "
            f"--first {args.first}`",
            f"- Healthy waypoint episodes, validation seeds {seeds[0]}-{seeds[-1]}, the shipped estimator with fault "
            f"detection; RMSE after {START:g} s [deg], mean over the episodes, per joint. Fed the true angle, the "
            "estimator still runs on the motion that loop makes and is scored there.",
            "",
            "| model | controller | tracking RMSE | estimate RMSE on that motion |",
            "|---|---|---|---|",
            *lines,
        ]
    )
    print(body)
    if not args.no_write:
        update_section("loop-feedback", body)


if __name__ == "__main__":
    main()
