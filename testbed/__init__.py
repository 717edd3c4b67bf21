"""The simulated world: the musculoskeletal leg, its soft sensors, faults, recordings, environments."""

__version__ = "0.1.0"
