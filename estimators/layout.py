"""Which sensors belong to which muscle.

The estimator only ever sees arrays; :class:`SensorLayout` is the one piece of structure it needs: the
sensor columns of a reading array are grouped by muscle, each muscle's sensors contiguous and in the
order of ``muscles``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SensorLayout:
    """Sensor columns grouped by muscle.

    Attributes:
        muscles: Muscle names, in column order.
        counts: Number of sensors of each muscle (same order); the sensors of muscle ``i`` are the
            columns ``sum(counts[:i])`` to ``sum(counts[:i + 1]) - 1``.
    """

    muscles: tuple[str, ...]
    counts: tuple[int, ...]

    def __post_init__(self) -> None:
        muscles = tuple(str(m) for m in self.muscles)
        try:
            counts = tuple(int(c) for c in self.counts)
        except (TypeError, ValueError):
            raise ValueError(f"sensor counts must be integers, got {self.counts!r}") from None
        if not muscles:
            raise ValueError("a sensor layout needs at least one muscle")
        if len(muscles) != len(counts):
            raise ValueError(f"{len(muscles)} muscles but {len(counts)} sensor counts: {muscles} / {counts}")
        if len(set(muscles)) != len(muscles):
            raise ValueError(f"muscle names must be unique, got {muscles}")
        if any(c < 1 for c in counts):
            raise ValueError(f"every muscle needs at least one sensor, got counts {counts}")
        object.__setattr__(self, "muscles", muscles)
        object.__setattr__(self, "counts", counts)

    @property
    def n_muscles(self) -> int:
        """Number of muscles."""
        return len(self.muscles)

    @property
    def n_sensors(self) -> int:
        """Total number of sensors (columns of a reading array)."""
        return sum(self.counts)

    def slices(self) -> tuple[slice, ...]:
        """The column slice of each muscle's sensors, in muscle order."""
        out, start = [], 0
        for c in self.counts:
            out.append(slice(start, start + c))
            start += c
        return tuple(out)

    def sensor_muscle(self) -> tuple[int, ...]:
        """For each sensor column, the index of its muscle."""
        return tuple(i for i, c in enumerate(self.counts) for _ in range(c))

    def to_dict(self) -> dict[str, list]:
        """JSON-able form, read back by :meth:`coerce`."""
        return {"muscles": list(self.muscles), "counts": list(self.counts)}

    def __str__(self) -> str:
        return ", ".join(f"{m}:{c}" for m, c in zip(self.muscles, self.counts, strict=True))

    @classmethod
    def coerce(cls, obj: Any) -> SensorLayout:
        """Build a layout from any layout-like object.

        Accepted: a :class:`SensorLayout`; any object with ``muscles`` and ``counts`` attributes (for
        example another library's layout type) or with ``muscles`` and ``sensor_counts`` (a
        recording); a mapping ``{"muscles": [...], "counts": [...]}``; or an ordered mapping
        ``{muscle: count}``.

        Raises:
            ValueError: If ``obj`` describes no valid layout.
        """
        if isinstance(obj, SensorLayout):
            return obj
        if isinstance(obj, Mapping):
            if "muscles" in obj and "counts" in obj:
                return cls(tuple(obj["muscles"]), tuple(obj["counts"]))
            return cls(tuple(obj.keys()), tuple(obj.values()))
        muscles = getattr(obj, "muscles", None)
        counts = getattr(obj, "counts", None)
        if counts is None:
            counts = getattr(obj, "sensor_counts", None)
        if muscles is None or counts is None:
            raise ValueError(
                f"cannot read a sensor layout from {type(obj).__name__}: expected a SensorLayout, an object "
                "with 'muscles' and 'counts' attributes, or a mapping"
            )
        return cls(tuple(muscles), tuple(counts))
