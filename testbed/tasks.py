"""The tracking task: targets, observation, reward and info (dm_control's ``Task``, apart from the leg).

:class:`TrackingTask` knows what the controller should do and how well it did; it holds no plant and
no estimator. It reads the leg only through :class:`testbed.sensed.SensedLeg`'s getters
(``joint_angles()``) and the estimate only through :class:`Feedback`'s (``angles()``,
``previous_angles()``, ``previous_action()``, ``zeroed()``). :class:`testbed.envs.KneeTrackingEnv`
composes it with a sensed leg and an estimator.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from testbed.models import ModelSpec
from testbed.plant import SAMPLE_DT

TARGET_KINDS = ("steps", "sine", "waypoints")
OBS_CLIP = 5.0  # every observation entry is scaled to about [-1, 1]; this bound is never reached in range
REWARD_TERMS = ("reward_tracking", "reward_effort", "reward_action_rate")  # the reward's terms in ``info``


def check_weight(value: Any, name: str) -> float:
    """A reward weight as a float >= 0 (else a ValueError naming it)."""
    try:
        weight = float(value)
    except (TypeError, ValueError):
        weight = float("nan")
    if isinstance(value, bool) or not (np.isfinite(weight) and weight >= 0):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    return weight


class TaskWeight:
    """An env attribute that reads and writes its ``task``'s reward weight of the same name (checked by
    :func:`check_weight`), so that setting it on the env (or by a vector env's ``set_attr``) changes the
    reward from the next step on."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.__doc__ = f"The task's ``{name}`` (setting it changes the reward from the next step on)."

    def __get__(self, env: Any, owner: type | None = None) -> Any:
        return self if env is None else getattr(env.task, self.name)

    def __set__(self, env: Any, value: float) -> None:
        setattr(env.task, self.name, check_weight(value, self.name))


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


class Feedback(Protocol):
    """What the task reads of the estimate in the loop (the env's :class:`testbed.envs.EstimatorInLoop`)."""

    def angles(self) -> np.ndarray:
        """(J,) the angle the controller is shown now [rad]."""
        ...

    def previous_angles(self) -> np.ndarray:
        """(J,) the angle it was shown one step earlier [rad]."""
        ...

    def previous_action(self) -> np.ndarray:
        """(M,) the excitations applied in the last step."""
        ...

    def zeroed(self) -> np.ndarray:
        """(S,) bool: readings the detector removes now."""
        ...


class LegState(Protocol):
    """What the task reads of the leg (:class:`testbed.sensed.SensedLeg` is one)."""

    def joint_angles(self) -> np.ndarray: ...


class TrackingTask:
    """Track target joint angles: targets per episode, observation, reward and its terms.

    Args:
        spec: The leg model (joint limits, muscles).
        target: ``steps``, ``sine`` or ``waypoints`` (drawn per episode from the env's generator), or
            an array (n, J) of target angles [rad] used as given (held at its last row past the end).
        episode_steps: Steps per episode (targets are drawn for one more, the last observation's).
        ctrl_cost_weight: Weight of the effort cost ``mean(u^2)``.
        action_rate_weight: Weight of the action-rate cost ``mean((u - u_prev)^2)`` (0: none), a
            smoothness penalty: a jittery policy drives the leg at frequencies the sensors' delay
            makes the estimate over-read.
    """

    def __init__(
        self,
        spec: ModelSpec,
        target: str | np.ndarray = "waypoints",
        *,
        episode_steps: int,
        ctrl_cost_weight: float = 0.05,
        action_rate_weight: float = 0.0,
    ) -> None:
        self.spec = spec
        self.n_joints, self.n_muscles = len(spec.joints), len(spec.muscle_names)
        self.target_spec = self._check_target(target)
        self.episode_steps = int(episode_steps)
        self.ctrl_cost_weight = check_weight(ctrl_cost_weight, "ctrl_cost_weight")
        self.action_rate_weight = check_weight(action_rate_weight, "action_rate_weight")
        limits = spec.limits
        self._mid = limits.mean(axis=1)
        self._half = (limits[:, 1] - limits[:, 0]) / 2
        self._targets = np.zeros((self.episode_steps + 1, self.n_joints))

    def _check_target(self, target: Any) -> str | np.ndarray:
        if isinstance(target, str):
            if target not in TARGET_KINDS:
                raise ValueError(f"unknown target {target!r}; valid targets: {', '.join(TARGET_KINDS)}")
            return target
        given = np.asarray(target, dtype=float)
        given = given.reshape(len(given), -1) if given.ndim else given
        if given.ndim != 2 or given.shape[1] != self.n_joints or len(given) == 0:
            raise ValueError(f"target array must have shape (n, {self.n_joints}), got {np.shape(target)}")
        if not np.isfinite(given).all():
            raise ValueError("target array must be finite")
        return given

    # ------------------------------------------------------------------------------------ spaces
    def action_space(self) -> spaces.Box:
        """Muscle excitations, ``Box(0, 1, (M,), float32)``."""
        return spaces.Box(0.0, 1.0, (self.n_muscles,), np.float32)

    def observation_space(self) -> spaces.Box:
        """``Box(-5, 5, (3J + M + 1,), float32)`` (see :mod:`testbed.envs` for the layout)."""
        high = np.full(3 * self.n_joints + self.n_muscles + 1, OBS_CLIP, np.float32)
        return spaces.Box(-high, high, dtype=np.float32)

    # ------------------------------------------------------------------------------------ episode
    def draw_targets(self, rng: np.random.Generator, target: str | np.ndarray | None = None) -> np.ndarray:
        """The targets (episode_steps + 1, J) of one episode: drawn from ``rng`` for a kind, indexed for an array.

        Args:
            rng: The episode's generator (a kind draws from it; an array does not).
            target: This episode's target instead of the constructor's.
        """
        spec = self.target_spec if target is None else self._check_target(target)
        n = self.episode_steps + 1
        if isinstance(spec, str):
            return make_targets(spec, n, self.spec.limits, rng)
        return spec[np.minimum(np.arange(n), len(spec) - 1)]

    def reset(self, rng: np.random.Generator, target: str | np.ndarray | None = None) -> None:
        """Targets of a new episode (:meth:`draw_targets`), held for :meth:`target`."""
        self.targets = self.draw_targets(rng, target)

    @property
    def targets(self) -> np.ndarray:
        """(episode_steps + 1, J) the current episode's targets [rad] (set by :meth:`reset` or by an env)."""
        return self._targets

    @targets.setter
    def targets(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=float)
        if value.shape != (self.episode_steps + 1, self.n_joints):
            raise ValueError(f"targets must have shape ({self.episode_steps + 1}, {self.n_joints}), got {value.shape}")
        self._targets = value

    def target(self, k: int) -> np.ndarray:
        """(J,) the target of step ``k`` (0-based), held at the last one past the episode."""
        return self._targets[min(k, len(self._targets) - 1)]

    def observation(self, k: int, feedback: Feedback) -> np.ndarray:
        """The observation before step ``k``: its target, the shown angle and its change, the last action,
        the fraction of readings being removed (see the table in :mod:`testbed.envs`)."""
        return self.observe(
            self.target(k), feedback.angles(), feedback.previous_angles(), feedback.previous_action(), feedback.zeroed()
        )

    def observe(
        self, target: np.ndarray, angles: np.ndarray, previous: np.ndarray, action: np.ndarray, zeroed: np.ndarray
    ) -> np.ndarray:
        """The observation from arrays, for one env ((J,), (M,), (S,)) or many (a leading axis on each).

        Args:
            target: The step's target angles [rad].
            angles: The angles the controller is shown [rad].
            previous: The angles it was shown one step earlier [rad].
            action: The last excitations.
            zeroed: Bool, the readings the detector removes now.
        """
        parts = [
            (target - self._mid) / self._half,
            (angles - self._mid) / self._half,
            (angles - previous) / self._half,
            action,
            zeroed.mean(axis=-1, keepdims=True),
        ]
        return np.clip(np.concatenate(parts, axis=-1), -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def reward(
        self, leg: LegState, target: np.ndarray, u: np.ndarray, previous: np.ndarray | None = None
    ) -> tuple[float, dict[str, Any]]:
        """The reward of a step from the *true* angle after it, and its terms.

        Args:
            leg: The leg after the step.
            target: The step's target angles.
            u: The step's excitations.
            previous: The excitations of the step before (the observation's last action); needed
                when ``action_rate_weight`` > 0.

        Returns:
            ``(reward, terms)``: ``reward = -tracking - effort - action_rate`` with ``tracking = mean_j
            |q_j - q*_j| / range_j``, ``effort = ctrl_cost_weight * mean(u^2)`` and ``action_rate =
            action_rate_weight * mean((u - previous)^2)``; ``terms`` holds ``reward_tracking``,
            ``reward_effort`` and ``reward_action_rate`` (negated, as added) and ``tracking_error_deg`` (J,).
        """
        reward, terms = self.rewards(leg.joint_angles(), target, u, previous)
        scalars = {key: float(terms[key]) for key in REWARD_TERMS}
        return float(reward), {**terms, **scalars}

    def rewards(
        self, true: np.ndarray, target: np.ndarray, u: np.ndarray, previous: np.ndarray | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """:meth:`reward` from arrays: true angles and targets (..., J), excitations (..., M).

        Returns:
            ``(reward, terms)`` with the leading shape of the inputs (0-d for one env).
        """
        error = true - target
        tracking = np.mean(np.abs(error) / (2 * self._half), axis=-1)
        effort = self.ctrl_cost_weight * np.mean(u**2, axis=-1)
        reward = -tracking - effort
        if self.action_rate_weight > 0:
            if previous is None:
                raise ValueError("action_rate_weight > 0 needs the previous action")
            rate = -self.action_rate_weight * np.mean((u - previous) ** 2, axis=-1)
            reward = reward + rate
        else:
            rate = np.zeros_like(effort)
        terms = {
            "tracking_error_deg": np.degrees(np.abs(error)),
            "reward_tracking": -tracking,
            "reward_effort": -effort,
            "reward_action_rate": rate,
        }
        return reward, terms

    def zero_terms(self, n: int | None = None) -> dict[str, Any]:
        """The reward terms of a reset (no step taken); with ``n``, for n envs at once."""
        if n is None:
            return {"tracking_error_deg": np.zeros(self.n_joints), **{key: 0.0 for key in REWARD_TERMS}}
        return {"tracking_error_deg": np.zeros((n, self.n_joints)), **{key: np.zeros(n) for key in REWARD_TERMS}}

    def info(
        self,
        time: Any,
        target: np.ndarray,
        true: np.ndarray,
        estimate: np.ndarray,
        terms: dict[str, Any],
        readings: np.ndarray,
        fault_mask: np.ndarray,
        zeroed: np.ndarray,
    ) -> dict[str, Any]:
        """A step's ``info`` (see :mod:`testbed.envs`) from arrays of one env or of many (a leading axis).

        The arrays are put in as given: pass copies of anything that changes in place later.
        """
        return {
            "time": time,
            "target": target,
            "true_angles": true,
            "estimated_angles": estimate,
            **terms,
            "readings": readings,
            "fault_mask": fault_mask,
            "zeroed": zeroed,
            "zeroed_fraction": zeroed.mean(axis=-1),
        }
