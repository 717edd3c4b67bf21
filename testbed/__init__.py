"""The simulated world: the musculoskeletal leg, its soft sensors, faults, recordings, environments."""

__version__ = "0.1.0"

from testbed.registration import ENV_IDS, register_envs  # noqa: E402

register_envs()

__all__ = ["ENV_IDS", "__version__", "register_envs"]
