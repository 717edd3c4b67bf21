"""PPO and SAC learn for a tiny budget, save and load (oracle env, in-process vector env)."""

import numpy as np
import pytest

from policies.residual import ResidualPolicy
from policies.sb3 import load_policy, random_faults, train_policy


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_tiny_training_saves_and_loads(algo, tmp_path):
    path = train_policy(
        algo,
        "original",
        tmp_path,
        timesteps=300 if algo == "sac" else 1024,
        n_envs=1,
        eval_freq=10_000,
        subprocess=False,
        progress=False,
    )
    assert path.is_file()
    policy = load_policy(algo, "original", path)
    obs = np.zeros(8, np.float32)
    a1, _ = policy.predict(obs, deterministic=True)
    a2, _ = load_policy(algo, "original", path).predict(obs, deterministic=True)
    assert a1.shape == (4,) and np.array_equal(a1, a2)


def test_tiny_residual_training_loads_as_a_residual_policy(tmp_path):
    path = train_policy(
        "ppo",
        "original",
        tmp_path,
        timesteps=512,
        n_envs=1,
        eval_freq=10_000,
        subprocess=False,
        progress=False,
        residual=True,
    )
    policy = load_policy("ppo", "original", path, residual=True)
    assert isinstance(policy, ResidualPolicy)
    policy.reset()
    u, _ = policy.predict(np.zeros(8, np.float32))
    assert u.shape == (4,) and np.all((u >= 0.0) & (u <= 1.0))
    with pytest.raises(ValueError, match="no residual_ppo policy"):
        load_policy("ppo", "original", tmp_path / "missing.zip", residual=True)


def test_load_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        load_policy("dqn", "original", tmp_path / "x.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a loadable ppo policy"):
        load_policy("ppo", "original", bad)
    with pytest.raises(ValueError, match="no sac policy"):
        load_policy("sac", "original", tmp_path / "missing.zip")


def test_random_faults_are_seeded_and_in_range():
    a = random_faults(np.random.default_rng(3))
    b = random_faults(np.random.default_rng(3))
    assert a == b
    draws = [random_faults(np.random.default_rng(s)) for s in range(200)]
    with_fault = [d for d in draws if d.events]
    assert 0.7 < len(with_fault) / 200 < 0.9
    assert all(0.1 <= d.events[0].fraction <= 0.5 and 0 <= d.events[0].start <= 24 for d in with_fault)


def test_shipped_ppo_policy_loads_and_acts_in_range():
    policy = load_policy("ppo", "original")
    action, _ = policy.predict(np.zeros(8, np.float32), deterministic=True)
    assert action.shape == (4,) and np.all(np.isfinite(action))


def test_shipped_residual_policy_starts_from_the_pid():
    """The shipped residual policy loads with its PID; its correction stays within the bound."""
    from policies.pid import PIDController
    from policies.residual import RESIDUAL_SCALE

    policy = load_policy("ppo", "original", residual=True)
    pid = PIDController("original")
    obs = np.array([0.2, 0.1, 0.0, 0.3, 0.3, 0.3, 0.3, 0.0], np.float32)
    for _ in range(3):
        u, _ = policy.predict(obs)
        base = pid.act(obs)
        assert np.all(np.abs(u - base) <= RESIDUAL_SCALE + 1e-6)
