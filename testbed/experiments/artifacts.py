"""Estimators for the leg models: their sensor layouts and their artifacts (this layer imports both sides).

The simulator describes its sensors as plain data (a model's muscle names and
:attr:`testbed.models.ModelSpec.sensor_counts`); the estimator library's :class:`estimators.SensorLayout`
is the one layout class, and :func:`layout_for_model` joins the two. :func:`load_estimator` loads any
artifact reference of :mod:`testbed.artifacts` (the project's one resolver): ``"shipped"``, a path.
"""

from __future__ import annotations

import os
from typing import Any

from estimators import GracefulDegradationEstimator, SensorLayout, load_artifact
from testbed.artifacts import artifact_path, is_shipped
from testbed.models import load_model


def layout_for_model(model: str) -> SensorLayout:
    """The sensor layout of a named model: its muscles, ``sensors_per_muscle`` each (from its data file)."""
    spec = load_model(model)
    return SensorLayout(spec.muscle_names, spec.sensor_counts)


def load_estimator(
    ref: str | os.PathLike | None, model: str, *, fault_detection: bool | None = None
) -> GracefulDegradationEstimator:
    """Load an estimator artifact for ``model``.

    Args:
        ref: ``"shipped"`` (or None) for the model's shipped estimator, ``"shipped:<model>"``, or a path.
        model: The leg model; an artifact with another sensor layout is a clear error.
        fault_detection: Switch the detector on or off (None: as the artifact has it).

    Raises:
        ValueError: A missing file (one line naming it and how to make one), or another layout.
    """
    # A missing file of one's own is named by the loader ("<path>: no such ... file"), like every file error.
    path = artifact_path(ref, model, check=is_shipped(ref))
    estimator = load_artifact(path, expected_layout=layout_for_model(model))
    return estimator if fault_detection is None else with_detection(estimator, fault_detection)


def with_detection(estimator: Any, fault_detection: bool) -> Any:
    """``estimator`` with its fault detection switched on or off (it needs ``with_options``)."""
    if not isinstance(fault_detection, bool):
        raise TypeError(f"fault_detection must be True or False, got {fault_detection!r}")
    options = getattr(estimator, "with_options", None)
    if not callable(options):
        raise TypeError(
            f"fault_detection= needs an estimator with with_options(fault_detection=...), "
            f"got a {type(estimator).__name__}"
        )
    return options(fault_detection=fault_detection)
