"""Gymnasium ids of the tracking environments, registered on ``import testbed``.

Only gymnasium is imported here: the entry points are strings, so the simulator loads when an env is
made, not when the package is imported.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "original": "softleg/KneeTracking-v0",
    "rflb": "softleg/KneeTrackingRFLB-v0",
    "six_muscle": "softleg/HipKneeTracking-v0",
}
EPISODE_STEPS = 300  # 30 s at 10 Hz


def register_envs() -> None:
    """Register every id (idempotent); truncation is left to gymnasium's ``TimeLimit``."""
    for model, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="testbed.envs:KneeTrackingEnv",
                max_episode_steps=EPISODE_STEPS,
                kwargs={"model": model, "episode_seconds": EPISODE_STEPS * 0.1},
            )
