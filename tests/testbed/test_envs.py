"""The tracking env: gymnasium's and SB3's checkers on every id, seeding, the task's numbers, misuse."""

import copy
import pickle
from collections import namedtuple

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import testbed
from testbed.envs import KneeTrackingEnv, make_targets
from testbed.faults import FaultSchedule
from testbed.models import load_model

Layout = namedtuple("Layout", "muscles counts")
ORIGINAL = Layout(("RF", "LB", "VI", "SB"), (10, 10, 10, 10))


@pytest.fixture
def headless(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


@pytest.mark.parametrize("env_id", sorted(testbed.ENV_IDS.values()))
def test_registered_env_passes_both_checkers_with_default_arguments(env_id, headless):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == 300
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array"]  # no display here: no human mode offered
    check_env(env.unwrapped)  # the render check included: it makes the env in every offered mode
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


@pytest.mark.parametrize(("seconds", "steps"), [(1.0, 10), (60.0, 600)])
def test_episode_seconds_sets_the_time_limit(seconds, steps):
    env = gym.make("softleg/KneeTracking-v0", episode_seconds=seconds, warmup_steps=0)
    assert env.spec.max_episode_steps == steps and env.unwrapped.episode_steps == steps
    env.reset(seed=0)
    truncated, k = False, 0
    while not truncated:
        _, _, _, truncated, _ = env.step(np.full(4, 0.2, np.float32))
        k += 1
    assert k == steps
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

    def __init__(self, layout, angle=1.0):
        self.layout = layout
        self.angle = angle
        self.calls = 0

    def reset(self):
        self.calls = 0

    def step(self, u, y):
        self.calls += 1
        assert u.shape == (4,) and y.shape == (40,) and np.all(y > 0)

        class E:
            angles = np.array([self.angle])
            zeroed = np.arange(40) < 2

        return E()


def test_env_uses_the_estimator_and_reports_its_mask():
    est = Dummy(ORIGINAL)
    env = KneeTrackingEnv("original", estimator=est, warmup_steps=5, episode_seconds=1.0)
    obs, _ = env.reset(seed=0)
    assert env.estimator.calls == 5 and est.calls == 0  # the env runs its own copy
    obs, _, _, _, info = env.step(env.action_space.sample())
    mid, half = np.radians(70.0), np.radians(70.0)
    assert obs[1] == pytest.approx((1.0 - mid) / half, abs=1e-6)
    assert obs[-1] == pytest.approx(0.05) and info["zeroed"].sum() == 2
    assert info["estimated_angles"][0] == 1.0 and info["true_angles"][0] != 1.0


def test_truth_feedback_shows_the_true_angle_with_the_estimator_in_the_shadow():
    env = KneeTrackingEnv("original", estimator=Dummy(ORIGINAL), episode_seconds=1.0, feedback="truth")
    env.reset(seed=0)
    obs, _, _, _, info = env.step(np.full(4, 0.3, np.float32))
    mid, half = np.radians(70.0), np.radians(70.0)
    assert obs[1] == pytest.approx((info["true_angles"][0] - mid) / half, abs=1e-6)
    assert info["estimated_angles"][0] == 1.0 and env.estimator.calls == 51
    with pytest.raises(ValueError, match="unknown feedback 'belief'"):
        KneeTrackingEnv("original", feedback="belief")


def test_mismatched_estimator_layout_is_refused():
    with pytest.raises(ValueError, match=r"estimator layout \{'RF': 20, 'LB': 20\} does not match"):
        KneeTrackingEnv("original", estimator=Dummy(Layout(("RF", "LB"), (20, 20))))


def test_reward_terms_and_target_in_info_are_those_of_the_step():
    # An estimator that reads 1 rad whatever the leg does: a reward or error computed from the estimate
    # instead of the true angle, or against another step's target, would not match below.
    env = KneeTrackingEnv("original", Dummy(ORIGINAL), ctrl_cost_weight=0.1, episode_seconds=2.0, target="sine")
    obs, _ = env.reset(seed=2)
    mid, half = np.radians(70.0), np.radians(70.0)
    for k in range(15):
        shown = mid + half * obs[0]  # the target the observation announces for this step
        obs, reward, _, _, info = env.step(np.full(4, 0.5, np.float32))
        err = abs(info["true_angles"][0] - info["target"][0])
        assert info["target"][0] == pytest.approx(shown, abs=1e-6)
        assert info["time"] == pytest.approx(0.1 * (k + 1))
        assert info["tracking_error_deg"][0] == pytest.approx(np.degrees(err))
        assert info["reward_tracking"] == pytest.approx(-err / np.radians(140.0))
        assert info["reward_effort"] == pytest.approx(-0.1 * 0.25)
        assert reward == pytest.approx(info["reward_tracking"] + info["reward_effort"])
        assert abs(info["true_angles"][0] - 1.0) > np.radians(1.0)  # the estimate is far from the truth


def test_action_rate_cost_is_the_weighted_mean_squared_change_of_the_excitations():
    # The previous action of step k is the observation's (the last warm-up action at the first step).
    env = KneeTrackingEnv("original", Dummy(ORIGINAL), action_rate_weight=2.0, episode_seconds=2.0)
    obs, info = env.reset(seed=4)
    assert info["reward_action_rate"] == 0.0
    previous = env.loop.u[0].copy()
    np.testing.assert_allclose(obs[3:7], previous, atol=1e-6)
    for u in ([0.1, 0.9, 0.5, 0.0], [0.1, 0.9, 0.5, 0.0], [0.6, 0.2, 0.5, 1.0]):
        u = np.array(u)
        obs, reward, _, _, info = env.step(u.astype(np.float32))
        assert info["reward_action_rate"] == pytest.approx(-2.0 * np.mean((u - previous) ** 2), abs=1e-6)
        assert reward == pytest.approx(info["reward_tracking"] + info["reward_effort"] + info["reward_action_rate"])
        previous = u
    assert info["reward_action_rate"] == pytest.approx(-2.0 * (0.25 + 0.49 + 0 + 1) / 4, abs=1e-6)
    env.ctrl_cost_weight, env.action_rate_weight = 0.0, 0.0  # a setter changes the reward from the next step
    _, reward, _, _, info = env.step(np.full(4, 0.5, np.float32))
    assert info["reward_action_rate"] == 0.0 and info["reward_effort"] == 0.0
    assert reward == info["reward_tracking"]
    with pytest.raises(ValueError, match="action_rate_weight must be a number >= 0"):
        env.action_rate_weight = -0.1


def test_rgb_array_render():
    env = KneeTrackingEnv("original", render_mode="rgb_array", episode_seconds=1.0)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8 and frame.min() < 200


def test_human_render_without_a_display_is_refused_at_construction(headless):
    with pytest.raises(ValueError, match="render_mode='human' opens the PyBullet GUI, which needs a display"):
        KneeTrackingEnv("original", render_mode="human")
    with pytest.raises(ValueError, match="needs a display"):
        gym.make("softleg/KneeTracking-v0", render_mode="human")


def test_copy_and_pickle_are_clear_errors():
    env = KneeTrackingEnv("original", episode_seconds=1.0)
    with pytest.raises(TypeError, match="cannot be deep-copied: it owns a PyBullet world"):
        copy.deepcopy(env)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(env)
    env.close()


def test_zero_warmup_works_and_starts_from_rest():
    env = KneeTrackingEnv("original", Dummy(ORIGINAL), warmup_steps=0, episode_seconds=1.0)
    obs, info = env.reset(seed=0)
    assert env.estimator.calls == 0 and not info["fault_mask"].any() and not info["readings"].any()
    np.testing.assert_array_equal(obs[3:7], 0.0)  # no previous action
    obs, *_ = env.step(np.full(4, 0.4, np.float32))
    np.testing.assert_allclose(obs[3:7], 0.4)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"episode_seconds": -5}, ValueError, "episode_seconds must be a positive number"),
        ({"episode_seconds": 0.0}, ValueError, "episode_seconds must be a positive number"),
        ({"episode_seconds": float("nan")}, ValueError, "episode_seconds must be a positive number"),
        ({"warmup_steps": -1}, ValueError, "warmup_steps must be an int >= 0"),
        ({"warmup_steps": 2.5}, ValueError, "warmup_steps must be an int >= 0"),
        ({"ctrl_cost_weight": -1.0}, ValueError, "ctrl_cost_weight"),
        ({"action_rate_weight": float("inf")}, ValueError, "action_rate_weight must be a number >= 0"),
        ({"action_rate_weight": "much"}, ValueError, "action_rate_weight must be a number >= 0"),
        ({"target": "zigzag"}, ValueError, "valid targets: steps, sine, waypoints"),
        ({"target": np.zeros((5, 2))}, ValueError, r"shape \(n, 1\)"),
        ({"faults": "offset"}, TypeError, "faults must be a FaultSchedule"),
        ({"estimator": "shipped"}, TypeError, "takes an estimator object"),
        ({"estimator": object()}, TypeError, "needs reset"),
        ({"render_mode": "ascii"}, ValueError, "unknown render_mode"),
        ({"model": "octopus"}, ValueError, "valid models"),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, error, message):
    with pytest.raises(error, match=message):
        KneeTrackingEnv(**kwargs)


def test_non_finite_actions_are_refused_and_finite_ones_clipped():
    env = KneeTrackingEnv("original", episode_seconds=1.0)
    env.reset(seed=0)
    for bad in (np.inf, -np.inf, np.nan):
        with pytest.raises(ValueError, match="4 finite excitations"):
            env.step(np.array([0.5, bad, 0.5, 0.5]))
    with pytest.raises(ValueError, match="4 finite excitations"):
        env.step(np.zeros(5))
    obs, *_ = env.step(np.array([2.0, -1.0, 0.5, 0.5]))
    np.testing.assert_allclose(obs[3:7], [1.0, 0.0, 0.5, 0.5])
    env.close()


def test_step_before_reset_and_after_close_are_clear_errors():
    env = KneeTrackingEnv("original", episode_seconds=1.0)
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros(4))
    env.reset(seed=0)
    env.close()
    env.close()  # idempotent
    for call in (lambda: env.step(np.zeros(4)), lambda: env.reset(seed=0), env.render):
        with pytest.raises(gym.error.ClosedEnvironmentError, match="closed KneeTrackingEnv"):
            call()


def _readings(env, seed, n, options=None):
    env.reset(seed=seed, options=options)
    infos = [env.step(np.full(4, 0.3, np.float32))[-1] for _ in range(n)]
    return np.array([i["readings"] for i in infos]), np.array([i["fault_mask"] for i in infos])


def test_reset_options_set_this_episodes_target_and_faults():
    schedule = FaultSchedule([(1.0, "lost", 0.3)])
    env = KneeTrackingEnv("original", episode_seconds=2.0, warmup_steps=3)
    given = KneeTrackingEnv("original", episode_seconds=2.0, warmup_steps=3, faults=schedule)
    y, mask = _readings(env, 5, 20, options={"faults": schedule})
    y_given, mask_given = _readings(given, 5, 20)
    np.testing.assert_array_equal(y, y_given)
    np.testing.assert_array_equal(mask, mask_given)
    assert mask[-1].sum() == 12 and not _readings(env, 5, 20)[1].any()  # the next reset: the constructor's
    flat = np.full((3, 1), np.radians(40.0))
    obs, _ = env.reset(seed=1, options={"target": flat})
    assert obs[0] == pytest.approx((np.radians(40.0) - np.radians(70.0)) / np.radians(70.0))
    with pytest.raises(ValueError, match="unknown reset option.*'speed'.*valid: target, faults"):
        env.reset(seed=0, options={"speed": 2})
    env.close()
    given.close()


def test_rescale_action_maps_minus_one_to_one_onto_the_excitations():
    raw = KneeTrackingEnv("original", episode_seconds=1.0)
    scaled = gym.wrappers.RescaleAction(KneeTrackingEnv("original", episode_seconds=1.0), np.float32(-1), np.float32(1))
    raw.reset(seed=0)
    scaled.reset(seed=0)
    a, *_ = raw.step(np.array([0.0, 1.0, 0.5, 0.25], np.float32))
    b, *_ = scaled.step(np.array([-1.0, 1.0, 0.0, -0.5], np.float32))
    np.testing.assert_allclose(a, b, atol=1e-6)
    raw.close()
    scaled.close()


# --------------------------------------------------------------------------------------- targets
@pytest.mark.parametrize("kind", ["steps", "sine", "waypoints"])
def test_targets_stay_inside_the_range_and_move_across_it(kind):
    limits = load_model("six_muscle").limits
    t = make_targets(kind, 3000, limits, np.random.default_rng(0))  # 300 s
    assert t.shape == (3000, 2)
    lo, hi = limits[:, 0] + np.radians(10.0), limits[:, 1] - np.radians(10.0)
    assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
    span = hi - lo
    assert np.all(np.ptp(t, axis=0) > 0.4 * span)  # a constant or timid target fails here
    assert not np.allclose(t, make_targets(kind, 3000, limits, np.random.default_rng(1)))
    step = np.abs(np.diff(t, axis=0))
    if kind == "steps":  # levels held 3-6 s, then a jump
        for j in range(2):
            changes = np.flatnonzero(step[:, j] > 0)
            assert len(changes) >= 40 and np.all(np.diff(changes) >= 29) and np.all(np.diff(changes) <= 61)
    elif kind == "sine":  # one sinusoid of 0.05-0.2 Hz per joint
        for j in range(2):
            spectrum = np.abs(np.fft.rfft(t[:, j] - t[:, j].mean()))
            assert 0.05 - 1 / 300 <= np.fft.rfftfreq(3000, 0.1)[np.argmax(spectrum)] <= 0.2 + 1 / 300
    else:  # cosine transitions over >= 2 s: never a jump
        assert np.all(step <= 0.1 * np.pi / 4 * span + 1e-12) and np.all(step.max(axis=0) > 0.01 * span)


def test_unknown_target_kind_is_refused():
    with pytest.raises(ValueError, match="valid targets: steps, sine, waypoints"):
        make_targets("zigzag", 10, load_model("original").limits, np.random.default_rng(0))
