"""What PPO training costs (issue 14): wall time of a user's 50k-step PPO on the vector env and on one env.

A user's SB3 script, SB3's PPO defaults but for ``n_steps``, which is ``2048 // N`` so both runs
update on rollouts of 2,048 transitions (SB3's single-env default): on the batched vector env
(``SB3VecEnv.make(id, N)``, i.e. ``gym.make_vec`` in SAME_STEP autoreset) and on one ``gym.make`` env
(``DummyVecEnv``), both with the shipped estimator in the loop and no faults, 1 torch thread, pinned
to one core. Reported: wall and CPU time of ``learn``, env steps per wall second, and the mean
tracking error (whole episode, deg) of the trained policy and of the zero-action policy on the first
4 test episodes (``splits.TEST_EPISODES``: a report, nothing is chosen on them).

    python benchmarks/bench_ppo_wall.py [--timesteps 50000] [--envs 16] [--cpu 0] [--no-write]

``--bare 1,2,4,16`` instead runs SB3's algorithms with nothing changed (``PPO("MlpPolicy", venv)``: ``n_steps``
2048 per sub-env; ``SAC("MlpPolicy", venv)``: one gradient step per vector step) on the batched vector env
with each of those sub-env counts, for each algorithm of ``--bare-algos`` (default ``ppo,sac``): the script a
user would write first (`examples/sb3_defaults.py`). Writes the ``ppo-bare`` section.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv

import testbed
from _results import machine, pin_to_core, today, update_section
from policies.vec_env import SB3VecEnv
from testbed.splits import TEST_EPISODES

ID = testbed.ENV_IDS["original"]
EVAL_SEEDS = TEST_EPISODES.first(4)


def tracking_error(predict, seeds: tuple[int, ...]) -> float:
    """Mean |true angle - target| [deg] over whole episodes of ``seeds`` (one batched env, one sub-env each)."""
    venv = gym.make_vec(ID, len(seeds), estimator="shipped", autoreset_mode="Disabled")
    obs, _ = venv.reset(seed=list(seeds))
    errors = []
    for _ in range(venv.episode_steps):
        obs, _, _, _, info = venv.step(predict(obs))
        errors.append(info["tracking_error_deg"])
    venv.close()
    return float(np.mean(errors))


def train(kind: str, n: int, timesteps: int, bare: bool = False, algo: str = "ppo") -> dict:
    venv = SB3VecEnv.make(ID, n, estimator="shipped") if kind == "vector" else DummyVecEnv(
        [lambda: gym.make(ID, estimator="shipped")]
    )  # fmt: skip
    venv.seed(20_000)  # training episode seeds (splits.TRAIN_EPISODES)
    if algo == "sac":
        agent = SAC("MlpPolicy", venv, seed=0, device="cpu", verbose=0)  # SB3's defaults, unchanged
    else:
        n_steps = 2048 if bare else 2048 // venv.num_envs
        agent = PPO("MlpPolicy", venv, n_steps=n_steps, seed=0, device="cpu", verbose=0)
    wall, cpu = time.perf_counter(), time.process_time()
    agent.learn(timesteps)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    venv.close()
    err = tracking_error(lambda o: agent.predict(o, deterministic=True)[0], EVAL_SEEDS)
    out = {"kind": kind, "algo": algo, "n": venv.num_envs, "steps": agent.num_timesteps, "wall": wall, "cpu": cpu}
    out["err"] = err
    print(out, flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--cpu", type=int, default=0, help="pin to this core (-1: do not pin)")
    parser.add_argument("--bare", default=None, help="comma-separated sub-env counts: SB3's defaults unchanged")
    parser.add_argument("--bare-algos", default="ppo,sac", help="the algorithms --bare runs (ppo, sac)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    args.algos = [a.strip() for a in args.bare_algos.split(",")]  # parsed once, checked here, run by bare()
    if unknown := sorted(set(args.algos) - {"ppo", "sac"}):
        parser.error(f"--bare-algos: unknown algorithm(s) {unknown}; choose from ppo, sac")
    torch.set_num_threads(1)
    pin_to_core(args.cpu)
    zero = tracking_error(lambda o: np.zeros((len(o), 4), np.float32), EVAL_SEEDS)
    if args.bare:
        return bare(args, zero)
    runs = [train("vector", args.envs, args.timesteps), train("single", 1, args.timesteps)]
    vec, one = runs
    label = {"vector": f"`SB3VecEnv.make(id, {vec['n']})` (batched)", "single": "one `gym.make` env (DummyVecEnv)"}
    rows = [
        f"| {label[r['kind']]} | {r['steps']:,} | {r['wall'] / 60:.1f} | {r['cpu'] / 60:.1f} | "
        f"{r['steps'] / r['wall']:.0f} | {r['err']:.2f} |"
        for r in runs
    ]
    per_m = {r["kind"]: r["wall"] / r["steps"] * 1e6 / 3600 for r in runs}  # hours per 1M steps
    body = "\n".join(
        [
            "## What PPO training costs on the vector env (issue 14)",
            "",
            f"- Date: {today()}; machine: {machine()}; pinned to one core, 1 torch thread, `nice -n 10`; the "
            "machine was shared with other jobs (wall times are under that load; both runs back to back).",
            f"- Command: `nice -n 10 python benchmarks/bench_ppo_wall.py --timesteps {args.timesteps} "
            f"--envs {args.envs}`",
            "- SB3 PPO defaults but `n_steps = 2048 // N` (rollouts of 2,048 transitions in both), the shipped "
            "estimator in the loop, no faults, training episode seeds from 20000. Tracking error: mean over "
            f"whole episodes of test seeds {', '.join(map(str, EVAL_SEEDS))}; the zero-action policy: "
            f"**{zero:.2f} deg**.",
            "",
            "| env | steps | wall [min] | CPU [min] | env steps / wall s | tracking error [deg] |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            f"- Speed-up of the whole training loop (rollouts + PPO updates): **{one['wall'] / vec['wall']:.2f}x** "
            f"wall, **{one['cpu'] / vec['cpu']:.2f}x** CPU time (the CPU ratio is the one the load distorts less). "
            f"At these wall rates 1M steps would cost {per_m['vector']:.1f} h on the vector env and "
            f"{per_m['single']:.1f} h on one env, on one shared core.",
            f"- Beats the zero-action policy after {args.timesteps:,} steps: vector env "
            f"{'yes' if vec['err'] < zero else 'no'} ({vec['err']:.2f} vs {zero:.2f} deg), one env "
            f"{'yes' if one['err'] < zero else 'no'} ({one['err']:.2f} deg). Not SB3's bare defaults: with "
            f"`n_steps=2048` per sub-env, {vec['n']} sub-envs gather {2048 * vec['n']:,} transitions per update, so "
            f"{args.timesteps:,} steps would be {-(-args.timesteps // (2048 * vec['n']))} updates "
            "(`--bare`: section `ppo-bare`).",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("ppo-wall", body)


def _updates(r: dict) -> str:
    """What one run's 50k steps amount to: PPO's rollouts of 2,048 transitions per sub-env, SAC's gradient steps."""
    if r["algo"] == "sac":
        return f"{r['steps'] // r['n']:,} gradient steps"
    return f"{-(-r['steps'] // (2048 * r['n']))} updates of {2048 * r['n']:,} transitions"


def bare(args, zero: float) -> None:
    """SB3's algorithms unchanged on the vector env with each sub-env count of ``--bare`` (``ppo-bare``)."""
    counts = [int(n) for n in args.bare.split(",")]
    runs = [train("vector", n, args.timesteps, bare=True, algo=a) for a in args.algos for n in counts]
    rows = [
        f"| {r['algo'].upper()} | {r['n']} | {_updates(r)} | {r['steps']:,} | {r['wall'] / 60:.1f} | "
        f"{r['cpu'] / 60:.1f} | {r['err']:.2f} | {'**yes**' if r['err'] < zero - 5.0 else 'no'} |"
        for r in runs
    ]
    best = min(runs, key=lambda r: r["err"])
    learned = [f"{r['algo'].upper()} on {r['n']} sub-env(s)" for r in runs if r["err"] < zero - 5.0]
    body = "\n".join(
        [
            "## A user's SB3 script with SB3's defaults on the vector env (issue 14)",
            "",
            f"- Date: {today()}; machine: {machine()}; pinned to one core, 1 torch thread, `nice -n 10`; the "
            "machine was shared with other jobs.",
            f"- Command: `nice -n 10 python benchmarks/bench_ppo_wall.py --timesteps {args.timesteps} --bare "
            f"{args.bare} --bare-algos {args.bare_algos}`",
            f'- `PPO("MlpPolicy", venv).learn({args.timesteps:_})` and '
            f'`SAC("MlpPolicy", venv).learn({args.timesteps:_})` with '
            '`venv = SB3VecEnv.make("softleg/KneeTracking-v0", N, estimator="shipped")` (`examples/sb3_defaults.py`; '
            "seed 0, training episode seeds from 20000), no faults, nothing else set. Tracking error: mean over "
            f"whole episodes of test seeds {', '.join(map(str, EVAL_SEEDS))}; the zero-action policy: "
            f'**{zero:.2f} deg**. "Learned" is a margin of more than 5 deg over it (a degree or two is no '
            "learned tracking: the trained policies of `ppo-wall` and `results/policies/` reach 11 and 3-4 deg).",
            "",
            f"| algorithm | sub-envs | what {args.timesteps:,} steps are | steps | wall [min] | CPU [min] | "
            "tracking error [deg] | learned |",
            "|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            f"- Best: {best['algo'].upper()} on {best['n']} sub-env(s), {best['err']:.2f} deg against "
            f"{zero:.2f}. SB3's defaults scale with the sub-env count: PPO gathers 2,048 transitions per "
            "sub-env before each update and SAC takes one gradient step per vector step, so more sub-envs mean "
            "fewer updates in the same 50k steps. Learned with nothing changed: "
            f"{', '.join(learned) or 'none'}. To use the vector env's speed, set `n_steps=128` for 16 sub-envs "
            "(rollouts of 2,048 transitions, SB3's single-env default: the README's snippet, 11 deg after 50k "
            "steps, `ppo-wall`).",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("ppo-bare", body)


if __name__ == "__main__":
    main()
