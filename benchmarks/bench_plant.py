"""Real-time factor of the plant: softleg's muscle-driven leg against a bare stepSimulation loop.

Both run the same URDF at the same 1 ms timestep in this one process, one after the other, so the
ratio shows what the muscles cost on top of PyBullet itself. Writes the "plant" section of
benchmarks/RESULTS.md.

    python benchmarks/bench_plant.py [--seconds 120] [--no-write]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import pybullet as p

from _results import machine, today, update_section
from testbed.babbling import babble
from testbed.models import MODELS, load_model
from testbed.plant import PHYSICS_DT, SAMPLE_DT, Leg


def bare_loop(model: str, seconds: float) -> float:
    """Simulated seconds per wall second of stepSimulation alone (motors off, nothing else)."""
    cid = p.connect(p.DIRECT)
    try:
        p.setTimeStep(PHYSICS_DT, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        body = p.loadURDF(str(load_model(model).urdf), useFixedBase=True, physicsClientId=cid)
        joints = list(range(p.getNumJoints(body, physicsClientId=cid)))
        p.setJointMotorControlArray(body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints), physicsClientId=cid)
        n = int(seconds / PHYSICS_DT)
        start = time.perf_counter()
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
        return seconds / (time.perf_counter() - start)
    finally:
        p.disconnect(physicsClientId=cid)


def leg_loop(model: str, seconds: float) -> float:
    """Simulated seconds per wall second of Leg.step under motor babbling (muscles, activation, lengths)."""
    with Leg(model) as leg:
        n = int(seconds / SAMPLE_DT)
        u = babble(leg.n_muscles, n, np.random.default_rng(0))
        leg.reset(seed=0)
        start = time.perf_counter()
        for k in range(n):
            leg.step(u[k])
        return seconds / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="simulated seconds per loop")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--no-write", action="store_true", help="print only, leave RESULTS.md alone")
    args = parser.parse_args()
    rows = []
    for model in MODELS:
        bare = max(bare_loop(model, args.seconds) for _ in range(args.repeats))
        leg = max(leg_loop(model, args.seconds) for _ in range(args.repeats))
        rows.append((model, leg, bare))
        print(f"{model:11s} leg {leg:6.0f}x  bare {bare:6.0f}x  ratio {leg / bare:.2f}", flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    goal = rows[0][1] >= 100
    body = [
        "## Plant real-time factor (issue 2)",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `python benchmarks/bench_plant.py --seconds {args.seconds:g} --repeats {args.repeats}`"
        " (or `make bench`)",
        "- Simulated seconds per wall second, one process, 1 ms physics step, best of "
        f"{args.repeats}; the leg under motor babbling, the bare loop `stepSimulation` alone on the same "
        "URDF.",
        "",
        "| model | softleg Leg.step | bare stepSimulation | leg / bare |",
        "|---|---|---|---|",
        *[f"| `{m}` | {leg:.0f}x | {bare:.0f}x | {leg / bare:.2f} |" for m, leg, bare in rows],
        "",
        f"- Peak memory of the benchmark process: {peak_mb:.0f} MB (ru_maxrss).",
        f"- Goal: `original` at least 100x real time: **{'met' if goal else 'missed'}** ({rows[0][1]:.0f}x).",
    ]
    print("\n".join(body))
    if not args.no_write:
        update_section("plant", "\n".join(body))


if __name__ == "__main__":
    main()
