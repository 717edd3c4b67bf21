"""Residual RL on the PID: a zero correction is the PID itself, in training and in evaluation."""

import gymnasium as gym
import numpy as np
import pytest

from policies.pid import PIDController
from policies.residual import RESIDUAL_SCALE, ResidualPIDEnv, ResidualPolicy
from testbed.envs import KneeTrackingEnv


class _Constant:
    def __init__(self, value):
        self.value = value

    def predict(self, obs, deterministic=True):
        return np.full(4, self.value, np.float32), None


def _pid_rollout(steps: int):
    env, pid = KneeTrackingEnv("original", episode_seconds=5.0), PIDController("original")
    obs, _ = env.reset(seed=3)
    out = []
    for _ in range(steps):
        obs, _, _, _, info = env.step(pid.act(obs))
        out.append(info["true_angles"][0])
    env.close()
    return np.array(out)


def test_zero_correction_reproduces_the_pid_episode():
    env = ResidualPIDEnv(KneeTrackingEnv("original", episode_seconds=5.0), "original")
    assert env.action_space.low.min() == -1.0 and env.action_space.high.max() == 1.0
    env.reset(seed=3)
    angles = []
    for _ in range(30):
        _, _, _, _, info = env.step(np.zeros(4, np.float32))
        angles.append(info["true_angles"][0])
        assert np.all(info["residual"] == 0.0)
    env.close()
    np.testing.assert_array_equal(angles, _pid_rollout(30))


def test_residual_policy_adds_a_bounded_correction():
    obs = np.array([0.3, -0.2, 0.01, 0.2, 0.2, 0.2, 0.2, 0.0], np.float32)
    pid = PIDController("original")
    base = pid.act(obs)
    policy = ResidualPolicy(_Constant(5.0), "original")  # out of range: clipped to +1
    u, _ = policy.predict(obs)
    np.testing.assert_allclose(u, np.clip(base + RESIDUAL_SCALE, 0.0, 1.0), atol=1e-6)
    policy.reset()
    u_again, _ = policy.predict(obs)
    np.testing.assert_array_equal(u, u_again)  # reset restarts the PID's integrator and lead
    with pytest.raises(ValueError, match="one observation"):
        policy.predict(np.zeros((2, 8), np.float32))


def test_the_vector_twin_with_zero_correction_runs_one_pid_per_sub_env_across_resets():
    from policies.residual import ResidualPIDVecEnv
    from policies.vec_env import SB3VecEnv

    kw = {"episode_seconds": 0.8, "warmup_steps": 3}  # 8 steps an episode: 12 steps cross a reset
    venv = ResidualPIDVecEnv(SB3VecEnv.make("softleg/KneeTracking-v0", 2, **kw), "original")
    assert venv.action_space.low.min() == -1.0 and venv.action_space.high.max() == 1.0
    venv.seed(3)
    venv.reset()
    got = []
    for _ in range(12):
        venv.step_async(np.zeros((2, 4), np.float32))
        _, _, dones, infos = venv.step_wait()
        got.append([info["true_angles"][0] for info in infos])
        assert all(np.all(info["residual"] == 0.0) for info in infos)
    venv.close()
    for i in range(2):  # sub-env i: seed 3 + i, its PID reset with each episode, as one env and one PID
        env, pid = gym.make("softleg/KneeTracking-v0", **kw), PIDController("original")  # with its TimeLimit
        obs, _ = env.reset(seed=3 + i)
        want = []
        for _ in range(12):
            obs, _, terminated, truncated, info = env.step(pid.act(obs))
            want.append(info["true_angles"][0])
            if terminated or truncated:
                obs, _ = env.reset()
                pid.reset()
        env.close()
        np.testing.assert_array_equal(np.array(got)[:, i], want)
