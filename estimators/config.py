"""Estimator sizes and training settings as named, frozen configurations.

Three presets ship: ``paper`` (the sizes and optimiser settings of Sugiyama et al. §2.4), ``default``
(sized for a 2-core CPU: a small LSTM, larger batches, higher learning rates, a cosine schedule and
weight decay) and ``tiny`` (seconds, for tests). Start from one and change fields with
:meth:`EstimatorConfig.replace`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEDULES = ("constant", "cosine")
REPLACE_MODES = ("zero", "mu", "peers", "auto")
COMMON_MODES = ("median", "consensus")
# Fields that only change how a trained estimator processes readings, not the networks; they may be
# changed on a trained estimator (GracefulDegradationEstimator.with_options).
DETECTION_FIELDS = (
    "n_sigma",
    "consensus_gate",
    "common_mode",
    "consensus_prior",
    "fault_detection",
    "meta_voting",
    "vote_fraction",
    "vote_window",
    "replace",
    "peer_width",
    "peer_prior",
    "peer_cap",
    "peer_min",
    "range_margin",
    "posture_prior",
    "backoff_gate",
    "backoff_hold",
    "cusum_limit",
    "cusum_alarm",
    "peer_rough",
    "rezero_window",
    "offset_window",
    "offset_width",
    "offset_tau",
    "offset_kappa",
    "offset_prior",
    "offset_min_ref",
    "offset_jump",
    "offset_ref_max",
    "offset_warm",
    "peer_hysteresis",
)
# Fields of the output filter that inverts the sensors' delay: they act after the networks, so they may
# change on a trained estimator too (the delay model itself, delay_zeta and delay_omega_n, may not: the
# TDFNN was trained to it).
OUTPUT_FIELDS = (
    "inverse_tau",
    "inverse_lead",
    "inverse_cap",
    "inverse_jump",
    "backoff_jump",
    "inverse_cut_hz",
    "inverse_cut_db",
    "inverse_cut_q",
    "handover_tau",
    "handover_hold",
    "handover_rise",
)
RUNTIME_FIELDS = DETECTION_FIELDS + OUTPUT_FIELDS


@dataclass(frozen=True)
class EstimatorConfig:
    """Everything that sizes, trains and runs the graceful-degradation estimator."""

    # ----------------------------------------------------------------------------- stochastic LSTM
    lstm_hidden: int = 1600
    """LSTM units per layer (paper: 1,600)."""
    lstm_layers: int = 1
    """Stacked LSTM layers (paper: 1)."""
    seq_len: int = 150
    """Length of each training sequence in steps (paper: 150 = 15 s)."""
    warmup: int = 50
    """Steps at the start of each training sequence left out of the loss (paper: t >= 50 counts)."""
    lstm_stride: int = 150
    """Step between the starts of consecutive training sequences (a random phase is drawn per epoch).
    The paper does not say; ``seq_len`` (non-overlapping chunks) is our reading for ``paper``."""
    lstm_batch: int = 8
    """Sequences per mini-batch (paper: 8)."""
    lstm_lr: float = 5e-5
    """Adam learning rate (paper: 5e-5)."""
    lstm_epochs: int = 75
    """Maximum number of epochs (paper: 75)."""
    lstm_patience: int = 0
    """Stop after this many epochs without a better validation loss; 0 disables early stopping."""
    lstm_weight_decay: float = 0.0
    """Decoupled (AdamW) weight decay; 0 is plain Adam."""
    lstm_schedule: str = "constant"
    """Learning-rate schedule over epochs: ``constant`` or ``cosine`` (down to ``min_lr_ratio``)."""
    lstm_grad_clip: float = 1.0
    """Clip the gradient norm to this value (0 disables)."""
    logvar_min: float = -14.0
    """Lower clamp of the predicted ln sigma^2, in units of the sensor's training variance: sigma
    never falls below exp(-7) ~ 0.1 % of a sensor's healthy spread, so exp(-ln sigma^2) stays finite."""
    logvar_max: float = 6.0
    """Upper clamp of the predicted ln sigma^2 (sigma at most exp(3) ~ 20 times the healthy spread)."""

    # ------------------------------------------------------------------------------ fault detection
    n_sigma: float = 3.0
    """A = |y - mu| / (n_sigma * sigma); A > 1 zeroes the reading (paper: 3)."""
    consensus_gate: float = 0.0
    """If > 0, the anomaly test first removes each muscle's common-mode residual (the LSTM's shared
    prediction error), taken over sensors whose standardized residual is below this gate; 0 is the
    paper's test of each sensor alone (see :func:`estimators.detection.common_mode`)."""
    common_mode: str = "median"
    """How the common mode is found when ``consensus_gate`` > 0: ``median`` of the residuals below the
    gate (:func:`estimators.detection.common_mode`), or ``consensus``, the largest group of agreeing
    sensors (:func:`estimators.detection.consensus_mode`), which sensors failing alike do not drag."""
    consensus_prior: float = 4.0
    """For ``consensus``: sigmas of common mode that cost one sensor's vote (ties go to the smaller)."""
    fault_detection: bool = True
    """False passes readings straight through (the paper's "without fault detection" rows); non-finite
    and negative readings are still zeroed so the proprioception net never sees them."""
    meta_voting: bool = False
    """Cancel the zeroing while more than ``vote_fraction`` of all sensors have been flagged for
    ``vote_window`` consecutive steps (paper §4.2; off in the paper's main method)."""
    vote_fraction: float = 0.5
    vote_window: int = 5
    replace: str = "zero"
    """What a flagged reading becomes: ``zero`` (the paper), ``mu`` (the LSTM's healthy estimate),
    ``peers`` (the reading its muscle's trusted consensus implies; ``mu`` where there is none) or
    ``auto`` (``mu`` where it lies within the LSTM's band of the peers' reading, else the peers')."""
    peer_width: float = 0.0
    """Gate of the peer test in peer scales (each sensor against the other sensors of its muscle,
    standardised by their healthy training statistics: :func:`estimators.detection.peer_test`); it needs
    the estimator's peer calibration. 0 is the paper's LSTM test alone."""
    peer_prior: float = 4.0
    """Peer test: LSTM sigmas of a candidate consensus's residual that cost it one vote."""
    peer_cap: float = 3.0
    """Peer test: most votes the LSTM can take from a candidate (a larger group outvotes it)."""
    peer_min: int = 3
    """Peer test: agreeing sensors that make a muscle's consensus trusted without the LSTM's agreement."""
    range_margin: float = 0.0
    """Peer test: a reading outside its sensor's healthy training range widened by this many spans on
    each side is implausible; 0 turns the range check off."""
    posture_prior: float = 0.0
    """Peer test: hold the vote again, charging each candidate one vote per this distance from the
    posture the other muscles' consensus implies (analytic redundancy across muscles), in units of the
    calibration's ``posture_scale`` (how far healthy readings lie from the training postures); 0: one
    vote, no posture prior."""
    backoff_gate: float = 0.0
    """Peer test: where all muscles' consensus lies farther than this many ``posture_scale`` from every
    training posture, the detector cannot tell good readings from bad ones and removes only invalid
    readings (as without fault detection); 0: never back off."""
    backoff_hold: int = 0
    """Peer test: readings removed before a back-off stay removed through its first this many steps
    (:func:`estimators.detection.hold_through_backoff`: the short back-offs of fast motion must not
    release a caught fault); 0: released at once."""
    cusum_limit: float = 0.0
    """Integrated excess over the gate, capped here, before a flag clears (in steps of full excess;
    :func:`estimators.detection.integrate`); 0 judges each step alone (the paper)."""
    cusum_alarm: float = 0.0
    """Integrated excess over the gate that raises a flag."""
    peer_rough: float = 0.0
    """Peer test: also judge each reading's step change against its muscle's median step change, in
    gates of this width (:attr:`estimators.detection.PeerResult.roughness`; a noise burst jumps about
    within the level gate); 0 judges the level alone (the peer test before this field)."""
    rezero_window: int = 0
    """Peer test: give a removed reading of a trusted muscle back less its running offset against the
    consensus, remembered over this many steps (:func:`estimators.detection.rezero`), where it then fits
    the gate; 0: removed readings are filled as ``replace`` says."""
    offset_window: int = 0
    """Take each sensor's steady offset from its muscle's reference group (the sensors the LSTM agrees
    with in the long run) off its reading before the tests, remembered over this many steps
    (:func:`estimators.detection.keep_offsets`); 0: off (readings are judged as they read)."""
    offset_width: float = 0.3
    """:func:`estimators.detection.keep_offsets`' ``width`` (standardised units)."""
    offset_tau: float = 0.3
    """Smallest offset taken off (standardised units)."""
    offset_kappa: float = 3.0
    """Largest spread of a corrected sensor about its offset, in its reference group's spreads."""
    offset_prior: float = 0.02
    """Standardised units of a candidate reference group's long-run residual that cost it one vote."""
    offset_min_ref: int = 1
    """Fewest sensors of a reference group."""
    offset_jump: float = 0.0
    """A sensor's difference from its reference this far (standardised units) from its running offset
    starts the offset afresh (a fault's onset, change or end); 0: never (artifacts store no inf)."""
    offset_ref_max: float = 0.0
    """The largest long-run residual against the LSTM (standardised units) of a reference group's voted
    sensor: a muscle whose best candidate lies further from the LSTM has no reference and corrects none
    of its sensors (all of them offset, the group the LSTM agrees with most is offset too, and the others
    would be corrected to its zero); 0: no limit (artifacts store no inf)."""
    offset_warm: int = 0
    """Steps in a sensor's offset mean before it is corrected where most of its muscle is offset (more than half
    of its valid sensors ready to be corrected: removal would leave it a sensor or two); elsewhere, and with 0,
    half of ``offset_window``."""
    peer_hysteresis: float = 0.0
    """Votes the peer test spares a candidate that was a member of its muscle's winning group at the step
    before (0: each step votes afresh). In a muscle whose sensors split into two groups (most of them
    offset alike) a fresh vote can switch groups from step to step, and the delay inverse turns each
    switch into a swing of the estimate; a sticky winner does not switch without a margin. At a fault's
    onset every member of the old group is spared alike, so the first choice is the same."""

    # ------------------------------------------------------------------------------------- TDFNN
    window: int = 20
    """Processed steps the TDFNN sees (paper: 20 = 2 s). Measured on the closed-loop recipe (RESULTS.md
    `short-window`): windows of 1-3 steps remove most of the long window's over-read at 0.7-1 Hz (`original` 1.31
    -> 1.10-1.15), but they pass more sensor noise and read offset readings badly. Without detection the 2 s
    window reads `original`'s Offset sweep at 80 / 90 % at 3.9 / 3.3 deg, 3 steps at 11 deg. The detector keeps
    every reading there, so with detection 4.2 / 3.9 become 7.3 / 8.4. The shipped `original` estimator keeps
    this window and hands over from a 3-step second net where it reads badly (``handover_tau``)."""
    hidden: tuple[int, ...] = (500, 500, 500)
    """Widths of the fully connected ReLU layers (paper: 3 x 500)."""
    conv_channels: int = 3
    kernel_size: int = 3
    pool_size: int = 3
    sensor_dropout: float = 0.0
    """Probability of zeroing a whole sensor for a training window (paper §4.2's alternative to mask
    augmentation); 0 disables."""
    linear_skip: bool = False
    """A linear map of the window's pooled features added to the TDFNN's output (not in the paper)."""
    tdfnn_batch: int = 512
    tdfnn_lr: float = 1e-4
    tdfnn_epochs: int = 30
    tdfnn_patience: int = 0
    tdfnn_weight_decay: float = 0.0
    tdfnn_schedule: str = "constant"
    tdfnn_rate_weight: float = 0.0
    """Weight of a second loss term on the change of the estimate from one step to the next (against the
    target's change), in the same standardised units: it weighs errors at frequency f by about
    (2 pi f dt)^2 more, so the net cannot ignore how it responds at the 0.3-1 Hz a loop lives at; 0 is
    the paper's position loss alone."""
    tdfnn_repeats: int = 1
    """Passes over the training windows per epoch, each with fresh random masks (the paper's 150
    masked copies of the data correspond to 150 passes per epoch, the ``paper`` preset)."""
    unmasked_fraction: float = 0.0
    """Fraction of training windows that get no mask from the bank."""
    mask_onset_fraction: float = 0.0
    """Fraction of masked training windows whose mask starts at a random step inside the window (a
    fault that began less than a window ago); the paper's copies are masked for the whole window."""
    flicker_rate: float = 0.0
    """Probability that any reading of a training window is also zeroed at one step: what the
    detector's scattered false alarms look like to the TDFNN. 0 in the paper."""

    # ------------------------------------------------------------------------------ delay inverse
    delay_inverse: bool = False
    """Train the TDFNN to the angle passed through the sensors' nominal delay (``delay_zeta``,
    ``delay_omega_n``; a near-static function of the readings) and invert that delay on its output
    (:mod:`estimators.delay`). False is the paper's TDFNN, which maps readings to the angle itself."""
    delay_zeta: float = 0.3087
    """Damping ratio of the sensors' nominal delay (the paper's sensor, SPEC §2)."""
    delay_omega_n: float = 3.587
    """Natural frequency of the sensors' nominal delay [rad/s] (the paper's sensor)."""
    delay_cutoff_hz: float = 3.0
    """Cutoff [Hz] of the readings' causal low-pass (second-order Butterworth; the paper's 3 Hz), the last
    stage of the nominal sensor the TDFNN learns (0: none). It is not inverted. Measured (ridge maps of
    one step of readings, sinusoids through the sensor chain): without it in the target a static map
    over-reads 1.2x at 0.7 Hz and 1.4x at 1 Hz (it would have to undo the filter's lag), with it 0.99x
    and 1.07x."""
    inverse_tau: float = 0.1
    """Time constant [s] of the low-pass that keeps the inverse causal (``L(s) = (1 + lead s)/(1 + tau s)^3``)."""
    inverse_lead: float = 0.2
    """Lead [s] of that low-pass, in [0, 1]: 0 is a plain low-pass, 3 tau cancels its lag at low frequency,
    3 tau + sqrt(2) / (2 pi delay_cutoff_hz) also the readings' low-pass lag (see :mod:`estimators.delay`)."""
    inverse_cap: float = 0.0
    """Largest correction the inverse may make to the TDFNN's output, per joint and step, in the units of the
    training angles (radians in the testbed; 0: no cap).
    On healthy motion the inverse moves the estimate by at most some 20 deg (the sensors' lag); where the
    detector switches most of a muscle's readings at once, the TDFNN's output jumps and the inverse's
    high-frequency gain (30x at the 5 Hz Nyquist frequency with tau 0.08 s, lead 0.2 s) turns a jump into
    a swing to the joint's stops (`diagnose_sweep.py`). The cap keeps the estimate within this much of the
    TDFNN's own."""
    inverse_jump: float = 0.0
    """On a step where the detector's removal set changed, the largest step of the TDFNN's output off the
    straight line through its two previous outputs that the inverse amplifies, per joint, in the units of
    the training angles (0: no limit). Where the detector switches a muscle's readings the TDFNN's output
    steps, and the inverse's high-frequency gain turns the step into a swing that alternates sign from step
    to step. The excess beyond this passes with unit gain instead: the filter's memory is shifted by it, as
    if the signal had always been that much higher (:func:`estimators.delay.shift_excess`). Steps without a
    switch, the leg's own motion and the world pushing it, are filtered as usual."""
    backoff_jump: float = 0.0
    """The same limit as ``inverse_jump``, on the steps where the detector backs off (``vote_cancelled``: the
    peer test's consensus is no posture of the healthy leg, or meta-voting cancelled the removals), 0: none.
    A fault's onset is such a step: its readings reach the TDFNN before the detector removes them, the
    output steps up, and one or two steps later steps back at the removal; the inverse turns both steps into
    a swing of up to ``inverse_cap``. While the detector cannot tell good readings from bad, a step of the
    output is as likely the fault's as the leg's, and passes with unit gain beyond this. Where both limits
    apply, the smaller one does."""
    inverse_cut_hz: float = 0.0
    """Centre [Hz] of a peaking cut after the inverse (:func:`estimators.delay.peaking_cut`): a trained
    net over-reads its delayed-angle target above the sensors' resonance (1.2x at 0.7-0.85 Hz on
    `original`'s, measured with sinusoids; `sensor-dynamics` in benchmarks/RESULTS.md traces it to the
    TDFNN's 2 s window), and the inverse passes that on; 0: no cut."""
    inverse_cut_db: float = 0.0
    """Depth of that cut [dB], <= 0."""
    inverse_cut_q: float = 1.0
    """Quality factor of that cut (centre over bandwidth), > 0."""
    sample_dt: float = 0.1
    """Sample interval of the readings [s] (the inverse filter's discretisation)."""

    # ------------------------------------------------------------------- two-speed TDFNN hand-over
    handover_tau: float = 0.5
    """An estimator with a second, short-window TDFNN (``short_tdfnn``, RESULTS.md `handover`) reads the
    angle as ``short + w (main - short)``: the short net's, handed over to the main (2 s) net's by the weight
    ``w`` where the short window reads badly. ``w`` moves toward 1 while the detector backs off (keeps the
    readings it flags, ``Estimate.vote_cancelled``: most of a muscle offset alike, which only the long
    window rejects) and for ``handover_hold`` steps after the removal set changed (the short net steps
    where the long one blends the change in over its window), and back toward 0 with this time constant
    [s]. Without a short TDFNN these three fields do nothing."""
    handover_hold: int = 5
    """Steps the hand-over stays with the main net after the detector's removal set changed (0: only the
    back-off hands over)."""
    handover_rise: float = 0.1
    """Time constant [s] of ``w``'s rise toward 1 (0: at once)."""

    # -------------------------------------------------------------------------------------- shared
    val_fraction: float = 0.25
    """Tail of each recording held out for validation when no validation arrays are given (3:1)."""
    scale_percentile: float = 99.0
    """Each sensor's normalisation scale is this percentile of its healthy training readings."""
    min_lr_ratio: float = 0.01
    """The cosine schedule ends at this fraction of the initial learning rate."""

    extra: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)
    """Free-form notes carried into artifacts (not used by the code)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        positive = (
            "lstm_hidden", "lstm_layers", "seq_len", "lstm_stride", "lstm_batch", "window", "conv_channels",
            "kernel_size", "pool_size", "tdfnn_batch", "tdfnn_repeats", "vote_window", "peer_min",
            "offset_min_ref",
        )  # fmt: skip
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"config field {name} must be >= 1, got {getattr(self, name)}")
        for name in ("backoff_hold", "rezero_window", "offset_window", "offset_warm", "handover_hold"):
            value = getattr(self, name)
            if not (float(value) == int(value) and value >= 0):
                raise ValueError(f"config field {name} must be a whole number of steps >= 0, got {value}")
            object.__setattr__(self, name, int(value))
        for name in ("lstm_epochs", "tdfnn_epochs", "lstm_patience", "tdfnn_patience", "warmup"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"config field {name} must be >= 0, got {getattr(self, name)}")
        if self.warmup >= self.seq_len:
            raise ValueError(f"warmup ({self.warmup}) must be shorter than seq_len ({self.seq_len})")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must list positive layer widths, got {self.hidden}")
        for name in ("lstm_schedule", "tdfnn_schedule"):
            if getattr(self, name) not in SCHEDULES:
                raise ValueError(f"config field {name} must be one of {SCHEDULES}, got {getattr(self, name)!r}")
        if self.common_mode not in COMMON_MODES:
            raise ValueError(f"config field common_mode must be one of {COMMON_MODES}, got {self.common_mode!r}")
        if not self.consensus_prior > 0:
            raise ValueError(f"consensus_prior must be positive, got {self.consensus_prior}")
        if not (np.isfinite(self.peer_hysteresis) and self.peer_hysteresis >= 0):
            raise ValueError(f"config field peer_hysteresis must be a number >= 0 (0: off), got {self.peer_hysteresis}")
        if not (np.isfinite(self.offset_jump) and self.offset_jump >= 0):
            raise ValueError(f"config field offset_jump must be a number >= 0 (0: never), got {self.offset_jump}")
        if self.offset_warm > self.offset_window > 0:
            raise ValueError(
                f"config field offset_warm ({self.offset_warm}) must not exceed offset_window ({self.offset_window})"
            )
        if not (np.isfinite(self.offset_ref_max) and self.offset_ref_max >= 0):
            raise ValueError(
                f"config field offset_ref_max must be a number >= 0 (0: no limit), got {self.offset_ref_max}"
            )
        for name in ("offset_width", "offset_tau", "offset_kappa", "offset_prior"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"config field {name} must be a positive number, got {getattr(self, name)}")
        if not self.consensus_gate >= 0:
            raise ValueError(f"consensus_gate must be >= 0 (inf allowed), got {self.consensus_gate}")
        if self.replace not in REPLACE_MODES:
            raise ValueError(f"config field replace must be one of {REPLACE_MODES}, got {self.replace!r}")
        for name in (
            "sensor_dropout",
            "unmasked_fraction",
            "mask_onset_fraction",
            "flicker_rate",
            "vote_fraction",
            "min_lr_ratio",
        ):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"config field {name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if not 0.0 < self.scale_percentile <= 100.0:
            raise ValueError(f"scale_percentile must be in (0, 100], got {self.scale_percentile}")
        for name in (
            "peer_width",
            "peer_rough",
            "cusum_limit",
            "cusum_alarm",
            "range_margin",
            "posture_prior",
            "backoff_gate",
        ):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"config field {name} must be a finite number >= 0, got {getattr(self, name)}")
        for name in ("peer_prior", "peer_cap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"config field {name} must be positive (inf allowed), got {getattr(self, name)}")
        if not self.n_sigma > 0:
            raise ValueError(f"n_sigma must be positive, got {self.n_sigma}")
        if not self.tdfnn_rate_weight >= 0:
            raise ValueError(f"tdfnn_rate_weight must be >= 0, got {self.tdfnn_rate_weight}")
        if not 0 <= self.delay_cutoff_hz < 0.5 / self.sample_dt:
            raise ValueError(
                f"delay_cutoff_hz must lie in [0, {0.5 / self.sample_dt:g}) Hz, got {self.delay_cutoff_hz}"
            )
        for name in ("delay_zeta", "delay_omega_n", "inverse_tau", "sample_dt"):
            if not (float(getattr(self, name)) > 0 and np.isfinite(float(getattr(self, name)))):
                raise ValueError(f"config field {name} must be a positive number, got {getattr(self, name)}")
        if not 0.0 <= self.inverse_lead <= 1.0:
            raise ValueError(f"inverse_lead must lie in [0, 1] s, got {self.inverse_lead}")
        if not (float(self.inverse_cap) >= 0 and np.isfinite(float(self.inverse_cap))):
            raise ValueError(f"inverse_cap must be a finite number >= 0 (0: no cap), got {self.inverse_cap}")
        if not (float(self.inverse_jump) >= 0 and np.isfinite(float(self.inverse_jump))):
            raise ValueError(f"inverse_jump must be a finite number >= 0 (0: no limit), got {self.inverse_jump}")
        if not (float(self.backoff_jump) >= 0 and np.isfinite(float(self.backoff_jump))):
            raise ValueError(f"backoff_jump must be a finite number >= 0 (0: no limit), got {self.backoff_jump}")
        if not 0.0 <= self.inverse_cut_hz < 0.5 / self.sample_dt:
            raise ValueError(
                f"inverse_cut_hz must lie in [0, {0.5 / self.sample_dt:g}) Hz (0: no cut), got {self.inverse_cut_hz}"
            )
        if not (np.isfinite(float(self.inverse_cut_db)) and self.inverse_cut_db <= 0):
            raise ValueError(f"inverse_cut_db must be a number <= 0 (a cut, in dB), got {self.inverse_cut_db}")
        if not (np.isfinite(float(self.inverse_cut_q)) and self.inverse_cut_q > 0):
            raise ValueError(f"inverse_cut_q must be a positive number, got {self.inverse_cut_q}")
        if not (np.isfinite(float(self.handover_tau)) and self.handover_tau > 0):
            raise ValueError(f"handover_tau must be a positive number of seconds, got {self.handover_tau}")
        if not (np.isfinite(float(self.handover_rise)) and self.handover_rise >= 0):
            raise ValueError(f"handover_rise must be a number of seconds >= 0 (0: at once), got {self.handover_rise}")
        if not self.logvar_min < self.logvar_max:
            raise ValueError(f"logvar_min ({self.logvar_min}) must be below logvar_max ({self.logvar_max})")

    def replace_fields(self, **changes: Any) -> EstimatorConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # ``replace`` is a field name (the imputation mode), so the copy method is ``replace_fields``.

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, read back by :meth:`from_dict`."""
        out = dataclasses.asdict(self)
        out["hidden"] = list(self.hidden)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EstimatorConfig:
        """Rebuild a configuration from :meth:`to_dict`; unknown fields raise ValueError."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown estimator configuration field(s): {', '.join(unknown)}")
        data = dict(data)
        if "hidden" in data:
            data["hidden"] = tuple(data["hidden"])
        return cls(**data)


# The class defaults are the paper's values, except the two the paper leaves open (see the fields).
PAPER = EstimatorConfig(tdfnn_repeats=150, extra={"preset": "paper"})

# Sized for a 2-core CPU. Measured on the synthetic 4 x 10-sensor leg of the tests (2 threads, idle
# machine): an LSTM epoch on 1,200 s of data takes ~1.5 s (50 epochs ~75 s; 3 epochs already flag
# Offset sensors with F1 > 0.99), a TDFNN epoch on 300 s ~0.5 s (200 epochs ~100 s). The plant's own
# numbers are to be measured with the simulator (benchmarks), and these values changed with them.
DEFAULT = EstimatorConfig(
    lstm_hidden=128,
    lstm_stride=10,
    lstm_batch=32,
    lstm_lr=3e-3,
    lstm_epochs=50,
    lstm_patience=8,
    lstm_weight_decay=1e-5,
    lstm_schedule="cosine",
    tdfnn_batch=256,
    tdfnn_lr=1e-3,
    # 25 epochs (was 200, patience 40 on 600 s of babbling): the closed-loop recipe trains on about 4x the
    # windows (excited loops and kinematic episodes, testbed.experiments.loop_data) and scores the rate too
    # (2x per window); on validation the best epoch came at 21-24 of 25 (val 0.91 deg of the delayed angle),
    # and 25 epochs cost about 11 min on a loaded 2-core machine.
    tdfnn_epochs=25,
    tdfnn_patience=10,
    tdfnn_weight_decay=1e-4,
    tdfnn_schedule="cosine",
    unmasked_fraction=0.1,
    # The closed loop (issue 11, benchmarks/RESULTS.md loop-variants): a TDFNN mapping readings to the angle
    # learns from babbling to over-read the angle 2-3x at 0.5-0.7 Hz with 40-110 deg of lag, and a PID through
    # it oscillates there (estimate error 12.6 deg on the loop's own waypoint trajectories). Trained to the
    # angle as the nominal sensor shows it (delay, then the readings' 3 Hz low-pass) and passed through the
    # delay's causal inverse, the same data give 1.22x / -36 deg at 0.7 Hz and 2.0 deg in the loop.
    delay_inverse=True,
    # The inverse's low-pass, chosen on the validation episodes among tau 0.06-0.1 s, lead 0.18-0.3 s: the
    # largest lead whose gain stays within 1.25x up to 0.7 Hz (more lead: less lag on slow motion, but
    # overshoot near 1 Hz and more of the net's noise).
    inverse_tau=0.08,
    inverse_lead=0.2,
    # Also score the estimate's change per step (weight 10): same data, q_d target; the TDFNN over-read
    # sinusoids through the sensor chain 1.3-1.5x at 0.7 Hz without it, 1.2x with it, and its validation error
    # fell from 1.10 to 0.91 deg.
    tdfnn_rate_weight=10.0,
    # Measured on the simulator (5 x 100 s trials): the paper's per-sensor test zeroes 2.7 % of healthy
    # readings, in bursts where the LSTM misjudges a motion, and costs 14 deg of Normal RMSE; removing
    # each muscle's common mode first (median, gate 10) zeroes 0.03 % and costs 0.06 deg. On trials of
    # new seeds the LSTM sometimes misjudges a muscle by far more than 10 sigma (one of 3 trials, for
    # 6-9 s: Normal 15 deg); a vote among the sensors with no gate (consensus, prior 4 sigma per vote,
    # chosen on those validation trials over priors 1, 2, 4) follows such errors and is not dragged by
    # sensors failing alike: Normal 15.0 -> 4.7 deg there (benchmarks/RESULTS.md, estimator-config).
    consensus_gate=1000.0,
    common_mode="consensus",
    consensus_prior=4.0,
    # Flagged readings replaced by the LSTM's mu instead of zeroed (the paper): same nets, better in all
    # 16 open-loop scenarios (`softleg ablate`; Offset 30 %: 6.90 -> 3.96 deg) and on the validation trials
    # of new seeds (original Offset 8.29 -> 6.88, Deviation 12.98 -> 8.75; six_muscle Lost 6.24 -> 6.46, the
    # one loss); in the PID loop on the tuning seeds the 30 % faults cost 12.3 / 11.6 / 13.7 / 12.0 deg
    # zeroed and 8.3 / 8.9 / 9.2 / 8.7 imputed (Lost / Stretch / Offset / Deviation; healthy 9.2 / 9.7).
    replace="peers",
    # Issue 13: the peer test (estimators.detection.peer_test), chosen on the validation trials (data
    # seed 7, 10 x 100 s, fault seed 7) and held / loaded trials of validation seeds (benchmarks/
    # bench_world.py --set validation), against the detector it replaces (the consensus common mode
    # above with replace "mu"); original, shipped nets, knee RMSE [deg]:
    # - foot held: during the holds 8.07 -> 1.34 (without detection 1.34), healthy readings removed
    #   5.8 % -> 0.0 %; knee loaded (+-30 % of the largest muscle's moment): 8.85 -> 2.53 (without 2.52):
    #   the sensors of a muscle agree with each other whatever the world does to the leg.
    # - 30 % faults: Normal 2.53 -> 2.11, Lost 4.63 -> 2.15, Stretch 3.49 -> 2.14, Offset 4.38 -> 2.14,
    #   Deviation 4.54 -> 2.14; Drift / Stuck / Intermittent / Gain loss / Noise burst recall (on the
    #   readings the fault moved) 0.73 / 0.87 / 0.66 / 0.72 / 0.37 -> 0.96 / 0.99 / 1.00 / 0.95 / 0.95 (counted
    #   then on every reading of a faulty sensor; on the readings the fault moved by more than 3x the noise,
    #   the count of bench_world.py today, the shipped nets' Noise burst recall was 0.711 before peer_rough).
    # - replace "peers": with the true flags, imputing mu costs 6.5 / 10.1 deg at Offset 50 / 80 %,
    #   imputing from peers 2.2 / 3.4; with the peer test's flags, 30 % faults: peers 2.14-2.15, auto
    #   2.63-2.66, mu 3.39-3.78. In the PID loop (validation episodes 1000-1005, after the onset) mu
    #   tracks better (Lost 7.96 against peers 9.30, healthy 9.0): mu damps the loop's 0.5 Hz ringing
    #   through the estimate (its estimate error 9.0 against 13.7 deg), a loop effect, not accuracy.
    #   So the shipped `original` artifact (the one model with PID gains tuned on the estimate) uses
    #   replace "auto" (mu where it lies in the LSTM's band of the peers' reading, else the peers'): in
    #   that loop (validation episodes 1000-1005, tracking after the onset; healthy / Lost / Stretch /
    #   Offset / Deviation) auto 9.06 / 8.45 / 8.31 / 8.18 / 8.24, peers 9.00 / 9.30 / 9.55 / 9.36 / 9.52,
    #   the detector before issue 13 9.02 / 7.74 / 8.20 / 8.44 / 8.18 deg; open loop (validation trials)
    #   auto keeps the world goals (held 1.34, loaded 2.53) and the sweep (50 / 80 / 90 %: 4.07 / 4.10 /
    #   3.97 against 6.21 / 4.18 / 4.06 without) at 2.63-2.66 deg on the 30 % faults, but costs one goal
    #   there: Noise burst 2.66 with detection against 2.38 without (peers 2.16; on the test trials auto
    #   2.35 against 2.41). The loop's 1-1.5 deg on four fault cells weighed more. rflb and six_muscle
    #   keep "peers" (this default): on six_muscle auto costs 1.5-2 deg (knee Lost 4.55 against 2.88,
    #   Offset 4.99 against 3.41, more than +2.0 above Normal; measured on their session-2 nets, before
    #   they got issue 11's recipe and estimate-tuned gains).
    #   Weighed again on issue 11's closed-loop nets with gate width 6 and the fault-tuned estimate gains
    #   (benchmarks/bench_world_loop.py --variants auto,peers,mu --seeds 8 --first 1002: validation
    #   episodes 1002-1009, apart from the tuning seeds 1000-1001), "peers" tracks every 30 % fault better
    #   in the loop (Lost / Stretch / Offset / Deviation 4.39 / 4.08 / 5.01 / 4.19 against auto 5.55 /
    #   4.74 / 5.32 / 5.10 and mu 5.29 / 4.80 / 5.67 / 4.93; healthy 3.73 / 3.72 / 3.72) and open loop on the
    #   validation trials (Lost / Stretch / Offset / Deviation 2.32 / 2.45 / 2.54 / 2.17 against auto 2.66 /
    #   2.77 / 2.87 / 2.48; Gain loss 3.58 against 4.00, now not worse than without detection, 3.97;
    #   sweep 80 / 90 % 6.64 / 5.26 against 6.52 / 5.16, the one loss): the shipped `original` artifact
    #   now uses "peers" too (RESULTS.md `world-loop`, `world-validation`).
    # - peer_prior: the shipped `original` artifact sets 0.75 (RESULTS.md `sweep-explore`: on the
    #   validation trials the Offset sweep 50 / 80 % 4.62 / 6.64 -> 3.94 / 5.81 deg, every 30 % cell within
    #   +0.05, the PID loop on validation episodes 1002-1009 the same); this preset keeps 2 for rflb and
    #   six_muscle, not weighed with 0.75.
    # - posture_prior 6 weighed again on 2026-12-22 (RESULTS.md `posture-prior`) against 4 / 3 / 2 / 1.5 / 1 /
    #   0.75 / 0.5 on original and six_muscle: smaller priors help six_muscle's 30 % cells (Offset hip
    #   4.21 -> 3.67 at 1) but make the Offset sweep worse from 70 % on for both models; kept.
    # - width 4 peer scales (healthy peer distances: p99.99 4.85 scales); LSTM prior 2 sigma per vote
    #   (1 and 4 worse on Lost / Gain loss); the LSTM takes at most 3 votes in a world event.
    # - CUSUM limit 30 steps, alarm 1 (without it: Noise burst recall 0.69, Intermittent 0.82).
    # - posture prior 6 and back-off gate 4 posture scales (prior 4 / 6, gate 3 / 4 / 5 tried): without
    #   them the Offset sweep is worse with detection than without from 60 % (80 %: 8.09 against 4.18);
    #   with them better at every level (50 / 80 / 90 %: 2.86 / 3.80 / 3.90 against 6.21 / 4.18 / 4.06).
    # - no range check (margin 0.1 spans: sweep 80 / 90 % 3.80 / 3.90 -> 5.85 / 6.30).
    # - backoff_hold 10 steps (session 6, RESULTS.md `backoff-hold`): in the PID loop the peer test backed off
    #   on 0.4-2 % of the steps after a 30 % fault (fast motion spreads the readings off every static
    #   posture), released the caught sensors and the estimate swung 18-69 deg there. Holding the removals
    #   through a back-off's first 10 steps, each held reading its value before the back-off moved on by
    #   mu's change: validation episodes 1002-1009 (tracking / estimate error after the onset) Lost 4.38 /
    #   5.39 -> 3.96 / 3.86, Stretch 3.98 / 4.68 -> 3.80 / 3.30, Offset 4.91 / 5.52 -> 4.04 / 3.96,
    #   Deviation 4.33 / 3.94 -> 3.87 / 3.10, healthy unchanged (3.73 / 2.90); validation trials every cell
    #   as good or better (Lost / Stretch / Offset 2.32 / 2.45 / 2.55 -> 2.09 / 2.09 / 2.17, Stuck 3.08 ->
    #   2.20, Gain loss 3.62 -> 2.67, sweep 50-90 % 3.94 / 5.56 / 5.82 / 5.81 / 4.84 -> 3.01 / 4.13 / 4.83 /
    #   5.06 / 4.32). Holds of 3 and 5 gave less; 20 tied with 10 (sweep +-0.2); frozen values lagged in
    #   the loop (Offset 4.62), the peers' imputation during the back-off failed at a stop (Deviation 2.71).
    # - peer_rough 1 (RESULTS.md `noise-burst-validation`): a reading's change since the last step against
    #   its muscle's median change; a burst makes one sensor jump about while its level stays in the gate.
    #   Noise burst recall 0.711 -> 0.901 (precision 1.000), 2.87 -> 2.47 deg; no other row of the
    #   validation trials moves by more than 0.06 deg, the PID loop within 0.02 deg (0.75: recall 0.962, but
    #   Lost removes 0.68 % healthy readings in the loop and Offset's estimate error 5.52 -> 5.90).
    peer_width=4.0,
    peer_prior=2.0,
    peer_cap=3.0,
    peer_min=3,
    posture_prior=6.0,
    backoff_gate=4.0,
    backoff_hold=10,
    peer_rough=1.0,
    cusum_limit=30.0,
    cusum_alarm=1.0,
    extra={"preset": "default"},
)

TINY = EstimatorConfig(
    lstm_hidden=24,
    seq_len=60,
    warmup=15,
    lstm_stride=10,
    lstm_batch=16,
    lstm_lr=1e-2,
    lstm_epochs=6,
    lstm_patience=0,
    lstm_schedule="cosine",
    window=6,
    hidden=(32, 32, 32),
    tdfnn_batch=64,
    tdfnn_lr=3e-3,
    tdfnn_epochs=6,
    tdfnn_schedule="cosine",
    unmasked_fraction=0.1,
    extra={"preset": "tiny"},
)

PRESETS: dict[str, EstimatorConfig] = {"default": DEFAULT, "paper": PAPER, "tiny": TINY}


def get_config(name: str) -> EstimatorConfig:
    """The named preset configuration.

    Args:
        name: One of ``default``, ``paper``, ``tiny``.

    Raises:
        ValueError: For an unknown name; the message lists the known ones.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(
            f"unknown estimator configuration {name!r}; known configurations: {', '.join(PRESETS)}"
        ) from None


def resolve_config(config: EstimatorConfig | str | None) -> EstimatorConfig:
    """A configuration object from an object, a preset name, or None (``default``)."""
    if config is None:
        return DEFAULT
    if isinstance(config, str):
        return get_config(config)
    if isinstance(config, EstimatorConfig):
        return config
    raise TypeError(f"config must be an EstimatorConfig or a preset name, got {type(config).__name__}")
