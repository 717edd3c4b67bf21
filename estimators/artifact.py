"""One file per trained estimator: both networks, normalisation, layout, configuration and provenance.

The file is a ``torch.save`` of plain tensors, strings and numbers (no pickled classes), read back with
``torch.load(weights_only=True)``, so loading a file cannot run code. It is written atomically
(temporary file beside the destination, then ``os.replace``): a reader sees the old file or the new
one, never half of one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import platform
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch

from estimators.calibration import PeerCalibration
from estimators.config import EstimatorConfig
from estimators.framework import GracefulDegradationEstimator
from estimators.layout import SensorLayout
from estimators.lstm import StochasticLSTM
from estimators.normalization import Normalizer
from estimators.predictor import ExcitationModel, PredictedEstimator, PredictorParams
from estimators.tdfnn import TDFNN

FORMAT = "softleg-estimator"
FORMAT_VERSION = 1


class ArtifactError(ValueError):
    """An estimator artifact (or training checkpoint) that cannot be used; one line naming the file."""


def atomic_write(path: str | os.PathLike, writer: Callable[[BinaryIO], None]) -> Path:
    """Call ``writer`` on a temporary file beside ``path`` and move it over ``path`` in one step."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; give a file name to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; an artifact should read like any other file
    try:
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0][:200] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def read_torch_file(path: str | os.PathLike, what: str) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` of a file, any failure as a one-line :class:`ArtifactError`."""
    path = Path(path)
    if path.is_dir():
        raise ArtifactError(f"{path}: is a folder, not a {what} file")
    if not path.is_file():
        raise ArtifactError(f"{path}: no such {what} file")
    data = path.read_bytes()
    if not data:
        raise ArtifactError(f"{path}: file is empty, not a {what}")
    try:
        obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for foreign or truncated files
        raise ArtifactError(
            f"{path}: not a readable {what} (truncated, corrupt or foreign: {_one_line(exc)})"
        ) from None
    if not isinstance(obj, dict):
        raise ArtifactError(f"{path}: not a {what} (holds a {type(obj).__name__}, expected a dict)")
    return obj


def library_versions() -> dict[str, str]:
    """Versions that produced an artifact."""
    return {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "softleg_estimators_format": str(FORMAT_VERSION),
    }


def save_artifact(
    path: str | os.PathLike,
    estimator: GracefulDegradationEstimator | PredictedEstimator,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write a trained estimator to one file, atomically.

    Args:
        path: Destination file (parent folders are created).
        estimator: The estimator to save; a :class:`estimators.predictor.PredictedEstimator` is saved as its
            estimator plus the excitation model and the filter's noise (:func:`load_artifact` rebuilds it).
        metadata: JSON-able provenance (data seeds, model name, ...); merged over ``estimator.metadata``.

    Returns:
        The path written.

    Raises:
        ValueError: If the metadata is not JSON-serialisable.
    """
    predictor = None
    if isinstance(estimator, PredictedEstimator):
        predictor, estimator = estimator, estimator.base
    meta = {**estimator.metadata, **(metadata or {})}
    header = {
        "layout": estimator.layout.to_dict(),
        "config": estimator.config.to_dict(),
        "joint_names": list(estimator.joint_names),
        "angle_limits": None if estimator.angle_limits is None else estimator.angle_limits.tolist(),
        "lstm_kwargs": estimator.lstm.init_kwargs(),
        "tdfnn_kwargs": estimator.tdfnn.init_kwargs(),
        "short_tdfnn_kwargs": None if estimator.short_tdfnn is None else estimator.short_tdfnn.init_kwargs(),
        "metadata": meta,
        "versions": library_versions(),
    }
    if predictor is not None:
        header["predictor_params"] = dataclasses.asdict(predictor.params)
    try:
        header_json = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"artifact metadata must be JSON-serialisable: {exc}") from None
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "header": header_json,
        "lstm": {k: v.detach().clone() for k, v in estimator.lstm.state_dict().items()},
        "tdfnn": {k: v.detach().clone() for k, v in estimator.tdfnn.state_dict().items()},
        "normalizer": estimator.normalizer.to_state(),
    }
    if estimator.calibration is not None:
        payload["calibration"] = estimator.calibration.to_state()
    if estimator.short_tdfnn is not None:
        payload["short_tdfnn"] = {k: v.detach().clone() for k, v in estimator.short_tdfnn.state_dict().items()}
    if predictor is not None:
        payload["predictor"] = predictor.model.to_state()
    return atomic_write(path, lambda fh: torch.save(payload, fh))


def load_artifact(
    path: str | os.PathLike, expected_layout: object | None = None
) -> GracefulDegradationEstimator | PredictedEstimator:
    """Read an estimator written by :func:`save_artifact`.

    Args:
        path: The artifact file.
        expected_layout: If given, the layout the caller's sensors have; a different one is refused.

    Returns:
        The estimator (reset, in eval mode), with ``metadata`` and ``versions`` attributes from the file; a
        :class:`estimators.predictor.PredictedEstimator` around it if the file holds an output predictor.

    Raises:
        ArtifactError: One line naming the file and the problem: missing, empty, truncated, corrupt or
            foreign file, unsupported format version, inconsistent contents, or a layout mismatch.
    """
    path = Path(path)
    obj = read_torch_file(path, "softleg estimator artifact")
    if obj.get("format") != FORMAT:
        raise ArtifactError(f"{path}: not a softleg estimator artifact (format {obj.get('format')!r})")
    version = obj.get("format_version")
    if version != FORMAT_VERSION:
        raise ArtifactError(
            f"{path}: estimator artifact format version {version!r} is not supported "
            f"(this softleg reads version {FORMAT_VERSION}); retrain or convert it"
        )
    try:
        header = json.loads(obj["header"])
        layout = SensorLayout.coerce(header["layout"])
        config = EstimatorConfig.from_dict(header["config"])
        lstm_kwargs = dict(header["lstm_kwargs"])
        tdfnn_kwargs = dict(header["tdfnn_kwargs"])
        tdfnn_kwargs["layout"] = SensorLayout.coerce(tdfnn_kwargs["layout"])
        joint_names = tuple(header["joint_names"])
        normalizer = Normalizer.from_state(obj["normalizer"])
        lstm_state, tdfnn_state = obj["lstm"], obj["tdfnn"]
        # Optional (issue 13): artifacts written before the peer test have none and keep the LSTM test.
        calibration = PeerCalibration.from_state(obj["calibration"]) if "calibration" in obj else None
        # Optional (issue 11's hand-over): artifacts with one TDFNN have neither.
        short_kwargs = header.get("short_tdfnn_kwargs")
        if (short_kwargs is None) != ("short_tdfnn" not in obj):
            raise ValueError("the short TDFNN's sizes and weights must come together")
        if short_kwargs is not None:
            short_kwargs = dict(short_kwargs)
            short_kwargs["layout"] = SensorLayout.coerce(short_kwargs["layout"])
    except (KeyError, TypeError, ValueError, json.JSONDecodeError, AttributeError) as exc:
        raise ArtifactError(f"{path}: inconsistent estimator artifact ({_one_line(exc)})") from None
    if expected_layout is not None:
        expected = SensorLayout.coerce(expected_layout)
        if expected != layout:
            raise ArtifactError(
                f"{path}: estimator was trained for sensor layout [{layout}] ({layout.n_sensors} sensors) "
                f"but the caller's layout is [{expected}] ({expected.n_sensors} sensors)"
            )
    try:
        lstm = StochasticLSTM(**lstm_kwargs)
        tdfnn = TDFNN(**tdfnn_kwargs)
        lstm.load_state_dict(lstm_state)
        tdfnn.load_state_dict(tdfnn_state)
        short = None
        if short_kwargs is not None:
            short = TDFNN(**short_kwargs)
            short.load_state_dict(obj["short_tdfnn"])
        estimator = GracefulDegradationEstimator(
            lstm,
            tdfnn,
            normalizer,
            layout,
            config,
            joint_names=joint_names,
            metadata=header.get("metadata", {}),
            angle_limits=header.get("angle_limits"),
            calibration=calibration,
            short_tdfnn=short,
        )
    except (RuntimeError, TypeError, ValueError, KeyError) as exc:
        raise ArtifactError(f"{path}: estimator artifact contents do not fit together ({_one_line(exc)})") from None
    estimator.versions = dict(header.get("versions", {}))
    if "predictor" not in obj and "predictor_params" not in header:
        return estimator
    try:
        model = ExcitationModel.from_state(obj["predictor"])
        return PredictedEstimator(estimator, model, PredictorParams(**header["predictor_params"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"{path}: the artifact's output predictor does not fit ({_one_line(exc)})") from None
