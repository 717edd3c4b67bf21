"""The training pipeline on the vector env (tiny budgets), loading with the saved normalisation, misuse."""

import json
import shutil

import numpy as np
import pytest

from policies.residual import ResidualPolicy
from policies.sb3 import (
    CenteredPolicy,
    NormalizedPolicy,
    PolicyTrainConfig,
    _algo,
    centered_to_excitation,
    load_policy,
    make_env,
    random_faults,
    train_policy,
    train_seeds,
    validation_seeds,
)
from policies.training_run import read_curve
from policies.vec_env import SB3VecEnv
from testbed import splits
from testbed.artifacts import normalization_path
from testbed.envs import KneeTrackingEnv
from testbed.splits import VALIDATION_EPISODES

TINY = {
    "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 2},
    "sac": {"learning_starts": 40, "batch_size": 32, "gradient_steps": 1},
}


def _cfg(algo="ppo", **kwargs):
    base = {
        "algo": algo,
        "timesteps": 256,
        "n_envs": 2,
        "estimator": None,
        "episode_seconds": 1.0,
        "eval_freq": 64,
        "eval_episodes": 2,
        "checkpoint_freq": 128,
        "hyperparams": TINY[algo],
    }
    return PolicyTrainConfig(**{**base, **kwargs})


def _untrained(cfg: PolicyTrainConfig):
    """The model ``train_policy`` starts from (same seed, same settings), before any step of learning."""
    venv = SB3VecEnv.make("softleg/KneeTracking-v0", 1, episode_seconds=1.0)
    model = _algo(cfg.algo)("MlpPolicy", venv, seed=cfg.seed, device="cpu", **cfg.algo_kwargs())
    venv.close()
    return model


def _moved(a, b) -> float:
    import torch

    with torch.no_grad():
        return sum(
            float((x - y).abs().sum()) for x, y in zip(a.policy.parameters(), b.policy.parameters(), strict=True)
        )


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_tiny_run_learns_writes_the_run_folder_and_loads_with_its_normalisation(algo, tmp_path):
    """The run folder is complete, the saved policy is not the untrained one (a run that saves its
    initialization, or stops before the first gradient step, fails) and loads with its statistics."""
    path = train_policy(_cfg(algo), tmp_path, progress=False)
    assert path == tmp_path / "policy.zip" and normalization_path(path).is_file()
    for name in ("best/policy.zip", "best/policy.vecnormalize.pkl", "learning_curve.png", "report.md", "summary.json"):
        assert (tmp_path / name).is_file(), name
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("*_steps.zip")) == [
        f"{algo}_128_steps.zip",
        f"{algo}_256_steps.zip",
    ]
    rows = read_curve(tmp_path / "eval" / "curve.csv")
    assert [r["timesteps"] for r in rows] == [64, 128, 192, 256]
    assert all(np.isfinite(r["mean_return"]) and r["rmse_deg"] > 0 for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["timesteps"] == 256 and summary["finished"] and summary["steps_per_second"] > 0
    assert (
        "--oracle" in summary["command"]
        and "--checkpoint-freq 128" in summary["command"]
        and "validation" in (tmp_path / "report.md").read_text()
    )

    policy = load_policy(algo, "original", path)
    # PPO acts in [-1, 1] by default (centred actions), mapped back to excitations by load_policy.
    assert isinstance(policy, CenteredPolicy) == (algo == "ppo")
    inner = policy.policy if algo == "ppo" else policy
    assert isinstance(inner, NormalizedPolicy)
    as_excitation = centered_to_excitation if algo == "ppo" else (lambda a: a)
    obs = np.linspace(-1, 1, 8).astype(np.float32)
    a1, _ = policy.predict(obs)
    want, _ = inner.policy.predict(inner.normalization.normalize_obs(obs), deterministic=True)
    a2, _ = load_policy(algo, "original", path).predict(obs)
    assert a1.shape == (4,) and np.array_equal(a1, as_excitation(want)) and np.array_equal(a1, a2)
    raw, _ = inner.policy.predict(obs, deterministic=True)
    assert not np.array_equal(as_excitation(raw), a1)  # the statistics changed what the policy sees
    assert _moved(_untrained(_cfg(algo)), inner.policy) > 1.0, "the saved policy is the untrained one"


def test_a_tiny_ppo_run_fits_its_critic_to_the_returns(tmp_path):
    """PPO's value net moves toward the discounted returns of an episode like those it trained on."""
    cfg = _cfg(n_envs=1, timesteps=1024, episode_seconds=30.0, normalize=False, eval_freq=10_000,
               checkpoint_freq=10_000, hyperparams={"n_steps": 512, "batch_size": 256})  # fmt: skip
    path = train_policy(cfg, tmp_path, progress=False)
    trained = _algo("ppo").load(path, device="cpu")
    start = _untrained(cfg)
    obs, returns = _episode_returns(trained, seed=splits.TRAIN_EPISODES.seeds[0], gamma=trained.gamma)
    import torch

    with torch.no_grad():
        err = [float(np.mean((m.policy.predict_values(torch.as_tensor(obs)).numpy().ravel() - returns) ** 2))
               for m in (start, trained)]  # fmt: skip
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


def test_validation_reads_validation_seeds_only_and_the_same_episodes_each_time(tmp_path):
    train_policy(
        _cfg(
            timesteps=128,
            eval_freq=64,
            checkpoint_freq=64,
            normalize=False,
            hyperparams={**TINY["ppo"], "learning_rate": 0.0},
        ),
        tmp_path,
        progress=False,
    )
    rows = read_curve(tmp_path / "eval" / "curve.csv")
    # Learning rate 0, no normalisation: the same policy twice on the same validation episodes, the same return.
    assert rows[0]["mean_return"] == rows[1]["mean_return"] and rows[0]["rmse_deg"] == rows[1]["rmse_deg"]
    from policies.sb3 import validation_seeds

    assert validation_seeds(8) == VALIDATION_EPISODES.first(8)


def test_resume_continues_from_the_last_checkpoint(tmp_path):
    cfg = _cfg(timesteps=128)
    train_policy(cfg, tmp_path, progress=False)
    with pytest.raises(ValueError, match="already holds checkpoints; pass --resume"):
        train_policy(cfg, tmp_path, progress=False)
    train_policy(_cfg(timesteps=256), tmp_path, resume=True, progress=False)
    rows = read_curve(tmp_path / "eval" / "curve.csv")
    assert [r["timesteps"] for r in rows] == [64, 128, 192, 256]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["timesteps"] == 256 and len(summary["segments"]) == 2
    with pytest.raises(ValueError, match="nothing to resume"):
        train_policy(cfg, tmp_path / "fresh", resume=True, progress=False)
    assert isinstance(load_policy("ppo", "original", tmp_path / "policy.zip"), CenteredPolicy)  # still tagged


def test_resume_refuses_the_other_action_space(tmp_path):
    """A centred run resumed without centring (or the other way) is refused before it trains: the saved
    VecNormalize carries the first run's action space, so SB3's own check would let it through."""
    train_policy(_cfg(timesteps=128), tmp_path / "centred", progress=False)
    with pytest.raises(ValueError, match=r"centred actions on, but this resume has them off; resume it with --cent"):
        train_policy(_cfg(timesteps=256, centered_actions=False), tmp_path / "centred", resume=True, progress=False)
    train_policy(_cfg(timesteps=128, centered_actions=False), tmp_path / "box", progress=False)
    with pytest.raises(ValueError, match=r"centred actions off, but this resume has them on; resume it with --no-cent"):
        train_policy(_cfg(timesteps=256), tmp_path / "box", resume=True, progress=False)
    assert [r["timesteps"] for r in read_curve(tmp_path / "box" / "eval" / "curve.csv")] == [64, 128]  # untouched


def test_a_tiny_residual_run_loads_as_a_residual_policy(tmp_path):
    path = train_policy(_cfg(residual=True, timesteps=128, checkpoint_freq=128), tmp_path, progress=False)
    policy = load_policy("ppo", "original", path, residual=True)
    assert isinstance(policy, ResidualPolicy) and isinstance(policy.policy, NormalizedPolicy)
    policy.reset()
    u, _ = policy.predict(np.zeros(8, np.float32))
    assert u.shape == (4,) and np.all((u >= 0.0) & (u <= 1.0))
    with pytest.raises(ValueError, match="no residual_ppo policy"):
        load_policy("ppo", "original", tmp_path / "missing.zip", residual=True)


def test_a_policy_without_its_normalisation_file_is_refused(tmp_path):
    path = train_policy(_cfg(timesteps=64, eval_freq=64, checkpoint_freq=64), tmp_path, progress=False)
    lonely = tmp_path / "copy" / "policy_ppo_original.zip"
    lonely.parent.mkdir()
    shutil.copy(path, lonely)
    with pytest.raises(ValueError, match=r"trained with VecNormalize but policy_ppo_original.vecnormalize.pkl"):
        load_policy("ppo", "original", lonely)
    normalization_path(lonely).write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a VecNormalize file"):
        load_policy("ppo", "original", lonely)


def test_load_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        load_policy("dqn", "original", tmp_path / "x.zip")
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a loadable ppo policy"):
        load_policy("ppo", "original", bad)
    with pytest.raises(ValueError, match="no sac policy"):
        load_policy("sac", "original", tmp_path / "missing.zip")
    with pytest.raises(ValueError, match="unknown algorithm 'a2c'"):
        PolicyTrainConfig(algo="a2c")
    with pytest.raises(ValueError, match="timesteps must be at least 1"):
        PolicyTrainConfig(timesteps=0)
    with pytest.raises(ValueError, match="action_rate_weight must be a number >= 0"):
        PolicyTrainConfig(action_rate_weight=float("nan"))


def test_ppo_starts_from_the_swept_settings_and_residual_from_its_gentle_noise():
    pure = PolicyTrainConfig("ppo").algo_kwargs()
    assert pure["policy_kwargs"] == {"log_std_init": -1.0, "net_arch": [128, 128]}
    assert (pure["n_steps"], pure["batch_size"]) == (128, 256)
    residual = PolicyTrainConfig("ppo", residual=True).algo_kwargs()
    assert residual["policy_kwargs"] == {"log_std_init": -2.0}  # SB3's 64-unit layers, as shipped
    own = PolicyTrainConfig("ppo", residual=True, hyperparams={"policy_kwargs": {"log_std_init": -3.0}})
    assert own.algo_kwargs()["policy_kwargs"] == {"log_std_init": -3.0}
    assert "policy_kwargs" not in PolicyTrainConfig("sac").algo_kwargs()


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


def _tracking_rmse(policy, seed: int, actions: list | None = None) -> float:
    env = KneeTrackingEnv("original", None, target="waypoints", episode_seconds=15.0)
    obs, _ = env.reset(seed=seed)
    errors = []
    for _ in range(env.episode_steps):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, _, _, info = env.step(action)
        errors.append(info["tracking_error_deg"][0])
        if actions is not None:
            actions.append(np.clip(action, 0.0, 1.0))
    env.close()
    return float(np.sqrt(np.mean(np.square(errors[50:]))))


def controller_faults(policy) -> list[str]:
    """Why ``policy`` is not a knee controller: actions out of [0, 1], blind to the target, tracking no
    better than holding one excitation, or leaving a muscle off (on validation episodes with the true
    angle; a muscle never driven takes the estimator's LSTM, which predicts the readings from all four
    excitations, off the motion it was trained on)."""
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
    driven = []
    for seed in splits.VALIDATION_EPISODES.seeds[:2]:
        best_constant = min(_tracking_rmse(_Constant(v), seed) for v in (0.0, 0.5, 1.0))
        mine = _tracking_rmse(policy, seed, driven)
        if not mine < 0.7 * best_constant:
            faults.append(f"seed {seed}: tracks at {mine:.1f} deg, a constant excitation at {best_constant:.1f}")
    mean = np.mean(driven, axis=0)
    for name, level in zip(("RF", "LB", "VI", "SB"), mean, strict=True):
        if level < 0.02:
            faults.append(f"leaves muscle {name} off (mean excitation {level:.3f})")
    return faults


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_shipped_policy_loads_and_tracks(algo):
    """The shipped PPO and SAC keep their excitations in [0, 1], flex for a higher target and track far better
    than any constant excitation (with the true angle, on validation episodes); a policy answering 7.5, or
    0.5, everywhere fails."""
    policy = load_policy(algo, "original")  # trained with VecNormalize: its statistics ship beside it
    assert isinstance(policy, CenteredPolicy) == (algo == "ppo")  # the shipped PPO acts in [-1, 1]
    assert isinstance(policy.policy if algo == "ppo" else policy, NormalizedPolicy)
    assert controller_faults(policy) == []
    assert "outside [0, 1]" in controller_faults(_Constant(7.5))[0]
    assert controller_faults(_Constant(0.5)) == ["does not flex more for a higher target"]


def test_a_controller_leaving_a_muscle_off_is_refused():
    """The oracle PID with its SB excitation cut still tracks and flexes, but leaves a muscle off."""
    from policies.pid import PIDController

    pid = PIDController("original", source="oracle")

    class _NoSB:
        def predict(self, obs, deterministic=True):
            u, _ = pid.predict(obs, deterministic=deterministic)
            u = np.array(u, np.float32)
            u[3] = 0.0
            return u, None

    assert controller_faults(_NoSB()) == ["leaves muscle SB off (mean excitation 0.000)"]


def test_training_envs_and_the_validation_env_never_read_test_episodes():
    train = train_seeds(_cfg(n_envs=4))
    assert train == [20_000, 20_001, 20_002, 20_003] and set(train) <= set(splits.TRAIN_EPISODES.seeds)
    assert train_seeds(_cfg(n_envs=4, seed=2), segment=1) == [22_004, 22_005, 22_006, 22_007]  # resumed: fresh
    assert set(validation_seeds(8)) <= set(splits.VALIDATION_EPISODES.seeds)
    first_test = (splits.TEST_EPISODES.seeds[0] - splits.TRAIN_EPISODES.seeds[0]) // 1000  # seed -15: 5000...
    with pytest.raises(splits.TestSeedError, match="SB3 policy training"):
        train_seeds(_cfg(n_envs=1, seed=first_test))
    with pytest.raises(ValueError, match="leaves the training episode seeds"):
        train_seeds(_cfg(n_envs=1, seed=10))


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


def test_the_action_rate_weight_reaches_the_training_env_and_its_command_line(tmp_path):
    from policies.training_run import command

    cfg = _cfg(action_rate_weight=0.25)
    venv = make_env(cfg, 2)
    assert venv.get_attr("action_rate_weight") == [0.25, 0.25]
    venv.close()
    assert "--action-rate-weight 0.25" in command(cfg, tmp_path)
    assert "--action-rate-weight" not in command(_cfg(), tmp_path)
    assert "--no-centered-actions" in command(_cfg(centered_actions=False), tmp_path)
    assert "centered" not in command(_cfg("sac"), tmp_path)


def test_a_tiny_centred_run_acts_in_minus_one_one_and_loads_giving_excitations(tmp_path):
    """Trained on actions a in [-1, 1] stepping the env with (a + 1) / 2; loaded, it gives those excitations."""
    cfg = _cfg()
    assert cfg.centered_actions and not _cfg("sac").centered_actions and not _cfg(residual=True).centered_actions
    venv = make_env(cfg, 2)
    assert venv.action_space.low.tolist() == [-1.0] * 4 and venv.action_space.high.tolist() == [1.0] * 4
    venv.reset()
    obs, _, _, infos = venv.step(np.array([[-1.0, 0.0, 0.5, 1.0], [-3.0, -0.5, 0.0, 2.0]], np.float32))
    np.testing.assert_allclose(obs[:, 3:7], [[0.0, 0.5, 0.75, 1.0], [0.0, 0.25, 0.5, 1.0]])  # the previous action
    venv.close()
    path = train_policy(cfg, tmp_path, progress=False)
    assert "--centered-actions" in json.loads((tmp_path / "summary.json").read_text())["command"]
    policy = load_policy("ppo", "original", path)
    assert isinstance(policy, CenteredPolicy) and isinstance(policy.policy, NormalizedPolicy)
    assert policy.action_space.low.tolist() == [0.0] * 4
    obs = np.linspace(-1, 1, 8).astype(np.float32)
    raw, _ = policy.policy.predict(obs)
    u, _ = policy.predict(obs)
    np.testing.assert_allclose(u, np.clip((raw + 1) / 2, 0, 1))
    assert u.min() >= 0 and u.max() <= 1
    with pytest.raises(ValueError, match="centered_actions is for a pure policy"):
        PolicyTrainConfig(residual=True, centered_actions=True)
    with pytest.raises(ValueError, match="a policy with centred actions, not a residual one"):
        load_policy("ppo", "original", path, residual=True)
