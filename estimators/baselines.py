"""Baselines to compare an estimator with (numpy only).

:class:`RidgeEstimator` is a linear ridge regression from the last ``window`` rows of readings (and,
optionally, of control inputs) to the joint angles: the reference of issue 11. It has the estimator's
protocol (``layout``, ``reset()``, ``step(u, y)``, ``estimate(u, y)``, results with ``angles`` and
``zeroed``), so it drops into the tracking env and the open-loop evaluation wherever the
graceful-degradation estimator does. It has no fault detection: it is a reference for healthy
dynamics, and what a linear map over the same window can already do (a 20-step window of 40 readings
holds the sensors' second-order delay, which a linear filter can partly invert).

Invalid readings (NaN, inf, negative) never reach the regression: each is replaced by that sensor's
training mean (its standardised feature 0) and reported in ``zeroed``, so the estimate stays finite.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators.config import DETECTION_FIELDS
from estimators.layout import SensorLayout


@dataclass(frozen=True)
class BaselineEstimate:
    """What a baseline made of one step ((J,), (S,)) or of a recording ((T, J), (T, S)).

    Attributes:
        angles: Estimated joint angles, in the training angles' units.
        zeroed: True where a reading was invalid and replaced by the sensor's training mean.
    """

    angles: np.ndarray
    zeroed: np.ndarray


def _as_list(arrays: Any, name: str) -> list[np.ndarray]:
    if arrays is None:
        return []
    if isinstance(arrays, np.ndarray):
        arrays = [arrays]
    out = []
    for i, a in enumerate(arrays):
        a = np.asarray(a, dtype=np.float64)
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2:
            raise ValueError(f"{name}[{i}] must be 2-D (T x columns), got shape {a.shape}")
        out.append(a)
    return out


def _windows(x: np.ndarray, window: int) -> np.ndarray:
    """(T, C) rows to (T, window * C) flattened windows, oldest first, padded with the first row."""
    idx = np.clip(np.arange(len(x))[:, None] - (window - 1) + np.arange(window)[None, :], 0, None)
    return x[idx].reshape(len(x), -1)


class RidgeEstimator:
    """Ridge regression over a window of readings (and optionally control inputs) to joint angles.

    Build one with :meth:`fit`. Features: the last ``window`` rows of the S readings (and, with
    ``use_inputs``, of the M inputs), flattened oldest first, each standardised by its training mean
    and spread; the angles are ``features @ weights + bias``. Before step ``window - 1`` the window is
    padded with the first row, as the graceful-degradation estimator does.

    Args:
        layout: The sensor layout (anything :meth:`SensorLayout.coerce` accepts).
        weights: (F, J) regression weights on the standardised features.
        bias: (J,) intercept.
        feature_mean: (F,) training means of the features.
        feature_std: (F,) training spreads of the features.
        window: Steps per window.
        n_inputs: Number of control inputs M (checked on every call even when unused), or None if
            unknown (fitted without inputs: any width is accepted).
        use_inputs: Whether the inputs are features.
        joint_names: Names of the estimated joints.
        angle_limits: Optional (J, 2) ranges the estimates are clipped into.
    """

    def __init__(
        self,
        layout: object,
        weights: np.ndarray,
        bias: np.ndarray,
        feature_mean: np.ndarray,
        feature_std: np.ndarray,
        *,
        window: int,
        n_inputs: int | None,
        use_inputs: bool = False,
        joint_names: Sequence[str] | None = None,
        angle_limits: Any = None,
    ) -> None:
        self._layout = SensorLayout.coerce(layout)
        self.window, self.use_inputs = int(window), bool(use_inputs)
        self.n_inputs = None if n_inputs is None else int(n_inputs)
        if self.use_inputs and self.n_inputs is None:
            raise ValueError("use_inputs needs the number of control inputs")
        self.weights = np.asarray(weights, dtype=np.float64)
        self.bias = np.asarray(bias, dtype=np.float64).reshape(-1)
        self.feature_mean = np.asarray(feature_mean, dtype=np.float64).reshape(-1)
        self.feature_std = np.asarray(feature_std, dtype=np.float64).reshape(-1)
        s = self._layout.n_sensors
        per_step = s + (self.n_inputs if self.use_inputs else 0)
        f = self.window * per_step
        if (
            self.weights.shape != (f, len(self.bias))
            or self.feature_mean.shape != (f,)
            or self.feature_std.shape != (f,)
        ):
            raise ValueError(
                f"a window of {self.window} steps x {per_step} columns needs weights ({f}, J), means and spreads "
                f"({f},); got {self.weights.shape}, {self.feature_mean.shape}, {self.feature_std.shape}"
            )
        j = len(self.bias)
        self.joint_names = tuple(joint_names) if joint_names is not None else tuple(f"joint{i}" for i in range(j))
        if len(self.joint_names) != j:
            raise ValueError(f"{len(self.joint_names)} joint names for {j} outputs")
        self.angle_limits = None if angle_limits is None else np.asarray(angle_limits, dtype=np.float64).reshape(-1, 2)
        # The fill of an invalid reading: its training mean (the latest lag's column of each sensor).
        self._fill = self.feature_mean[(self.window - 1) * per_step : (self.window - 1) * per_step + s]
        self._ring = np.zeros((2 * self.window, per_step))
        self.reset()

    @property
    def layout(self) -> SensorLayout:
        """The sensor layout the baseline was fitted for."""
        return self._layout

    @classmethod
    def fit(
        cls,
        y: Any,
        angles: Any,
        layout: object,
        *,
        u: Any = None,
        window: int = 20,
        ridge: float = 1e-4,
        use_inputs: bool = False,
        joint_names: Sequence[str] | None = None,
        angle_limits: Any = None,
    ) -> RidgeEstimator:
        """Fit the regression on training recordings (windows never straddle two recordings).

        Solves ``(Z^T Z + ridge * N * I) w = Z^T (q - mean q)`` in closed form, with Z the standardised
        features of the N training windows (the intercept is the angles' mean, unpenalised).

        Args:
            y: (T, S) readings, or a list (one per recording). Invalid readings are filled as at run time.
            angles: (T, J) joint angles, or a list.
            layout: The sensor layout.
            u: (T, M) control inputs, or a list; needed with ``use_inputs``, else only their width is used.
            window: Steps per window (>= 1).
            ridge: Ridge strength per training row (>= 0).
            use_inputs: Use the inputs' windows as features too.
            joint_names: Names of the joints.
            angle_limits: Optional (J, 2) joint ranges.

        Raises:
            ValueError: On inconsistent shapes, a bad window or ridge, or no full window of data.
        """
        layout = SensorLayout.coerce(layout)
        ys, qs, us = _as_list(y, "y"), _as_list(angles, "angles"), _as_list(u, "u")
        if not ys or len(ys) != len(qs) or (us and len(us) != len(ys)):
            raise ValueError(f"give as many angle (and input) recordings as reading recordings ({len(ys)})")
        if use_inputs and not us:
            raise ValueError("use_inputs needs the control inputs u")
        if int(window) < 1 or not ridge >= 0:
            raise ValueError(f"window must be >= 1 and ridge >= 0, got {window}, {ridge}")
        window = int(window)
        n_inputs = us[0].shape[1] if us else None
        for i, (a, q) in enumerate(zip(ys, qs, strict=True)):
            if a.shape[1] != layout.n_sensors or len(q) != len(a) or (us and us[i].shape != (len(a), us[0].shape[1])):
                raise ValueError(
                    f"recording {i}: readings {a.shape}, angles {q.shape}"
                    + (f", inputs {us[i].shape}" if us else "")
                    + f"; expected (T, {layout.n_sensors}) readings and as many rows of each"
                )
            if not np.isfinite(q).all():
                raise ValueError(f"recording {i}: training angles contain non-finite values")
        valid = [np.isfinite(a) & (a >= 0) for a in ys]
        counts = sum(v.sum(axis=0) for v in valid)
        if np.any(counts == 0):
            raise ValueError(f"sensor column(s) {np.flatnonzero(counts == 0).tolist()} have no valid training reading")
        fill = sum(np.where(v, a, 0.0).sum(axis=0) for a, v in zip(ys, valid, strict=True)) / counts
        rows = [np.where(v, a, fill) for a, v in zip(ys, valid, strict=True)]
        if use_inputs:
            rows = [np.concatenate([r, b], axis=1) for r, b in zip(rows, us, strict=True)]
        feats = [_windows(r, window)[window - 1 :] for r in rows if len(r) >= window]
        if not feats:
            raise ValueError(f"no training recording is as long as one window ({window} steps)")
        target = np.concatenate([q[window - 1 :] for q, r in zip(qs, rows, strict=True) if len(r) >= window])
        X = np.concatenate(feats)
        mean, std = X.mean(axis=0), X.std(axis=0)
        std = np.where(std > 1e-12, std, 1.0)
        Z = (X - mean) / std
        n = len(Z)
        bias = target.mean(axis=0)
        gram = Z.T @ Z + ridge * n * np.eye(Z.shape[1])
        weights = np.linalg.solve(gram, Z.T @ (target - bias)) if ridge > 0 else np.linalg.lstsq(Z, target - bias)[0]
        return cls(
            layout,
            weights,
            bias,
            mean,
            std,
            window=window,
            n_inputs=n_inputs,
            use_inputs=use_inputs,
            joint_names=joint_names,
            angle_limits=angle_limits,
        )

    # ------------------------------------------------------------------------------------- helpers
    def with_options(self, **changes: Any) -> RidgeEstimator:
        """The same baseline: it has no detector, so detection options (``fault_detection=False`` for
        the "without fault detection" rows) change nothing. Other fields are refused."""
        bad = sorted(set(changes) - set(DETECTION_FIELDS))
        if bad:
            raise ValueError(f"only detection options {DETECTION_FIELDS} can change, not {bad}")
        return self

    def _rows(self, u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(invalid="ignore"):
            invalid = ~(np.isfinite(y) & (y >= 0))
        rows = np.where(invalid, self._fill, y)
        if self.use_inputs:
            rows = np.concatenate([rows, u], axis=1)
        return rows, invalid

    def _angles(self, feats: np.ndarray) -> np.ndarray:
        out = ((feats - self.feature_mean) / self.feature_std) @ self.weights + self.bias
        if self.angle_limits is not None:
            out = np.clip(out, self.angle_limits[:, 0], self.angle_limits[:, 1])
        return out

    def _check(self, u: Any, y: Any, single: bool) -> tuple[np.ndarray, np.ndarray]:
        s = self._layout.n_sensors
        u, y = np.asarray(u, dtype=np.float64), np.asarray(y, dtype=np.float64)
        m = self.n_inputs if self.n_inputs is not None else (u.shape[-1] if u.ndim else 0)
        if single:
            if u.shape != (m,) or y.shape != (s,):
                raise ValueError(f"u_t and y_t must have shapes ({m},) and ({s},), got {u.shape} and {y.shape}")
            u, y = u[None], y[None]
        elif u.ndim != 2 or y.ndim != 2 or u.shape[1] != m or y.shape[1] != s or len(u) != len(y) or not len(u):
            raise ValueError(f"u and y must have shapes (T, {m}) and (T, {s}) with T >= 1, got {u.shape} and {y.shape}")
        if not np.isfinite(u).all():
            raise ValueError("control inputs u must be finite (only readings may be faulty)")
        return u, y

    # ------------------------------------------------------------------------------- the protocol
    def estimate(self, u: Any, y: Any) -> BaselineEstimate:
        """Estimate a whole recording from a fresh state: angles (T, J), zeroed (T, S)."""
        u, y = self._check(u, y, single=False)
        rows, invalid = self._rows(u, y)
        return BaselineEstimate(self._angles(_windows(rows, self.window)), invalid)

    def reset(self) -> None:
        """Forget the window."""
        self._t = 0

    def step(self, u_t: Any, y_t: Any) -> BaselineEstimate:
        """One step, continuing from the previous call: angles (J,), zeroed (S,). Same numbers as
        :meth:`estimate` on the whole recording."""
        u, y = self._check(u_t, y_t, single=True)
        rows, invalid = self._rows(u, y)
        w, i = self.window, self._t % self.window
        if self._t == 0:
            self._ring[:] = rows[0]
        else:
            self._ring[i] = rows[0]
            self._ring[i + w] = rows[0]
        self._t += 1
        return BaselineEstimate(self._angles(self._ring[i + 1 : i + 1 + w].reshape(1, -1))[0], invalid[0])
