"""SB3VecEnv: a gymnasium vector env behaves as SB3's DummyVecEnv over N single envs, and SB3 trains on it."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

import testbed  # noqa: F401 - registers the ids
from policies.vec_env import SB3VecEnv
from testbed.faults import FaultSchedule

ID = "softleg/KneeTracking-v0"
KW = {"episode_seconds": 0.8, "warmup_steps": 3}
FAULTS = [None, FaultSchedule([(0.3, "offset", 0.3)]), FaultSchedule([(0.5, "lost", 0.5)])]


def _drive(venv, steps=20):
    venv.seed(5)  # sub-env i: seed 5 + i, at the next reset only
    out = [(venv.reset(), [dict(i) for i in venv.reset_infos])]
    actions = np.random.default_rng(2).uniform(0, 1, (steps, venv.num_envs, 4)).astype(np.float32)
    for a in actions:
        venv.step_async(a)
        out.append((*venv.step_wait(), [dict(i) for i in venv.reset_infos]))
    venv.close()
    return out


def _same(a, b, where):
    if isinstance(a, dict):
        assert sorted(a) == sorted(b), (where, sorted(a), sorted(b))
        for key in a:
            _same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    else:
        x, y = np.asarray(a), np.asarray(b)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), where


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_the_adapter_steps_as_dummy_vec_env_over_single_envs(mode):
    dummy = DummyVecEnv([functools.partial(gym.make, ID, faults=f, **KW) for f in FAULTS])
    ours = SB3VecEnv(gym.make_vec(ID, 3, faults=FAULTS, autoreset_mode=mode, **KW))
    want, got = _drive(dummy), _drive(ours)
    _same(got, want, "run")
    dones = np.array([step[2] for step in want[1:]])
    assert dones[7].all() and dones[15].all() and dones.sum() == 6  # 8 steps an episode, reset in the same step
    last = got[8][3][1]
    assert last["TimeLimit.truncated"] and last["time"] == pytest.approx(0.8)
    assert last["terminal_observation"].shape == (8,) and not np.array_equal(last["terminal_observation"], got[8][0][1])


def test_gymnasium_default_next_step_autoreset_is_refused_with_the_fix():
    venv = gym.make_vec(ID, 2, **KW)
    with pytest.raises(ValueError, match="autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP"):
        SB3VecEnv(venv)
    venv.close()


def test_attributes_methods_and_wrappers():
    ours = SB3VecEnv.make(ID, 2, **KW)
    assert ours.get_attr("episode_steps") == [8, 8] and ours.get_attr("model", indices=[1]) == ["original"]
    assert ours.env_is_wrapped(gym.Wrapper) == [False, False] and ours.render_mode is None
    ours.set_attr("ctrl_cost_weight", 0.05)
    with pytest.raises(TypeError, match="call vector_env.reset"):
        ours.env_method("reset")
    ours.set_options([{"target": "sine"}, {"target": "steps"}])
    with pytest.raises(ValueError, match="one options dict for every sub-env"):
        ours.reset()
    ours.close()
    sync = SB3VecEnv.make(ID, 2, vectorization_mode="sync", **KW)  # the adapter takes any gymnasium vector env
    assert sync.env_method("get_wrapper_attr", "episode_steps") == [8, 8]
    assert sync.env_is_wrapped(gym.wrappers.TimeLimit) == [True, True]
    sync.close()


def test_vec_monitor_and_vec_normalize_on_top():
    venv = VecMonitor(SB3VecEnv.make(ID, 2, faults=FAULTS[1], **KW))
    norm = VecNormalize(venv, norm_obs=True, norm_reward=True)
    norm.seed(0)
    obs = norm.reset()
    rewards, episodes = [], []
    for _ in range(8):
        obs, reward, done, infos = norm.step(np.full((2, 4), 0.3, np.float32))
        rewards.append(norm.get_original_reward())
        episodes += [info["episode"] for info in infos if "episode" in info]
    assert done.all() and len(episodes) == 2 and obs.shape == (2, 8)
    np.testing.assert_allclose([e["r"] for e in episodes], np.sum(rewards, axis=0), rtol=1e-5)
    assert [e["l"] for e in episodes] == [8, 8]
    assert norm.obs_rms.count > 8  # the statistics were updated
    mean, _ = evaluate_policy(PPO("MlpPolicy", norm, seed=0, device="cpu"), norm, n_eval_episodes=2)
    assert np.isfinite(mean)
    norm.close()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_ppo_and_sac_learn_on_the_vector_env(algo):
    venv = VecMonitor(SB3VecEnv.make(ID, 4, **KW))
    if algo == "ppo":
        agent = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, seed=0, device="cpu")
    else:
        agent = SAC("MlpPolicy", venv, learning_starts=16, batch_size=32, seed=0, device="cpu")
    before = [p.detach().clone() for p in agent.policy.parameters()]
    agent.learn(64)
    assert agent.num_timesteps == 64
    # learning happened: the gradient steps moved the networks (SAC: after its 16 random steps)
    assert any(not np.array_equal(b, p.detach()) for b, p in zip(before, agent.policy.parameters(), strict=True))
    action, _ = agent.predict(np.zeros((4, 8), np.float32), deterministic=True)
    assert action.shape == (4, 4) and np.all((action >= 0) & (action <= 1))
    venv.close()


def test_an_unknown_id_or_no_sub_envs_is_a_clear_error():
    with pytest.raises(gym.error.NameNotFound, match="Environment `KneeTraking` doesn't exist"):
        SB3VecEnv.make("softleg/KneeTraking-v0", 2)
    with pytest.raises(ValueError, match="num_envs must be an int >= 1, got 0"):
        SB3VecEnv.make(ID, 0)
