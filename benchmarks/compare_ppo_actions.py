"""A user's short PPO run on the env's own [0, 1] action box against centred actions (issue 14; validation).

The shipped pure PPO acts in [-1, 1] mapped to excitations ``(a + 1) / 2`` (``--centered-actions``,
section ``policy-compare``): on the box, its 1M-step run had learnt to leave two muscles off. This
asks whether the same mapping helps the README's short run as well: SB3's PPO with its defaults but
``n_steps = 2048 // N`` on ``SB3VecEnv.make(id, N)`` through the shipped estimator (no faults, training
episode seeds from 20000), once on the box and once wrapped in :func:`policies.sb3.CenteredActionVecEnv`,
for each of ``--seeds`` PPO seeds. Scored on the first 4 validation episodes (whole episodes, mean
|true angle - target|) with each muscle's mean excitation, beside the zero-action policy.

    python benchmarks/compare_ppo_actions.py [--timesteps 50000] [--envs 16] [--seeds 3] [--cpu 0] [--no-write]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from tqdm import tqdm

import testbed
from _results import cpu_flag, machine, pin_to_core, today, update_section
from policies.sb3 import CenteredActionVecEnv, centered_to_excitation
from policies.vec_env import SB3VecEnv
from testbed.splits import VALIDATION_EPISODES, check_validation_episodes

ID = testbed.ENV_IDS["original"]
EVAL_SEEDS = VALIDATION_EPISODES.seeds[:4]
KINDS = ("box", "centred")
MUSCLES = ("RF", "LB", "VI", "SB")


def evaluate(predict) -> tuple[float, np.ndarray]:
    """Mean |true angle - target| [deg] over whole validation episodes, and each muscle's mean excitation."""
    venv = gym.make_vec(ID, len(EVAL_SEEDS), estimator="shipped", autoreset_mode="Disabled")
    obs, _ = venv.reset(seed=list(EVAL_SEEDS))
    errors, actions = [], []
    for _ in range(venv.episode_steps):
        u = predict(obs)
        actions.append(u)
        obs, _, _, _, info = venv.step(u)
        errors.append(info["tracking_error_deg"])
    venv.close()
    return float(np.mean(errors)), np.mean(actions, axis=(0, 1))


def train(kind: str, n: int, seed: int, timesteps: int) -> dict:
    """One PPO run of ``kind`` ("box" or "centred"): its validation error, muscle means and wall time."""
    venv = SB3VecEnv.make(ID, n, estimator="shipped")
    venv.seed(20_000)  # training episode seeds (splits.TRAIN_EPISODES)
    if kind == "centred":
        venv = CenteredActionVecEnv(venv)
    agent = PPO("MlpPolicy", venv, n_steps=2048 // n, seed=seed, device="cpu", verbose=0)
    wall = time.perf_counter()
    agent.learn(timesteps)
    wall = time.perf_counter() - wall
    venv.close()
    to_u = centered_to_excitation if kind == "centred" else (lambda a: np.clip(a, 0.0, 1.0))
    err, muscles = evaluate(lambda o: to_u(agent.predict(o, deterministic=True)[0]))
    return {"kind": kind, "seed": seed, "err": err, "muscles": muscles.tolist(), "wall": wall}


def report(args, runs: list[dict], zero: float) -> str:
    rows = [
        f"| {r['seed']} | {r['kind']} | {r['err']:.2f} | " + " | ".join(f"{m:.3f}" for m in r["muscles"]) + " |"
        for r in runs
    ]
    med = {k: float(np.median([r["err"] for r in runs if r["kind"] == k])) for k in KINDS}
    wins = sum(
        a["err"] < b["err"]
        for a in runs
        for b in runs
        if a["kind"] == "centred" and b["kind"] == "box" and a["seed"] == b["seed"]
    )
    better = "centred" if med["centred"] < med["box"] else "box"
    return "\n".join(
        [
            "## A user's short PPO run: the [0, 1] box or centred actions (issue 14): validation episodes",
            "",
            f"- Date: {today()}; machine: {machine()}; one core, 1 torch thread; "
            f"{sum(r['wall'] for r in runs) / 60:.1f} min of training in all",
            f"- Command: `python benchmarks/compare_ppo_actions.py --timesteps {args.timesteps} --envs {args.envs} "
            f"--seeds {args.seeds}{cpu_flag(args.cpu)}`",
            f"- SB3 PPO, defaults but `n_steps = {2048 // args.envs}` on `SB3VecEnv.make(id, {args.envs})`, "
            f"{args.timesteps:,} steps, the shipped estimator, no faults; `centred` wraps the VecEnv in "
            "`policies.sb3.CenteredActionVecEnv` (actions in [-1, 1] as `(a + 1) / 2`). Error: mean |true angle - "
            f"target| [deg] over whole validation episodes {', '.join(map(str, EVAL_SEEDS))}; the zero-action policy: "
            f"**{zero:.2f} deg**.",
            "",
            "| PPO seed | actions | error [deg] | " + " | ".join(MUSCLES) + " |",
            "|---|---|---|" + "---|" * len(MUSCLES),
            *rows,
            "",
            f"- Median error: box {med['box']:.2f}, centred {med['centred']:.2f} deg; centred better on "
            f"{wins} of {args.seeds} seeds. For this short run the better is **{better}**.",
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--seeds", type=int, default=3, help="PPO seeds 0..N-1, each run on both action spaces")
    parser.add_argument("--cpu", type=int, default=0, help="pin to this core (-1: do not pin)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    if args.timesteps < 1 or args.envs < 1 or args.seeds < 1:
        parser.error("--timesteps, --envs and --seeds must be at least 1")
    check_validation_episodes(EVAL_SEEDS)
    torch.set_num_threads(1)
    pin_to_core(args.cpu)
    zero, _ = evaluate(lambda o: np.zeros((len(o), 4), np.float32))
    runs = []
    jobs = [(kind, seed) for seed in range(args.seeds) for kind in KINDS]
    for kind, seed in tqdm(jobs, desc="ppo runs", unit="run"):
        runs.append(train(kind, args.envs, seed, args.timesteps))
        tqdm.write(f"  {kind} seed {seed}: {runs[-1]['err']:.2f} deg, muscles {np.round(runs[-1]['muscles'], 3)}")
    body = report(args, runs, zero)
    print(body)
    if not args.no_write:
        update_section("ppo-actions", body)


if __name__ == "__main__":
    main()
