"""An output predictor in the style of PX4's EKF2 (issue 11): the knee propagated by a forward model driven
by the known excitations, corrected by the nets' delayed-angle output through the nominal sensor delay.

The shipped estimators turn the TDFNN's delayed-angle output ``q_d_hat`` into the angle with a fixed causal
inverse ``F = H^-1 L`` (:mod:`estimators.delay`): its low-pass ``L`` trades the lag it leaves against the
noise it amplifies (30x at 5 Hz), whatever the leg is doing. This module weighs the other way a flight
controller solves the same problem (its sensors are delayed too): propagate the state with the inputs it
knows, and let the delayed measurements correct it.

- :class:`ExcitationModel`: a one-step forward model of each joint, ``q_k = f(q_{k-1..k-na}, u_{k..k-nu+1})``,
  linear in fixed features of the recent angles and excitations (:func:`model_features`), fitted by ridge
  regression on recordings of the leg (angles and excitations only: the training babbling and closed-loop
  episodes; never validation or test data).
- :class:`OutputPredictor`: an extended Kalman filter per joint on the state (the last angles, the delay
  filter's past outputs, and a bias ``b`` added to each step's prediction, a random walk that absorbs what
  the model does not know: a hold, a load). The measurement is the nets' delayed angle, ``H`` of the angle
  exactly as the nets were trained to output it (:meth:`estimators.delay.DelayInverse.delay`).
- :class:`PredictedEstimator`: a :class:`estimators.framework.GracefulDegradationEstimator` with this
  predictor in place of its delay inverse (the detector, the nets and the hand-over unchanged).

Only numpy (the networks stay the wrapped estimator's). Results: section ``output-predictor`` of
``benchmarks/RESULTS.md`` (``python benchmarks/bench_output_predictor.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators.delay import delay_model


def model_features(q_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
    """Features of one step's prediction: (n, na) past angles (newest first) and (n, nu, M) excitations
    (newest first, ``u_k`` first) -> (n, F).

    A constant, the past angles, the last angle's square and cube; per excitation and lag the excitation
    and its products with the last angle and its square (a muscle's moment arm and force-length relation
    depend on the posture); for the newest excitation also its square and its product with the last
    step's angle change (the force-velocity relation).
    """
    q1 = q_hist[:, 0]
    cols = [np.ones_like(q1), *(q_hist[:, i] for i in range(q_hist.shape[1])), q1**2, q1**3]
    for j in range(u_hist.shape[1]):
        for m in range(u_hist.shape[2]):
            x = u_hist[:, j, m]
            cols += [x, x * q1, x * q1**2]
            if j == 0:
                cols += [x * (q_hist[:, 0] - q_hist[:, 1]), x * x]
    return np.stack(cols, 1)


_ARRAYS = ("mean", "scale", "coef", "residual")  # ExcitationModel's arrays, as an artifact stores them


@dataclass(frozen=True)
class ExcitationModel:
    """A fitted one-step forward model of ``J`` joints from ``M`` excitations (see :func:`model_features`).

    Attributes:
        na: Past angles per prediction (>= 2).
        nu: Excitation lags per prediction (``u_k`` to ``u_{k-nu+1}``, >= 1).
        n_muscles: M.
        mean, scale: (J, F) feature standardisation of each joint's regression.
        coef: (J, F) ridge coefficients on the standardised features.
        residual: (J,) RMS one-step residual on the fitting data [rad].
    """

    na: int
    nu: int
    n_muscles: int
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    residual: np.ndarray

    @staticmethod
    def fit(
        recordings: Sequence[tuple[np.ndarray, np.ndarray]], *, na: int = 3, nu: int = 3, ridge: float = 1e-4
    ) -> ExcitationModel:
        """Fit on ``(angles (T, J), u (T, M))`` pairs, ``u[k]`` the excitation applied over the step that
        ends at ``angles[k]`` (how the env and the recordings store them).

        Raises:
            ValueError: On no recordings, mismatched shapes, non-finite values or too short recordings.
        """
        if na < 2 or nu < 1:
            raise ValueError(f"na must be >= 2 and nu >= 1, got na={na}, nu={nu}")
        if not recordings:
            raise ValueError("no recordings to fit the excitation model on")
        xs: list[list[np.ndarray]] = []
        ys: list[list[np.ndarray]] = []
        n_joints = n_muscles = None
        for i, (q, u) in enumerate(recordings):
            q, u = np.asarray(q, float), np.asarray(u, float)
            q = q[:, None] if q.ndim == 1 else q
            if q.ndim != 2 or u.ndim != 2 or len(q) != len(u):
                raise ValueError(f"recording {i}: angles {q.shape} and excitations {u.shape} must be (T, J), (T, M)")
            if (n_joints, n_muscles) != (None, None) and (q.shape[1], u.shape[1]) != (n_joints, n_muscles):
                raise ValueError(f"recording {i} has {q.shape[1]} joints and {u.shape[1]} excitations, "
                                 f"the first {n_joints} and {n_muscles}")  # fmt: skip
            if not (np.isfinite(q).all() and np.isfinite(u).all()):
                raise ValueError(f"recording {i} holds non-finite angles or excitations")
            n_joints, n_muscles = q.shape[1], u.shape[1]
            k = np.arange(max(na, nu), len(q))
            if not len(k):
                raise ValueError(f"recording {i} has {len(q)} steps; a fit needs more than {max(na, nu)}")
            uh = np.stack([u[k - j] for j in range(nu)], 1)
            for jt in range(n_joints):
                if len(xs) <= jt:
                    xs.append([])
                    ys.append([])
                qh = np.stack([q[k - 1 - i, jt] for i in range(na)], 1)
                xs[jt].append(model_features(qh, uh))
                ys[jt].append(q[k, jt])
        means, scales, coefs, res = [], [], [], []
        for x_parts, y_parts in zip(xs, ys, strict=True):
            x, y = np.concatenate(x_parts), np.concatenate(y_parts)
            mean, scale = x.mean(0), x.std(0) + 1e-12
            mean[0], scale[0] = 0.0, 1.0  # the constant stays a constant
            z = (x - mean) / scale
            coef = np.linalg.solve(z.T @ z + ridge * len(z) * np.eye(z.shape[1]), z.T @ y)
            means.append(mean)
            scales.append(scale)
            coefs.append(coef)
            res.append(float(np.sqrt(np.mean((z @ coef - y) ** 2))))
        return ExcitationModel(
            na, nu, int(n_muscles), np.array(means), np.array(scales), np.array(coefs), np.array(res)
        )

    @property
    def n_joints(self) -> int:
        return len(self.coef)

    def to_state(self) -> dict[str, Any]:
        """Plain numbers and tensors for an artifact (:func:`estimators.artifact.save_artifact`)."""
        import torch

        arrays = {k: torch.from_numpy(np.asarray(getattr(self, k), np.float64).copy()) for k in _ARRAYS}
        return {"na": self.na, "nu": self.nu, "n_muscles": self.n_muscles, **arrays}

    @staticmethod
    def from_state(state: dict[str, Any]) -> ExcitationModel:
        """The model :meth:`to_state` wrote.

        Raises:
            ValueError: On missing entries or arrays whose shapes do not fit together.
        """
        na, nu, m = int(state["na"]), int(state["nu"]), int(state["n_muscles"])
        arrays = {k: np.asarray(state[k], np.float64) for k in _ARRAYS}
        features = model_features(np.zeros((1, max(na, 2))), np.zeros((1, max(nu, 1), max(m, 1)))).shape[1]
        joints = len(arrays["coef"])
        for k in ("mean", "scale", "coef"):
            if arrays[k].shape != (joints, features):
                raise ValueError(f"excitation model {k} has shape {arrays[k].shape}, expected ({joints}, {features})")
        if arrays["residual"].shape != (joints,) or na < 2 or nu < 1 or m < 1 or not joints:
            raise ValueError(f"excitation model sizes do not fit: na {na}, nu {nu}, {m} excitations, {joints} joints")
        if not all(np.isfinite(a).all() for a in arrays.values()):
            raise ValueError("excitation model holds non-finite numbers")
        return ExcitationModel(na, nu, m, **arrays)

    def predict(self, joint: int, q_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """One-step predictions of ``joint`` from (n, na) past angles and (n, nu, M) excitations."""
        z = (model_features(q_hist, u_hist) - self.mean[joint]) / self.scale[joint]
        return z @ self.coef[joint]


@dataclass(frozen=True)
class PredictorParams:
    """The Kalman filter's noise model, in degrees (the filter runs in radians), and what it measures.

    Attributes:
        process_deg: Standard deviation of the model's one-step prediction error.
        measurement_deg: Standard deviation of the measurement's error (taken as white).
        bias_deg: Step of the bias random walk per sample (how fast the filter accepts that the world holds
            or pushes the leg away from what the model predicts).
        measurement: ``delayed``: the nets' delayed angle, through the nominal sensor delay H; ``inverse``: the
            wrapped estimator's own output, through its delay inverse's low-pass (``F(H(q)) = L(q)``,
            :meth:`estimators.delay.DelayInverse.lowpass`).
    """

    process_deg: float = 3.0
    measurement_deg: float = 1.0
    bias_deg: float = 0.3
    measurement: str = "delayed"

    def __post_init__(self) -> None:
        for name in ("process_deg", "measurement_deg", "bias_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"unknown measurement {self.measurement!r}; valid: {', '.join(MEASUREMENTS)}")


MEASUREMENTS = ("delayed", "inverse")


class OutputPredictor:
    """The extended Kalman filter of one joint (see the module docstring), one sample at a time.

    State: the last ``P`` angles ``q_k .. q_{k-P+1}`` (``P`` = max(na, order + 1)), the delay filter's last
    ``order`` outputs ``d_{k-1} .. d_{k-order}``, and the bias. The measurement ``d_k = sum_i b_i q_{k-i} -
    sum_i a_i d_{k-i}`` is linear in the state; the model's prediction is linearised numerically.
    """

    def __init__(
        self, model: ExcitationModel, joint: int, b: np.ndarray, a: np.ndarray, params: PredictorParams
    ) -> None:
        self.model, self.joint, self.params = model, joint, params
        self.b, self.a = np.asarray(b, float), np.asarray(a, float)
        self.order = len(self.a) - 1
        self.p = max(model.na, self.order + 1)
        self.n = self.p + self.order + 1
        self.dc = float(self.b.sum() / self.a.sum())
        self.h = np.zeros(self.n)
        self.h[: self.order + 1] = self.b
        self.h[self.p : self.p + self.order] = -self.a[1:]
        # The transition's constant part: the angles and delay outputs shift, the new delay output is h @ x, the
        # bias stays; only the first row's derivatives in the past angles change from step to step.
        p, o = self.p, self.order
        self._f = np.zeros((self.n, self.n))
        self._f[0, -1] = 1.0
        self._f[np.arange(1, p), np.arange(p - 1)] = 1.0
        self._f[p] = self.h
        self._f[np.arange(p + 1, p + o), np.arange(p, p + o - 1)] = 1.0
        self._f[-1, -1] = 1.0
        self.q_noise = np.zeros((self.n, self.n))
        self.q_noise[0, 0] = np.radians(params.process_deg) ** 2
        self.q_noise[-1, -1] = np.radians(params.bias_deg) ** 2
        self.r = np.radians(params.measurement_deg) ** 2
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.cov: np.ndarray | None = None

    def step(self, u_hist: np.ndarray, z: float) -> float:
        """One sample: ``u_hist`` (nu, M) excitations newest first, ``z`` the nets' delayed angle [rad].
        Returns the angle estimate. A first sample starts the filter at rest at ``z``."""
        p, o = self.p, self.order
        if self.x is None:
            q0 = z / self.dc
            self.x = np.concatenate([np.full(p, q0), np.full(o, z), [0.0]])
            self.cov = np.eye(self.n) * np.radians(5.0) ** 2
            self.cov[-1, -1] = np.radians(0.5) ** 2
            return float(q0)
        x, na = self.x, self.model.na
        qh, uh = x[:na][None], u_hist[None]
        # The prediction and, in the same call, its forward differences in each past angle (the model is smooth
        # in the angles): one feature matrix of na + 1 rows costs what one row does.
        rows = np.repeat(qh, na + 1, axis=0)
        rows[np.arange(1, na + 1), np.arange(na)] += 1e-4
        preds = self.model.predict(self.joint, rows, np.repeat(uh, na + 1, axis=0))
        pred = float(preds[0])
        jac = (preds[1:] - preds[0]) / 1e-4
        f = self._f.copy()
        f[0, :na] = jac
        xn = np.empty(self.n)
        xn[0] = pred + x[-1]
        xn[1:p] = x[: p - 1]
        xn[p] = self.h @ x  # this step's delay output becomes the newest past one
        xn[p + 1 : p + o] = x[p : p + o - 1]
        xn[-1] = x[-1]
        cov = f @ self.cov @ f.T + self.q_noise
        hc = self.h @ cov
        gain = hc / (hc @ self.h + self.r)
        self.x = xn + gain * (z - self.h @ xn)
        self.cov = cov - np.outer(gain, hc)
        return float(self.x[0])


class PredictedEstimator:
    """A graceful-degradation estimator whose nets' delayed-angle output is turned into the angle by
    :class:`OutputPredictor` instead of the delay inverse, or (``measurement="inverse"``) whose own estimate the
    predictor fuses with the model (every other part, the detector included, is the wrapped estimator's). Batch
    :meth:`estimate` and streaming :meth:`step` agree to the nets' float32 rounding.

    Raises:
        ValueError: If ``estimator`` has no delay inverse (its nets would not output the delayed angle) or the
            model's joints and excitations differ from the estimator's.
    """

    batch = None  # no batch of streams: an env steps its own copy (testbed.envs.CopiedStreams)

    def __init__(self, estimator: Any, model: ExcitationModel, params: PredictorParams | None = None) -> None:
        if not estimator.config.delay_inverse:
            raise ValueError("the output predictor needs an estimator trained on the delayed angle (delay_inverse)")
        if model.n_joints != len(estimator.joint_names) or model.n_muscles != estimator.n_inputs:
            raise ValueError(
                f"the excitation model has {model.n_joints} joints and {model.n_muscles} excitations, the "
                f"estimator {len(estimator.joint_names)} and {estimator.n_inputs}"
            )
        self.base = estimator
        self.model = model
        self.params = params or PredictorParams()
        self._measured()
        self.reset()

    def _measured(self) -> None:
        """The estimator whose output the filter measures (``delayed``), and the filter's measurement model."""
        if self.params.measurement == "delayed":
            self.delayed = self.base.delayed_output()
            filt = delay_model(self.base.config).delay()
        else:  # the estimator's own output (a copy with its own streaming state)
            self.delayed = self.base.with_options()
            filt = delay_model(self.base.config).lowpass()
        self._filt = (filt.b, filt.a)

    def __getattr__(self, name: str) -> Any:  # layout, joint_names, config, ...: the wrapped estimator's
        if name.startswith("__") or "base" not in self.__dict__:
            raise AttributeError(name)
        return getattr(self.__dict__["base"], name)

    def _filters(self) -> list[OutputPredictor]:
        return [OutputPredictor(self.model, j, *self._filt, self.params) for j in range(self.model.n_joints)]

    def _around(self, estimator: Any) -> PredictedEstimator:
        """This predictor around another estimator (what a method that builds a new estimator returns)."""
        return PredictedEstimator(estimator, self.model, self.params)

    def with_options(self, **changes: Any) -> PredictedEstimator:
        return self._around(self.base.with_options(**changes))

    def with_short_tdfnn(self, short_tdfnn: Any) -> PredictedEstimator:
        return self._around(self.base.with_short_tdfnn(short_tdfnn))

    def with_calibration(self, calibration: Any) -> PredictedEstimator:
        return self._around(self.base.with_calibration(calibration))

    def calibrated(self, readings: Any, held_out: Any = None) -> PredictedEstimator:
        return self._around(self.base.calibrated(readings, held_out))

    def refresh(self) -> None:
        """Re-read the networks' weights (after changing them) and reset the streaming state."""
        self.base.refresh()
        self._measured()
        self.reset()

    def healthy_prediction(self, u: Any, *, streamed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        return self.delayed.healthy_prediction(u, streamed=streamed)

    def estimate(self, u: Any, y: Any, *, healthy: tuple[np.ndarray, np.ndarray] | None = None) -> Any:
        """A whole recording from a fresh state (as :meth:`GracefulDegradationEstimator.estimate`)."""
        out = self.delayed.estimate(u, y, healthy=healthy)
        u = np.asarray(u, float)
        # (T, nu, M) excitations newest first at each step, the first one repeated before the start (as the stream)
        steps = np.arange(len(u))
        u_hist = np.stack([u[np.maximum(steps - j, 0)] for j in range(self.model.nu)], 1)
        filters = self._filters()
        angles = np.empty(out.angles.shape)
        for k in range(len(u)):
            angles[k] = [f.step(u_hist[k], float(z)) for f, z in zip(filters, out.angles[k], strict=True)]
        return dataclasses.replace(out, angles=self.base._clip(angles.astype(out.angles.dtype)))

    def reset(self) -> None:
        self.delayed.reset()
        self._stream = self._filters()
        self._u: np.ndarray | None = None

    def step(self, u_t: Any, y_t: Any) -> Any:
        """One step, continuing from the previous call (as :meth:`GracefulDegradationEstimator.step`)."""
        out = self.delayed.step(u_t, y_t)
        u_t = np.asarray(u_t, float)
        self._u = (
            np.repeat(u_t[None], self.model.nu, 0) if self._u is None else np.concatenate([u_t[None], self._u[:-1]])
        )
        angles = np.array([f.step(self._u, float(z)) for f, z in zip(self._stream, out.angles, strict=True)])
        return dataclasses.replace(out, angles=self.base._clip(angles.astype(out.angles.dtype)))
