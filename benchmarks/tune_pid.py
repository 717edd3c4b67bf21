"""Tune the PID for the estimated-angle loop and write its gains into ``policies/pid_gains.toml``.

1. Measures the feedforward (the excitation pattern that holds each knee angle, every 5 deg) from
   the plant at each candidate co-contraction (:func:`policies.pid.measure_feedforward`).
2. Coordinate search (two passes, each parameter over a fixed candidate list, the others held) of
   kp, ki, kd, the derivative filter, the feedforward lead and the co-contraction, scored by the mean
   tracking RMSE (true angle against target, after the first 5 s) of healthy waypoint episodes with
   the shipped estimator and fault detection in the loop, on the tuning seeds 1000-1003 (validation
   episodes of ``testbed.splits``; the tracking grid evaluates the test episodes, and ``score`` refuses
   any of them through ``splits.check_selection``).
3. Writes ``[<model>.estimate]`` (gains and feedforward) into the gains file, keeping every other
   table, and prints the search.

The search is deterministic (fixed candidates, fixed seeds): re-running it gives the same file.

    python benchmarks/tune_pid.py --model original
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from policies.pid import GAINS_FILE, PIDController, PIDGains, measure_feedforward
from testbed import splits
from testbed.envs import KneeTrackingEnv
from testbed.experiments.artifacts import load_estimator
from testbed.experiments.rollout import rollout

TUNING_SEEDS = (1000, 1001, 1002, 1003)
FF_ANGLES = tuple(float(a) for a in range(0, 145, 5))
START = {"kp": 0.5, "ki": 0.3, "kd": 0.0, "derivative_tau": 0.0, "feedforward_lead": 1.5, "co_contraction": 0.2}
CANDIDATES = {
    "kp": (0.2, 0.3, 0.4, 0.5, 0.6, 0.8),
    "ki": (0.1, 0.2, 0.3, 0.5, 0.8),
    "kd": (0.0, 0.05, 0.1, 0.2),
    "derivative_tau": (0.0, 0.2, 0.5),
    "feedforward_lead": (0.0, 1.0, 1.5, 2.0),
    "co_contraction": (0.1, 0.2, 0.3),
}


def score(model: str, estimator, gains: PIDGains, seeds=TUNING_SEEDS, skip_seconds: float = 5.0) -> float:
    """Mean tracking RMSE [deg] of healthy waypoint episodes through ``estimator``.

    Raises:
        splits.TestSeedError: For a test episode seed: tuning is a choice, made on validation episodes.
    """
    splits.check_selection(episodes=seeds, what="benchmarks/tune_pid.py")
    out = []
    for seed in seeds:
        env = KneeTrackingEnv(model, estimator, target="waypoints")
        try:
            errors = rollout(env, PIDController(model, gains), seed=seed, fields=("tracking_error_deg",))
        finally:
            env.close()
        keep = int(round(skip_seconds * 10))
        out.append(float(np.sqrt(np.mean(np.square(errors["tracking_error_deg"][keep:])))))
    return float(np.mean(out))


def make_gains(p: dict, feedforward: dict) -> PIDGains:
    return PIDGains(
        (p["kp"],),
        (p["ki"],),
        (p["kd"],),
        p["co_contraction"],
        derivative_tau=p["derivative_tau"],
        feedforward=feedforward[p["co_contraction"]],
        feedforward_lead=p["feedforward_lead"],
    )


def _toml_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(round(v, 6))
    return json.dumps(v)


def write_gains_file(table: dict, path: Path, header: str) -> None:
    """A TOML writer for the gains file's shape: model tables, source sub-tables, one feedforward each."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    for model, entry in table.items():
        lines.append("")
        lines.append(f"[{model}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in entry.items() if not isinstance(v, dict)]
        for source, sub in ((k, v) for k, v in entry.items() if isinstance(v, dict)):
            lines.append("")
            lines.append(f"[{model}.{source}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in sub.items() if not isinstance(v, dict)]
            ff = sub.get("feedforward")
            if ff is not None:
                lines.append("")
                lines.append(f"[{model}.{source}.feedforward]")
                lines.append(f"angles_deg = {_toml_value(ff['angles_deg'])}")
                lines.append("excitations = [")
                lines += [f"  {_toml_value(row)}," for row in ff["excitations"]]
                lines.append("]")
    text = "\n".join(lines) + "\n"
    tomllib.loads(text)  # never write a file the loader cannot read
    path.write_text(text)


HEADER = """PID gains per model, in the tracking env's observation units (angles over half the joint range;
excitation per unit). The model's table is the oracle loop's (tuned on step targets with the true
angle: see tests/policies/test_pid.py for the settling bound they meet); a [<model>.estimate]
sub-table overrides it for the loop through the estimator. One entry per tracked joint
(six_muscle: hip, knee). The estimate tables are written by `python benchmarks/tune_pid.py`
(coordinate search on tuning seeds 1000-1003, healthy waypoints, shipped estimator with fault
detection); their feedforward is the excitation pattern that holds each angle, measured from the
plant (policies.pid.measure_feedforward)."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="original", choices=("original", "rflb"))
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--gains-file", default=str(GAINS_FILE))
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    feedforward = {co: measure_feedforward(args.model, np.array(FF_ANGLES), co) for co in CANDIDATES["co_contraction"]}
    print(f"feedforward tables measured in {time.perf_counter() - t0:.0f} s", flush=True)
    estimator = load_estimator("shipped", args.model)
    best = dict(START)
    cache: dict[tuple, float] = {}

    def evaluate(p: dict) -> float:
        key = tuple(sorted(p.items()))
        if key not in cache:
            cache[key] = score(args.model, estimator, make_gains(p, feedforward))
            print(f"  {json.dumps(p)} -> {cache[key]:.2f} deg", flush=True)
        return cache[key]

    best_score = evaluate(best)
    for n in range(args.passes):
        for name, values in CANDIDATES.items():
            for v in values:
                trial = {**best, name: v}
                s = evaluate(trial)
                if s < best_score - 1e-9:
                    best, best_score = trial, s
        print(f"pass {n + 1}: {json.dumps(best)} -> {best_score:.2f} deg", flush=True)
    gains = make_gains(best, feedforward)
    path = Path(args.gains_file)
    table = tomllib.loads(path.read_text())
    ff = gains.feedforward
    table[args.model]["estimate"] = {
        "kp": list(gains.kp),
        "ki": list(gains.ki),
        "kd": list(gains.kd),
        "co_contraction": gains.co_contraction,
        "derivative_tau": gains.derivative_tau,
        "feedforward_lead": gains.feedforward_lead,
        "tuning_score_deg": round(best_score, 3),
        "feedforward": {"angles_deg": list(ff.angles_deg), "excitations": [list(r) for r in ff.excitations]},
    }
    write_gains_file(table, path, HEADER)
    print(f"wrote {path} ({len(cache)} evaluations, {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
