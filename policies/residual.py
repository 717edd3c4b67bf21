"""Residual RL on top of the PID: the policy adds a bounded correction to the PID's excitations.

``u = clip(u_pid(obs) + scale * a, 0, 1)`` with ``a`` in [-1, 1]^M from the SB3 policy and the PID
(feedforward included) of ``policies/pid_gains.toml`` for the estimated-angle loop. A fresh policy's
mean action is about 0, so training starts from the PID's tracking and only has to learn what the
PID misses. This is *not* a pure RL controller: reports label it ``residual_ppo`` and keep the pure
PPO rows beside it.

The same composition runs in training (:class:`ResidualPIDEnv`, a gymnasium wrapper around the
tracking env) and in evaluation (:class:`ResidualPolicy`, the loaded SB3 policy plus its PID, with the
SB3 ``predict`` signature); both call the PID exactly once per env step, so its integrator and
feedforward lead see the same sequence.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from policies.pid import PIDController

RESIDUAL_SCALE = 0.1  # the largest correction per muscle (excitation units)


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
        a = np.clip(np.asarray(action, dtype=float).reshape(-1), -1.0, 1.0)
        u = np.clip(self.pid.act(self._obs) + self.scale * a, 0.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = {**info, "pid_action": u - self.scale * a, "residual": self.scale * a}
        self._obs = obs
        return obs, reward, terminated, truncated, info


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
        u = np.clip(self.pid.act(obs) + self.scale * np.clip(a, -1.0, 1.0), 0.0, 1.0)
        return u.astype(np.float32), state
