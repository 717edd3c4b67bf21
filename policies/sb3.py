"""stable-baselines3 policies for the tracking envs: training (`softleg train-policy`) and loading.

Training runs on the batched vector env (:mod:`testbed.vector`, ``gym.make_vec``): ``n_envs`` tracking
envs in this one process, adapted to SB3 by :class:`policies.vec_env.SB3VecEnv`, each with the
estimator in the loop and a random fault switched on at a random time in most episodes
(:func:`random_faults`), so the policy learns to track through what the estimator makes of broken
sensors. The stack is ``SB3VecEnv -> [ResidualPIDVecEnv] -> VecMonitor -> VecNormalize``:
``VecNormalize`` normalises observations and rewards, and its statistics are saved beside every
policy file (``<name>.vecnormalize.pkl``, :func:`testbed.artifacts.normalization_path`) and applied
by :func:`load_policy`, so the tracking grid and ``softleg track --controller ppo|sac`` see the
policy's observations as it was trained on them.

A run folder holds ``policy.zip`` (the last policy), ``best/policy.zip`` (the checkpoint with the
best mean return on the validation episodes, :data:`testbed.splits.VALIDATION_EPISODES`; nothing
else chooses it), ``checkpoints/`` (every ``checkpoint_freq`` steps, with the normalisation and,
for SAC, the replay buffer: ``resume=True`` continues from the last one), ``eval/curve.csv`` and
``learning_curve.png`` (validation return and tracking RMSE against steps), ``report.md``,
``summary.json`` (wall time, steps/s) and TensorBoard logs when tensorboard is installed.

With ``centered_actions=True`` the policy acts in [-1, 1]^M, mapped to excitations ``(a + 1) / 2``
(:func:`CenteredActionVecEnv`; :func:`load_policy` maps a saved policy's actions back). An untrained
PPO's Gaussian has mean 0: on the env's own [0, 1] box that is no excitation, and the half of its
samples below 0 are clipped to the same 0, so a muscle whose mean drifts below 0 gets no gradient
back and stays off; centred, every muscle starts at 0.5.

With ``residual=True`` the policy learns a bounded correction on top of the tuned PID instead of
the excitations themselves (:mod:`policies.residual`); its files are named ``residual_<algo>``.

Seeds (:mod:`testbed.splits`): the training sub-envs reset from ``TRAIN_EPISODES`` seeds
(:func:`train_seeds`), the validation env (whose best checkpoint is a choice) from
``VALIDATION_EPISODES`` (:func:`validation_seeds`); both pass ``splits.check_selection``, so no run
reads a test episode.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import json
import os
import pickle
import time
from pathlib import Path
from typing import Any

import numpy as np

from testbed import splits
from testbed.artifacts import artifact_path, normalization_path
from testbed.faults import FaultSchedule
from testbed.registration import ENV_IDS
from testbed.tasks import check_weight

ALGOS = ("ppo", "sac")
TRAIN_FAULTS = ("lost", "stretch", "offset", "deviation")
NORMALIZATION_TAG = "vecnormalize"  # what a trained model records of its observation normalisation
CENTERED_TAG = "centered"  # what a trained model records of actions in [-1, 1] mapped to (a + 1) / 2

#: Per-algorithm settings the runs start from (SB3 defaults otherwise). PPO: a rollout of 128 steps per
#: sub-env (2,048 transitions with 16 envs, SB3's single-env default) in minibatches of 256, an initial
#: action noise of std e^-1 (SB3's 1.0 is the whole excitation range) and two hidden layers of 128
#: (chosen on validation episodes, ``benchmarks/sweep_ppo.py``, RESULTS.md ``ppo-sweep``). SAC: one
#: gradient step per 4 transitions of 8 sub-envs, after 5,000 random steps.
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {"n_steps": 128, "batch_size": 256, "policy_kwargs": {"log_std_init": -1.0, "net_arch": [128, 128]}},
    "sac": {"learning_starts": 5_000, "train_freq": 1, "gradient_steps": 2, "batch_size": 256},
}
DEFAULT_ENVS = {"ppo": 16, "sac": 8}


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


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    """One `softleg train-policy` run.

    Attributes:
        algo: ``ppo`` or ``sac``.
        model: Leg model.
        timesteps: Env steps to train for (over all sub-envs).
        seed: Seed of the networks and of the training episodes (sub-env i of the vector env starts
            from episode seed ``20000 + 1000 * seed + i``, inside :data:`testbed.splits.TRAIN_EPISODES`).
        n_envs: Sub-envs of the vector env (all in this process); None: 16 for PPO, 8 for SAC.
        estimator: The estimator in the loop: ``"shipped"``, an artifact path, or None (oracle: the
            true angle).
        residual: Learn a correction on top of the PID (:mod:`policies.residual`).
        faults: Random faults in the training and validation episodes (:func:`random_faults`).
        episode_seconds: Episode length.
        eval_freq: Validate every this many env steps.
        eval_episodes: Validation episodes per evaluation (the first seeds of ``VALIDATION_EPISODES``).
        checkpoint_freq: Checkpoint every this many env steps.
        normalize: Normalise observations and rewards with ``VecNormalize``.
        centered_actions: The policy acts in [-1, 1] mapped to excitations ``(a + 1) / 2`` (see the
            module docstring); not with ``residual`` (whose corrections are in [-1, 1] already). None
            (default): True for a pure PPO (the shipped one's recipe), False otherwise (SAC squashes its
            actions into the env's box itself).
        action_rate_weight: The env's action-rate (smoothness) cost in the training and validation
            episodes (see :mod:`testbed.envs`); 0 is the env's default reward.
        hyperparams: Overrides of :data:`HYPERPARAMS` (SB3 keyword arguments of the algorithm).
    """

    algo: str = "ppo"
    model: str = "original"
    timesteps: int = 1_000_000
    seed: int = 0
    n_envs: int | None = None
    estimator: str | None = "shipped"
    residual: bool = False
    faults: bool = True
    episode_seconds: float = 30.0
    eval_freq: int = 25_000
    eval_episodes: int = 8
    checkpoint_freq: int = 100_000
    normalize: bool = True
    centered_actions: bool | None = None
    action_rate_weight: float = 0.0
    hyperparams: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        _algo(self.algo)
        if self.model not in ENV_IDS:
            raise ValueError(f"unknown model {self.model!r}; valid: {', '.join(ENV_IDS)}")
        for name in ("timesteps", "eval_freq", "eval_episodes", "checkpoint_freq"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.n_envs is not None and self.n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {self.n_envs}")
        if self.centered_actions is None:
            object.__setattr__(self, "centered_actions", self.algo == "ppo" and not self.residual)
        if self.centered_actions and self.residual:
            raise ValueError("centered_actions is for a pure policy; a residual one acts in [-1, 1] already")
        object.__setattr__(self, "action_rate_weight", check_weight(self.action_rate_weight, "action_rate_weight"))

    @property
    def name(self) -> str:
        """The policy's name: ``ppo``, ``sac``, ``residual_ppo`` or ``residual_sac``."""
        return f"residual_{self.algo}" if self.residual else self.algo

    @property
    def envs(self) -> int:
        return DEFAULT_ENVS[self.algo] if self.n_envs is None else self.n_envs

    def algo_kwargs(self) -> dict[str, Any]:
        base = dict(HYPERPARAMS[self.algo])
        if self.residual:  # the plant turns 0.03 of excitation into tens of degrees mid-range: start gently
            base["policy_kwargs"] = {"log_std_init": -2.0}
        return {**base, **self.hyperparams}


def make_env(cfg: PolicyTrainConfig, n_envs: int):
    """The SB3 env stack of a run without its normalisation: ``SB3VecEnv -> [residual] -> VecMonitor``."""
    from stable_baselines3.common.vec_env import VecMonitor

    from policies.vec_env import SB3VecEnv

    faults = functools.partial(random_faults, episode_seconds=cfg.episode_seconds) if cfg.faults else None
    venv = SB3VecEnv.make(
        ENV_IDS[cfg.model],
        n_envs,
        estimator=cfg.estimator,
        faults=faults,
        episode_seconds=cfg.episode_seconds,
        action_rate_weight=cfg.action_rate_weight,
    )
    if cfg.residual:
        from policies.residual import ResidualPIDVecEnv

        venv = ResidualPIDVecEnv(venv, cfg.model)
    if cfg.centered_actions:
        venv = CenteredActionVecEnv(venv)
    return VecMonitor(venv)


def centered_to_excitation(actions: np.ndarray) -> np.ndarray:
    """Actions in [-1, 1] as excitations ``(a + 1) / 2``, clipped to [0, 1]."""
    return np.clip((np.asarray(actions, dtype=np.float32) + 1.0) * 0.5, 0.0, 1.0)


def CenteredActionVecEnv(venv):  # noqa: N802
    """An SB3 VecEnv whose actions are in [-1, 1]^M, stepping ``venv`` with ``(a + 1) / 2``."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _CenteredActionVecEnv(VecEnvWrapper):
        def __init__(self) -> None:
            m = venv.action_space.shape[0]
            super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, (m,), np.float32))

        def reset(self):
            return self.venv.reset()

        def step_async(self, actions) -> None:
            self.venv.step_async(centered_to_excitation(actions))

        def step_wait(self):
            return self.venv.step_wait()

    return _CenteredActionVecEnv()


def train_seeds(cfg: PolicyTrainConfig, segment: int = 0) -> list[int]:
    """Episode seeds of the training sub-envs (a resumed segment starts from fresh ones), all training seeds."""
    first = splits.TRAIN_EPISODES.seeds[0] + 1000 * cfg.seed + cfg.envs * segment
    seeds = list(range(first, first + cfg.envs))
    splits.check_selection(episodes=seeds, what="SB3 policy training")
    if not set(seeds) <= set(splits.TRAIN_EPISODES.seeds):
        raise ValueError(
            f"seed {cfg.seed} with {cfg.envs} envs leaves the training episode seeds (splits.TRAIN_EPISODES)"
        )
    return seeds


def validation_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` validation episode seeds (consecutive: an SB3 VecEnv seeds sub-env i with ``s + i``)."""
    seeds = splits.VALIDATION_EPISODES.first(n)
    splits.check_selection(episodes=seeds, what="policy checkpoint selection (train-policy)")
    if seeds != tuple(range(seeds[0], seeds[0] + n)):
        raise ValueError(f"{n} validation episodes are not consecutive seeds; use at most 100")
    return seeds


def train_policy(
    cfg: PolicyTrainConfig, out: str | os.PathLike, *, resume: bool = False, progress: bool = True
) -> Path:
    """Train a PPO or SAC policy on the vector env; ``<out>/policy.zip`` (see the module docstring).

    Raises:
        ValueError: A run folder with checkpoints and ``resume`` False, ``resume`` with none, or a resume
            whose ``centered_actions`` is not the run's.
    """
    import torch
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from policies import training_run

    out = Path(out)
    done = training_run.checkpoints(out / "checkpoints", cfg.algo)
    if done and not resume:
        raise ValueError(f"{out} already holds checkpoints; pass --resume to continue, or choose another --out")
    if resume and not done:
        raise ValueError(f"nothing to resume: no {cfg.algo} checkpoint in {out / 'checkpoints'}")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    history = training_run.load_summary(out) if resume else {}
    seeds = validation_seeds(cfg.eval_episodes)
    # The eval env first: a missing or mismatched estimator fails here, in one line.
    eval_env = VecNormalize(make_env(cfg, cfg.eval_episodes), training=False, norm_obs=cfg.normalize, norm_reward=False)
    train_env = make_env(cfg, cfg.envs)
    train_env.seed(train_seeds(cfg, len(history.get("segments", [])))[0])
    try:
        agent, train_env = _agent(cfg, train_env, out, done[-1] if resume else None)
    except Exception:
        train_env.close()
        eval_env.close()
        raise
    n = cfg.envs
    validation = training_run.ValidationCallback(eval_env, seeds, out, max(1, cfg.eval_freq // n), cfg.name)
    callbacks = [
        validation,
        CheckpointCallback(
            max(1, cfg.checkpoint_freq // n),
            str(out / "checkpoints"),
            name_prefix=cfg.algo,
            save_replay_buffer=cfg.algo == "sac",
            save_vecnormalize=True,
        ),
    ]
    if progress:
        callbacks.append(training_run.progress_bar(cfg.timesteps, f"{cfg.name} {cfg.model}"))
    start_steps, start = agent.num_timesteps, time.perf_counter()
    try:
        agent.learn(
            total_timesteps=max(0, cfg.timesteps - start_steps),
            callback=callbacks,
            reset_num_timesteps=not resume,
            tb_log_name=cfg.name,
        )
        path = save_policy(agent, out / "policy.zip")
    finally:
        wall = time.perf_counter() - start
        segment = {"steps": agent.num_timesteps - start_steps, "wall_seconds": wall, "eval_seconds": validation.seconds}
        training_run.finish(out, cfg, history, segment, agent.num_timesteps)
        train_env.close()
        eval_env.close()
    return path


def _agent(cfg: PolicyTrainConfig, venv, out: Path, checkpoint: tuple | None):
    """A new agent on ``VecNormalize(venv)``, or the one of ``checkpoint`` with its normalisation (and buffer)."""
    from stable_baselines3.common.vec_env import VecNormalize

    cls = _algo(cfg.algo)
    tb = str(out / "tensorboard") if importlib.util.find_spec("tensorboard") else None
    gamma = cfg.algo_kwargs().get("gamma", 0.99)
    if checkpoint is None:
        env = VecNormalize(venv, norm_obs=cfg.normalize, norm_reward=cfg.normalize, gamma=gamma)
        agent = cls("MlpPolicy", env, seed=cfg.seed, verbose=0, tensorboard_log=tb, device="cpu", **cfg.algo_kwargs())
        agent.softleg_normalization = NORMALIZATION_TAG if cfg.normalize else None
        agent.softleg_actions = CENTERED_TAG if cfg.centered_actions else None
        return agent, env
    _, zip_path, norm_path, buffer_path = checkpoint
    env = VecNormalize.load(str(norm_path), venv)
    agent = cls.load(zip_path, env=env, device="cpu", tensorboard_log=tb)
    _check_resumed(agent, cfg, zip_path)
    if buffer_path is not None and cfg.algo == "sac":
        agent.load_replay_buffer(buffer_path)
    return agent, env


def _check_resumed(agent, cfg: PolicyTrainConfig, path: Path) -> None:
    """Refuse to resume ``agent`` (loaded from ``path``) with an action space other than the one it was trained in.

    The saved ``VecNormalize`` carries the action space of the run that wrote it, so SB3's own space check
    passes whatever ``cfg`` builds; without this a run resumed with the other ``--centered-actions``
    setting would train on actions it maps one way and save a policy tagged the other.
    """
    saved = getattr(agent, "softleg_actions", None) == CENTERED_TAG  # a run from before the tag: not centred
    if saved != bool(cfg.centered_actions):
        state = {True: "on", False: "off"}
        flag = "--centered-actions" if saved else "--no-centered-actions"
        raise ValueError(
            f"{path}: the run was trained with centred actions {state[saved]}, but this resume has them "
            f"{state[bool(cfg.centered_actions)]}; resume it with {flag} (the command in its summary.json)"
        )


def save_policy(agent, path: str | os.PathLike) -> Path:
    """Save ``agent`` and, beside it, its ``VecNormalize`` statistics (what :func:`load_policy` reads)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    agent.save(path)
    norm = agent.get_vec_normalize_env()
    if norm is not None:
        norm.save(str(normalization_path(path)))
    return path


class NormalizedPolicy:
    """An SB3 policy and the ``VecNormalize`` statistics it was trained with: ``predict`` on raw observations."""

    def __init__(self, policy, normalization) -> None:
        self.policy, self.normalization = policy, normalization
        self.observation_space, self.action_space = policy.observation_space, policy.action_space

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = self.normalization.normalize_obs(np.asarray(obs, dtype=np.float32))
        return self.policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)


class CenteredPolicy:
    """A policy trained with ``centered_actions``: ``predict`` gives excitations ``(a + 1) / 2`` in [0, 1]."""

    def __init__(self, policy) -> None:
        from gymnasium import spaces

        self.policy = policy
        self.observation_space = policy.observation_space
        self.action_space = spaces.Box(0.0, 1.0, policy.action_space.shape, np.float32)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        actions, state = self.policy.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        return centered_to_excitation(actions), state


def _load_normalization(path: Path, trained_with: Any):
    """The saved ``VecNormalize`` beside a policy (frozen), or None for a policy trained without one."""
    norm_path = normalization_path(path)
    if not norm_path.is_file():
        if trained_with == NORMALIZATION_TAG:
            raise ValueError(
                f"{path}: the policy was trained with VecNormalize but {norm_path.name} is not beside it; "
                "copy the .vecnormalize.pkl that came with it"
            )
        return None
    try:
        with open(norm_path, "rb") as fh:
            norm = pickle.load(fh)
        obs_rms = norm.obs_rms
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign pickle raises many kinds
        raise ValueError(f"{norm_path}: not a VecNormalize file ({type(exc).__name__})") from None
    norm.training, norm.norm_reward = False, False
    if getattr(obs_rms, "mean", np.zeros(0)).shape != norm.observation_space.shape:
        raise ValueError(f"{norm_path}: normalisation statistics of another observation shape")
    return norm


def load_policy(algo: str, model: str, path: str | os.PathLike | None = None, *, residual: bool = False):
    """A saved SB3 policy (default: the shipped one for ``model``), ready for ``predict`` on the env's observations.

    A ``<name>.vecnormalize.pkl`` beside the file (written by training) is applied to every observation
    (:class:`NormalizedPolicy`). ``residual``: the policy is a correction on top of the PID; returns a
    :class:`policies.residual.ResidualPolicy` (call its ``reset`` at each episode start).

    Raises:
        ValueError: One line naming the file: missing, empty, not an SB3 ``algo`` file (truncated,
            corrupt or foreign), a policy whose observation or action shape is not ``model``'s env's,
            or one trained with normalisation whose statistics are missing or broken.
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
    centered = getattr(policy, "softleg_actions", None) == CENTERED_TAG
    if centered and residual:
        raise ValueError(f"{path}: a policy with centred actions, not a residual one")
    norm = _load_normalization(path, getattr(policy, "softleg_normalization", None))
    if norm is not None:
        policy = NormalizedPolicy(policy, norm)
    if centered:
        return CenteredPolicy(policy)
    if not residual:
        return policy
    from policies.residual import ResidualPolicy

    return ResidualPolicy(policy, model)


def write_json(path: Path, data: dict) -> None:
    from testbed.io import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
