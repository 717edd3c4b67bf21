"""Normalisation of readings and control inputs (SPEC §3 Decision).

Readings are divided by a per-sensor scale, a high percentile of that sensor's healthy training
readings. A pure scale keeps a zeroed reading exactly 0 and every healthy (positive) reading positive,
so the proprioception net's max pooling can tell a zeroed sensor from a healthy one, and a sensor that
really reads 0 (a rupture, or a mask applied to raw data) looks exactly like one the detector zeroed.
An offset or a standardisation would break both properties.

Control inputs are standardised (mean 0, standard deviation 1 per input) for the LSTM.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

ArrayList = np.ndarray | Sequence[np.ndarray]


def as_list(arrays: ArrayList | None, name: str, ndim: int = 2) -> list[np.ndarray]:
    """One array or a sequence of arrays (one per recording) as a list of float arrays."""
    if arrays is None:
        return []
    if isinstance(arrays, np.ndarray) or torch.is_tensor(arrays):
        arrays = [arrays]
    out = []
    for i, a in enumerate(arrays):
        a = np.asarray(a, dtype=np.float64)
        if a.ndim == 1 and ndim == 2:
            a = a[:, None]
        if a.ndim != ndim:
            raise ValueError(f"{name}[{i}] must be {ndim}-D (T x columns), got shape {a.shape}")
        out.append(a)
    return out


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-sensor reading scales and per-input standardisation, fitted on training data.

    Attributes:
        y_scale: (S,) reading scale in reading units (kOhm): normalised reading = reading / y_scale.
        u_mean: (M,) control-input means.
        u_std: (M,) control-input standard deviations (1 where an input never moved).
    """

    y_scale: np.ndarray
    u_mean: np.ndarray
    u_std: np.ndarray

    def __post_init__(self) -> None:
        for name in ("y_scale", "u_mean", "u_std"):
            arr = np.asarray(getattr(self, name), dtype=np.float32).reshape(-1).copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not (np.all(np.isfinite(self.y_scale)) and np.all(self.y_scale > 0)):
            raise ValueError("every reading scale must be finite and positive")
        if not (np.all(np.isfinite(self.u_std)) and np.all(self.u_std > 0) and np.all(np.isfinite(self.u_mean))):
            raise ValueError("control-input statistics must be finite with positive standard deviations")

    @property
    def n_sensors(self) -> int:
        return int(self.y_scale.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.u_mean.shape[0])

    @classmethod
    def fit(cls, y: ArrayList, u: ArrayList | None = None, *, percentile: float = 99.0) -> Normalizer:
        """Fit the scales on training data.

        Args:
            y: (T, S) readings, or a list of them (one per recording). Only healthy readings (finite
                and positive) enter the percentile.
            u: (T, M) control inputs, or a list; None leaves the inputs unscaled (mean 0, std 1).
            percentile: The percentile of each sensor's healthy readings used as its scale.

        Raises:
            ValueError: If a sensor has no healthy reading.
        """
        ys = as_list(y, "y")
        if not ys:
            raise ValueError("no readings to fit the normalisation on")
        stacked = np.concatenate(ys, axis=0)
        healthy = np.where(np.isfinite(stacked) & (stacked > 0), stacked, np.nan)
        if np.any(np.all(np.isnan(healthy), axis=0)):
            bad = np.flatnonzero(np.all(np.isnan(healthy), axis=0)).tolist()
            raise ValueError(f"sensor column(s) {bad} have no healthy (finite, positive) training reading")
        scale = np.nanpercentile(healthy, percentile, axis=0)
        us = as_list(u, "u")
        if us:
            cat = np.concatenate(us, axis=0)
            if not np.all(np.isfinite(cat)):
                raise ValueError("control inputs u contain non-finite values")
            mean, std = cat.mean(axis=0), cat.std(axis=0)
            std = np.where(std > 1e-8, std, 1.0)
        else:
            mean, std = np.zeros(0), np.zeros(0)
        return cls(y_scale=scale, u_mean=mean, u_std=std)

    def normalize_y(self, y: np.ndarray) -> np.ndarray:
        """Readings in reading units to normalised units (float32); 0 stays 0, NaN stays NaN."""
        return (np.asarray(y, dtype=np.float32) / self.y_scale).astype(np.float32, copy=False)

    def denormalize_y(self, y: np.ndarray) -> np.ndarray:
        """Normalised readings (or spreads) back to reading units."""
        return (np.asarray(y, dtype=np.float32) * self.y_scale).astype(np.float32, copy=False)

    def normalize_u(self, u: np.ndarray) -> np.ndarray:
        """Control inputs to standardised units (float32)."""
        u = np.asarray(u, dtype=np.float32)
        if self.n_inputs == 0:
            return u
        return ((u - self.u_mean) / self.u_std).astype(np.float32, copy=False)

    def with_inputs(self, u: ArrayList) -> Normalizer:
        """A copy whose control-input statistics are fitted on ``u`` (reading scales kept)."""
        fitted = Normalizer.fit(np.ones((1, 1)), u)
        return Normalizer(self.y_scale, fitted.u_mean, fitted.u_std)

    def to_state(self) -> dict[str, torch.Tensor]:
        """Plain tensors for an artifact."""
        return {name: torch.from_numpy(np.array(getattr(self, name))) for name in ("y_scale", "u_mean", "u_std")}

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor]) -> Normalizer:
        """Rebuild from :meth:`to_state`."""
        return cls(**{name: np.asarray(state[name].numpy()) for name in ("y_scale", "u_mean", "u_std")})

    def same_as(self, other: Normalizer) -> bool:
        """True if both normalise identically."""
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("y_scale", "u_mean", "u_std"))
