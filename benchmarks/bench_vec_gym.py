"""The gymnasium vector env (issue 14): env steps/s of ``gym.make_vec`` against SyncVectorEnv of N envs, one core.

For each N, ``gym.make_vec("softleg/KneeTracking-v0", N)`` (the batched
:class:`testbed.vector.KneeTrackingVectorEnv`), gymnasium's ``SyncVectorEnv`` over N ``gym.make`` envs
(``vectorization_mode="sync"``), both in ``SAME_STEP`` autoreset as SB3 runs them, and one
``gym.make`` env run whole default episodes (30 s: 300 steps, then the reset with its 50 warm-up
steps), with the shipped estimator and in oracle mode, Offset on 30 % of each episode's sensors from
10 s, random actions. Every configuration runs ``--rounds`` times, each round cut into pieces of
``--chunk`` steps that take turns between the configurations (a slow spell of the shared machine falls on
all alike), and the speed-ups are medians of the per-round ratios (rates are per CPU second of the process).
Memory per leg: RSS growth of a fresh process from a 1-env to an N-env batched vector env (with the
estimator), over N - 1.

    python benchmarks/bench_vec_gym.py [--legs 1,4,16] [--rounds 3] [--episodes 1] [--chunk 25] [--cpu 0] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

import testbed
from _results import cpu_flag, machine, pin_to_core, plant_kernel, today, update_section
from testbed.faults import FaultSchedule
from testbed.io import atomic_save

ID = testbed.ENV_IDS["original"]
FAULTS = FaultSchedule([(10.0, "offset", 0.3)])
PNG = Path(__file__).with_name("vec_gym.png")
KERNEL = plant_kernel()  # what the plant's kernel="compiled" runs here
MODES = {"estimator": "shipped", "oracle": None}


class Runner:
    """Whole episodes of one env (``kind`` "single"), or of N sub-envs ("batched": ``gym.make_vec``'s
    vector entry point; "sync": SyncVectorEnv of N ``gym.make`` envs); ``rate()``: env steps per CPU second."""

    def __init__(self, kind: str, n: int, estimator: str | None) -> None:
        self.kind, self.n = kind, n
        if kind == "single":
            self.env = gym.make(ID, estimator=estimator, faults=FAULTS)
            self.steps = self.env.unwrapped.episode_steps
        elif kind == "batched":
            self.env = gym.make_vec(ID, n, "vector_entry_point", estimator=estimator, faults=FAULTS,
                                    autoreset_mode=AutoresetMode.SAME_STEP)  # fmt: skip
            self.steps = self.env.episode_steps
        else:
            self.env = gym.make_vec(ID, n, "sync", {"autoreset_mode": AutoresetMode.SAME_STEP},
                                    estimator=estimator, faults=FAULTS)  # fmt: skip
            self.steps = self.env.envs[0].unwrapped.episode_steps
        self.shape = self.env.action_space.shape
        self.rng = np.random.default_rng(0)
        self.env.reset(seed=0)

    def run(self, steps: int) -> tuple[int, float]:
        """``steps`` calls of ``step`` (a single env resets at its episode's end): env steps and CPU seconds."""
        actions = self.rng.uniform(0.0, 1.0, (steps, *self.shape)).astype(np.float32)
        start = time.process_time()
        for a in actions:
            out = self.env.step(a)
            if self.kind == "single" and (out[2] or out[3]):
                self.env.reset()
        return steps * (1 if self.kind == "single" else self.n), time.process_time() - start

    def close(self) -> None:
        self.env.close()


def measure(ns: list[int], rounds: int, episodes: int, chunk: int) -> dict:
    """Per mode: median rates of the single env and of each (kind, N), and median per-round ratios.

    A round is ``episodes`` whole episodes of every configuration, cut into pieces of ``chunk`` steps
    that take turns, so a slow spell of the shared machine falls on all of them alike.
    """
    out: dict = {}
    for mode, est in MODES.items():
        keys = [("single", 1), *((kind, n) for n in ns for kind in ("sync", "batched"))]
        runners = {k: Runner(k[0], k[1], est) for k in keys}
        runs: dict = {k: [] for k in keys}
        total = runners[keys[0]].steps * episodes
        pieces = [min(chunk, total - i) for i in range(0, total, chunk)]
        for r in range(rounds):
            done = {k: [0, 0.0] for k in keys}
            for piece in pieces:
                for k, runner in runners.items():
                    steps, cpu = runner.run(piece)
                    done[k][0] += steps
                    done[k][1] += cpu
            for k in keys:
                runs[k].append(done[k][0] / done[k][1])
            line = ", ".join(f"{k[0]} {k[1]} {v[-1]:.0f}" for k, v in runs.items())
            print(f"  {mode} round {r + 1}: {line}", flush=True)
        for runner in runners.values():
            runner.close()
        table = {"single": float(np.median(runs[("single", 1)]))}
        one = np.array(runs[("single", 1)])
        for n in ns:
            b, y = np.array(runs[("batched", n)]), np.array(runs[("sync", n)])
            table[("batched", n)], table[("sync", n)] = float(np.median(b)), float(np.median(y))
            table[("x_sync", n)], table[("x_one", n)] = float(np.median(b / y)), float(np.median(b / one))
            table[("x_one_range", n)] = (float(np.min(b / one)), float(np.max(b / one)))
        out[mode] = table
    return out


def vec_rss(n: int) -> float:
    """In a fresh process: RSS growth [MB] of making an n-env vector env with the estimator and stepping it."""
    code = (
        "import torch; torch.set_num_threads(1); import gymnasium as gym, numpy as np, testbed\n"
        "from testbed.experiments.envs import resolve_estimator\n"
        "from testbed.experiments.soak import rss_mb\n"
        "est = resolve_estimator('shipped', 'original'); before = rss_mb()\n"
        f"v = gym.make_vec({ID!r}, {n}, estimator=est); v.reset(seed=0)\n"
        f"for _ in range(3): v.step(np.full(({n}, 4), 0.3, np.float32))\n"
        "print(rss_mb() - before)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def plot(ns: list[int], table: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, mode in zip(axes, MODES, strict=True):
        t = table[mode]
        ax.plot(ns, [t[("batched", n)] for n in ns], marker="o", color="C0", label="gym.make_vec (batched)")
        ax.plot(ns, [t[("sync", n)] for n in ns], marker="s", color="C2", label="SyncVectorEnv of N gym.make")
        ax.axhline(t["single"], color="k", ls="--", lw=1, label="one gym.make env")
        for n in ns:
            ax.annotate(f"{t[('x_sync', n)]:.2f}x", (n, t[("batched", n)]), textcoords="offset points",
                        xytext=(0, 6), ha="center", fontsize=8)  # fmt: skip
        ax.set_xscale("log", base=2)
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.set_xlabel("sub-envs N in one process")
        ax.set_title(f"{mode}" + (" (shipped)" if mode == "estimator" else " (true angle)"))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("env steps per CPU second (one core)")
    axes[0].legend(fontsize=8)
    fig.suptitle("softleg/KneeTracking-v0: batched vector env against SyncVectorEnv (labels: batched / sync)")
    fig.tight_layout()
    atomic_save(PNG, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def report(args, ns: list[int], table: dict, mem: tuple[float, float], pinned: bool, load: tuple) -> str:
    e, o = table["estimator"], table["oracle"]
    rows = [
        f"| {n} | {e[('sync', n)]:.0f} | {e[('batched', n)]:.0f} | **{e[('x_sync', n)]:.2f}x** | "
        f"{e[('x_one', n)]:.2f}x | {o[('sync', n)]:.0f} | {o[('batched', n)]:.0f} | **{o[('x_sync', n)]:.2f}x** | "
        f"{o[('x_one', n)]:.2f}x |"
        for n in ns
    ]
    big = max(ns)
    verdict = "; ".join(
        f"{m}: {table[m][('x_one', 16)]:.2f}x one env (rounds {table[m][('x_one_range', 16)][0]:.2f}-"
        f"{table[m][('x_one_range', 16)][1]:.2f}x), {table[m][('x_sync', 16)]:.2f}x SyncVectorEnv(16) "
        f"({'met' if table[m][('x_one', 16)] >= 3 else 'missed'}; moonshot 10x "
        f"{'met' if table[m][('x_one', 16)] >= 10 else 'missed'})"
        for m in MODES
        if ("x_one", 16) in table[m]
    )
    return "\n".join(
        [
            "## The gymnasium vector env (issue 14, part 2)",
            "",
            f"- Date: {today()}; machine: {machine()}; {'pinned to one core' if pinned else 'not pinned'}, 1 torch "
            f"thread; 1-minute load average {load[0]:.1f} before and {load[1]:.1f} after the timing on "
            f"{os.cpu_count()} cores (other jobs may share the machine), so rates are per CPU second of the "
            "process, medians "
            f"of {args.rounds} rounds, each cut into pieces of {args.chunk} steps that take turns between the "
            "configurations, and the ratios within the run (medians of per-round ratios) are what to read.",
            f"- Command: `nice -n 10 python benchmarks/bench_vec_gym.py --legs {args.legs} --rounds {args.rounds} "
            f"--episodes {args.episodes} --chunk {args.chunk}{cpu_flag(args.cpu)}`",
            f'- `gym.make_vec("{ID}", N)` (the vector entry point, `KneeTrackingVectorEnv`) against '
            '`gym.make_vec(..., vectorization_mode="sync")` (SyncVectorEnv of N `gym.make` envs), both '
            f"`SAME_STEP` autoreset, and one `gym.make` env; each runs {args.episodes} whole default episode(s) "
            "per round (300 steps and the reset with its 50 warm-up steps), Offset on 30 % from 10 s, random "
            f"actions. One env: **{e['single']:.0f} steps/s** with the shipped estimator, "
            f"**{o['single']:.0f} steps/s** in oracle mode.",
            "",
            "| N | estimator: sync | batched | batched / sync | batched / one env | oracle: sync | batched | "
            "batched / sync | batched / one env |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"- Goal at N = 16 (at least 3x one env, moonshot 10x, both modes): {verdict}.",
            f"- Memory per leg: **{mem[0]:.2f} MB** (RSS growth of a fresh process from a 1-env to a {big}-env "
            f"batched vector env with the estimator, over {big - 1}); the 1-env vector env adds {mem[1]:.0f} MB.",
            f"- Plot: `benchmarks/{PNG.name}`. The plant runs the {KERNEL} kernel. Where the time goes at N = 16 "
            "is part 1's breakdown (`vec-env` above): the plant is most of it (with numba's kernel, mostly "
            "PyBullet's own calls: the joint-state read, the torque write and `stepSimulation`, about 1.6 us per "
            "leg per 1 ms step, 12.7 us for the 8-leg body); the env layer (observation, reward, info, autoreset) adds "
            "little on top of the parts.",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--legs", default="1,4,16", help="comma-separated N")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=1, help="whole episodes per timed run")
    parser.add_argument("--chunk", type=int, default=25, help="steps each configuration runs before the next's turn")
    parser.add_argument("--cpu", type=int, default=0, help="pin to this core (-1: do not pin)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    if args.chunk < 1 or args.rounds < 1 or args.episodes < 1:
        parser.error("--chunk, --rounds and --episodes must be at least 1")
    torch.set_num_threads(1)
    pinned = pin_to_core(args.cpu)
    ns = [int(x) for x in args.legs.split(",")]
    load0 = os.getloadavg()[0]
    table = measure(ns, args.rounds, args.episodes, args.chunk)
    load = (load0, os.getloadavg()[0])
    big = max(ns)
    one = vec_rss(1)
    mem = ((vec_rss(big) - one) / max(big - 1, 1), one)
    body = report(args, ns, table, mem, pinned, load)
    print(body)
    if not args.no_write:
        plot(ns, table)
        update_section("vec-gym", body)


if __name__ == "__main__":
    main()
