"""The batched vector env gives each sub-env the numbers of its own single env (gymnasium's SyncVectorEnv).

The reference is ``gymnasium.vector.SyncVectorEnv`` over N ``gym.make`` envs, each with its sub-env's
faults, in the same autoreset mode: the same observations, rewards, flags and infos (keys, dtypes,
``_key`` masks), across an autoreset boundary and with faults switching on mid-episode in some
sub-envs only. Exact in oracle mode; with the estimator, everything the estimate does not touch is
exact and the estimate is held to float32 rounding (the batch's matrix products run over N rows).
"""

from __future__ import annotations

import copy
import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import testbed
from testbed.faults import FaultSchedule
from testbed.vector import KneeTrackingVectorEnv

ID = "softleg/KneeTracking-v0"
SECONDS, WARMUP = 1.2, 4  # 12 steps an episode: 30 steps cross two autoreset boundaries


def _late_lost(rng):
    """A callable fault: Lost on 30 % from a random time in the episode."""
    return FaultSchedule([(float(rng.uniform(0.2, 0.9)), "lost", 0.3)])


# Sub-env 0 healthy, 1 Offset from 0.5 s, 2 a random Lost per episode, 3 Stretch from 0.8 s.
FAULTS = [None, FaultSchedule([(0.5, "offset", 0.3)]), _late_lost, FaultSchedule([(0.8, "stretch", 0.4)])]
N = len(FAULTS)


@pytest.fixture(scope="module")
def estimator():
    torch.set_num_threads(1)
    from testbed.experiments.artifacts import load_estimator

    return load_estimator("shipped", "original")


def _pair(mode=AutoresetMode.NEXT_STEP, model_id=ID, faults=FAULTS, **kwargs):
    kwargs = {"episode_seconds": SECONDS, "warmup_steps": WARMUP, **kwargs}
    fns = [functools.partial(gym.make, model_id, faults=f, **kwargs) for f in faults]
    ref = SyncVectorEnv(fns, autoreset_mode=mode)
    vec = gym.make_vec(model_id, len(faults), vectorization_mode="vector_entry_point", faults=list(faults),
                       autoreset_mode=mode, **kwargs)  # fmt: skip
    return ref, vec


def _run(env, seed, steps=30, m=4):
    actions = np.random.default_rng(11).uniform(0.0, 1.0, (steps, env.num_envs, m)).astype(np.float32)
    out = [env.reset(seed=seed)]
    out += [env.step(a) for a in actions]
    env.close()
    return out


ESTIMATE_KEYS = ("estimated_angles", "zeroed", "zeroed_fraction")


def _assert_same(got, want, exact=True):
    """Every output equal; with ``exact`` False the estimate's own entries within float32 rounding."""
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        g, w = list(g), list(w)
        g_info, w_info = g.pop(), w.pop()
        assert sorted(g_info) == sorted(w_info), k
        if exact:
            assert data_equivalence(g, w, exact=True), k
            assert data_equivalence(g_info, w_info, exact=True), (
                k,
                [key for key in w_info if not data_equivalence(g_info[key], w_info[key], exact=True)],
            )
            continue
        obs_g, obs_w = g.pop(0), w.pop(0)
        assert data_equivalence(g, w, exact=True), k  # rewards, terminated, truncated
        j = 1  # one joint: obs [target, estimate, change, u (4), zeroed fraction]
        plain = [0, *range(3 * j, 3 * j + 4)]
        assert np.array_equal(obs_g[:, plain], obs_w[:, plain]), k
        np.testing.assert_allclose(obs_g, obs_w, rtol=0, atol=2e-5, err_msg=str(k))
        for key in w_info:
            if key.startswith("_") or key in ESTIMATE_KEYS:
                assert data_equivalence(g_info[key], w_info[key], exact=key.startswith("_") or key == "zeroed"), (
                    k,
                    key,
                )
            else:
                assert data_equivalence(g_info[key], w_info[key], exact=True), (k, key)
        np.testing.assert_allclose(g_info["estimated_angles"], w_info["estimated_angles"], rtol=0, atol=1e-5)


def _truncations(out):
    return np.array([step[3] for step in out[1:]])


def test_oracle_mode_gives_every_number_of_separate_envs_across_autoresets():
    ref, vec = _pair()
    assert isinstance(vec, KneeTrackingVectorEnv) and vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    want, got = _run(ref, 5), _run(vec, 5)
    _assert_same(got, want)
    trunc = _truncations(want)
    assert trunc[11].all() and trunc[24].all() and trunc.sum() == 2 * N  # 12 steps, a reset step, 12 steps
    masks = np.array([step[-1]["fault_mask"].any(axis=1) for step in want[1:]])
    assert not masks[:, 0].any() and not masks[:4, 1].any() and masks[4:12, 1].all()  # Offset at the 0.5 s sample on
    assert masks[:, 2].any() and masks[:, 3].any()


def test_action_rate_cost_matches_separate_envs_across_autoresets():
    # Each episode's first step measures the change from its own warm-up's last action, in both.
    ref, vec = _pair(action_rate_weight=0.7)
    want, got = _run(ref, 6), _run(vec, 6)
    _assert_same(got, want)
    rates = np.array([step[-1]["reward_action_rate"] for step in got[1:]])
    resets = np.zeros(len(rates), dtype=bool)
    resets[[12, 25]] = True  # the autoreset steps after the truncations at steps 11 and 24 take no action
    assert (rates[resets] == 0).all() and (rates[~resets] < 0).all() and rates.min() < -0.05


def test_same_step_autoreset_moves_the_last_step_into_final_obs_and_final_info():
    ref, vec = _pair(AutoresetMode.SAME_STEP)
    want, got = _run(ref, 9, steps=14), _run(vec, 9, steps=14)
    _assert_same(got, want)
    last = got[12][-1]
    assert last["_final_obs"].all() and last["final_info"]["_time"].all()
    np.testing.assert_allclose(last["final_info"]["time"], 1.2)
    assert (last["time"] == 0.0).all()  # the reset's info at the top level


def test_estimator_streams_agree_with_separate_envs_to_float32_rounding(estimator):
    ref, vec = _pair(estimator=estimator)
    want, got = _run(ref, 21), _run(vec, 21)
    _assert_same(got, want, exact=False)
    zeroed = np.array([step[-1]["zeroed"].any(axis=1) for step in want[1:]])
    assert zeroed[:, 1].any()  # the detector acted on the Offset sub-env: the comparison covers its mask


def test_an_estimator_without_batch_is_stepped_as_copies_exactly(estimator):
    class Plain:  # reset, step and layout only: the env protocol
        def __init__(self, est):
            self.est, self.layout = est, est.layout

        def reset(self):
            self.est.reset()

        def step(self, u, y):
            return self.est.step(u, y)

    ref, vec = _pair(estimator=Plain(estimator), faults=FAULTS[:2])
    _assert_same(_run(vec, 2, steps=14), _run(ref, 2, steps=14))


def test_truth_feedback_and_the_two_joint_model(estimator):
    ref, vec = _pair(estimator=estimator, feedback="truth", faults=FAULTS[:2])
    _assert_same(_run(vec, 4, steps=14), _run(ref, 4, steps=14), exact=False)
    ref, vec = _pair(model_id="softleg/HipKneeTracking-v0", faults=[None, FaultSchedule([(0.3, "offset", 0.3)])])
    _assert_same(_run(vec, 4, steps=14, m=6), _run(ref, 4, steps=14, m=6))


def test_reset_seeds_masks_and_options_follow_sync_vector_env():
    ref, vec = _pair(faults=FAULTS[:3])
    mask = np.array([False, True, True])
    calls = [
        {"seed": [7, 8, 9]},
        {"seed": None},  # each sub-env's generator continues
        {"seed": [None, 3, None], "options": {"reset_mask": mask}},
        {"options": {"target": "sine", "faults": FaultSchedule([(0.1, "lost", 0.5)])}},
    ]
    for kwargs in calls:
        want = ref.reset(**copy.deepcopy(kwargs))
        got = vec.reset(**copy.deepcopy(kwargs))
        assert data_equivalence(got, want, exact=True), kwargs
    a = np.full((3, 4), 0.4, np.float32)
    assert data_equivalence(vec.step(a), ref.step(a), exact=True)
    assert vec.np_random_seed == ref.np_random_seed
    ref.close()
    vec.close()


def test_disabled_autoreset_leaves_the_reset_to_the_caller():
    vec = gym.make_vec(ID, 2, episode_seconds=0.2, warmup_steps=0, autoreset_mode="Disabled")
    vec.reset(seed=0)
    a = np.full((2, 4), 0.5, np.float32)
    vec.step(a)
    assert vec.step(a)[3].all()
    with pytest.raises(gym.error.ResetNeeded, match=r"ended \(autoreset_mode DISABLED\); reset them"):
        vec.step(a)
    obs, info = vec.reset(options={"reset_mask": np.array([True, False])})
    assert info["_time"].tolist() == [True, False]
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-env\(s\) \[1\] ended"):
        vec.step(a)
    vec.close()


def test_every_id_makes_the_batched_env_by_default():
    for model, env_id in testbed.ENV_IDS.items():
        vec = gym.make_vec(env_id, 2, episode_seconds=0.5)
        assert isinstance(vec, KneeTrackingVectorEnv) and vec.model == model
        assert vec.spec.id == env_id and vec.max_episode_steps == 5
        obs, _ = vec.reset(seed=0)
        assert obs.shape == vec.observation_space.shape and vec.observation_space.contains(obs)
        vec.close()


def test_misuse_is_a_clear_error(estimator):
    with pytest.raises(ValueError, match="num_envs must be an int >= 1"):
        KneeTrackingVectorEnv(0)
    with pytest.raises(ValueError, match="does not render"):
        gym.make_vec(ID, 2, render_mode="rgb_array")
    with pytest.raises(ValueError, match=r"one entry per sub-env \(2\), got 3"):
        gym.make_vec(ID, 2, faults=[None] * 3)
    with pytest.raises(ValueError, match="unknown autoreset_mode 'sometimes'"):
        gym.make_vec(ID, 2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="model='rflb' is not an option"):
        gym.make_vec(ID, 2, model="rflb")
    with pytest.raises(ValueError, match="fault_detection= needs an estimator"):
        gym.make_vec(ID, 2, fault_detection=True)
    vec = gym.make_vec(ID, 2, estimator="shipped", fault_detection=False)
    assert vec.estimator.config.fault_detection is False and vec.estimator is not estimator
    with pytest.raises(gym.error.ResetNeeded, match="never reset"):
        vec.step(np.zeros((2, 4), np.float32))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 4\)"):
        vec.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.array([[0.1] * 4, [np.nan] * 4], np.float32))
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"targets": "sine"})
    with pytest.raises(TypeError, match="cannot be deep-copied"):
        copy.deepcopy(vec)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(vec)
    with pytest.raises(TypeError, match="call vector_env.reset"):
        vec.call("reset")
    assert vec.get_attr("episode_steps") == (300, 300) and len(vec.get_attr("np_random")) == 2
    with pytest.raises(ValueError, match="cannot take different values"):
        vec.set_attr("ctrl_cost_weight", [0.1, 0.2])
    with pytest.raises(ValueError, match="action_rate_weight must be a number >= 0"):
        vec.set_attr("action_rate_weight", -1.0)
    vec.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        vec.reset()
