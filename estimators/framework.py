"""The graceful-degradation estimator: stochastic LSTM -> anomaly test -> zeroing -> TDFNN (paper §2.1).

:meth:`GracefulDegradationEstimator.estimate` runs a whole recording at once;
:meth:`GracefulDegradationEstimator.step` runs one sample at a time for a controller, keeping the LSTM
state, the TDFNN's window and the meta-voting run across calls until :meth:`reset`. Both give the same
numbers: the TDFNN runs through the same folded weights in both, and the batch LSTM (``nn.LSTM`` over
the sequence) and the step LSTM (the same cell, one step) differ only by float rounding.

The estimator snapshots the networks' weights for fast inference when it is built; call
:meth:`GracefulDegradationEstimator.refresh` after changing them (for example after more training).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from estimators.calibration import PeerCalibration
from estimators.config import DETECTION_FIELDS, EstimatorConfig
from estimators.detection import DetectorState, Processed, process_readings
from estimators.layout import SensorLayout
from estimators.lstm import FrozenLSTM, StochasticLSTM
from estimators.normalization import Normalizer, as_list
from estimators.tdfnn import TDFNN, FrozenTDFNN, window_index

_CHUNK = 4096  # rows per TDFNN head call in batch mode (bounds memory on long recordings)


@dataclass(frozen=True)
class Estimate:
    """What the estimator made of one step (1-D arrays) or of a whole recording (leading T axis).

    Attributes:
        angles: (T, J) or (J,) estimated joint angles, in the units of the training angles.
        zeroed: (T, S) or (S,) bool, True where a reading was removed before the TDFNN.
        anomaly: (T, S) or (S,) anomaly coefficient A = |y - mu| / (n_sigma * sigma); inf for
            non-finite readings.
        mu: (T, S) or (S,) the LSTM's healthy reading estimate, in reading units (kOhm).
        sigma: (T, S) or (S,) its standard deviation, in reading units.
        flagged: (T, S) or (S,) bool, the detector's verdict (A > 1 or an invalid reading) whether or
            not it was acted on (fault detection off, or cancelled by meta-voting).
        flagged_fraction: (T,) or float, the fraction of sensors flagged (what meta-voting counts).
        zeroed_fraction: (T,) or float, the fraction of sensors removed.
        vote_cancelled: (T,) or bool, True where meta-voting cancelled the zeroing.
    """

    angles: np.ndarray
    zeroed: np.ndarray
    anomaly: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    flagged: np.ndarray
    flagged_fraction: np.ndarray | float
    zeroed_fraction: np.ndarray | float
    vote_cancelled: np.ndarray | bool


def _check_trained_normalization(lstm: StochasticLSTM, tdfnn: TDFNN, normalizer: Normalizer) -> None:
    """Refuse a normaliser other than the one a network was trained with (where that is recorded)."""

    def differs(recorded: torch.Tensor, used: np.ndarray) -> bool:
        rec = recorded.detach().numpy()
        if rec.size == 0 or not rec.any():
            return False  # not recorded (a network built by hand)
        return used.shape != rec.shape or not np.allclose(rec, used, rtol=1e-6, atol=0.0)

    n_u = normalizer.n_inputs
    checks = [
        ("LSTM", "reading scales", lstm.trained_y_scale, normalizer.y_scale),
        ("TDFNN", "reading scales", tdfnn.trained_y_scale, normalizer.y_scale),
        ("LSTM", "input means", lstm.trained_u_mean, normalizer.u_mean if n_u else np.zeros(lstm.n_inputs)),
        ("LSTM", "input spreads", lstm.trained_u_std, normalizer.u_std if n_u else np.ones(lstm.n_inputs)),
    ]
    for net, what, recorded, used in checks:
        if differs(recorded, used):
            raise ValueError(
                f"the {net} was trained with other {what} than this normalizer's; build the estimator "
                "with the normalizer both nets were trained with (pass train_lstm's to train_tdfnn)"
            )


def _negative_to_nan(y: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.where(y < 0, np.nan, y)


class GracefulDegradationEstimator:
    """Joint angles from control inputs and redundant, possibly faulty, soft-sensor readings.

    Args:
        lstm: Trained stochastic LSTM (fault detection).
        tdfnn: Trained TDFNN (proprioception).
        normalizer: The normalisation both networks were trained with.
        layout: Sensor layout (anything :meth:`SensorLayout.coerce` accepts).
        config: Configuration; its detection fields (``n_sigma``, ``fault_detection``,
            ``meta_voting``, ``vote_fraction``, ``vote_window``, ``replace``) decide the processing.
        joint_names: Names of the estimated joints (default ``joint0``, ``joint1``, ...).
        metadata: JSON-able notes carried into artifacts (data seeds, for example).
        angle_limits: Optional (J, 2) joint ranges; estimates are clipped into them (a joint never
            passes its stops, and a wild input never yields an impossible angle).
        calibration: The sensors' healthy statistics (:class:`PeerCalibration`, fitted on the training
            readings) the peer test needs; without it the peer test is off whatever the configuration
            says (an artifact from before issue 13 behaves as it did).

    Raises:
        ValueError: If the networks, normalizer and layout disagree on sizes.
    """

    def __init__(
        self,
        lstm: StochasticLSTM,
        tdfnn: TDFNN,
        normalizer: Normalizer,
        layout: object,
        config: EstimatorConfig,
        *,
        joint_names: Sequence[str] | None = None,
        metadata: dict[str, Any] | None = None,
        angle_limits: Any = None,
        calibration: PeerCalibration | None = None,
    ) -> None:
        self._layout = SensorLayout.coerce(layout)
        self._groups = self._layout.slices()
        s = self._layout.n_sensors
        if lstm.n_sensors != s or tdfnn.layout != self._layout or normalizer.n_sensors != s:
            raise ValueError(
                f"sizes disagree: layout has {s} sensors ({self._layout}), LSTM {lstm.n_sensors}, "
                f"TDFNN layout ({tdfnn.layout}), normalizer {normalizer.n_sensors}"
            )
        if normalizer.n_inputs not in (0, lstm.n_inputs):
            raise ValueError(f"normalizer has {normalizer.n_inputs} inputs, the LSTM {lstm.n_inputs}")
        _check_trained_normalization(lstm, tdfnn, normalizer)
        if calibration is not None and calibration.n_sensors != s:
            raise ValueError(f"peer calibration has {calibration.n_sensors} sensors, the layout {s}")
        self.calibration = calibration
        names = tuple(joint_names) if joint_names is not None else tuple(f"joint{i}" for i in range(tdfnn.n_outputs))
        if len(names) != tdfnn.n_outputs:
            raise ValueError(f"{len(names)} joint names for a TDFNN with {tdfnn.n_outputs} outputs")
        self.lstm = lstm.eval()
        self.tdfnn = tdfnn.eval()
        self.normalizer = normalizer
        self.config = config
        self.metadata: dict[str, Any] = dict(metadata or {})
        self.versions: dict[str, str] = {}  # library versions that wrote the artifact (set on loading)
        self._joint_names = names
        self.angle_limits = None if angle_limits is None else np.asarray(angle_limits, dtype=np.float32).reshape(-1, 2)
        if self.angle_limits is not None and len(self.angle_limits) != tdfnn.n_outputs:
            raise ValueError(f"angle_limits must have one (low, high) row per joint ({tdfnn.n_outputs})")
        self._n_inputs = lstm.n_inputs
        self._mu_scale = normalizer.y_scale
        # Streaming state; a buffer of 2W feature rows written twice, so rows [i + 1, i + 1 + W) are
        # always the current window in time order without copying.
        w, f = tdfnn.window, tdfnn.features_per_step
        self._ring = torch.zeros(2 * w, f)
        self.refresh()

    # ----------------------------------------------------------------------------------- properties
    @property
    def layout(self) -> SensorLayout:
        """The sensor layout the estimator was trained for."""
        return self._layout

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the estimated joints, the columns of ``Estimate.angles``."""
        return self._joint_names

    @property
    def n_inputs(self) -> int:
        """Number of control inputs M."""
        return self._n_inputs

    def with_options(self, **changes: Any) -> GracefulDegradationEstimator:
        """A new estimator sharing the trained networks, with some detection options changed.

        Only the fields in ``DETECTION_FIELDS`` may change (for example ``fault_detection=False`` for
        the paper's "without fault detection" rows, or ``meta_voting=True``).

        Raises:
            ValueError: For any other field.
        """
        bad = sorted(set(changes) - set(DETECTION_FIELDS))
        if bad:
            raise ValueError(f"only detection options {DETECTION_FIELDS} can change, not {bad}")
        other = GracefulDegradationEstimator(
            self.lstm,
            self.tdfnn,
            self.normalizer,
            self._layout,
            dataclasses.replace(self.config, **changes),
            joint_names=self._joint_names,
            metadata=self.metadata,
            angle_limits=self.angle_limits,
            calibration=self.calibration,
        )
        other.versions = dict(self.versions)
        return other

    def calibrated(self, readings: Any, held_out: Any = None) -> GracefulDegradationEstimator:
        """A copy with the peer calibration fitted on healthy training readings.

        Args:
            readings: (T, S) healthy readings in reading units (kOhm), or a list of them (one per
                recording): the training data, never the data the estimator is judged on.
            held_out: Healthy readings of the training runs held out from ``readings`` (their
                validation split), for the posture scale (:class:`PeerCalibration`); None uses
                ``readings``.
        """

        def norm(arrays: Any) -> list[np.ndarray]:
            return [
                self.normalizer.normalize_y(_negative_to_nan(np.asarray(a, np.float32)))
                for a in as_list(arrays, "readings")
            ]

        extra = None if held_out is None else norm(held_out)
        return self.with_calibration(PeerCalibration.fit(norm(readings), self._groups, held_out=extra))

    def with_calibration(self, calibration: PeerCalibration | None) -> GracefulDegradationEstimator:
        """A new estimator sharing the trained networks and options, with another peer calibration."""
        other = GracefulDegradationEstimator(
            self.lstm,
            self.tdfnn,
            self.normalizer,
            self._layout,
            self.config,
            joint_names=self._joint_names,
            metadata=self.metadata,
            angle_limits=self.angle_limits,
            calibration=calibration,
        )
        other.versions = dict(self.versions)
        return other

    # -------------------------------------------------------------------------------------- checks
    def _check(self, u: Any, y: Any, single: bool) -> tuple[np.ndarray, np.ndarray]:
        m, s = self._n_inputs, self._layout.n_sensors
        u = np.asarray(u, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        if single:
            if u.shape != (m,):
                raise ValueError(f"u_t must have shape ({m},) (one value per control input), got {u.shape}")
            if y.shape != (s,):
                raise ValueError(f"y_t must have shape ({s},) (one reading per sensor), got {y.shape}")
            if not np.isfinite(u).all():
                raise ValueError(f"u_t contains non-finite control inputs: {u.tolist()}")
            return u[None], y[None]
        if u.ndim != 2 or u.shape[1] != m:
            raise ValueError(f"u must have shape (T, {m}) (T steps x control inputs), got {u.shape}")
        if y.ndim != 2 or y.shape[1] != s:
            raise ValueError(f"y must have shape (T, {s}) (T steps x sensors), got {y.shape}")
        if y.shape[0] != u.shape[0]:
            raise ValueError(
                f"u has {u.shape[0]} steps but y has {y.shape[0]}; expected y of shape ({u.shape[0]}, {s})"
            )
        if u.shape[0] == 0:
            raise ValueError(f"u and y are empty; expected shapes (T, {m}) and (T, {s}) with T >= 1")
        bad = ~np.isfinite(u).all(axis=1)
        if bad.any():
            rows = np.flatnonzero(bad)
            raise ValueError(
                f"u contains non-finite control inputs at {rows.size} step(s), first at step {rows[0]}; "
                "control inputs must be finite (only readings may be faulty)"
            )
        return u, y

    def _process(
        self, y: np.ndarray, mu: np.ndarray, logvar: np.ndarray, state: DetectorState | None
    ) -> tuple[Processed, np.ndarray]:
        sigma = np.exp(0.5 * logvar)
        c = self.config
        scale = self.calibration.posture_scale if self.calibration is not None else 1.0
        processed = process_readings(
            # A negative reading is invalid however small: mark it before scaling can round it to -0.
            self.normalizer.normalize_y(_negative_to_nan(y)),
            mu,
            sigma,
            n_sigma=c.n_sigma,
            fault_detection=c.fault_detection,
            meta_voting=c.meta_voting,
            vote_fraction=c.vote_fraction,
            vote_window=c.vote_window,
            replace=c.replace,
            groups=self._groups,
            consensus_gate=c.consensus_gate,
            common_mode_method=c.common_mode,
            consensus_prior=c.consensus_prior,
            calibration=self.calibration,
            peer_width=c.peer_width,
            peer_prior=c.peer_prior,
            peer_cap=c.peer_cap,
            peer_min=c.peer_min,
            range_margin=c.range_margin if c.range_margin > 0 else np.inf,
            # Both in units of how far healthy readings lie from the training postures (per leg).
            posture_prior=c.posture_prior * scale,
            backoff_gate=c.backoff_gate * scale if c.backoff_gate > 0 else np.inf,
            cusum_limit=c.cusum_limit,
            cusum_alarm=c.cusum_alarm,
            state=state,
        )
        return processed, sigma

    def _clip(self, angles: np.ndarray) -> np.ndarray:
        """Keep estimates inside the joints' range (when known): a stop is never passed."""
        if self.angle_limits is None:
            return angles
        return np.clip(angles, self.angle_limits[:, 0], self.angle_limits[:, 1])

    def _estimate(self, angles: np.ndarray, p: Processed, mu: np.ndarray, sigma: np.ndarray) -> Estimate:
        return Estimate(
            angles=angles,
            zeroed=p.zeroed,
            anomaly=p.anomaly,
            mu=mu * self._mu_scale,
            sigma=sigma * self._mu_scale,
            flagged=p.flagged,
            flagged_fraction=p.flagged.mean(axis=-1),
            zeroed_fraction=p.zeroed.mean(axis=-1),
            vote_cancelled=p.cancelled,
        )

    # ----------------------------------------------------------------------------------------- batch
    def healthy_prediction(self, u: Any) -> tuple[np.ndarray, np.ndarray]:
        """The LSTM's (mu, ln sigma^2) of a whole recording's healthy readings (normalised units).

        It depends on the control inputs alone: pass it to :meth:`estimate` (``healthy=``) to judge
        several readings of the same inputs (fault scenarios, detection options) without rerunning it.
        """
        u = self._check(u, np.zeros((np.shape(u)[0], self._layout.n_sensors)), single=False)[0]
        with torch.inference_mode():
            mu_t, logvar_t, _ = self.lstm(torch.from_numpy(self.normalizer.normalize_u(u))[None])
        return mu_t[0].numpy(), logvar_t[0].numpy()

    def estimate(self, u: Any, y: Any, *, healthy: tuple[np.ndarray, np.ndarray] | None = None) -> Estimate:
        """Estimate a whole recording, starting from a fresh state (the streaming state is untouched).

        Args:
            u: (T, M) control inputs; must be finite.
            y: (T, S) readings in reading units (kOhm); NaN, inf and negative readings are allowed and
                always removed.
            healthy: :meth:`healthy_prediction` of ``u`` by this estimator's LSTM, if already known.

        Returns:
            An :class:`Estimate` with a leading T axis.

        Raises:
            ValueError: On wrong shapes (the message names the expected shape) or non-finite ``u``.
        """
        u, y = self._check(u, y, single=False)
        mu, logvar = self.healthy_prediction(u) if healthy is None else healthy
        if np.shape(mu) != y.shape or np.shape(logvar) != y.shape:
            raise ValueError(f"healthy prediction of shape {np.shape(mu)}, readings {y.shape}")
        with torch.inference_mode():
            p, sigma = self._process(y, mu, logvar, None)
            fast = self._tdfnn_fast
            feats = fast.step_features(torch.from_numpy(p.rows))
            idx = torch.from_numpy(window_index(len(y), fast.window))
            angles = torch.cat(
                [fast.head(feats[idx[i : i + _CHUNK]].flatten(1)) for i in range(0, len(y), _CHUNK)]
            ).numpy()
        return self._estimate(self._clip(angles), p, mu, sigma)

    # ------------------------------------------------------------------------------------- streaming
    def refresh(self) -> None:
        """Re-read the networks' weights (after changing them) and reset the streaming state."""
        self.lstm.eval()
        self.tdfnn.eval()
        self._lstm_step = FrozenLSTM(self.lstm)
        self._tdfnn_fast = FrozenTDFNN(self.tdfnn)
        self.reset()

    @property
    def lstm_state(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """A copy of the streaming LSTM state: (h, c) of every layer, each (hidden,).

        For monitoring long runs: ``h`` is bounded by 1 (tanh); a cell state ``c`` that keeps growing
        would push the gates into saturation.
        """
        return [(h[0].numpy().copy(), c[0].numpy().copy()) for h, c in self._state]

    def reset(self) -> None:
        """Forget the streaming state: LSTM state, TDFNN window and the detector's state."""
        self._state = self._lstm_step.zero_state()
        self._t = 0
        self._detector = DetectorState()

    def step(self, u_t: Any, y_t: Any) -> Estimate:
        """Estimate one step, continuing from the previous call (or from rest after :meth:`reset`).

        Args:
            u_t: (M,) control input of this step; must be finite.
            y_t: (S,) readings of this step in reading units; any value is allowed.

        Returns:
            An :class:`Estimate` with 1-D arrays (and scalar fractions).

        Raises:
            ValueError: On wrong shapes (the message names the expected shape) or non-finite ``u_t``.
        """
        u, y = self._check(u_t, y_t, single=True)
        fast = self._tdfnn_fast
        w = fast.window
        with torch.inference_mode():
            x = torch.from_numpy(self.normalizer.normalize_u(u))
            mu_t, logvar_t, self._state = self._lstm_step.step(x, self._state)
            mu, logvar = mu_t.numpy(), logvar_t.numpy()
            p, sigma = self._process(y, mu, logvar, self._detector)
            self._detector = p.state
            f = fast.step_features(torch.from_numpy(p.rows))[0]
            i = self._t % w
            if self._t == 0:
                self._ring[:] = f  # pad the first window with the first row (see window_index)
            else:
                self._ring[i] = f
                self._ring[i + w] = f
            angles = self._clip(fast.head(self._ring[i + 1 : i + 1 + w].reshape(1, -1))[0].numpy())
        self._t += 1
        return Estimate(
            angles=angles,
            zeroed=p.zeroed[0],
            anomaly=p.anomaly[0],
            mu=mu[0] * self._mu_scale,
            sigma=sigma[0] * self._mu_scale,
            flagged=p.flagged[0],
            flagged_fraction=float(p.flagged[0].mean()),
            zeroed_fraction=float(p.zeroed[0].mean()),
            vote_cancelled=bool(p.cancelled[0]),
        )
