"""The registered tracking envs' entry points: estimator specs resolved, the time limit set.

``gym.make("softleg/KneeTracking-v0", estimator="shipped", fault_detection=False)`` comes here: the
core env (:class:`testbed.envs.KneeTrackingEnv`) takes estimator *objects* only, because finding and
loading an artifact needs :mod:`estimators`, which the core never imports. This layer resolves
``estimator=`` (an object, an artifact path, ``"shipped"``; see :mod:`testbed.artifacts`), applies
``fault_detection=``, and wraps the env in ``TimeLimit`` for ``episode_seconds``::

    env = gym.make("softleg/KneeTracking-v0", estimator="shipped", episode_seconds=60)  # 600 steps
    vec = gym.make_vec("softleg/KneeTracking-v0", 16, estimator="shipped")  # the batched vector env
    vec = gym.make_vec("softleg/KneeTracking-v0", 4, vectorization_mode="sync", estimator=my_estimator)

Every id also has a ``vector_entry_point`` (:func:`knee_tracking_vector` and its siblings), the
default of ``gym.make_vec``: a :class:`testbed.vector.KneeTrackingVectorEnv` stepping all sub-envs'
legs, sensors and estimator streams together in this process, with the same keywords (and
``autoreset_mode=``, which gymnasium passes to sync envs through ``vector_kwargs``).

Each env deep-copies the estimator it is given (a loaded artifact is cached per process and copied),
so sub-envs never share a recurrent state. Every id fixes its model: ``model=`` is refused.

With an estimator, ``vectorization_mode="async"`` needs ``vector_kwargs={"context": "spawn"}`` (as SB3
training uses ``start_method="spawn"``): the parent builds one env to read the spaces, which starts
torch's thread pool, and a pool started before ``fork`` hangs the forked sub-envs (measured: no step
within 300 s with the default fork context; spawn, or ``torch.set_num_threads(1)`` first, works).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import gymnasium as gym

from testbed.artifacts import artifact_path, is_shipped
from testbed.envs import KneeTrackingEnv
from testbed.experiments.artifacts import load_estimator, with_detection
from testbed.registration import ENV_IDS
from testbed.vector import KneeTrackingVectorEnv


def resolve_estimator(estimator: Any, model: str, fault_detection: bool | None = None) -> Any:
    """An estimator object from a spec: None (oracle), an object, an artifact path or ``"shipped"``.

    Raises:
        ValueError: A missing artifact or one for other sensors; ``fault_detection`` without estimator.
    """
    if estimator is None:
        if fault_detection is not None:
            raise ValueError("fault_detection= needs an estimator (estimator=None is the oracle: the true angle)")
        return None
    if isinstance(estimator, (str, os.PathLike)):
        path = artifact_path(estimator, model, check=is_shipped(estimator))
        stamp = path.stat().st_mtime_ns if path.is_file() else 0  # a missing file: the loader names it
        estimator = _cached_artifact(str(path.resolve()), stamp, model)
    return estimator if fault_detection is None else with_detection(estimator, fault_detection)


@functools.lru_cache(maxsize=8)
def _cached_artifact(path: str, mtime_ns: int, model: str) -> Any:
    """One load per file version and process; every env deep-copies what it gets."""
    del mtime_ns  # part of the cache key: a rewritten file is loaded again
    return load_estimator(Path(path), model)


def make_env(
    model: str,
    *,
    estimator: Any = None,
    fault_detection: bool | None = None,
    episode_seconds: float = 30.0,
    **kwargs: Any,
) -> gym.Env:
    """A tracking env for ``model`` with its estimator resolved, in a ``TimeLimit`` of ``episode_seconds``.

    Args:
        model: Leg model.
        estimator: None (oracle), an estimator object, an artifact path, or ``"shipped"``.
        fault_detection: Switch the estimator's detector on (True) or off (False); None keeps it.
        episode_seconds: Episode length; the time limit is ``round(episode_seconds / 0.1)`` steps.
        **kwargs: The rest of :class:`testbed.envs.KneeTrackingEnv`'s keywords.
    """
    env = KneeTrackingEnv(
        model, resolve_estimator(estimator, model, fault_detection), episode_seconds=episode_seconds, **kwargs
    )
    return gym.wrappers.TimeLimit(env, max_episode_steps=env.episode_steps)


def make_vector_env(
    model: str,
    num_envs: int,
    *,
    estimator: Any = None,
    fault_detection: bool | None = None,
    **kwargs: Any,
) -> KneeTrackingVectorEnv:
    """The batched vector env of ``num_envs`` tracking envs for ``model``, its estimator resolved.

    Args:
        model: Leg model.
        num_envs: Sub-envs.
        estimator: None (oracle), an estimator object, an artifact path, or ``"shipped"``.
        fault_detection: Switch the estimator's detector on (True) or off (False); None keeps it.
        **kwargs: The rest of :class:`testbed.vector.KneeTrackingVectorEnv`'s keywords.
    """
    return KneeTrackingVectorEnv(num_envs, model, resolve_estimator(estimator, model, fault_detection), **kwargs)


def _check_id_model(model: str, kwargs: dict[str, Any]) -> None:
    if "model" in kwargs and kwargs["model"] != model:
        raise ValueError(
            f"{ENV_IDS[model]} is the {model} leg; model={kwargs['model']!r} is not an option of this id "
            f"(use {ENV_IDS.get(kwargs['model'], 'one of ' + ', '.join(ENV_IDS.values()))})"
        )
    kwargs.pop("model", None)


def _registered(model: str, kwargs: dict[str, Any]) -> gym.Env:
    _check_id_model(model, kwargs)
    return make_env(model, **kwargs)


def _registered_vector(model: str, num_envs: int, kwargs: dict[str, Any]) -> KneeTrackingVectorEnv:
    _check_id_model(model, kwargs)
    return make_vector_env(model, num_envs, **kwargs)


def knee_tracking(**kwargs: Any) -> gym.Env:
    """Entry point of ``softleg/KneeTracking-v0`` (the ``original`` leg)."""
    return _registered("original", kwargs)


def knee_tracking_rflb(**kwargs: Any) -> gym.Env:
    """Entry point of ``softleg/KneeTrackingRFLB-v0`` (the ``rflb`` leg)."""
    return _registered("rflb", kwargs)


def hip_knee_tracking(**kwargs: Any) -> gym.Env:
    """Entry point of ``softleg/HipKneeTracking-v0`` (the ``six_muscle`` leg)."""
    return _registered("six_muscle", kwargs)


def knee_tracking_vector(num_envs: int = 1, **kwargs: Any) -> KneeTrackingVectorEnv:
    """Vector entry point of ``softleg/KneeTracking-v0``."""
    return _registered_vector("original", num_envs, kwargs)


def knee_tracking_rflb_vector(num_envs: int = 1, **kwargs: Any) -> KneeTrackingVectorEnv:
    """Vector entry point of ``softleg/KneeTrackingRFLB-v0``."""
    return _registered_vector("rflb", num_envs, kwargs)


def hip_knee_tracking_vector(num_envs: int = 1, **kwargs: Any) -> KneeTrackingVectorEnv:
    """Vector entry point of ``softleg/HipKneeTracking-v0``."""
    return _registered_vector("six_muscle", num_envs, kwargs)
