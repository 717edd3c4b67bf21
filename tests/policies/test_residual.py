"""Residual RL on the PID: a zero correction is the PID itself, in training and in evaluation."""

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
