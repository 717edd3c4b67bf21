import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import testbed
from testbed.envs import KneeTrackingEnv, make_targets
from testbed.experiments.artifacts import layout_for_model
from testbed.faults import FaultSchedule
from testbed.models import load_model


@pytest.mark.parametrize("env_id", sorted(testbed.ENV_IDS.values()))
def test_registered_env_passes_both_checkers(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 300
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    env.close()


def _rollout(env, seed, n=40):
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(0, 1, (n, env.action_space.shape[0])).astype(np.float32)
    out = [obs]
    for a in actions:
        obs, reward, *_ = env.step(a)
        out.append(np.append(obs, reward))
    return np.concatenate(out)


@pytest.mark.parametrize("env_id", sorted(testbed.ENV_IDS.values()))
def test_seeded_determinism(env_id):
    env = gym.make(env_id)
    a, b, c = _rollout(env, 3), _rollout(env, 3), _rollout(env, 4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    env.close()


def test_truncation_by_time_limit():
    env = gym.make("softleg/KneeTracking-v0")
    env.reset(seed=0)
    for k in range(300):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated and truncated == (k == 299)
    env.close()


def test_fault_schedule_switches_on_at_its_step():
    env = KneeTrackingEnv("original", faults=FaultSchedule([(2.0, "offset", 0.3)]), episode_seconds=4.0)
    _, info = env.reset(seed=1)
    assert not info["fault_mask"].any()
    counts = []
    for _ in range(40):
        _, _, _, _, info = env.step(env.action_space.sample())
        counts.append((round(info["time"], 1), int(info["fault_mask"].sum())))
    # Step k ends at time (k + 1) * 0.1 s; the fault starts at 2.0 s.
    assert [n for t, n in counts if t < 2.0] == [0] * 19
    assert [n for t, n in counts if t >= 2.0] == [12] * 21


class Dummy:
    """The smallest estimator: returns a fixed angle and zeroes the first two sensors."""

    def __init__(self, layout):
        self.layout = layout
        self.calls = 0

    def reset(self):
        self.calls = 0

    def step(self, u, y):
        self.calls += 1
        assert u.shape == (4,) and y.shape == (40,) and np.all(y > 0)

        class E:
            angles = np.array([1.0])
            zeroed = np.arange(40) < 2

        return E()


def test_env_uses_the_estimator_and_reports_its_mask():
    est = Dummy(layout_for_model("original"))
    env = KneeTrackingEnv("original", estimator=est, warmup_steps=5, episode_seconds=1.0)
    obs, _ = env.reset(seed=0)
    assert est.calls == 5
    obs, _, _, _, info = env.step(env.action_space.sample())
    mid, half = np.radians(70.0), np.radians(70.0)
    assert obs[1] == pytest.approx((1.0 - mid) / half, abs=1e-6)
    assert obs[-1] == pytest.approx(0.05) and info["zeroed"].sum() == 2
    assert info["estimated_angles"][0] == 1.0 and info["true_angles"][0] != 1.0


def test_mismatched_estimator_layout_is_refused():
    with pytest.raises(ValueError, match=r"estimator layout \{'RF': 20, 'LB': 20\} does not match"):
        KneeTrackingEnv("original", estimator=Dummy(layout_for_model("rflb")))


def test_reward_terms_in_info():
    env = KneeTrackingEnv("original", ctrl_cost_weight=0.1, episode_seconds=1.0)
    env.reset(seed=2)
    _, reward, _, _, info = env.step(np.full(4, 0.5, np.float32))
    assert reward == pytest.approx(info["reward_tracking"] + info["reward_effort"])
    assert info["reward_effort"] == pytest.approx(-0.1 * 0.25)
    err = abs(info["true_angles"][0] - info["target"][0])  # noqa: F841 (target already advanced)
    assert info["tracking_error_deg"][0] == pytest.approx(-info["reward_tracking"] * 140.0)


def test_rgb_array_render():
    env = KneeTrackingEnv("original", render_mode="rgb_array", episode_seconds=1.0)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8 and frame.min() < 200


def test_targets_stay_inside_the_range():
    limits = load_model("six_muscle").limits
    for kind in ("steps", "sine", "waypoints"):
        t = make_targets(kind, 3000, limits, np.random.default_rng(0))
        assert t.shape == (3000, 2)
        assert np.all(t >= limits[:, 0] + np.radians(9.99)) and np.all(t <= limits[:, 1] - np.radians(9.99))
    with pytest.raises(ValueError, match="valid targets: steps, sine, waypoints"):
        make_targets("zigzag", 10, limits, np.random.default_rng(0))
