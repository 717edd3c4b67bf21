"""The parts of a vectorized env (issue 14): N legs stepped together against one KneeTrackingEnv, one core.

For N legs the stacks are: the plant (``LegBatch``), plant + sensors (``SensorBatch``, Offset on 30 %
of each leg's sensors from the start, per-leg fault and noise seeds), and plant + sensors + the
shipped estimator (``EstimatorBatch``), against N plain ``Leg``s stepped one after the other and one
``KneeTrackingEnv`` (with the estimator and in oracle mode) measured in the same process. Rates are
leg-steps per CPU second of the process (a vector env of N legs makes N env steps per step; CPU
time, because the machine is shared); random excitations; no resets in the timed region. Every
configuration runs ``--rounds`` times, interleaved, and the median is reported. Memory per leg is
the RSS growth of building the full stack of the largest N, divided by N.

    python benchmarks/bench_vec_env.py [--legs 1,4,16,64] [--seconds 1.5] [--rounds 3] [--cpu 0] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from _results import cpu_flag, machine, pin_to_core, plant_kernel, today, update_section
from testbed.envs import KneeTrackingEnv
from testbed.experiments.tracking import shipped_estimator
from testbed.faults import FaultSchedule
from testbed.io import atomic_save
from testbed.models import load_model
from testbed.plant import LEGS_PER_BODY, Leg, LegBatch
from testbed.sensors import SensorBatch

MODEL = "original"  # the default; --model picks another
FAULTS = FaultSchedule([(0.0, "offset", 0.3)])
PNG = Path(__file__).with_name("vec_env.png")
KERNEL = plant_kernel()  # what the plant's kernel="compiled" runs here


class Stack:
    """N legs' plant, optionally with sensors and the batched estimator, stepped as one."""

    def __init__(self, n: int, sensors: bool, estimator, model: str = MODEL, kernel: str = "compiled"):
        spec = load_model(model)
        self.n, self.m = n, spec.muscles.n_muscles
        self.legs = LegBatch(model, n, kernel=kernel)
        self.legs.reset(seed=list(range(n)))
        self.sensors = None
        if sensors:
            counts = (spec.sensors_per_muscle,) * spec.muscles.n_muscles
            self.sensors = SensorBatch.for_seeds(spec.muscle_names, counts, spec.l_min, [0] * n)
            self.sensors.reset(None, self.legs.muscle_lengths(), [FAULTS] * n, list(range(n)), list(range(n)))
        self.estimator = None if estimator is None else estimator.batch(n)
        self.rng = np.random.default_rng(0)

    def step(self) -> None:
        u = self.rng.uniform(0.0, 1.0, (self.n, self.m))
        self.legs.step(u)
        if self.sensors is not None:
            _, y = self.sensors.step(self.legs.lengths_fine)
            if self.estimator is not None:
                self.estimator.step(u, y)

    def close(self) -> None:
        self.legs.close()


class SeparateLegs:
    """N plain Legs stepped one after the other: what N single envs' plants cost."""

    def __init__(self, n: int, model: str = MODEL):
        self.legs = [Leg(model) for _ in range(n)]
        for i, leg in enumerate(self.legs):
            leg.reset(seed=i)
        self.n, self.m, self.rng = n, self.legs[0].n_muscles, np.random.default_rng(0)

    def step(self) -> None:
        for leg, u in zip(self.legs, self.rng.uniform(0.0, 1.0, (self.n, self.m)), strict=True):
            leg.step(u)

    def close(self) -> None:
        for leg in self.legs:
            leg.close()


class SingleEnv:
    """One KneeTrackingEnv in one long episode (no resets while timed)."""

    def __init__(self, estimator, model: str = MODEL):
        self.env = KneeTrackingEnv(model, estimator, faults=FAULTS, episode_seconds=3600.0)
        self.env.reset(seed=0)
        self.n, self.rng = 1, np.random.default_rng(0)

    def step(self) -> None:
        self.env.step(self.rng.uniform(0.0, 1.0, self.env.action_space.shape).astype(np.float32))

    def close(self) -> None:
        self.env.close()


def rate(thing, seconds: float) -> float:
    """Leg-steps per CPU second of this process over about ``seconds`` (after two untimed steps).

    CPU time, not wall time: on a machine shared with other jobs the process is descheduled at
    random, and its own CPU time is what an idle core would take (one thread: torch is set to 1).
    """
    for _ in range(2):
        thing.step()
    steps, start = 0, time.process_time()
    while True:
        thing.step()
        steps += 1
        elapsed = time.process_time() - start
        if elapsed >= seconds and steps >= 3:
            return steps * thing.n / elapsed


def measure(configs: dict[str, Callable[[], object]], singles: dict, seconds: float, rounds: int) -> dict[str, float]:
    """Median rate of every configuration over interleaved rounds, and median per-round ratios.

    Each round also times the single envs, so a stack's speed-up is taken against the env measured
    minutes, not tens of minutes, apart (``full/env``: the full stack against the env with the
    estimator; ``plant+sensors/oracle``: the estimator-free stack against the oracle env).
    """
    built = {name: make() for name, make in configs.items()}
    runs: dict[str, list[float]] = {name: [] for name in [*configs, *singles]}
    for r in range(rounds):
        for name, thing in [*built.items(), *singles.items()]:
            runs[name].append(rate(thing, seconds))
        print(f"  round {r + 1}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in runs.items()), flush=True)
    for thing in built.values():
        thing.close()
    out = {name: float(np.median(v)) for name, v in runs.items()}
    out["full/env"] = float(np.median(np.divide(runs["full"], runs["env"])))
    out["plant+sensors/oracle"] = float(np.median(np.divide(runs["plant+sensors"], runs["oracle env"])))
    return out


def stack_rss(n: int, model: str) -> float:
    """In a fresh process: RSS growth [MB] of building the full stack of n legs and stepping it 3 times."""
    here = str(Path(__file__).parent)
    code = (
        f"import sys; sys.path.insert(0, {here!r}); import torch; torch.set_num_threads(1)\n"
        "import bench_vec_env as b\n"
        "from testbed.experiments.soak import rss_mb\n"
        "from testbed.experiments.tracking import shipped_estimator\n"
        f"est = shipped_estimator({model!r}); before = rss_mb(); s = b.Stack({n}, True, est, {model!r})\n"
        "for _ in range(3): s.step()\n"
        "print(rss_mb() - before)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def memory_per_leg(n: int, model: str) -> tuple[float, float]:
    """Per leg [MB]: the RSS growth from a 1-leg to an n-leg stack over n - 1; and the 1-leg stack's own growth."""
    one = stack_rss(1, model)
    return (stack_rss(n, model) - one) / max(n - 1, 1), one


def plot(ns: list[int], table: dict[int, dict[str, float]], single: dict[str, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for key, label in (
        ("separate", "N plain Legs (plant only)"),
        ("plant", f"LegBatch (plant only, {KERNEL} kernel)"),
        ("plant generated", "LegBatch (plant only, generated kernel)"),
        ("plant+sensors", "+ SensorBatch"),
        ("full", "+ EstimatorBatch (plant, sensors, estimator)"),
    ):
        ax.plot(ns, [table[n][key] for n in ns], marker="o", label=label)
    ax.axhline(single["env"], color="k", ls="--", lw=1, label="one KneeTrackingEnv, estimator")
    ax.axhline(single["oracle env"], color="grey", ls=":", lw=1, label="one KneeTrackingEnv, oracle")
    ax.set_xscale("log", base=2)
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.set_xlabel("legs stepped together (N)")
    ax.set_ylabel("leg-steps per CPU second (one core)")
    ax.set_title("Vectorized env parts: throughput per core")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    atomic_save(PNG, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def report(args, ns, table, single, mem, pinned) -> str:
    model = args.model
    per = LEGS_PER_BODY if len(load_model(model).joints) == 1 else 1
    env, oracle = single["env"], single["oracle env"]
    rows = [
        f"| {n} | {t['separate']:.0f} | {t['plant generated']:.0f} | {t['plant']:.0f} | {t['plant+sensors']:.0f} "
        f"| {t['full']:.0f} "
        f"| {t['env']:.0f} / {t['oracle env']:.0f} | **{t['full/env']:.2f}x** | {t['plant+sensors/oracle']:.2f}x |"
        for n, t in ((n, table[n]) for n in ns)
    ]
    big = max(ns)
    return "\n".join(
        [
            "## Vectorized env parts (issue 14, part 1)",
            "",
            f"- Date: {today()}; machine: {machine()}; {'pinned to one core' if pinned else 'not pinned'}, "
            f"1 torch thread. The machine may be shared with other jobs (1-minute load average "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores as the report was written), so rates are "
            f"per CPU second of the process, medians of {args.rounds} interleaved rounds; the ratios "
            "within the run are what to read.",
            f"- Command: `python benchmarks/bench_vec_env.py --model {model} --legs {args.legs} "
            f"--seconds {args.seconds:g} --rounds {args.rounds}{cpu_flag(args.cpu)}`",
            f"- One `KneeTrackingEnv` (`{model}`, Offset on 30 % from 0 s, random actions, one long episode), "
            f"timed in every round next to the stacks: median **{env:.0f} steps/s** with the shipped estimator, "
            f"**{oracle:.0f} steps/s** in oracle mode. The speed-ups are medians of the per-round ratios.",
            f"- Leg-steps per second of N legs stepped together (plant: `LegBatch`, {per} legs per PyBullet body, "
            f"the {KERNEL} kernel everywhere but the generated-kernel column (`kernel='generated'`, the "
            "straight-line Python one, the same numbers); sensors: `SensorBatch` with the same faults; "
            "estimator: `EstimatorBatch` of the shipped one):",
            "",
            "| N | N plain `Leg`s | `LegBatch`, generated kernel | `LegBatch` | + sensors | + sensors + estimator "
            "| one env (estimator / oracle) | full stack / env with estimator | plant + sensors / oracle env |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"- Memory per leg: **{mem[0]:.2f} MB** (RSS of a fresh process after building and stepping the "
            f"full stack of {big} legs, minus that of 1 leg, over {big - 1}); the 1-leg stack itself adds "
            f"{mem[1]:.0f} MB to the process (the estimator, torch and PyBullet's first client).",
            f"- Plot: `benchmarks/{PNG.name}`. The vector env itself (obs, reward, autoreset) is part 2; "
            "these are the rates it is built on.",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=MODEL)
    parser.add_argument("--legs", default="1,4,16,64", help="comma-separated N")
    parser.add_argument("--seconds", type=float, default=1.5, help="wall seconds per timed run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--cpu", type=int, default=0, help="pin to this core (-1: do not pin)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    pinned = pin_to_core(args.cpu)
    ns = [int(x) for x in args.legs.split(",")]
    model = args.model
    est = shipped_estimator(model)
    singles = {"env": SingleEnv(est, model), "oracle env": SingleEnv(None, model)}
    table = {}
    for n in ns:
        print(f"N = {n}", flush=True)
        table[n] = measure(
            {
                "separate": lambda n=n: SeparateLegs(n, model),
                "plant": lambda n=n: Stack(n, False, None, model),
                "plant generated": lambda n=n: Stack(n, False, None, model, kernel="generated"),
                "plant+sensors": lambda n=n: Stack(n, True, None, model),
                "full": lambda n=n: Stack(n, True, est, model),
            },
            singles,
            args.seconds,
            args.rounds,
        )
    single = {k: float(np.median([table[n][k] for n in ns])) for k in singles}
    mem = memory_per_leg(max(ns), model)
    body = report(args, ns, table, single, mem, pinned)
    print(body)
    if not args.no_write and model == MODEL:  # other models: printed only
        plot(ns, table, single)
        update_section("vec-env", body)


if __name__ == "__main__":
    main()
