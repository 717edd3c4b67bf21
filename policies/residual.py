"""Residual RL on top of the PID: the policy adds a bounded correction to the PID's excitations.

``u = clip(u_pid(obs) + scale * a, 0, 1)`` with ``a`` in [-1, 1]^M from the SB3 policy and the PID
(feedforward included) of ``policies/pid_gains.toml`` for the estimated-angle loop. A fresh policy's
mean action is about 0, so training starts from the PID's tracking and only has to learn what the
PID misses. This is *not* a pure RL controller: reports label it ``residual_ppo`` and keep the pure
PPO rows beside it.

The same composition (:func:`compose`) runs in training (:class:`ResidualPIDEnv`, a gymnasium wrapper
around one tracking env, or :class:`ResidualPIDVecEnv`, an SB3 VecEnv wrapper with one PID per
sub-env) and in evaluation (:class:`ResidualPolicy`, the loaded SB3 policy plus its PID, with the SB3
``predict`` signature); each calls a PID exactly once per env step, so its integrator and
feedforward lead see the same sequence, and resets it when its episode starts.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policies.pid import PIDController

RESIDUAL_SCALE = 0.1  # the largest correction per muscle (excitation units)


def compose(pid_u: np.ndarray, action: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The excitations ``clip(pid_u + scale * clip(action, -1, 1), 0, 1)`` (float32) and the correction."""
    correction = scale * np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
    return np.clip(pid_u + correction, 0.0, 1.0).astype(np.float32), correction


class ResidualPIDEnv(gym.Wrapper):
    """The tracking env with actions in [-1, 1]^M as corrections to the PID's excitations.

    Args:
        env: A tracking env (``KneeTrackingEnv``, possibly wrapped).
        model: Leg model of the PID.
        scale: The largest correction per muscle.
        source: Which stored PID gains to use (``estimate`` or ``oracle``).
    """

    def __init__(self, env: gym.Env, model: str, scale: float = RESIDUAL_SCALE, source: str = "estimate"):
        super().__init__(env)
        self.pid = PIDController(model, source=source)
        self.scale = float(scale)
        M = env.action_space.shape[0]
        self.action_space = spaces.Box(-1.0, 1.0, (M,), np.float32)
        self._obs = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.pid.reset()
        self._obs = obs
        return obs, info

    def step(self, action):
        u, correction = compose(self.pid.act(self._obs), np.asarray(action).reshape(-1), self.scale)
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = {**info, "pid_action": u - correction, "residual": correction}
        self._obs = obs
        return obs, reward, terminated, truncated, info


def ResidualPIDVecEnv(venv, model: str, scale: float = RESIDUAL_SCALE, source: str = "estimate"):  # noqa: N802
    """An SB3 VecEnv of tracking envs with actions in [-1, 1]^M as corrections to one PID per sub-env.

    The SB3 twin of :class:`ResidualPIDEnv` (a class made when called, SB3 being imported lazily): each
    sub-env's PID acts on its last observation and is reset when its episode ends (SB3 VecEnvs reset an
    ended sub-env in the same step, so the next observation is the new episode's first).
    """
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _ResidualPIDVecEnv(VecEnvWrapper):
        def __init__(self) -> None:
            m = venv.action_space.shape[0]
            super().__init__(venv, action_space=spaces.Box(-1.0, 1.0, (m,), np.float32))
            self.pids = [PIDController(model, source=source) for _ in range(venv.num_envs)]
            self.scale = float(scale)
            self._obs = None
            self._last = None

        def reset(self):
            obs = self.venv.reset()
            for pid in self.pids:
                pid.reset()
            self._obs = obs
            return obs

        def step_async(self, actions) -> None:
            rows = [compose(pid.act(o), a, self.scale) for pid, o, a in zip(self.pids, self._obs, actions, strict=True)]
            self._last = rows
            self.venv.step_async(np.stack([u for u, _ in rows]))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            for i, (u, correction) in enumerate(self._last):
                infos[i]["pid_action"], infos[i]["residual"] = u - correction, correction
                if dones[i]:
                    self.pids[i].reset()
            self._obs = obs
            return obs, rewards, dones, infos

    return _ResidualPIDVecEnv()


class ResidualPolicy:
    """A trained residual SB3 policy and its PID, acting like one SB3 policy on the tracking env.

    Call :meth:`reset` at each episode start and :meth:`predict` once per step.
    """

    def __init__(self, policy, model: str, scale: float = RESIDUAL_SCALE, source: str = "estimate"):
        self.policy = policy
        self.pid = PIDController(model, source=source)
        self.scale = float(scale)

    def reset(self) -> None:
        self.pid.reset()

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 1:
            raise ValueError("ResidualPolicy acts on one observation at a time (its PID has state)")
        a, _ = self.policy.predict(obs, deterministic=deterministic)
        return compose(self.pid.act(obs), a, self.scale)[0], state
