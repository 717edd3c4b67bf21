"""Gymnasium ids of the tracking environments, registered on ``import testbed``.

Only gymnasium is imported here: the entry points are strings, so the simulator loads when an env is
made, not when the package is imported. They name the factories of :mod:`testbed.experiments.envs`,
which resolve ``estimator=`` (an object, an artifact path or ``"shipped"``) and set the time limit from
``episode_seconds`` (default 30 s: 300 steps); the ids are registered without a ``max_episode_steps`` of
their own because the factory's ``TimeLimit`` is the one that follows ``episode_seconds``. Each id's
``vector_entry_point`` (the default of ``gym.make_vec``) is the batched vector env of
:mod:`testbed.vector`, made by the same module.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "original": "softleg/KneeTracking-v0",
    "rflb": "softleg/KneeTrackingRFLB-v0",
    "six_muscle": "softleg/HipKneeTracking-v0",
}
ENTRY_POINTS = {
    "original": "testbed.experiments.envs:knee_tracking",
    "rflb": "testbed.experiments.envs:knee_tracking_rflb",
    "six_muscle": "testbed.experiments.envs:hip_knee_tracking",
}
VECTOR_ENTRY_POINTS = {model: f"{point}_vector" for model, point in ENTRY_POINTS.items()}
EPISODE_STEPS = 300  # 30 s at 10 Hz


def register_envs() -> None:
    """Register every id (idempotent); truncation is left to gymnasium's ``TimeLimit``."""
    for model, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point=ENTRY_POINTS[model],
                vector_entry_point=VECTOR_ENTRY_POINTS[model],
                kwargs={"episode_seconds": EPISODE_STEPS * 0.1},
            )
