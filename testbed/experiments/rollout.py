"""The one loop over env steps: an env and a controller in, the episode's arrays out.

Every closed-loop study runs its episodes here: tracking episodes and the grid
(:func:`testbed.experiments.tracking.run_episode`), the soak, closed-loop data collection
(:func:`testbed.experiments.training.collect_closed_loop`) and the benchmarks that score or diagnose
the loop (``benchmarks/tune_pid.py``, ``benchmarks/diagnose_loop.py``)::

    env = KneeTrackingEnv("original", estimator, faults=FaultSchedule([(10.0, "offset", 0.3)]))
    episode = rollout(env, PIDController("original"), seed=3)
    episode.true, episode.estimate, episode["fault_mask"], episode.rmse_deg(start=10.0)

A controller is anything with stable-baselines3's ``predict(obs, deterministic=True) -> (action,
state)`` (and optionally ``reset()``, called after the env's reset): the PID, a loaded SB3 policy,
:class:`OpenLoop` for a fixed excitation sequence. Every value of the step's ``info`` that is a number
or an array is kept, as one row per step, with the action (float64), the reward and the observation
after the step. The arrays are allocated and filled at the first step, so a long run's memory does
not grow while it runs (the soak measures that).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

OnStep = Callable[[int, np.ndarray, float, dict[str, Any]], None]


class OpenLoop:
    """A controller that plays a fixed sequence of excitations (one row per step), whatever it observes."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions)
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        if self._k >= len(self.actions):
            raise IndexError(f"OpenLoop has {len(self.actions)} actions; asked for step {self._k + 1}")
        action = self.actions[self._k]
        self._k += 1
        return action, state


@dataclass
class Rollout:
    """One episode, step by step: ``arrays[name]`` has one row per step.

    Names: ``action``, ``reward``, ``obs`` (after the step) and every numeric ``info`` key of the
    tracking env (``time``, ``target``, ``true_angles``, ``estimated_angles``, ``tracking_error_deg``,
    ``reward_tracking``, ``reward_effort``, ``readings``, ``fault_mask``, ``zeroed``,
    ``zeroed_fraction``, and whatever a wrapper adds).
    """

    arrays: dict[str, np.ndarray]
    first_obs: np.ndarray
    first_info: dict[str, Any]
    frames: list[np.ndarray] = field(default_factory=list)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.arrays:
            raise KeyError(f"no {name!r} in this rollout; it has: {', '.join(self.arrays)}")
        return self.arrays[name]

    def __len__(self) -> int:
        return len(self.arrays["reward"])

    @property
    def time(self) -> np.ndarray:
        return self["time"]

    @property
    def target(self) -> np.ndarray:
        """(T, J) the target each step's error was measured against [rad]."""
        return self["target"]

    @property
    def true(self) -> np.ndarray:
        return self["true_angles"]

    @property
    def estimate(self) -> np.ndarray:
        return self["estimated_angles"]

    @property
    def action(self) -> np.ndarray:
        return self["action"]

    def rmse_deg(self, start: float = 0.0) -> np.ndarray:
        """Tracking RMSE per joint (true angle against target) over the steps after ``start`` s."""
        keep = self.time > start
        if not keep.any():
            return np.full(self.true.shape[1], np.nan)
        return np.degrees(np.sqrt(np.mean((self.true[keep] - self.target[keep]) ** 2, axis=0)))


def rollout(
    env: Any,
    controller: Any,
    *,
    seed: int | None = None,
    steps: int | None = None,
    options: dict[str, Any] | None = None,
    fields: Sequence[str] | None = None,
    on_step: OnStep | None = None,
    frames_every: int = 0,
    progress: bool | str = False,
) -> Rollout:
    """Reset ``env`` with ``seed`` and run ``controller`` for ``steps`` steps (or until the episode ends).

    Args:
        env: A gymnasium env (the tracking env, raw or wrapped).
        controller: ``predict(obs, deterministic=True) -> (action, state)``; ``reset()`` if it has one.
        seed: The reset's seed.
        steps: Steps to run; default the env's ``episode_steps``. The loop also stops when the env
            terminates or truncates.
        options: Passed to ``env.reset``.
        fields: Info keys to keep (default all numeric ones); ``action``, ``reward`` and ``obs`` always.
        on_step: Called as ``on_step(k, obs, reward, info)`` after each step (for what the info does
            not hold: an estimator's internal state, the process's memory).
        frames_every: Render a frame every this many steps (0: none).
        progress: Show a progress bar (a string is its label).
    """
    obs, first_info = env.reset(seed=seed, options=options)
    if callable(getattr(controller, "reset", None)):
        controller.reset()
    n = int(getattr(env.unwrapped, "episode_steps", 0) if steps is None else steps)
    if n < 1:
        raise ValueError(f"a rollout needs at least one step; got steps={steps!r} for {type(env.unwrapped).__name__}")
    first_obs, frames, rows = obs, [], _Rows(n, fields)
    bar = tqdm(total=n, desc=progress if isinstance(progress, str) else "rollout", unit="step", disable=not progress)
    bar_every = max(1, n // 200)
    with bar:
        for k in range(n):
            action, _ = controller.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            rows.add(k, np.asarray(action, dtype=float), obs, float(reward), info)
            if on_step is not None:
                on_step(k, obs, reward, info)
            if frames_every and k % frames_every == 0:
                frames.append(env.render())
            if (k + 1) % bar_every == 0:
                bar.update(bar_every)
            if terminated or truncated:
                break
        bar.update(rows.done - bar.n)
    return Rollout(rows.arrays(), first_obs, first_info, frames)


class _Rows:
    """Preallocated per-step arrays, made (and their memory touched) at the first step."""

    def __init__(self, n: int, fields: Sequence[str] | None) -> None:
        self.n, self.fields, self.done = n, None if fields is None else set(fields), 0
        self._arrays: dict[str, np.ndarray] = {}

    def add(self, k: int, action: np.ndarray, obs: Any, reward: float, info: dict[str, Any]) -> None:
        values = {"action": action, "reward": reward, "obs": obs}
        for key, value in info.items():
            if (self.fields is None or key in self.fields) and _numeric(value):
                values[key] = value
        if k == 0:
            for key, value in values.items():
                arr = np.asarray(value)
                fill = False if arr.dtype == bool else (np.nan if arr.dtype.kind in "fc" else 0)
                self._arrays[key] = np.full((self.n, *arr.shape), fill, dtype=arr.dtype)
        for key, value in values.items():
            self._arrays[key][k] = value
        self.done = k + 1

    def arrays(self) -> dict[str, np.ndarray]:
        return {key: arr[: self.done] for key, arr in self._arrays.items()}


def _numeric(value: Any) -> bool:
    if isinstance(value, (bool, int, float, np.number, np.bool_)):
        return True
    return isinstance(value, np.ndarray) and value.dtype.kind in "biuf"
