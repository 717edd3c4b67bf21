"""A first SB3 script on softleg: SAC or PPO with SB3's defaults, nothing changed, on the vector env.

    python examples/sb3_defaults.py [--algo sac|ppo] [--envs 1] [--timesteps 50000]

`SB3VecEnv.make` is `gym.make_vec("softleg/KneeTracking-v0", N)` (N legs in one process, one batched
estimator call per step) behind SB3's `VecEnv` interface (SB3 2.x cannot take a gymnasium `VectorEnv`
itself). SB3's defaults scale with the sub-env count: PPO gathers 2,048 transitions per sub-env before
each update, SAC takes one gradient step per vector step, so more sub-envs mean fewer updates in the same
number of steps. `ppo-bare` in benchmarks/RESULTS.md measures 1, 2, 4 and 16 sub-envs for both.
"""

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO, SAC

import testbed  # noqa: F401 - registers the softleg env ids
from policies.vec_env import SB3VecEnv


def mean_tracking_error(predict, seeds=(5000, 5001, 5002, 5003)) -> float:
    """Mean |true knee angle - target| [deg] over whole episodes, one sub-env per seed."""
    venv = gym.make_vec("softleg/KneeTracking-v0", len(seeds), estimator="shipped", autoreset_mode="Disabled")
    obs, _ = venv.reset(seed=list(seeds))
    errors = []
    for _ in range(venv.episode_steps):
        obs, _, _, _, info = venv.step(predict(obs))
        errors.append(info["tracking_error_deg"])
    venv.close()
    return float(np.mean(errors))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    ap.add_argument("--envs", type=int, default=1)
    ap.add_argument("--timesteps", type=int, default=50_000)
    args = ap.parse_args()
    venv = SB3VecEnv.make("softleg/KneeTracking-v0", args.envs, estimator="shipped")
    model = {"sac": SAC, "ppo": PPO}[args.algo]("MlpPolicy", venv, verbose=1).learn(args.timesteps)
    venv.close()
    trained = mean_tracking_error(lambda o: model.predict(o, deterministic=True)[0])
    zero = mean_tracking_error(lambda o: np.zeros((len(o), 4), np.float32))
    print(f"mean tracking error: {args.algo.upper()} {trained:.2f} deg, zero action {zero:.2f} deg")


if __name__ == "__main__":
    main()
