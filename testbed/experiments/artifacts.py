"""Estimators for the leg models: their sensor layouts and their artifacts (this layer imports both sides).

The simulator describes its sensors as plain data (a model's muscle names and
:attr:`testbed.models.ModelSpec.sensor_counts`); the estimator library's :class:`estimators.SensorLayout`
is the one layout class. :func:`layout_for_model` joins the two.
"""

from __future__ import annotations

from estimators import SensorLayout
from testbed.models import load_model


def layout_for_model(model: str) -> SensorLayout:
    """The sensor layout of a named model: its muscles, ``sensors_per_muscle`` each (from its data file)."""
    spec = load_model(model)
    return SensorLayout(spec.muscle_names, spec.sensor_counts)
