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
from estimators.config import RUNTIME_FIELDS, EstimatorConfig
from estimators.delay import delay_model, shift_excess
from estimators.detection import OFFSET_STATE, DetectorState, Processed, process_readings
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
        zeroed: (T, S) or (S,) bool, True where a reading was removed before the TDFNN (or taken less
            its offset: ``offset_window``).
        anomaly: (T, S) or (S,) anomaly coefficient A = |y - mu| / (n_sigma * sigma); inf for
            non-finite readings.
        mu: (T, S) or (S,) the LSTM's healthy reading estimate, in reading units (kOhm).
        sigma: (T, S) or (S,) its standard deviation, in reading units.
        flagged: (T, S) or (S,) bool, the detector's verdict (A > 1 or an invalid reading) whether or
            not it was acted on (fault detection off, or cancelled by meta-voting).
        flagged_fraction: (T,) or float, the fraction of sensors flagged (what meta-voting counts).
        zeroed_fraction: (T,) or float, the fraction of sensors removed.
        vote_cancelled: (T,) or bool, True where meta-voting cancelled the zeroing.
        long_weight: (T,) or float, the main (long-window) TDFNN's weight ``w`` in the estimate: 1 for an
            estimator without a short TDFNN; with one, the estimate is ``short + w (main - short)``
            (:func:`handover_step`).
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
    long_weight: np.ndarray | float


def handover_step(
    w: np.ndarray, left: np.ndarray, cancelled: np.ndarray, switched: np.ndarray, config: EstimatorConfig
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the hand-over weight of a two-speed estimator (``EstimatorConfig.handover_tau``).

    Args:
        w: The main net's weight after the last step, float64, any shape (one per stream).
        left: Steps of hand-over left after the last removal-set change, int64, same shape.
        cancelled: True where the detector backs off this step (``Estimate.vote_cancelled``).
        switched: True where the removal set changed this step.
        config: The ``handover_*`` fields.

    Returns:
        This step's ``(w, left)``: ``w`` moves toward 1 (time constant ``handover_rise``) while the
        detector backs off or for ``handover_hold`` steps from a switch on, else toward 0
        (``handover_tau``).
    """
    rise, fall = _handover_factors(config)
    left = np.where(switched, config.handover_hold, left)
    target = (cancelled | (left > 0)).astype(float)
    a = np.where(target > w, rise, fall)
    return a * w + (1.0 - a) * target, np.maximum(left - 1, 0)


def _handover_factors(config: EstimatorConfig) -> tuple[float, float]:
    """Per-step factors of the hand-over weight's rise and fall (float64, shared by batch and stream)."""
    dt = config.sample_dt
    rise = float(np.exp(-dt / config.handover_rise)) if config.handover_rise > 0 else 0.0
    return rise, float(np.exp(-dt / config.handover_tau))


def handover_weights(cancelled: np.ndarray, switched: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """:func:`handover_step` over a whole (T,) recording from rest, in plain floats (the same float64
    arithmetic, without numpy's per-call cost on every step)."""
    rise, fall = _handover_factors(config)
    hold = config.handover_hold
    out = np.empty(len(cancelled))
    w, left = 0.0, 0
    flags = zip(np.asarray(cancelled, bool).tolist(), np.asarray(switched, bool).tolist(), strict=True)
    for t, (c, s) in enumerate(flags):
        if s:
            left = hold
        target = 1.0 if (c or left > 0) else 0.0
        a = rise if target > w else fall
        w = a * w + (1.0 - a) * target
        left = max(left - 1, 0)
        out[t] = w
    return out


def _handed_over(main: np.ndarray, short: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(N, J) float32 estimate ``short + w (main - short)`` for (N,) weights (batch and stream alike)."""
    return (short + w[:, None] * (main - short)).astype(np.float32)


def _switches(zeroed: np.ndarray) -> np.ndarray:
    """(T,) True where the removal set of a (T, S) recording changed from the step before."""
    z = np.asarray(zeroed)
    switched = np.zeros(len(z), bool)
    switched[1:] = (z[1:] != z[:-1]).any(axis=-1)
    return switched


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
        short_tdfnn: Optional second TDFNN with a short window, trained on the same data and normaliser
            (``softleg train --short-window``): the estimate is then its output, handed over to the main
            TDFNN's where the short window reads badly (``EstimatorConfig.handover_tau``). None: the main
            TDFNN alone.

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
        short_tdfnn: TDFNN | None = None,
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
        if short_tdfnn is not None:
            if short_tdfnn.layout != self._layout or short_tdfnn.n_outputs != tdfnn.n_outputs:
                raise ValueError(
                    f"the short TDFNN has layout ({short_tdfnn.layout}) and {short_tdfnn.n_outputs} outputs, "
                    f"the main one ({tdfnn.layout}) and {tdfnn.n_outputs}"
                )
            _check_trained_normalization(lstm, short_tdfnn, normalizer)
        self.short_tdfnn = None if short_tdfnn is None else short_tdfnn.eval()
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
        # _sane's bounds: one joint range beyond each stop (float32, as the TDFNNs' outputs).
        self._sane_bounds = None
        if self.angle_limits is not None:
            lo, hi = self.angle_limits[:, 0], self.angle_limits[:, 1]
            self._sane_bounds = (lo - (hi - lo), hi + (hi - lo))
        self._n_inputs = lstm.n_inputs
        self._mu_scale = normalizer.y_scale
        # With delay_inverse the TDFNN outputs the delayed angle; this filter turns it into the angle
        # (batch: :meth:`estimate`; streaming: each stream of :class:`EstimatorBatch` keeps its state).
        self._inverse = delay_model(config).inverse() if config.delay_inverse else None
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
        """A new estimator sharing the trained networks, with some detection or output options changed.

        Only the fields in ``RUNTIME_FIELDS`` may change: the detection options (for example
        ``fault_detection=False`` for the paper's "without fault detection" rows, or ``meta_voting=True``)
        and the delay inverse's low-pass (``inverse_tau``, ``inverse_lead``).

        Raises:
            ValueError: For any other field.
        """
        bad = sorted(set(changes) - set(RUNTIME_FIELDS))
        if bad:
            raise ValueError(f"only detection options and the output filter's {RUNTIME_FIELDS} can change, not {bad}")
        return self._rebuilt(config=dataclasses.replace(self.config, **changes))

    def delayed_output(self) -> GracefulDegradationEstimator:
        """A new estimator sharing the trained networks whose ``angles`` are the nets' delayed-angle output
        (the hand-over's blend of them, when there are two), before the delay inverse: the measurement
        :class:`estimators.predictor.OutputPredictor` fuses. Its :meth:`with_options` builds an estimator
        with the inverse again (the options are a configuration's; the missing inverse is not).

        Raises:
            ValueError: If this estimator has no delay inverse (its nets output the angle itself).
        """
        if self._inverse is None:
            raise ValueError("this estimator has no delay inverse: its nets output the angle itself")
        out = self._rebuilt()
        out._inverse = None
        out.refresh()  # the streams read the inverse when they are built
        return out

    def with_short_tdfnn(self, short_tdfnn: TDFNN | None) -> GracefulDegradationEstimator:
        """A new estimator sharing the networks and options, with another (or no) short TDFNN."""
        return self._rebuilt(short_tdfnn=short_tdfnn)

    def _rebuilt(self, **changes: Any) -> GracefulDegradationEstimator:
        """A new estimator sharing this one's networks and notes, with ``config``, ``calibration`` or
        ``short_tdfnn`` replaced (the others kept)."""
        parts = {"config": self.config, "calibration": self.calibration, "short_tdfnn": self.short_tdfnn, **changes}
        other = GracefulDegradationEstimator(
            self.lstm,
            self.tdfnn,
            self.normalizer,
            self._layout,
            parts["config"],
            joint_names=self._joint_names,
            metadata=self.metadata,
            angle_limits=self.angle_limits,
            calibration=parts["calibration"],
            short_tdfnn=parts["short_tdfnn"],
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
        return self._rebuilt(calibration=calibration)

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
            backoff_hold=c.backoff_hold,
            cusum_limit=c.cusum_limit,
            cusum_alarm=c.cusum_alarm,
            peer_rough=c.peer_rough,
            rezero_window=c.rezero_window,
            offset_window=c.offset_window,
            offset_width=c.offset_width,
            offset_tau=c.offset_tau,
            offset_kappa=c.offset_kappa,
            offset_prior=c.offset_prior,
            offset_min_ref=c.offset_min_ref,
            offset_jump=c.offset_jump if c.offset_jump > 0 else np.inf,
            offset_ref_max=c.offset_ref_max if c.offset_ref_max > 0 else np.inf,
            offset_warm=c.offset_warm,
            peer_hysteresis=c.peer_hysteresis,
            state=state,
        )
        return processed, sigma

    def _jump_limits(self, switched: np.ndarray | None, cancelled: Any) -> np.ndarray | float:
        """The delay inverse's jump limit per step (or stream), 0 where none: ``inverse_jump`` where the removal
        set ``switched``, ``backoff_jump`` where the detector backs off, the smaller where both."""
        c = self.config
        jump, backoff = float(c.inverse_jump), float(c.backoff_jump)
        if jump <= 0 and backoff <= 0:
            return 0.0
        out = np.zeros(np.shape(cancelled))
        if jump > 0 and switched is not None:
            out[switched] = jump
        if backoff > 0:
            off = np.asarray(cancelled, bool)
            out[off] = np.where(out[off] > 0, np.minimum(out[off], backoff), backoff)
        return out

    def _capped(self, raw: np.ndarray, filtered: np.ndarray) -> np.ndarray:
        """The delay inverse's output, at most ``inverse_cap`` from the TDFNN's (float32, as both)."""
        if self.config.inverse_cap <= 0:
            return filtered
        cap = np.float32(self.config.inverse_cap)
        gap = filtered - raw
        return np.where(np.abs(gap) <= cap, filtered, raw + np.clip(gap, -cap, cap))  # exact where it does not bind

    def _sane(self, raw: np.ndarray) -> np.ndarray:
        """A TDFNN's output bounded to one joint range beyond each stop (when the range is known), before the
        delay inverse.

        On any reading a healthy or faulty sensor can give, the output stays well inside that bound and passes
        unchanged. Absurd readings the detector keeps (a back-off keeps all but the invalid ones: 1e30 is a
        finite, positive reading) can drive it to 1e25 rad; the inverse's tail of such a step is then a
        difference of huge numbers for tens of steps, whose sign depends on how the batch and the streaming
        nets rounded the step, and the estimate would sit at either end of ``inverse_cap``."""
        return raw if self._sane_bounds is None else np.clip(raw, *self._sane_bounds)

    def _clip(self, angles: np.ndarray) -> np.ndarray:
        """Keep estimates inside the joints' range (when known): a stop is never passed."""
        if self.angle_limits is None:
            return angles
        return angles.clip(self.angle_limits[:, 0], self.angle_limits[:, 1])

    def _estimate(
        self, angles: np.ndarray, p: Processed, mu: np.ndarray, sigma: np.ndarray, long_weight: np.ndarray
    ) -> Estimate:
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
            long_weight=long_weight,
        )

    # ----------------------------------------------------------------------------------------- batch
    def healthy_prediction(self, u: Any, *, streamed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The LSTM's (mu, ln sigma^2) of a whole recording's healthy readings (normalised units).

        It depends on the control inputs alone: pass it to :meth:`estimate` (``healthy=``) to judge
        several readings of the same inputs (fault scenarios, detection options) without rerunning it.

        By default the whole sequence is one ``nn.LSTM`` call. It agrees with :meth:`step`'s cell to
        float32 rounding (about 1e-5), not bit for bit, so a reading within that rounding of the
        detector's n-sigma boundary may be judged differently by :meth:`estimate` and :meth:`step`
        (and the estimates then differ, most where the delay inverse amplifies the switch).
        ``streamed=True`` runs :meth:`step`'s own cell one step at a time instead: ``estimate`` with it
        is what a fresh stream of one gives, to the rounding of the TDFNNs' batched products. It costs
        about 40 us a step (0.24 s for 6,000 steps, ten minutes at 10 Hz) against 4 us.
        """
        u = self._check(u, np.zeros((np.shape(u)[0], self._layout.n_sensors)), single=False)[0]
        with torch.inference_mode():
            x = torch.from_numpy(self.normalizer.normalize_u(u))
            if not streamed:
                mu_t, logvar_t, _ = self.lstm(x[None])
                return mu_t[0].numpy(), logvar_t[0].numpy()
            cell, state = self._lstm_step, self._lstm_step.zero_state()
            mu, logvar = (np.empty((len(x), self._layout.n_sensors), np.float32) for _ in range(2))
            for t in range(len(x)):
                mu_t, logvar_t, state = cell.step(x[t : t + 1], state)
                mu[t], logvar[t] = mu_t[0].numpy(), logvar_t[0].numpy()
            return mu, logvar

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
            rows = torch.from_numpy(p.rows)
            nets = [self._tdfnn_fast] + ([] if self._short_frozen is None else [self._short_frozen])
            outs = []
            for net in nets:
                feats = net.step_features(rows)
                idx = torch.from_numpy(window_index(len(y), net.window))
                chunks = [net.head(feats[idx[i : i + _CHUNK]].flatten(1)) for i in range(0, len(y), _CHUNK)]
                outs.append(self._sane(torch.cat(chunks).numpy()))
        jump = float(self.config.inverse_jump) if self._inverse is not None else 0.0
        # Where the detector's removal set changed: read by the jump limit and the hand-over only.
        switched = _switches(p.zeroed) if jump > 0 or len(outs) > 1 else None
        if self._inverse is not None:
            limits = self._jump_limits(switched, p.cancelled)
            outs = [self._capped(a, self._inverse.filter(a, jump=limits).astype(a.dtype)) for a in outs]
        angles, w = outs[0], np.ones(len(y))
        if len(outs) > 1:
            w = handover_weights(p.cancelled, switched, self.config)
            angles = _handed_over(outs[0], outs[1], w)
        return self._estimate(self._clip(angles), p, mu, sigma, w)

    # ------------------------------------------------------------------------------------- streaming
    def refresh(self) -> None:
        """Re-read the networks' weights (after changing them) and reset the streaming state."""
        self.lstm.eval()
        self.tdfnn.eval()
        self._lstm_step = FrozenLSTM(self.lstm)
        self._tdfnn_fast = FrozenTDFNN(self.tdfnn)
        self._short_frozen = None
        if self.short_tdfnn is not None:
            self.short_tdfnn.eval()
            self._short_frozen = FrozenTDFNN(self.short_tdfnn)
        self._stream = EstimatorBatch(self, 1)

    def batch(self, n: int) -> EstimatorBatch:
        """``n`` independent streams of this estimator, stepped together (see :class:`EstimatorBatch`).

        The batch shares this estimator's weight snapshot; build a new one after :meth:`refresh`.
        """
        return EstimatorBatch(self, n)

    @property
    def lstm_state(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """A copy of the streaming LSTM state: (h, c) of every layer, each (hidden,).

        For monitoring long runs: ``h`` is bounded by 1 (tanh); a cell state ``c`` that keeps growing
        would push the gates into saturation.
        """
        return [(h[0].copy(), c[0].copy()) for h, c in self._stream.lstm_state]

    def reset(self) -> None:
        """Forget the streaming state: LSTM state, TDFNN window, the detector's state and the output filter."""
        self._stream.reset()

    def step(self, u_t: Any, y_t: Any) -> Estimate:
        """Estimate one step, continuing from the previous call (or from rest after :meth:`reset`).

        One step is a batch of one stream (:class:`EstimatorBatch`): the same code steps one leg or many.

        Args:
            u_t: (M,) control input of this step; must be finite.
            y_t: (S,) readings of this step in reading units; any value is allowed.

        Returns:
            An :class:`Estimate` with 1-D arrays (and scalar fractions).

        Raises:
            ValueError: On wrong shapes (the message names the expected shape) or non-finite ``u_t``.
        """
        u, y = self._check(u_t, y_t, single=True)
        out = self._stream._step(u, y, None)
        return Estimate(
            angles=out.angles[0],
            zeroed=out.zeroed[0],
            anomaly=out.anomaly[0],
            mu=out.mu[0],
            sigma=out.sigma[0],
            flagged=out.flagged[0],
            flagged_fraction=float(out.flagged_fraction[0]),
            zeroed_fraction=float(out.zeroed_fraction[0]),
            vote_cancelled=bool(out.vote_cancelled[0]),
            long_weight=float(out.long_weight[0]),
        )


class EstimatorBatch:
    """``n`` independent streams of one estimator (one per leg), stepped together.

    Each stream has its own LSTM state, TDFNN window and meta-voting run, exactly as its own
    :class:`GracefulDegradationEstimator` would; a step of all streams is one LSTM call, one detection
    call and one TDFNN call over ``n`` rows. Streams may be reset and stepped alone or in any subset
    (``index``), so a leg can restart (and warm up) while the others wait.

    A single estimator's :meth:`GracefulDegradationEstimator.step` is a batch of one, so both run the
    same code. A stream in a batch of ``n`` > 1 agrees with its own stream to float32 rounding, not
    bit for bit: the matrix products run over ``n`` rows at once and the BLAS kernel (and with it the
    summation order) depends on the row count (a few float32 ulps per step; the LSTM does not amplify
    them). A reading within that rounding of the n-sigma boundary can therefore be flagged in one and
    not the other.

    Build with :meth:`GracefulDegradationEstimator.batch`; the batch shares that estimator's weight
    snapshot (build a new batch after :meth:`GracefulDegradationEstimator.refresh`).

    Args:
        estimator: The estimator whose networks, normalizer and detection options every stream uses.
        n: Number of streams (>= 1).
    """

    def __init__(self, estimator: GracefulDegradationEstimator, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"a batch needs n >= 1 streams, got {n!r}")
        self.estimator = estimator
        self.n = int(n)
        self._lstm = estimator._lstm_step
        # The main TDFNN, then the short one if the estimator has one; per net and stream, 2W feature rows
        # written twice, so rows [i + 1, i + 1 + W) are the current window in time order.
        self._nets = [estimator._tdfnn_fast] + ([] if estimator._short_frozen is None else [estimator._short_frozen])
        self._rings = [np.zeros((self.n, 2 * t.window, t.features_per_step), dtype=np.float32) for t in self._nets]
        self._offsets = [np.arange(1, t.window + 1) for t in self._nets]
        self._all = np.arange(self.n)
        self._state = [(torch.zeros(self.n, self._lstm.hidden_size), torch.zeros(self.n, self._lstm.hidden_size))
                       for _ in self._lstm.layers]  # fmt: skip
        # The delay inverse's IIR state per stream (past inputs and outputs, newest first): (n, order, nets x J),
        # the main net's J columns first; the nets' outputs are filtered side by side, in one call.
        self._inverse = estimator._inverse
        if self._inverse is not None:
            shape = (self.n, self._inverse.order, len(self._nets) * estimator.tdfnn.n_outputs)
            self._fx, self._fy = np.zeros(shape), np.zeros(shape)
        self._w = np.zeros(self.n)  # the hand-over's weight on the main net (two nets only)
        self._left = np.zeros(self.n, dtype=np.int64)  # hand-over steps left after a removal-set switch
        self._t = np.zeros(self.n, dtype=np.int64)  # steps since each stream's reset
        # The detector's state per stream (estimators.detection.DetectorState with the stream axis):
        # meta-voting runs, the CUSUM's integrated excess and flags, the peer test's last readings.
        s = estimator.layout.n_sensors
        self._run = np.zeros(self.n, dtype=np.int64)
        self._cusum = np.zeros((self.n, s), dtype=np.float32)
        self._flagged = np.zeros((self.n, s), dtype=bool)
        self._prev_z = np.full((self.n, s), np.nan, dtype=np.float32)
        self._backoff_run = np.zeros(self.n, dtype=np.int64)
        self._held = np.zeros((self.n, s), dtype=bool)
        self._anchor = np.full((self.n, s), np.nan, dtype=np.float32)
        self._bias = np.zeros((self.n, s), dtype=np.float32)
        self._bias_count = np.zeros((self.n, s), dtype=np.int64)
        self._keep_state = np.zeros((self.n, s, OFFSET_STATE), dtype=np.float32)
        self._removed = np.zeros((self.n, s), dtype=bool)  # the last step's removal set (inverse_jump, hand-over)
        self._members = np.zeros((self.n, s), dtype=bool)  # the peer test's last winners (peer_hysteresis)
        self.reset()

    @property
    def layout(self) -> SensorLayout:
        """The sensor layout every stream expects."""
        return self.estimator.layout

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the estimated joints, the columns of ``Estimate.angles``."""
        return self.estimator.joint_names

    @property
    def lstm_state(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """A copy of every stream's LSTM state: (h, c) of every layer, each (n, hidden)."""
        return [(h.numpy().copy(), c.numpy().copy()) for h, c in self._state]

    def _index(self, index: Any) -> np.ndarray | None:
        """None (all streams) or distinct stream indices as an int array (a bool mask is allowed)."""
        if index is None:
            return None
        idx = np.asarray(index)
        if idx.dtype == bool:
            if idx.shape != (self.n,):
                raise ValueError(f"a stream mask must have shape ({self.n},), got {idx.shape}")
            return np.flatnonzero(idx)
        idx = idx.reshape(-1)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"stream indices must be ints, got {index!r}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise ValueError(f"stream indices must lie in [0, {self.n}), got {idx.tolist()}")
        if np.unique(idx).size != idx.size:
            raise ValueError(f"stream indices repeat: {idx.tolist()}")
        return idx

    def reset(self, index: Any = None) -> None:
        """Forget the state of some streams (default all): LSTM state, TDFNN window and meta-voting run.

        Args:
            index: None for all streams, a stream index, a sequence of them or an (n,) bool mask.
        """
        idx = self._index(index)
        rows = slice(None) if idx is None else torch.from_numpy(idx)
        with torch.inference_mode():  # the state tensors come out of inference-mode steps
            for h, c in self._state:
                h[rows] = 0.0
                c[rows] = 0.0
        sel = slice(None) if idx is None else idx
        self._t[sel] = 0
        self._run[sel] = 0
        self._cusum[sel] = 0.0
        self._flagged[sel] = False
        self._prev_z[sel] = np.nan
        self._backoff_run[sel] = 0
        self._held[sel] = False
        self._anchor[sel] = np.nan
        self._bias[sel] = 0.0
        self._bias_count[sel] = 0
        self._keep_state[sel] = 0.0
        self._removed[sel] = False
        self._members[sel] = False
        self._w[sel] = 0.0
        self._left[sel] = 0

    def _detector_state(self, rows: np.ndarray | slice) -> DetectorState:
        """The detector's state of some streams, as :func:`estimators.detection.process_readings` takes it."""
        return DetectorState(
            run=self._run[rows],
            cusum=self._cusum[rows],
            flagged=self._flagged[rows],
            prev_z=self._prev_z[rows],
            backoff_run=self._backoff_run[rows],
            held=self._held[rows],
            anchor=self._anchor[rows],
            bias=self._bias[rows],
            bias_count=self._bias_count[rows],
            offsets=self._keep_state[rows],
            members=self._members[rows],
        )

    def _keep_detector_state(self, rows: np.ndarray | slice, state: DetectorState) -> None:
        """Store the detector's state of some streams after a step (what it did not carry stays)."""
        self._run[rows] = state.run
        self._backoff_run[rows] = state.backoff_run
        pairs = (
            (self._cusum, state.cusum),
            (self._flagged, state.flagged),
            (self._prev_z, state.prev_z),
            (self._held, state.held),
            (self._anchor, state.anchor),
            (self._bias, state.bias),
            (self._bias_count, state.bias_count),
            (self._keep_state, state.offsets),
            (self._members, state.members),
        )
        for mine, theirs in pairs:
            if theirs is not None:
                mine[rows] = theirs

    def step(self, u: Any, y: Any, index: Any = None) -> Estimate:
        """Estimate one step of some streams (default all), each continuing from its previous step.

        Args:
            u: (k, M) control inputs, one row per stepped stream; must be finite.
            y: (k, S) readings in reading units, one row per stepped stream; any value is allowed.
            index: The k streams these rows belong to (None: all n, in order; an index, a sequence of
                distinct indices or an (n,) bool mask). The other streams keep their state.

        Returns:
            An :class:`Estimate` with a leading axis of k rows (fractions and ``vote_cancelled`` (k,)).

        Raises:
            ValueError: On wrong shapes (the message names the expected shape), non-finite ``u`` or a
                bad ``index``.
        """
        idx = self._index(index)
        k = self.n if idx is None else idx.size
        m, s = self.estimator.n_inputs, self.layout.n_sensors
        u = np.asarray(u, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        if u.shape != (k, m):
            raise ValueError(f"u must have shape ({k}, {m}) (stepped streams x control inputs), got {u.shape}")
        if y.shape != (k, s):
            raise ValueError(f"y must have shape ({k}, {s}) (stepped streams x sensors), got {y.shape}")
        bad = ~np.isfinite(u).all(axis=1)
        if bad.any():
            raise ValueError(f"u contains non-finite control inputs for stream(s) {np.flatnonzero(bad).tolist()}")
        return self._step(u, y, idx)

    def _filter(
        self, x: np.ndarray, rows: np.ndarray, fresh: np.ndarray, limits: np.ndarray | float = 0.0
    ) -> np.ndarray:
        """The delay inverse on one step of the nets' outputs side by side for the streams ``rows`` (k, nets x J);
        a fresh stream starts from rest at its first sample, and ``limits`` ((k,), 0: none) limits the step of
        each stream (:meth:`GracefulDegradationEstimator._jump_limits`). The same arithmetic as
        :meth:`estimators.delay.IIRFilter.step` (each column is its own filter)."""
        f = self._inverse
        fx, fy = self._fx, self._fy
        x64 = x.astype(float)
        if fresh.any():
            fx[rows[fresh]] = x64[fresh][:, None, :]
            fy[rows[fresh]] = f.dc_gain * x64[fresh][:, None, :]
        px, py = fx[rows], fy[rows]
        if np.ndim(limits) and (sel := limits > 0).any():  # a scalar limit is 0: none
            sx, sy = px[sel], py[sel]
            shift_excess(x64[sel], sx, sy, limits[sel][:, None], f.dc_gain)
            px[sel], py[sel] = sx, sy
        # Term by term, in the order of IIRFilter's plain-float recursion, so that stream and batch round alike
        # (a matmul may sum in another order, which matters after a jump limit shifted the memory by much).
        bx, ay = np.zeros_like(x64), np.zeros_like(x64)
        for i in range(f.order):
            bx += f.b[i + 1] * px[:, i]
            ay += f.a[i + 1] * py[:, i]
        out = f.b[0] * x64 + bx - ay
        if f.order:  # newest first: shift the history by one and put this step in front
            fx[rows, 1:], fx[rows, 0] = px[:, :-1], x64
            fy[rows, 1:], fy[rows, 0] = py[:, :-1], out
        return out.astype(x.dtype)

    def _step(self, u: np.ndarray, y: np.ndarray, idx: np.ndarray | None) -> Estimate:
        """:meth:`step` on checked float32 arrays; ``idx`` None (all streams) or int indices."""
        est = self.estimator
        with torch.inference_mode():
            x = torch.from_numpy(est.normalizer.normalize_u(u))
            if idx is None:
                mu_t, logvar_t, self._state = self._lstm.step(x, self._state)
                rows = self._all
            else:
                sel = torch.from_numpy(idx)
                mu_t, logvar_t, new = self._lstm.step(x, [(h[sel], c[sel]) for h, c in self._state])
                for (h, c), (h_new, c_new) in zip(self._state, new, strict=True):
                    h[sel] = h_new
                    c[sel] = c_new
                rows = idx
            mu, logvar = mu_t.numpy(), logvar_t.numpy()
            # All streams: the state as views (the detector copies what it changes), not fancy-index copies.
            streams = slice(None) if idx is None else rows
            p, sigma = est._process(y[None], mu[None], logvar[None], self._detector_state(streams))
            self._keep_detector_state(streams, p.state)
            processed = torch.from_numpy(p.rows[0])
            t = self._t[rows]
            fresh = t == 0
            outs = []
            for net, ring, offsets in zip(self._nets, self._rings, self._offsets, strict=True):
                w = net.window
                feats = net.step_features(processed).numpy()
                i = t % w
                if fresh.any():  # pad a stream's first window with its first row (see window_index)
                    ring[rows[fresh]] = feats[fresh][:, None, :]
                    old = ~fresh
                    r, f, j = rows[old], feats[old], i[old]
                else:  # the usual step: every stream goes on
                    r, f, j = rows, feats, i
                ring[r, j] = f
                ring[r, j + w] = f
                windows = ring[rows[:, None], i[:, None] + offsets]
                outs.append(est._sane(net.head(torch.from_numpy(windows.reshape(len(rows), -1))).numpy()))
        zeroed, flagged = p.zeroed[0], p.flagged[0]
        two = len(outs) > 1
        switched = None
        if two or (self._inverse is not None and est.config.inverse_jump > 0):  # they read the last removal set
            switched = ~fresh & (zeroed != self._removed[rows]).any(axis=-1)
            self._removed[rows] = zeroed
        if self._inverse is not None:
            limits = est._jump_limits(switched, p.cancelled[0])
            raw = np.concatenate(outs, axis=1) if two else outs[0]
            outs = np.split(est._capped(raw, self._filter(raw, rows, fresh, limits)), len(outs), axis=1)
        angles, weight = outs[0], np.ones(len(rows))
        if two:
            weight, self._left[rows] = handover_step(
                self._w[rows], self._left[rows], np.asarray(p.cancelled[0], bool), switched, est.config
            )
            self._w[rows] = weight
            angles = _handed_over(outs[0], outs[1], weight)
        self._t[rows] = t + 1
        s = flagged.shape[-1]
        return Estimate(
            angles=est._clip(angles),
            zeroed=zeroed,
            anomaly=p.anomaly[0],
            mu=mu * est._mu_scale,
            sigma=sigma[0] * est._mu_scale,
            flagged=flagged,
            # Counts over S: the same float64 as ``mean`` (an exact sum divided by S), without its overhead.
            flagged_fraction=np.count_nonzero(flagged, axis=-1) / s,
            zeroed_fraction=np.count_nonzero(zeroed, axis=-1) / s,
            vote_cancelled=p.cancelled[0],
            long_weight=weight,
        )
