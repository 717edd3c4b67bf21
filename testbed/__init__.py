"""The simulated world: the musculoskeletal leg, its soft sensors, faults, recordings, environments."""

__version__ = "0.1.0"

from pathlib import Path  # noqa: E402

#: Shipped trained artifacts (estimators, policies), installed as package data.
DATA_DIR = Path(__file__).resolve().parent / "data"

from testbed.registration import ENV_IDS, register_envs  # noqa: E402

register_envs()

__all__ = ["DATA_DIR", "ENV_IDS", "__version__", "register_envs"]
