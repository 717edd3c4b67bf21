"""Gymnasium environments: track joint-angle targets with the leg, seeing only the estimator's output.

The controller never sees the true angle (unless the env runs in oracle mode): each 10 Hz step the
leg moves, its soft sensors are read (with whatever faults the schedule has switched on), and the
estimator handed to the env turns control input and readings into an angle estimate. The reward is
computed from the true angle.

Registered ids (on ``import testbed``):

- ``softleg/KneeTracking-v0`` (``original``), ``softleg/KneeTrackingRFLB-v0`` (``rflb``): the knee;
- ``softleg/HipKneeTracking-v0`` (``six_muscle``): hip and knee.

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

Action: muscle excitations, ``Box(0, 1, (M,), float32)``.

Reward: ``-tracking - effort`` with ``tracking = mean_j |q_j - q*_j| / range_j`` (true angles) and
``effort = ctrl_cost_weight * mean(u^2)``; both terms (negated, as added to the reward) and the
tracking error in degrees are in ``info`` together with the true angle, the estimate, the sensor
readings, the true fault mask and the detector's zeroing mask.

Each episode starts with a warm-up of ``warmup_steps`` babbling steps (not part of the episode) so
that the estimator's LSTM state has forgotten its initial condition, as the paper's evaluation
ignores the first 50 steps. Fault times are measured from the end of the warm-up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from testbed.babbling import BabblingParams, babble
from testbed.faults import FaultSchedule
from testbed.models import load_model
from testbed.plant import SAMPLE_DT
from testbed.sensed import SensedLeg

TARGET_KINDS = ("steps", "sine", "waypoints")


class Estimator(Protocol):
    """What the env needs of an estimator (``estimators.GracefulDegradationEstimator`` is one)."""

    layout: Any

    def reset(self) -> None: ...

    def step(self, u_t: np.ndarray, y_t: np.ndarray) -> Any:
        """Return an object with ``angles`` (J,) and ``zeroed`` (S,) bool."""
        ...


def make_targets(
    kind: str, n_steps: int, limits: np.ndarray, rng: np.random.Generator, margin_deg: float = 10.0
) -> np.ndarray:
    """Target angles (n_steps, J) [rad] inside ``limits`` (J, 2), ``margin_deg`` away from the stops.

    ``steps``: random levels held 3-6 s; ``sine``: a random-amplitude, random-frequency (0.05-0.2 Hz)
    sinusoid about the middle of the range; ``waypoints``: random points 2-5 s apart joined by
    smooth (cosine) transitions.
    """
    if kind not in TARGET_KINDS:
        raise ValueError(f"unknown target {kind!r}; valid targets: {', '.join(TARGET_KINDS)}")
    margin = np.radians(margin_deg)
    lo, hi = limits[:, 0] + margin, limits[:, 1] - margin
    t = np.arange(n_steps) * SAMPLE_DT
    out = np.empty((n_steps, len(limits)))
    for j in range(len(limits)):
        if kind == "sine":
            mid, half = (lo[j] + hi[j]) / 2, (hi[j] - lo[j]) / 2
            amp = rng.uniform(0.4, 1.0) * half
            freq, phase = rng.uniform(0.05, 0.2), rng.uniform(0, 2 * np.pi)
            out[:, j] = mid + amp * np.sin(2 * np.pi * freq * t + phase)
            continue
        hold = (3.0, 6.0) if kind == "steps" else (2.0, 5.0)
        knots_t, knots_v = [0.0], [rng.uniform(lo[j], hi[j])]
        horizon = t[-1] if n_steps else 0.0
        while knots_t[-1] <= horizon:
            knots_t.append(knots_t[-1] + rng.uniform(*hold))
            knots_v.append(rng.uniform(lo[j], hi[j]))
        idx = np.searchsorted(knots_t, t, side="right") - 1
        if kind == "steps":
            out[:, j] = np.asarray(knots_v)[idx]
        else:
            k0 = np.clip(idx, 0, len(knots_t) - 2)
            t0, t1 = np.asarray(knots_t)[k0], np.asarray(knots_t)[k0 + 1]
            w = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - t0) / (t1 - t0), 0, 1))
            out[:, j] = np.asarray(knots_v)[k0] * (1 - w) + np.asarray(knots_v)[k0 + 1] * w
    return out


class KneeTrackingEnv(gym.Env):
    """Track target angles through the estimator (see the module docstring for spaces and reward).

    Args:
        model: Leg model name.
        estimator: An object with ``reset()``, ``step(u, y)`` and ``layout``; None runs in oracle mode
            (the controller sees the true angles).
        target: ``steps``, ``sine`` or ``waypoints`` (drawn per episode from its seed), or an array
            (n, J) of target angles [rad] used as given (held at its last row past the end).
        faults: A :class:`testbed.faults.FaultSchedule` (times from the episode start), a callable
            that draws one per episode from the episode's ``numpy.random.Generator`` (for training
            under random faults), or None.
        episode_seconds: Episode length (the registered ids set ``max_episode_steps`` to match).
        leg_seed: The physical leg (fixes its sensors; use the estimator's training leg).
        ctrl_cost_weight: Weight of the effort cost.
        warmup_steps: Babbling steps before each episode so the estimator's state settles.
        render_mode: ``"human"`` (PyBullet GUI) or ``"rgb_array"``.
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
        warmup_steps: int = 50,
        render_mode: str | None = None,
    ):
        if isinstance(target, str) and target not in TARGET_KINDS:
            raise ValueError(f"unknown target {target!r}; valid targets: {', '.join(TARGET_KINDS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: human, rgb_array")
        if faults is not None and not (isinstance(faults, FaultSchedule) or callable(faults)):
            raise TypeError(f"faults must be a FaultSchedule, a callable or None, got {type(faults).__name__}")
        self.spec_model = load_model(model)
        self.model = model
        self.render_mode = render_mode
        if estimator is not None:
            _check_layout(estimator, self.spec_model.muscle_names, self.spec_model.sensor_counts)
        self.sensed = SensedLeg(self.spec_model, leg_seed, gui=render_mode == "human")
        self.leg = self.sensed.leg
        self.estimator = estimator
        self.target_kind = target
        self.faults = faults
        self.episode_steps = int(round(episode_seconds / SAMPLE_DT))
        self.ctrl_cost_weight = float(ctrl_cost_weight)
        self.warmup_steps = int(warmup_steps)
        limits = self.spec_model.limits
        self._mid = limits.mean(axis=1)
        self._half = (limits[:, 1] - limits[:, 0]) / 2
        J, M = self.leg.n_joints, self.leg.n_muscles
        self.action_space = spaces.Box(0.0, 1.0, (M,), np.float32)
        high = np.full(3 * J + M + 1, 5.0, np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._targets = np.zeros((self.episode_steps + 1, J))
        self._k = 0

    # ---------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        episode_seed = int(rng.integers(2**31))
        J, M = self.leg.n_joints, self.leg.n_muscles
        if isinstance(self.target_kind, str):
            self._targets = make_targets(self.target_kind, self.episode_steps + 1, self.spec_model.limits, rng)
        else:
            given = np.asarray(self.target_kind, dtype=float).reshape(len(self.target_kind), -1)
            if given.shape[1] != J:
                raise ValueError(f"target array must have shape (n, {J}), got {given.shape}")
            idx = np.minimum(np.arange(self.episode_steps + 1), len(given) - 1)
            self._targets = given[idx]
        warm_seconds = self.warmup_steps * SAMPLE_DT
        faults = self.faults(rng) if callable(self.faults) else self.faults
        schedule = None if faults is None else faults.shifted(warm_seconds)
        self.sensed.reset(episode_seed, schedule, fault_seed=episode_seed, noise_seed=episode_seed)
        if self.estimator is not None:
            self.estimator.reset()
        warm = babble(M, self.warmup_steps, rng, BabblingParams()) * self.spec_model.babbling_max
        self._estimate = self.leg.joint_angles()
        self._zeroed = np.zeros(self.sensed.n_sensors, bool)
        self._y = np.zeros(self.sensed.n_sensors)
        for u in warm:
            self._sense(u)
        self._prev_estimate = self._estimate.copy()
        self._prev_u = warm[-1] if len(warm) else np.zeros(M)
        self._k = 0
        return self._obs(), self._info(np.zeros(J), 0.0, 0.0)

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=float).reshape(-1), 0.0, 1.0)
        if u.shape != (self.leg.n_muscles,) or not np.all(np.isfinite(u)):
            raise ValueError(f"action must be {self.leg.n_muscles} finite excitations, got {action}")
        target = self._target()
        self._prev_estimate = self._estimate.copy()
        self._sense(u)
        self._prev_u = u
        self._k += 1
        true = self.leg.joint_angles()
        error = true - target
        tracking = float(np.mean(np.abs(error) / (2 * self._half)))
        effort = self.ctrl_cost_weight * float(np.mean(u**2))
        reward = -tracking - effort
        return self._obs(), reward, False, False, self._info(error, -tracking, -effort)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.leg.render_rgb()
        return None

    def close(self) -> None:
        self.sensed.close()

    # ------------------------------------------------------------------------------------ inner
    def _sense(self, u: np.ndarray) -> None:
        y = self.sensed.step(u).readings
        if self.estimator is None:
            self._estimate = self.leg.joint_angles()
        else:
            est = self.estimator.step(u, y)
            self._estimate = np.asarray(est.angles, dtype=float).reshape(-1)
            self._zeroed = np.asarray(est.zeroed, dtype=bool).reshape(-1)
        self._y = y

    def _target(self) -> np.ndarray:
        """The target of the coming step (held at the last one past ``episode_seconds``)."""
        return self._targets[min(self._k, len(self._targets) - 1)]

    def _obs(self) -> np.ndarray:
        target = self._target()
        parts = [
            (target - self._mid) / self._half,
            (self._estimate - self._mid) / self._half,
            (self._estimate - self._prev_estimate) / self._half,
            self._prev_u,
            [self._zeroed.mean()],
        ]
        return np.clip(np.concatenate(parts), -5.0, 5.0).astype(np.float32)

    def _info(self, error: np.ndarray, tracking: float, effort: float) -> dict[str, Any]:
        return {
            "time": self._k * SAMPLE_DT,
            "target": self._target().copy(),
            "true_angles": self.leg.joint_angles(),
            "estimated_angles": self._estimate.copy(),
            "tracking_error_deg": np.degrees(np.abs(error)),
            "reward_tracking": tracking,
            "reward_effort": effort,
            "readings": self._y.copy(),
            "fault_mask": self.sensed.fault_mask().copy(),
            "zeroed": self._zeroed.copy(),
            "zeroed_fraction": float(self._zeroed.mean()),
        }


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
