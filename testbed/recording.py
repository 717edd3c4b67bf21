"""Recordings: what the leg and its sensors did, sampled at 10 Hz, in one file with its metadata.

Row ``k`` of every array belongs to the sample instant ``time[k] = (k + 1) * dt``: ``u[k]`` is the
excitation held during the interval that ends there, and angles, lengths and readings are observed at
its end. So ``y[k]`` depends on ``u[:k + 1]`` and never on a later input.

The sensor columns (``raw``, ``readings``, ``fault_mask``) are optional: the plant alone fills the
mechanical ones, the sensor array adds the rest with :meth:`Recording.replace`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed import __version__
from testbed.io import atomic_save

FORMAT = "softleg-recording"
FORMAT_VERSION = 1

_ARRAYS = ("time", "u", "angles", "velocities", "lengths", "length_rates", "lengths_fine")
_OPTIONAL = ("raw", "readings", "fault_mask")


class RecordingError(ValueError):
    """A recording file or array that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True, eq=False)
class Recording:
    """A 10 Hz recording of one leg.

    Attributes:
        model: Model name (``original``, ``rflb``, ``six_muscle``).
        dt: Sample interval in seconds (0.1).
        muscles: Muscle names, the column order of ``u``, ``lengths`` and ``length_rates``.
        joints: Joint names, the column order of ``angles`` and ``velocities``.
        time: (T,) sample instants in seconds.
        u: (T, M) excitations in [0, 1].
        angles: (T, J) joint angles in radians.
        velocities: (T, J) joint angular velocities in rad/s.
        lengths: (T, M) muscle lengths in metres.
        length_rates: (T, M) muscle lengthening velocities in m/s.
        lengths_fine: (T, K, M) muscle lengths at K evenly spaced instants inside each sample interval
            (the last equals ``lengths``): what the sensors integrate between two samples.
        raw: (T, S) raw sensor resistance in kOhm, or None.
        readings: (T, S) low-pass filtered resistance in kOhm, or None.
        fault_mask: (T, S) bool, True where a sensor is faulty at that sample, or None.
        sensor_counts: Sensors per muscle (same order as ``muscles``), or None without sensors.
        meta: Free-form JSON-serializable metadata (seeds, versions, fault specification).
    """

    model: str
    dt: float
    muscles: tuple[str, ...]
    joints: tuple[str, ...]
    time: np.ndarray
    u: np.ndarray
    angles: np.ndarray
    velocities: np.ndarray
    lengths: np.ndarray
    length_rates: np.ndarray
    lengths_fine: np.ndarray
    raw: np.ndarray | None = None
    readings: np.ndarray | None = None
    fault_mask: np.ndarray | None = None
    sensor_counts: tuple[int, ...] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    # ----------------------------------------------------------------------------------------- shape
    @property
    def n_steps(self) -> int:
        return int(self.time.shape[0])

    @property
    def n_sensors(self) -> int:
        return 0 if self.sensor_counts is None else int(sum(self.sensor_counts))

    @property
    def duration(self) -> float:
        return self.n_steps * self.dt

    def validate(self, source: str = "recording") -> None:
        """Check every array's shape against the others; raise :class:`RecordingError` naming the field."""
        T, M, J = self.time.shape[0] if self.time.ndim == 1 else -1, len(self.muscles), len(self.joints)
        if T < 0:
            raise RecordingError(f"{source}: field 'time' must be 1-D, got shape {self.time.shape}")
        expected = {
            "u": (T, M),
            "angles": (T, J),
            "velocities": (T, J),
            "lengths": (T, M),
            "length_rates": (T, M),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise RecordingError(f"{source}: field '{name}' has shape {arr.shape}, expected {shape}")
        if self.lengths_fine.ndim != 3 or self.lengths_fine.shape[0] != T or self.lengths_fine.shape[2] != M:
            raise RecordingError(
                f"{source}: field 'lengths_fine' has shape {self.lengths_fine.shape}, expected ({T}, K, {M})"
            )
        if self.sensor_counts is not None:
            if len(self.sensor_counts) != M:
                raise RecordingError(
                    f"{source}: field 'sensor_counts' has {len(self.sensor_counts)} entries for {M} muscles"
                )
            S = int(sum(self.sensor_counts))
            for name in _OPTIONAL:
                arr = getattr(self, name)
                if arr is not None and arr.shape != (T, S):
                    raise RecordingError(f"{source}: field '{name}' has shape {arr.shape}, expected {(T, S)}")
        elif any(getattr(self, name) is not None for name in _OPTIONAL):
            raise RecordingError(f"{source}: sensor columns given without 'sensor_counts'")

    def replace(self, **changes: Any) -> Recording:
        """A copy with some fields changed (for example the sensor columns added)."""
        return dataclasses.replace(self, **changes)

    def slice(self, start: int, stop: int) -> Recording:
        """Rows ``start:stop`` as a new recording (metadata kept)."""
        changes = {name: getattr(self, name)[start:stop] for name in _ARRAYS}
        for name in _OPTIONAL:
            arr = getattr(self, name)
            if arr is not None:
                changes[name] = arr[start:stop]
        return self.replace(**changes)

    # ------------------------------------------------------------------------------------------ disk
    def save(self, path: str | os.PathLike) -> Path:
        """Write the recording to one ``.npz`` file, atomically (temp file + rename)."""
        path = Path(path)
        header = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "softleg_version": __version__,
            "model": self.model,
            "dt": self.dt,
            "muscles": list(self.muscles),
            "joints": list(self.joints),
            "sensor_counts": None if self.sensor_counts is None else list(self.sensor_counts),
            "meta": self.meta,
        }
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({n: getattr(self, n) for n in _OPTIONAL if getattr(self, n) is not None})
        arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
        atomic_save(path, lambda fh: np.savez(fh, **arrays))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> Recording:
        """Read a recording written by :meth:`save`; any problem raises a one-line :class:`RecordingError`."""
        path = Path(path)
        if path.is_dir():
            raise RecordingError(f"{path}: is a folder, not a recording file")
        if not path.is_file():
            raise RecordingError(f"{path}: no such recording file")
        data = path.read_bytes()
        if not data:
            raise RecordingError(f"{path}: file is empty, not a softleg recording")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                contents = {name: npz[name] for name in npz.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            raise RecordingError(f"{path}: not a readable softleg recording ({exc.__class__.__name__})") from None
        if "header" not in contents:
            raise RecordingError(f"{path}: not a softleg recording (no header)")
        try:
            header = json.loads(contents.pop("header").tobytes().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise RecordingError(f"{path}: corrupt recording header") from None
        if not isinstance(header, dict):
            raise RecordingError(f"{path}: corrupt recording header (a {type(header).__name__}, not a mapping)")
        if header.get("format") != FORMAT:
            raise RecordingError(f"{path}: not a softleg recording (format {header.get('format')!r})")
        if header.get("format_version") != FORMAT_VERSION:
            raise RecordingError(
                f"{path}: recording format version {header.get('format_version')} is not supported "
                f"(this softleg reads version {FORMAT_VERSION})"
            )
        missing = [name for name in _ARRAYS if name not in contents]
        if missing:
            raise RecordingError(f"{path}: recording lacks field(s) {', '.join(missing)}")
        counts = header.get("sensor_counts")
        if not isinstance(header.get("meta", {}), dict):
            raise RecordingError(f"{path}: recording header field 'meta' is not a mapping")
        try:
            return cls(
                model=str(header["model"]),
                dt=float(header["dt"]),
                muscles=tuple(header["muscles"]),
                joints=tuple(header["joints"]),
                sensor_counts=None if counts is None else tuple(int(c) for c in counts),
                meta=header.get("meta", {}),
                **{name: contents[name] for name in _ARRAYS},
                **{name: contents.get(name) for name in _OPTIONAL},
            )
        except KeyError as exc:
            raise RecordingError(f"{path}: recording header lacks field {exc}") from None
        except RecordingError as exc:
            raise RecordingError(f"{path}: {str(exc).removeprefix('recording: ')}") from None
        except (TypeError, ValueError, AttributeError) as exc:
            detail = (str(exc).splitlines() or [""])[0][:200]
            raise RecordingError(f"{path}: recording header or arrays of the wrong type ({detail})") from None
