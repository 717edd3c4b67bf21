"""The one rollout loop: the same arrays as stepping the env by hand, and its options."""

import gymnasium as gym
import numpy as np
import pytest

import testbed  # noqa: F401 - registers the ids
from policies.pid import PIDController
from testbed.envs import KneeTrackingEnv
from testbed.experiments.rollout import OpenLoop, rollout
from testbed.faults import FaultSchedule


def _env():
    return KneeTrackingEnv("original", faults=FaultSchedule([(1.0, "lost", 0.3)]), episode_seconds=3.0)


def test_rollout_records_what_stepping_by_hand_sees():
    env = _env()
    pid = PIDController("original", source="oracle")
    obs, _ = env.reset(seed=4)
    pid.reset()
    by_hand = {"action": [], "reward": [], "target": [], "true_angles": [], "fault_mask": [], "readings": []}
    for _ in range(env.episode_steps):
        action, _ = pid.predict(obs)
        obs, reward, _, _, info = env.step(action)
        by_hand["action"].append(np.asarray(action, float))
        by_hand["reward"].append(reward)
        for key in ("target", "true_angles", "fault_mask", "readings"):
            by_hand[key].append(info[key])
    r = rollout(env, PIDController("original", source="oracle"), seed=4)
    env.close()
    assert len(r) == 30 and r["obs"].shape == (30, 8) and r["obs"].dtype == np.float32
    for key, rows in by_hand.items():
        np.testing.assert_array_equal(r[key], np.array(rows), err_msg=key)
    assert r["fault_mask"].dtype == bool and r["fault_mask"][-1].sum() == 12
    np.testing.assert_allclose(r.time, 0.1 * np.arange(1, 31))
    with pytest.raises(KeyError, match="no 'mu' in this rollout"):
        r["mu"]


def test_open_loop_hooks_frames_and_fields():
    u = np.linspace(0.1, 0.6, 20)[:, None] * np.ones(4)
    env = KneeTrackingEnv("original", episode_seconds=2.0, render_mode="rgb_array")
    seen = []
    r = rollout(env, OpenLoop(u), seed=0, fields=("true_angles",), frames_every=5, on_step=lambda k, *_: seen.append(k))
    np.testing.assert_array_equal(r.action, u)
    assert seen == list(range(20)) and len(r.frames) == 4 and r.frames[0].shape == (320, 320, 3)
    assert set(r.arrays) == {"action", "reward", "obs", "true_angles"}
    with pytest.raises(IndexError, match="OpenLoop has 20 actions"):
        rollout(env, OpenLoop(u), seed=0, steps=21)
    env.close()


def test_rollout_stops_where_the_time_limit_truncates():
    env = gym.make("softleg/KneeTracking-v0", episode_seconds=1.0, warmup_steps=0)
    r = rollout(env, OpenLoop(np.full((50, 4), 0.3)), seed=0, steps=50)
    assert len(r) == 10 and r.true.shape == (10, 1)
    env.close()
