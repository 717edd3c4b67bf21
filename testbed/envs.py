"""Gymnasium environments: track joint-angle targets with the leg, seeing only the estimator's output.

The controller never sees the true angle (unless the env runs in oracle mode): each 10 Hz step the
leg moves, its soft sensors are read (with whatever faults the schedule has switched on), and the
estimator handed to the env turns control input and readings into an angle estimate. The reward is
computed from the true angle.

:class:`KneeTrackingEnv` = a :class:`testbed.sensed.SensedLeg` (the leg, its sensors, the run's
faults) + a :class:`testbed.tasks.TrackingTask` (targets, observation, reward) + an estimator object.

Registered ids (on ``import testbed``), made by :func:`testbed.experiments.envs.make_env`:

- ``softleg/KneeTracking-v0`` (``original``), ``softleg/KneeTrackingRFLB-v0`` (``rflb``): the knee;
- ``softleg/HipKneeTracking-v0`` (``six_muscle``): hip and knee.

``gym.make(id, estimator=...)`` takes an estimator object, an artifact path or ``"shipped"`` (the
model's shipped estimator), ``fault_detection=True/False`` switches its detector, and
``episode_seconds`` sets the time limit (30 s: 300 steps). The id fixes the model (``model=`` is
refused). Constructing :class:`KneeTrackingEnv` directly takes an estimator *object* only: finding
an artifact needs :mod:`estimators`, which this core module never imports.

Observation (float32, every entry scaled to roughly [-1, 1]), for J tracked joints and M muscles:

==============  =====  =================================================================
slice           size   content
==============  =====  =================================================================
``[0, J)``      J      target angle(s), ``(q* - mid) / half_range``
``[J, 2J)``     J      estimated angle(s), same scaling
``[2J, 3J)``    J      change of the estimate over the last step, ``dq_hat / half_range``
``[3J, 3J+M)``  M      previous action (excitations in [0, 1])
``[3J+M]``      1      fraction of sensors the detector currently zeroes (0 in oracle mode)
==============  =====  =================================================================

Action: muscle excitations, ``Box(0, 1, (M,), float32)``. Finite values outside [0, 1] are clipped
(a muscle's drive saturates); NaN or infinite entries are a ``ValueError``. For SB3 algorithms that
expect actions in [-1, 1] (SAC's tanh squashing), wrap the env in
``gymnasium.wrappers.RescaleAction(env, np.float32(-1), np.float32(1))`` (float32 bounds keep the
space float32); ``-1`` is then no excitation, ``1`` full excitation.

Reward: ``-tracking - effort - action_rate`` with ``tracking = mean_j |q_j - q*_j| / range_j`` (true
angles), ``effort = ctrl_cost_weight * mean(u^2)`` and ``action_rate = action_rate_weight * mean((u -
u_prev)^2)`` (0 by default; ``u_prev`` is the observation's previous action, the last warm-up action at
an episode's first step). ``info`` of a step holds the three terms (negated, as added to the reward),
``tracking_error_deg`` and ``target``, the target that error was measured against (the observation
already shows the next one), the true angle, the estimate, the sensor readings, the true fault mask, the
detector's zeroing mask and the zeroed fraction. ``info`` of a reset has the same keys
(``target`` is the first step's, errors and terms are 0).

Each episode starts with a warm-up of ``warmup_steps`` babbling steps (not part of the episode; 0 is
allowed) so that the estimator's LSTM state has forgotten its initial condition, as the paper's
evaluation ignores the first 50 steps. Fault times are measured from the end of the warm-up.

Random streams: ``reset(seed=...)`` seeds the env's generator; each episode draws, in this order, its
episode seed (starting posture, which sensors fail, sensor noise), its targets, its faults (if
``faults`` is a callable) and its warm-up babbling.

``reset(options=...)`` accepts ``{"target": ..., "faults": ...}`` for this episode only (a target kind
or array; a :class:`testbed.faults.FaultSchedule` or None); any other key is a ``ValueError``.

An estimator object is deep-copied into each env (``env.unwrapped.estimator`` is the copy in the loop),
so the sub-envs of ``gym.make_vec(..., vectorization_mode="sync")`` or SB3's ``DummyVecEnv`` never
share a recurrent state. The env owns a PyBullet world: ``copy.deepcopy(env)`` and ``pickle.dumps(env)``
raise ``TypeError`` (make another env with the same arguments, ``env.spec.make()``).
"""

from __future__ import annotations

import copy
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from testbed.babbling import BabblingParams, babble
from testbed.faults import FaultSchedule
from testbed.models import check_model_name, load_model
from testbed.plant import SAMPLE_DT
from testbed.sensed import SensedLeg
from testbed.tasks import TARGET_KINDS, TaskWeight, TrackingTask, make_targets

__all__ = ["FEEDBACK", "TARGET_KINDS", "Estimator", "EstimatorInLoop", "KneeTrackingEnv", "make_targets"]

FEEDBACK = ("estimate", "truth")
RESET_OPTIONS = ("target", "faults")


class Estimator(Protocol):
    """What the env needs of an estimator (``estimators.GracefulDegradationEstimator`` is one).

    A vector env (:mod:`testbed.vector`) also uses ``batch(n)`` where the estimator has one (n
    independent streams stepped in one call, :class:`Streams`); without it, it steps n copies.
    """

    layout: Any

    def reset(self) -> None: ...

    def step(self, u_t: np.ndarray, y_t: np.ndarray) -> Any:
        """Return an object with ``angles`` (J,) and ``zeroed`` (S,) bool."""
        ...


class Streams(Protocol):
    """n independent estimator streams (``estimators.EstimatorBatch`` is one), each reset and stepped
    in any subset: ``index`` None is all n in order, else the int indices of the rows given."""

    def reset(self, index: Any = None) -> None: ...

    def step(self, u: np.ndarray, y: np.ndarray, index: Any = None) -> Any:
        """Return an object with ``angles`` (k, J) and ``zeroed`` (k, S) for the k stepped streams."""
        ...


class StreamRows:
    """What the loop reads of k streams' step: ``angles`` (k, J) and ``zeroed`` (k, S) bool."""

    def __init__(self, angles: np.ndarray, zeroed: np.ndarray) -> None:
        self.angles, self.zeroed = angles, zeroed


class OneStream:
    """One estimator as a batch of one stream: what a single env runs (``output`` is its own step's result)."""

    def __init__(self, estimator: Estimator) -> None:
        self.estimator = estimator
        self.output: Any = None

    def reset(self, index: Any = None) -> None:
        self.estimator.reset()
        self.output = None

    def step(self, u: np.ndarray, y: np.ndarray, index: Any = None) -> StreamRows:
        self.output = self.estimator.step(u[0], y[0])
        angles = np.asarray(self.output.angles, dtype=float).reshape(1, -1)
        return StreamRows(angles, np.asarray(self.output.zeroed, dtype=bool).reshape(1, -1))


class CopiedStreams:
    """n deep copies of an estimator that has no ``batch(n)``, stepped one after another."""

    def __init__(self, estimator: Estimator, n: int) -> None:
        self.copies = [OneStream(copy.deepcopy(estimator)) for _ in range(n)]

    def _rows(self, index: Any) -> list[int]:
        return list(range(len(self.copies))) if index is None else [int(i) for i in np.atleast_1d(index)]

    def reset(self, index: Any = None) -> None:
        for i in self._rows(index):
            self.copies[i].reset()

    def step(self, u: np.ndarray, y: np.ndarray, index: Any = None) -> StreamRows:
        out = [self.copies[i].step(u[k : k + 1], y[k : k + 1]) for k, i in enumerate(self._rows(index))]
        return StreamRows(np.concatenate([o.angles for o in out]), np.concatenate([o.zeroed for o in out]))


def estimator_streams(estimator: Estimator, n: int) -> Streams:
    """n independent streams of ``estimator``: its ``batch(n)`` (one call for all) or n copies of it."""
    batch = getattr(estimator, "batch", None)
    return batch(n) if callable(batch) else CopiedStreams(estimator, n)


def has_display() -> bool:
    """Whether a window can open here (always assumed off Linux; on Linux, DISPLAY or WAYLAND_DISPLAY)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class EstimatorInLoop:
    """The estimator the env runs every step (or the oracle), and what the controller is shown, for n legs.

    One env is the case n = 1 (its estimator as a :class:`OneStream`); a vector env steps its legs'
    rows in any subset. ``rows`` is None (every leg) or an int array of legs, and every array handed
    in has one row per leg in ``rows``. The arrays (``estimate``, ``shown``, ``previous``, ``zeroed``,
    ``u``, ``y``: one row per leg) are what the task observes.

    Args:
        streams: The estimator streams (:class:`Streams`), or None (oracle: the true angle is the estimate).
        n: Legs.
        n_joints, n_muscles, n_sensors: Sizes of the angles, excitations and readings.
        feedback: ``estimate`` shows the controller the estimate; ``truth`` shows the true angle while
            the estimator still runs on every step (its output stays in ``info``): the loop closed
            through the true angle with the estimator in its shadow.
    """

    def __init__(
        self, streams: Streams | None, n: int, n_joints: int, n_muscles: int, n_sensors: int, feedback: str
    ) -> None:
        self.streams = streams
        self.feedback = feedback
        self.estimate = np.zeros((n, n_joints))
        self.shown = np.zeros((n, n_joints))
        self.previous = np.zeros((n, n_joints))
        self.zeroed = np.zeros((n, n_sensors), dtype=bool)
        self.u = np.zeros((n, n_muscles))
        self.y = np.zeros((n, n_sensors))

    def reset(self, rows: np.ndarray | None, true_angles: np.ndarray) -> None:
        """New episodes: the streams' state reset, the estimate at the legs' true angles."""
        sel = slice(None) if rows is None else rows
        if self.streams is not None:
            self.streams.reset(rows)
        self.estimate[sel] = true_angles
        self.shown[sel] = true_angles
        self.previous[sel] = true_angles
        self.zeroed[sel] = False
        self.u[sel] = 0.0
        self.y[sel] = 0.0

    def update(self, rows: np.ndarray | None, u: np.ndarray, readings: np.ndarray, true_angles: np.ndarray) -> None:
        """One step's excitations and readings in: the new estimates."""
        sel = slice(None) if rows is None else rows
        if self.streams is None:
            self.estimate[sel] = true_angles
        else:
            out = self.streams.step(u, readings, rows)
            self.estimate[sel] = out.angles
            self.zeroed[sel] = out.zeroed
        self.shown[sel] = true_angles if self.feedback == "truth" and self.streams is not None else self.estimate[sel]
        self.u[sel] = u
        self.y[sel] = readings

    def mark(self, rows: np.ndarray | None) -> None:
        """Remember the shown angles as the previous ones (before a step, and at the end of a reset)."""
        sel = slice(None) if rows is None else rows
        self.previous[sel] = self.shown[sel]


@dataclass(frozen=True)
class EpisodeDraw:
    """What an episode's generator draws at its reset, in this order (see :func:`draw_episode`).

    Attributes:
        seed: The episode seed (starting posture, which sensors fail, sensor noise).
        targets: (episode_steps + 1, J) target angles [rad].
        schedule: The episode's faults, shifted by the warm-up (times from the reset), or None.
        warmup: (warmup_steps, M) babbling excitations of the warm-up.
    """

    seed: int
    targets: np.ndarray
    schedule: FaultSchedule | None
    warmup: np.ndarray


def draw_episode(
    rng: np.random.Generator, task: TrackingTask, faults: Any, target: Any, warmup_steps: int
) -> EpisodeDraw:
    """Draw one episode from its env's generator: episode seed, targets, faults (a callable draws), warm-up.

    Every tracking env (one env or a vector env's sub-env) starts its episodes here, so the same
    generator state gives the same episode.
    """
    seed = int(rng.integers(2**31))
    targets = task.draw_targets(rng, target)
    if callable(faults) and not isinstance(faults, FaultSchedule):
        faults = faults(rng)
        if faults is not None and not isinstance(faults, FaultSchedule):
            raise TypeError(f"the faults callable must return a FaultSchedule or None, got {type(faults).__name__}")
    schedule = None if faults is None else faults.shifted(warmup_steps * SAMPLE_DT)
    warm = babble(task.n_muscles, warmup_steps, rng, BabblingParams()) * task.spec.babbling_max
    return EpisodeDraw(seed, targets, schedule, warm)


def check_actions(action: Any, n_muscles: int, n: int | None = None) -> np.ndarray:
    """Excitations as float64 clipped to [0, 1]: (M,) for one env, (n, M) for n; NaN or inf is a ValueError."""
    u = np.asarray(action, dtype=float)
    shape = (n_muscles,) if n is None else (n, n_muscles)
    u = u.reshape(-1) if n is None else u
    if u.shape != shape or not np.all(np.isfinite(u)):
        what = f"{n_muscles} finite excitations" if n is None else f"shape {shape} (envs x muscles), finite"
        raise ValueError(f"action must be {what}, got {action}")
    return np.clip(u, 0.0, 1.0)


class KneeTrackingEnv(gym.Env):
    """Track target angles through the estimator (see the module docstring for spaces and reward).

    Args:
        model: Leg model name.
        estimator: An object with ``reset()``, ``step(u, y)`` and ``layout`` (deep-copied into this
            env); None runs in oracle mode (the controller sees the true angles). Paths and
            ``"shipped"`` are resolved by ``gym.make`` (:func:`testbed.experiments.envs.make_env`).
        target: ``steps``, ``sine`` or ``waypoints`` (drawn per episode from its seed), or an array
            (n, J) of target angles [rad] used as given (held at its last row past the end).
        faults: A :class:`testbed.faults.FaultSchedule` (times from the episode start), a callable
            that draws one per episode from the episode's ``numpy.random.Generator`` (for training
            under random faults), or None.
        episode_seconds: Episode length (``gym.make`` sets the time limit to match).
        leg_seed: The physical leg (fixes its sensors; use the estimator's training leg).
        ctrl_cost_weight: Weight of the effort cost.
        action_rate_weight: Weight of the action-rate (smoothness) cost, 0 for none.
        warmup_steps: Babbling steps before each episode so the estimator's state settles (>= 0).
        render_mode: ``"human"`` (PyBullet GUI; needs a display) or ``"rgb_array"``.
        feedback: ``estimate`` (default) or ``truth``: the observation shows the true angle while the
            estimator runs in the shadow (see :class:`EstimatorInLoop`).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": int(round(1 / SAMPLE_DT))}

    def __init__(
        self,
        model: str = "original",
        estimator: Estimator | None = None,
        *,
        target: str | np.ndarray = "waypoints",
        faults: FaultSchedule | Callable[[np.random.Generator], FaultSchedule] | None = None,
        episode_seconds: float = 30.0,
        leg_seed: int = 0,
        ctrl_cost_weight: float = 0.05,
        action_rate_weight: float = 0.0,
        warmup_steps: int = 50,
        render_mode: str | None = None,
        feedback: str = "estimate",
    ):
        self.spec_model = load_model(check_model_name(model))
        self.model = model
        self.episode_steps = episode_steps(episode_seconds)
        self.task = TrackingTask(
            self.spec_model,
            target,
            episode_steps=self.episode_steps,
            ctrl_cost_weight=ctrl_cost_weight,
            action_rate_weight=action_rate_weight,
        )
        self.target_kind = target
        self.faults = check_faults(faults)
        self.warmup_steps = check_warmup(warmup_steps)
        check_feedback(feedback)
        self.render_mode = _check_render_mode(render_mode)
        self.metadata = {**self.metadata, "render_modes": ["human", "rgb_array"] if has_display() else ["rgb_array"]}
        self.estimator = own_copy(estimator, self.spec_model)
        self.sensed = SensedLeg(self.spec_model, leg_seed, gui=render_mode == "human")
        self.leg = self.sensed.leg
        streams = None if self.estimator is None else OneStream(self.estimator)
        sizes = (self.sensed.n_joints, self.sensed.n_muscles, self.sensed.n_sensors)
        self.loop = EstimatorInLoop(streams, 1, *sizes, feedback)
        self.action_space = self.task.action_space()
        self.observation_space = self.task.observation_space()
        self._k: int | None = None  # steps into the episode; None before the first reset
        self._closed = False

    # ---------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._check_open("reset")
        target, faults = reset_options(options, self.faults)
        super().reset(seed=seed)
        draw = draw_episode(self.np_random, self.task, faults, target, self.warmup_steps)
        self.task.targets = draw.targets
        self.sensed.reset(draw.seed, draw.schedule, fault_seed=draw.seed, noise_seed=draw.seed)
        self.loop.reset(None, self.sensed.joint_angles())
        for u in draw.warmup:
            reading = self.sensed.step(u)
            self.loop.update(None, u[None], reading.readings[None], self.sensed.joint_angles())
        self.loop.mark(None)
        self._k = 0
        return self._observation(), self._info(self.task.target(0), self.task.zero_terms())

    def step(self, action):
        if self._k is None:
            self._check_open("step")
            raise gym.error.ResetNeeded("call reset() before step()")
        self._check_open("step")
        u = check_actions(action, self.sensed.n_muscles)
        target = self.task.target(self._k)
        previous = self.loop.u[0].copy()
        self.loop.mark(None)
        reading = self.sensed.step(u)
        self.loop.update(None, u[None], reading.readings[None], self.sensed.joint_angles())
        self._k += 1
        reward, terms = self.task.reward(self.sensed, target, u, previous)
        return self._observation(), reward, False, False, self._info(target, terms)

    def render(self):
        self._check_open("render")
        if self.render_mode == "rgb_array":
            return self.sensed.render_rgb()
        return None

    def close(self) -> None:
        """Disconnect the PyBullet world (idempotent); the env cannot be used afterwards."""
        self.sensed.close()
        self._closed = True

    ctrl_cost_weight = TaskWeight()  # the effort cost's weight
    action_rate_weight = TaskWeight()  # the action-rate cost's weight

    @property
    def last_estimate(self) -> Any:
        """What the estimator's ``step`` returned last (None in oracle mode or before the first step)."""
        return None if self.loop.streams is None else self.loop.streams.output

    def __deepcopy__(self, memo: dict) -> KneeTrackingEnv:
        raise TypeError(
            "KneeTrackingEnv cannot be deep-copied: it owns a PyBullet world that the copy would share; "
            "make another env with the same arguments (env.unwrapped.spec.make() for a registered id)"
        )

    def __reduce__(self):
        raise TypeError(
            "KneeTrackingEnv cannot be pickled: it owns a PyBullet world; pickle a factory instead (the env "
            "id and its keyword arguments, as gymnasium's and SB3's subprocess vector envs do)"
        )

    # ------------------------------------------------------------------------------------ inner
    def _check_open(self, what: str) -> None:
        if self._closed:
            raise gym.error.ClosedEnvironmentError(f"{what}() on a closed KneeTrackingEnv; make a new env")

    def _observation(self) -> np.ndarray:
        loop = self.loop
        return self.task.observe(self.task.target(self._k), loop.shown[0], loop.previous[0], loop.u[0], loop.zeroed[0])

    def _info(self, target: np.ndarray, terms: dict[str, Any]) -> dict[str, Any]:
        loop = self.loop
        info = self.task.info(
            self._k * SAMPLE_DT,
            target.copy(),
            self.sensed.joint_angles(),
            loop.estimate[0].copy(),
            terms,
            loop.y[0].copy(),
            self.sensed.fault_mask().copy(),
            loop.zeroed[0].copy(),
        )
        info["zeroed_fraction"] = float(info["zeroed_fraction"])
        return info


def episode_steps(seconds: Any) -> int:
    """Steps of an episode of ``seconds`` (a positive number of 0.1 s steps, else a ValueError)."""
    try:
        value = float(seconds)
    except (TypeError, ValueError):
        value = float("nan")
    steps = int(round(value / SAMPLE_DT)) if np.isfinite(value) else 0
    if isinstance(seconds, bool) or steps < 1:
        raise ValueError(
            f"episode_seconds must be a positive number of seconds (at least one {SAMPLE_DT:g} s step), got {seconds!r}"
        )
    return steps


def check_warmup(warmup_steps: Any) -> int:
    """The warm-up steps as an int >= 0 (else a ValueError)."""
    if isinstance(warmup_steps, bool) or not isinstance(warmup_steps, (int, np.integer)) or warmup_steps < 0:
        raise ValueError(f"warmup_steps must be an int >= 0, got {warmup_steps!r}")
    return int(warmup_steps)


def check_feedback(feedback: Any) -> str:
    """``estimate`` or ``truth`` (else a ValueError)."""
    if feedback not in FEEDBACK:
        raise ValueError(f"unknown feedback {feedback!r}; valid: {', '.join(FEEDBACK)}")
    return feedback


def check_faults(faults: Any) -> Any:
    """A :class:`FaultSchedule`, a callable drawing one per episode, or None (else a TypeError)."""
    if faults is not None and not (isinstance(faults, FaultSchedule) or callable(faults)):
        raise TypeError(f"faults must be a FaultSchedule, a callable or None, got {type(faults).__name__}")
    return faults


def _check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in KneeTrackingEnv.metadata["render_modes"]:
        raise ValueError(f"unknown render_mode {render_mode!r}; valid: human, rgb_array")
    if render_mode == "human" and not has_display():
        raise ValueError(
            "render_mode='human' opens the PyBullet GUI, which needs a display, and none is set (DISPLAY and "
            "WAYLAND_DISPLAY are empty); on a headless machine use render_mode='rgb_array' and save the frames"
        )
    return render_mode


def reset_options(options: dict[str, Any] | None, faults: Any) -> tuple[Any, Any]:
    """``(target, faults)`` of this episode from ``reset(options=...)`` (None: the constructor's)."""
    if options is None:
        return None, faults
    if not isinstance(options, dict):
        raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; valid: {', '.join(RESET_OPTIONS)}")
    return options.get("target"), check_faults(options["faults"]) if "faults" in options else faults


def own_copy(estimator: Any, spec: Any) -> Any:
    """The env's own deep copy of an estimator object, after checking it fits the model's sensors."""
    if estimator is None:
        return None
    if isinstance(estimator, (str, os.PathLike)):
        raise TypeError(
            f"KneeTrackingEnv takes an estimator object, got {estimator!r}; for an artifact path or 'shipped' "
            "use gym.make(env_id, estimator=...) or testbed.experiments.envs.make_env"
        )
    if not (callable(getattr(estimator, "reset", None)) and callable(getattr(estimator, "step", None))):
        raise TypeError(f"the estimator needs reset() and step(u, y) methods; got a {type(estimator).__name__}")
    _check_layout(estimator, spec.muscle_names, spec.sensor_counts)
    try:
        return copy.deepcopy(estimator)
    except Exception as exc:  # noqa: BLE001 - any object may refuse to be copied
        raise TypeError(
            f"the estimator ({type(estimator).__name__}) cannot be deep-copied ({type(exc).__name__}: {exc}); "
            "the env keeps its own copy so that vector envs never share an estimator's state"
        ) from None


def _check_layout(estimator: Any, muscles: tuple[str, ...], counts: tuple[int, ...]) -> None:
    theirs = getattr(estimator, "layout", None)
    if theirs is None:
        raise ValueError("the estimator has no 'layout'; it must say which sensors it was trained on")
    theirs_m, theirs_c = tuple(getattr(theirs, "muscles", ())), tuple(getattr(theirs, "counts", ()))
    if (theirs_m, theirs_c) != (muscles, counts):
        raise ValueError(
            f"estimator layout {dict(zip(theirs_m, theirs_c, strict=False))} does not match the env's sensors "
            f"{dict(zip(muscles, counts, strict=True))}"
        )
