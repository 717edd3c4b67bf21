"""PPO and SAC learn for a tiny budget, save and load (oracle env, in-process vector env)."""

import numpy as np
import pytest

from policies.residual import ResidualPolicy
from policies.sb3 import EVAL_SEED_BASE, load_policy, policy_env_seeds, random_faults, train_policy
from testbed import splits
from testbed.envs import KneeTrackingEnv


def _untrained(algo: str):
    """The model ``train_policy`` starts from (same seed, same settings), before any step of learning."""
    from policies.sb3 import EnvFactory, _algo, make_vec_env

    vec = make_vec_env(EnvFactory("original", None), 1, 0, subprocess=False)
    kwargs = {"n_steps": 512, "batch_size": 256} if algo == "ppo" else {"learning_starts": 1_000, "train_freq": 4}
    model = _algo(algo)("MlpPolicy", vec, seed=0, device="cpu", **kwargs)
    vec.close()
    return model


def _moved(a, b) -> float:
    import torch

    with torch.no_grad():
        return sum(
            float((x - y).abs().sum()) for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True)
        )


# SAC's first gradient step comes after learning_starts (1,000) steps: a budget below it trains nothing.
@pytest.mark.parametrize(("algo", "steps"), [("ppo", 1024), ("sac", 1100)])
def test_tiny_training_learns_saves_and_loads(algo, steps, tmp_path):
    """Training moves the networks away from their initialization (a run that saves the untrained model, or
    stops before the first gradient step, fails), and PPO's critic moves toward the returns it saw."""
    from policies.sb3 import _algo

    path = train_policy(
        algo, "original", tmp_path, timesteps=steps, n_envs=1, eval_freq=10_000, subprocess=False, progress=False
    )
    assert path.is_file()
    policy = load_policy(algo, "original", path)
    obs = np.zeros(8, np.float32)
    a1, _ = policy.predict(obs, deterministic=True)
    a2, _ = load_policy(algo, "original", path).predict(obs, deterministic=True)
    assert a1.shape == (4,) and np.array_equal(a1, a2)
    start = _untrained(algo)
    assert _moved(start, policy) > 1.0, "the saved policy is the untrained one"
    if algo == "ppo":
        obs, returns = _episode_returns(policy, seed=splits.TRAIN_EPISODES.seeds[0], gamma=policy.gamma)
        import torch

        with torch.no_grad():
            err = [float(np.mean((m.policy.predict_values(torch.as_tensor(obs)).numpy().ravel() - returns) ** 2))
                   for m in (start, _algo(algo).load(path, device="cpu"))]  # fmt: skip
        assert err[1] < 0.99 * err[0], err  # the value net fitted the (negative) returns a little


def _episode_returns(policy, seed: int, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Observations of the first half of one oracle episode and their discounted returns to its end."""
    env = KneeTrackingEnv("original", None, target="waypoints", episode_seconds=30.0)
    obs, _ = env.reset(seed=seed)
    seen, rewards = [], []
    for _ in range(env.episode_steps):
        action, _ = policy.predict(obs, deterministic=True)
        seen.append(obs)
        obs, reward, _, _, _ = env.step(action)
        rewards.append(reward)
    env.close()
    g, returns = 0.0, np.zeros(len(rewards))
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    half = len(rewards) // 2
    return np.asarray(seen[:half], np.float32), returns[:half]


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


class _Constant:
    """A policy answering the same excitation whatever it sees (the broken variants)."""

    def __init__(self, value: float) -> None:
        self.value = value

    def predict(self, obs, deterministic=True):
        return np.full(4, self.value, np.float32), None


def _tracking_rmse(policy, seed: int) -> float:
    env = KneeTrackingEnv("original", None, target="waypoints", episode_seconds=15.0)
    obs, _ = env.reset(seed=seed)
    errors = []
    for _ in range(env.episode_steps):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, _, _, info = env.step(action)
        errors.append(info["tracking_error_deg"][0])
    env.close()
    return float(np.sqrt(np.mean(np.square(errors[50:]))))


def controller_faults(policy) -> list[str]:
    """Why ``policy`` is not a knee controller: actions out of [0, 1], blind to the target, or tracking no
    better than holding one excitation (on validation episodes with the true angle)."""
    faults = []
    obs = np.zeros(8, np.float32)
    actions = {}
    for target in (-0.8, 0.8):
        obs[0] = target
        actions[target], _ = policy.predict(obs.copy(), deterministic=True)
        if actions[target].shape != (4,) or not np.all((actions[target] >= 0.0) & (actions[target] <= 1.0)):
            faults.append(f"action {actions[target]} outside [0, 1]^4")
    w = np.array([-1.0, 1.0, -1.0, 1.0])  # RF VI extend, LB SB flex: a higher target needs more flexion
    if not float(w @ actions[0.8]) > float(w @ actions[-0.8]):
        faults.append("does not flex more for a higher target")
    if faults:
        return faults
    for seed in splits.VALIDATION_EPISODES.seeds[:2]:
        best_constant = min(_tracking_rmse(_Constant(v), seed) for v in (0.0, 0.5, 1.0))
        mine = _tracking_rmse(policy, seed)
        if not mine < 0.7 * best_constant:
            faults.append(f"seed {seed}: tracks at {mine:.1f} deg, a constant excitation at {best_constant:.1f}")
    return faults


def test_shipped_ppo_policy_loads_and_tracks():
    """The shipped PPO keeps its excitations in [0, 1], flexes for a higher target and tracks far better than
    any constant excitation (with the true angle, on validation episodes); a policy answering 7.5, or 0.5,
    everywhere fails."""
    assert controller_faults(load_policy("ppo", "original")) == []
    assert "outside [0, 1]" in controller_faults(_Constant(7.5))[0]
    assert controller_faults(_Constant(0.5)) == ["does not flex more for a higher target"]


def test_training_envs_and_the_eval_callback_never_read_test_episodes():
    train, evaluation = policy_env_seeds(0, 2)
    assert set(train) <= set(splits.TRAIN_EPISODES.seeds) and set(evaluation) <= set(splits.VALIDATION_EPISODES.seeds)
    with pytest.raises(splits.TestSeedError, match="the SB3 EvalCallback"):
        policy_env_seeds(splits.TEST_EPISODES.seeds[0] - EVAL_SEED_BASE, 1)
    with pytest.raises(splits.TestSeedError, match="SB3 policy training"):
        policy_env_seeds(splits.TEST_EPISODES.seeds[0] - splits.TRAIN_EPISODES.seeds[0], 1)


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
