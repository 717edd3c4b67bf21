"""Tune the PID for the estimated-angle loop and write its gains into ``policies/pid_gains.toml``.

1. Measures the feedforward (the excitation pattern that holds each knee angle, every 5 deg) from
   the plant at each candidate co-contraction (:func:`policies.pid.measure_feedforward`).
2. Coordinate search (two passes, each parameter over a fixed candidate list, the others held; from the
   best of four starts: a gentle one, the oracle's stiff gains, session 2's gentle estimate gains and
   the estimate gains the file holds now) of kp, ki, kd, the derivative filter, the feedforward lead and
   the co-contraction, scored by the mean tracking RMSE (true angle against target, after the first 5 s)
   of waypoint episodes with the shipped estimator and fault detection in the loop: healthy, and with
   ``--with-faults`` also each paper fault on 30 % of the sensors from 10 s (the tracking grid's; gains
   tuned on healthy episodes alone can let the loop run away under faults), on the tuning seeds
   1000-1003 (``--seeds N``: the first N; validation episodes of ``testbed.splits``; the tracking grid
   evaluates the test episodes, and ``score`` refuses any of them through ``splits.check_selection``).
3. Writes ``[<model>.estimate]`` (gains and feedforward) into the gains file, keeping every other
   table, and prints the search.

The search is deterministic (fixed candidates, fixed seeds): re-running it gives the same file.

    python benchmarks/tune_pid.py --model original [--with-faults] [--seeds N] [--artifact runs/.../estimator.pt]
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
from testbed.faults import FaultSchedule
from testbed.models import load_model

TUNING_SEEDS = (1000, 1001, 1002, 1003)
FAULT_ONSET, FAULT_FRACTION = 10.0, 0.3
PAPER_FAULTS = ("lost", "stretch", "offset", "deviation")
FF_ANGLES = tuple(float(a) for a in range(0, 145, 5))
START = {"kp": 0.5, "ki": 0.3, "kd": 0.0, "derivative_tau": 0.0, "feedforward_lead": 1.5, "co_contraction": 0.2}
# The gentle values the estimate of session 2 needed (it resonated near 0.65 Hz) and the stiff ones of the
# oracle loop (kp 6, ki 2, kd 1): with an estimate that is right at loop frequencies the search may go there.
CANDIDATES = {
    "kp": (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.2, 2.0, 3.0, 4.0, 6.0),
    "ki": (0.1, 0.2, 0.3, 0.5, 0.8, 1.2, 2.0),
    "kd": (0.0, 0.05, 0.1, 0.2, 0.4, 0.7, 1.0),
    "derivative_tau": (0.0, 0.2, 0.5),
    "feedforward_lead": (0.0, 0.5, 1.0, 1.5, 2.0),
    "co_contraction": (0.1, 0.2, 0.3),
}


def score(
    model: str, estimator, gains: PIDGains, seeds=TUNING_SEEDS, skip_seconds: float = 5.0, faults=("none",)
) -> float:
    """Mean tracking RMSE [deg] of waypoint episodes through ``estimator``: healthy (``none``) and with each
    fault of ``faults`` on 30 % of the sensors from 10 s (the tracking grid's faults), every seed.

    Raises:
        splits.TestSeedError: For a test episode seed: tuning is a choice, made on validation episodes.
    """
    splits.check_selection(episodes=seeds, what="benchmarks/tune_pid.py")
    out = []
    for seed, fault in ((s, f) for f in faults for s in seeds):
        schedule = None if fault == "none" else FaultSchedule([(FAULT_ONSET, fault, FAULT_FRACTION)])
        env = KneeTrackingEnv(model, estimator, target="waypoints", faults=schedule)
        try:
            errors = rollout(env, PIDController(model, gains), seed=seed, fields=("tracking_error_deg",))
        finally:
            env.close()
        keep = int(round(skip_seconds * 10))
        out.append(float(np.sqrt(np.mean(np.square(errors["tracking_error_deg"][keep:])))))
    return float(np.mean(out))


def make_gains(p: dict, feedforward: dict | None, n_joints: int = 1) -> PIDGains:
    """Gains of a search point; the same gains for every joint. ``feedforward`` None (models with more
    than one joint, whose feedforward table does not exist) keeps the fixed co-contraction."""
    return PIDGains(
        (p["kp"],) * n_joints,
        (p["ki"],) * n_joints,
        (p["kd"],) * n_joints,
        p["co_contraction"],
        derivative_tau=p["derivative_tau"],
        feedforward=None if feedforward is None else feedforward[p["co_contraction"]],
        feedforward_lead=p["feedforward_lead"] if feedforward is not None else 0.0,
    )


def _current_point(path: Path, model: str, n_joints: int) -> dict | None:
    """The search point of the ``[<model>.estimate]`` gains in ``path`` (None: there are none, or their
    co-contraction has no measured feedforward table, or the joints do not share their gains)."""
    entry = tomllib.loads(path.read_text()).get(model, {}).get("estimate")
    if entry is None or entry["co_contraction"] not in CANDIDATES["co_contraction"]:
        return None
    if any(len(set(entry[k])) != 1 for k in ("kp", "ki", "kd")):
        return None
    point = {k: float(entry[k][0]) for k in ("kp", "ki", "kd")}
    point["derivative_tau"] = float(entry.get("derivative_tau", 0.0))
    point["co_contraction"] = float(entry["co_contraction"])
    if n_joints == 1:
        point["feedforward_lead"] = float(entry.get("feedforward_lead", 0.0))
    else:
        point["feedforward_lead"] = START["feedforward_lead"]
    return point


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
(coordinate search on the tuning seeds 1000-1003, validation episodes; waypoints, healthy or with
--with-faults also each paper fault on 30 % from 10 s, as `tuning_episodes` says; shipped estimator
with fault detection); their feedforward is the excitation pattern that holds each angle, measured
from the plant (policies.pid.measure_feedforward)."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="original", choices=("original", "rflb", "six_muscle"))
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--gains-file", default=str(GAINS_FILE))
    ap.add_argument("--artifact", default=None, help="estimator to tune for (default: the shipped one)")
    ap.add_argument("--seeds", type=int, default=len(TUNING_SEEDS), help="the first N tuning seeds")
    ap.add_argument(
        "--with-faults",
        action="store_true",
        help="score healthy episodes and each paper fault on 30 %% from 10 s (the grid's), not healthy only",
    )
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    n_joints = len(load_model(args.model).joints)
    candidates = dict(CANDIDATES)
    if n_joints == 1:
        feedforward = {
            co: measure_feedforward(args.model, np.array(FF_ANGLES), co) for co in CANDIDATES["co_contraction"]
        }
        print(f"feedforward tables measured in {time.perf_counter() - t0:.0f} s", flush=True)
    else:  # the feedforward table is one-joint only: a PID on each joint with a fixed co-contraction
        feedforward = None
        candidates.pop("feedforward_lead")
    estimator = load_estimator(args.artifact or "shipped", args.model)
    seeds = TUNING_SEEDS[: args.seeds]
    faults = ("none", *PAPER_FAULTS) if args.with_faults else ("none",)
    best = dict(START)
    cache: dict[tuple, float] = {}

    def evaluate(p: dict) -> float:
        key = tuple(sorted(p.items()))
        if key not in cache:
            cache[key] = score(args.model, estimator, make_gains(p, feedforward, n_joints), seeds, faults=faults)
            print(f"  {json.dumps(p)} -> {cache[key]:.2f} deg", flush=True)
        return cache[key]

    best_score = evaluate(best)
    # Also start from the oracle's stiff gains (with the feedforward): the better start is searched from.
    stiff = {**START, "kp": 6.0, "ki": 2.0, "kd": 1.0, "derivative_tau": 0.0, "feedforward_lead": 0.0}
    if (s := evaluate(stiff)) < best_score:
        best, best_score = stiff, s
    # And from the gentle gains the babbling-trained estimator of session 2 was tuned to (its oscillation
    # near 0.65 Hz needed them): under faults the loop may need the low feedback gain again.
    gentle = {**START, "kp": 0.8, "ki": 0.1, "kd": 0.2, "derivative_tau": 0.5, "feedforward_lead": 2.0}
    gentle["co_contraction"] = 0.3
    if (s := evaluate(gentle)) < best_score:
        best, best_score = gentle, s
    # And from the gains the file holds now (a re-run on more seeds or a new detector cannot end worse, on
    # its own score, than what is shipped).
    if (current := _current_point(Path(args.gains_file), args.model, n_joints)) is not None:
        if (s := evaluate(current)) < best_score:
            best, best_score = current, s
    for n in range(args.passes):
        for name, values in candidates.items():
            for v in values:
                trial = {**best, name: v}
                s = evaluate(trial)
                if s < best_score - 1e-9:
                    best, best_score = trial, s
        print(f"pass {n + 1}: {json.dumps(best)} -> {best_score:.2f} deg", flush=True)
    gains = make_gains(best, feedforward, n_joints)
    path = Path(args.gains_file)
    table = tomllib.loads(path.read_text())
    ff = gains.feedforward
    entry = {
        "kp": list(gains.kp),
        "ki": list(gains.ki),
        "kd": list(gains.kd),
        "co_contraction": gains.co_contraction,
        "derivative_tau": gains.derivative_tau,
        "tuning_score_deg": round(best_score, 3),
        "tuning_episodes": f"waypoints, seeds {seeds[0]}-{seeds[-1]}, " + ", ".join(faults),
    }
    if ff is not None:
        entry["feedforward_lead"] = gains.feedforward_lead
        entry["feedforward"] = {"angles_deg": list(ff.angles_deg), "excitations": [list(r) for r in ff.excitations]}
    table[args.model]["estimate"] = entry
    write_gains_file(table, path, HEADER)
    print(f"wrote {path} ({len(cache)} evaluations, {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
