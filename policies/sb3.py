"""stable-baselines3 policies for the tracking envs: training (`softleg train-policy`) and loading.

Training runs ``n_envs`` environments in subprocesses (one per core), each with the estimator in the
loop and a random fault switched on at a random time in most episodes, so the policy learns to track
through what the estimator makes of broken sensors. Each env is wrapped in ``Monitor``; evaluation
and checkpoint callbacks write into the run folder, TensorBoard logs too when tensorboard is
installed (``pip install softleg[rl]``).

With ``residual=True`` the policy learns a bounded correction on top of the tuned PID instead of
the excitations themselves (:mod:`policies.residual`); its files are named ``residual_<algo>``.

Seeds (:mod:`testbed.splits`): the training envs reset from ``TRAIN_EPISODES`` seeds, the
EvalCallback's env (whose best checkpoint is a choice) from ``VALIDATION_EPISODES``; both pass
``splits.check_selection``, so no run reads a test episode (:func:`policy_env_seeds`).

``VecNormalize`` is not used: the env's observations are already scaled to about [-1, 1] and its
reward is a bounded tracking error, which is the job VecNormalize would do.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed import splits
from testbed.artifacts import artifact_path
from testbed.faults import FaultSchedule
from testbed.registration import ENV_IDS

ALGOS = ("ppo", "sac")
TRAIN_FAULTS = ("lost", "stretch", "offset", "deviation")
#: The EvalCallback's env is seeded from the validation episodes (a best-checkpoint pick is a choice),
#: the training envs from the training episodes (testbed.splits); ``seed`` offsets both.
EVAL_SEED_BASE = 1500


def policy_env_seeds(seed: int, n_envs: int) -> tuple[list[int], list[int]]:
    """The seeds of a training run's envs (``splits.TRAIN_EPISODES``) and of its EvalCallback env
    (``splits.VALIDATION_EPISODES``), for the run's ``seed``.

    Raises:
        splits.TestSeedError: If either would read a test episode seed.
    """
    train = [splits.TRAIN_EPISODES.seeds[0] + seed + i for i in range(n_envs)]
    evaluation = [EVAL_SEED_BASE + seed]
    splits.check_selection(episodes=train, what="SB3 policy training")
    splits.check_selection(episodes=evaluation, what="the SB3 EvalCallback (checkpoint choice)")
    return train, evaluation


def _algo(name: str):
    from stable_baselines3 import PPO, SAC

    table = {"ppo": PPO, "sac": SAC}
    if name not in table:
        raise ValueError(f"unknown algorithm {name!r}; valid: {', '.join(ALGOS)}")
    return table[name]


def random_faults(rng: np.random.Generator, episode_seconds: float = 30.0, p_fault: float = 0.8) -> FaultSchedule:
    """A training episode's faults: with probability ``p_fault`` one paper fault on 10-50 % of the
    sensors, switched on at a random time; otherwise none."""
    if rng.random() >= p_fault:
        return FaultSchedule.normal()
    fault = TRAIN_FAULTS[int(rng.integers(len(TRAIN_FAULTS)))]
    return FaultSchedule([(float(rng.uniform(0.0, 0.8 * episode_seconds)), fault, float(rng.uniform(0.1, 0.5)))])


@dataclass(frozen=True)
class EnvFactory:
    """Picklable env constructor for subprocess vector envs (each process loads its own estimator).

    The env is the registered id's (``gym.make``), which resolves ``estimator_path`` (a path or
    ``"shipped"``; None: the oracle) and sets the time limit from ``episode_seconds``.
    """

    model: str
    estimator_path: str | None
    target: str = "waypoints"
    episode_seconds: float = 30.0
    faults: bool = True
    residual: bool = False

    def __call__(self):
        import gymnasium as gym
        import torch
        from stable_baselines3.common.monitor import Monitor

        torch.set_num_threads(1)
        wrapped = gym.make(
            ENV_IDS[self.model],
            estimator=self.estimator_path,
            target=self.target,
            faults=random_faults if self.faults else None,
            episode_seconds=self.episode_seconds,
        )
        if self.residual:
            from policies.residual import ResidualPIDEnv

            wrapped = ResidualPIDEnv(wrapped, self.model)
        return Monitor(wrapped)


def make_vec_env(factory: EnvFactory, n_envs: int, seed: int, subprocess: bool = True):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns: list[Callable] = [factory] * n_envs
    vec = SubprocVecEnv(fns, start_method="spawn") if subprocess and n_envs > 1 else DummyVecEnv(fns)
    vec.seed(seed)
    return vec


def train_policy(
    algo: str,
    model: str,
    out: str | os.PathLike,
    *,
    timesteps: int,
    seed: int = 0,
    n_envs: int = 2,
    estimator_path: str | os.PathLike | None = None,
    eval_freq: int = 5_000,
    subprocess: bool = True,
    progress: bool = True,
    residual: bool = False,
) -> Path:
    """Train a PPO or SAC policy and save ``<out>/policy.zip`` (plus the best one, checkpoints, logs).

    ``residual``: learn a correction on top of the PID (:mod:`policies.residual`); the policy starts
    with a small action noise (log std -2) because the plant turns 0.03 of excitation into tens of
    degrees near the middle of its range.
    """
    import torch
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    cls = _algo(algo)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    est = None if estimator_path is None else str(estimator_path)
    train_seeds, eval_seeds = policy_env_seeds(seed, n_envs)
    # The in-process eval env first: a missing or mismatched artifact fails here, in one line, not
    # inside every subprocess env.
    eval_env = make_vec_env(EnvFactory(model, est, residual=residual), 1, eval_seeds[0], subprocess=False)
    train_env = make_vec_env(EnvFactory(model, est, residual=residual), n_envs, train_seeds[0], subprocess)
    tb = str(out / "tensorboard") if importlib.util.find_spec("tensorboard") else None
    kwargs = {"n_steps": 512, "batch_size": 256} if algo == "ppo" else {"learning_starts": 1_000, "train_freq": 4}
    if residual:
        kwargs["policy_kwargs"] = {"log_std_init": -2.0}
    agent = cls("MlpPolicy", train_env, seed=seed, verbose=0, tensorboard_log=tb, device="cpu", **kwargs)
    callbacks = [
        EvalCallback(
            eval_env,
            best_model_save_path=str(out / "best"),
            log_path=str(out / "eval"),
            eval_freq=max(1, eval_freq // n_envs),
            n_eval_episodes=3,
            deterministic=True,
        ),
        CheckpointCallback(max(1, 4 * eval_freq // n_envs), str(out / "checkpoints"), name_prefix=algo),
    ]
    try:
        if progress:
            callbacks.append(_TqdmCallback(timesteps, f"{algo} {model}"))
        agent.learn(total_timesteps=timesteps, callback=callbacks)
        path = out / "policy.zip"
        agent.save(path)
    finally:
        train_env.close()
        eval_env.close()
    return path


def _TqdmCallback(total: int, desc: str):  # noqa: N802 - a class factory (SB3 imported lazily)
    """A progress bar over timesteps with tqdm (SB3's own bar needs the optional rich package)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class Bar(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, desc=desc, unit="step")

        def _on_step(self) -> bool:
            self.bar.n = self.num_timesteps
            self.bar.refresh()
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return Bar()


def load_policy(algo: str, model: str, path: str | os.PathLike | None = None, *, residual: bool = False):
    """A saved SB3 policy (default: the shipped one for ``model``), ready for ``predict``.

    ``residual``: the policy is a correction on top of the PID; returns a
    :class:`policies.residual.ResidualPolicy` (call its ``reset`` at each episode start).

    Raises:
        ValueError: One line naming the file: missing, empty, not an SB3 ``algo`` file (truncated,
            corrupt or foreign), or a policy whose observation or action shape is not ``model``'s env's.
    """
    from testbed.models import load_model

    cls = _algo(algo)
    name = f"residual_{algo}" if residual else algo
    path = artifact_path(path, model, "policy", name=name)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a {algo} policy file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: file is empty, not a {algo} policy")
    try:
        policy = cls.load(path, device="cpu")
    except Exception as exc:  # noqa: BLE001 - SB3 raises many kinds on a foreign file
        lines = str(exc).strip().splitlines()
        detail = f"{type(exc).__name__}: {lines[0][:200]}" if lines else type(exc).__name__
        raise ValueError(f"{path}: not a loadable {algo} policy (truncated, corrupt or foreign: {detail})") from None
    spec = load_model(model)
    n_joints, n_muscles = len(spec.joints), len(spec.muscle_names)
    want_obs, want_act = (3 * n_joints + n_muscles + 1,), (n_muscles,)
    got_obs, got_act = policy.observation_space.shape, policy.action_space.shape
    if (got_obs, got_act) != (want_obs, want_act):
        raise ValueError(
            f"{path}: policy takes observations {got_obs} and gives actions {got_act}, but the {model} "
            f"env has observations {want_obs} and actions {want_act} (a policy for another model?)"
        )
    if not residual:
        return policy
    from policies.residual import ResidualPolicy

    return ResidualPolicy(policy, model)
