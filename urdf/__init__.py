"""Model files shipped as package data (`testbed.urdf`): one URDF and one muscle data file per model."""
