"""The registered ids' factory: estimator specs (object, path, "shipped"), detection, vector envs."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

import testbed
from testbed import DATA_DIR
from testbed.experiments.artifacts import layout_for_model, load_estimator
from testbed.faults import FaultSchedule

ID = "softleg/KneeTracking-v0"
OFFSET = FaultSchedule([(1.0, "offset", 0.3)])
ACTIONS = np.random.default_rng(7).uniform(0.1, 0.6, (15, 4)).astype(np.float32)


@pytest.fixture(scope="module")
def estimator():
    torch.set_num_threads(1)
    return load_estimator("shipped", "original")


def _single(seed, **kwargs):
    env = gym.make(ID, faults=OFFSET, episode_seconds=3.0, **kwargs)
    env.reset(seed=seed)
    out = np.array([env.step(a)[-1]["estimated_angles"] for a in ACTIONS])
    env.close()
    return out


@pytest.mark.parametrize("model", sorted(testbed.ENV_IDS))
def test_shipped_estimator_by_name_on_every_id(model):
    env = gym.make(testbed.ENV_IDS[model], estimator="shipped", fault_detection=False)
    est = env.unwrapped.estimator
    assert (est.layout.muscles, est.layout.counts) == (layout_for_model(model).muscles, layout_for_model(model).counts)
    assert est.config.fault_detection is False
    assert gym.make(testbed.ENV_IDS[model], estimator="shipped").unwrapped.estimator is not est
    env.close()


def test_an_artifact_path_is_the_same_estimator_as_shipped():
    by_path = _single(3, estimator=str(DATA_DIR / "estimator_original.pt"))
    np.testing.assert_array_equal(by_path, _single(3, estimator="shipped"))
    nofd = _single(3, estimator="shipped", fault_detection=False)
    assert not np.array_equal(nofd, by_path)  # 30 % Offset from 1 s: detection changes the estimate


def test_bad_estimator_specs_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match=r"gone\.pt: no such softleg estimator artifact file"):
        gym.make(ID, estimator=tmp_path / "gone.pt")
    with pytest.raises(
        ValueError, match=r"estimator_rflb.pt: estimator was trained for sensor layout \[RF:20, LB:20\]"
    ):
        gym.make(ID, estimator=DATA_DIR / "estimator_rflb.pt")
    with pytest.raises(ValueError, match="fault_detection= needs an estimator"):
        gym.make(ID, fault_detection=False)
    with pytest.raises(ValueError, match=r"KneeTracking-v0 is the original leg; model='rflb' is not an option"):
        gym.make(ID, model="rflb")


def test_sync_vector_env_sub_envs_keep_their_own_estimator(estimator):
    singles = [_single(seed, estimator=estimator) for seed in (3, 4)]
    vec = gym.make_vec(ID, 2, vectorization_mode="sync", estimator=estimator, faults=OFFSET, episode_seconds=3.0)
    vec.reset(seed=[3, 4])
    got = np.array([vec.step(np.stack([a, a]))[-1]["estimated_angles"] for a in ACTIONS])
    vec.close()
    np.testing.assert_array_equal(got[:, 0], singles[0])
    np.testing.assert_array_equal(got[:, 1], singles[1])
    assert not np.array_equal(singles[0], singles[1])


def test_sb3_dummy_vec_env_sub_envs_keep_their_own_estimator(estimator):
    singles = [_single(seed, estimator=estimator) for seed in (3, 4)]
    vec = DummyVecEnv([lambda: gym.make(ID, estimator=estimator, faults=OFFSET, episode_seconds=3.0)] * 2)
    assert vec.envs[0].unwrapped.estimator is not vec.envs[1].unwrapped.estimator
    vec.seed(3)  # sub-env i gets seed 3 + i
    vec.reset()
    got = []
    for a in ACTIONS:
        vec.step_async(np.stack([a, a]))
        got.append([info["estimated_angles"] for info in vec.step_wait()[-1]])
    vec.close()
    got = np.array(got)
    np.testing.assert_array_equal(got[:, 0], singles[0])
    np.testing.assert_array_equal(got[:, 1], singles[1])
