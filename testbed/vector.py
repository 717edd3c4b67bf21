"""A vector env: N tracking envs stepped as one, in one process (a gymnasium ``VectorEnv``).

:class:`KneeTrackingVectorEnv` is N :class:`testbed.envs.KneeTrackingEnv` s whose legs, sensors and
estimator streams are batched: the legs are a :class:`testbed.sensed.SensedLegBatch` (one-joint legs
share PyBullet bodies), every step is one sensor call and **one estimator call for all N** (the
estimator's ``batch(n)``, each stream its own LSTM state, TDFNN window and detector state), and the
task's observation and reward run over arrays. Each sub-env draws its episodes from its own
generator in the order :func:`testbed.envs.draw_episode` fixes, so with the same seeds sub-env i
runs the episodes of the i-th of N separate envs (``gym.make_vec(..., vectorization_mode="sync")``):
the same observations, rewards and infos bit for bit in oracle mode, and within the estimator's
float32 rounding with one (a stream of a batch of N runs its matrix products over N rows, see
``estimators.EstimatorBatch``).

Made by ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", ...)`` (the ids'
default vectorization), which takes every keyword ``gym.make`` takes (the estimator as an object, a
path or ``"shipped"``, ``fault_detection``, ``faults``, ``target``, ``episode_seconds``, ...) and
resolves the estimator in :mod:`testbed.experiments.envs`; this core module takes estimator objects
only. ``faults`` may also be a list of N (one schedule, callable or None per sub-env).

Gymnasium's vector API as :class:`gymnasium.vector.SyncVectorEnv` gives it:

- ``reset(seed=s)`` seeds sub-env i with ``s + i``; ``reset(seed=[...])`` one seed each; ``None``
  keeps each sub-env's generator (or seeds it from entropy the first time). ``options`` go to every
  sub-env reset (``target``, ``faults``; see :class:`testbed.envs.KneeTrackingEnv`), and
  ``options={"reset_mask": mask}`` resets only the masked sub-envs.
- Autoreset (``metadata["autoreset_mode"]``, the constructor's ``autoreset_mode``): ``NEXT_STEP``
  (gymnasium's default) returns a sub-env's last step with ``truncated`` set, and its next ``step``
  resets it (reward 0, its action ignored, the reset's observation and info); ``SAME_STEP`` resets
  it in the step that ends it and puts the last observation and info into ``info["final_obs"]`` and
  ``info["final_info"]`` (what SB3 needs); ``DISABLED`` leaves the reset to the caller
  (``reset_mask``).
- Episodes end by truncation at ``episode_seconds`` (never by termination).
- ``info`` is a dict of arrays with one row per sub-env and a ``_key`` bool mask for each key (the
  rows of sub-envs that returned that key), with the single env's per-step keys.

The vector env owns PyBullet worlds: ``copy.deepcopy`` and ``pickle`` raise ``TypeError``; it does not
render (use ``vectorization_mode="sync"`` with ``render_mode="rgb_array"`` for frames).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import error
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from testbed.envs import (
    EstimatorInLoop,
    check_actions,
    check_faults,
    check_feedback,
    check_warmup,
    draw_episode,
    episode_steps,
    estimator_streams,
    own_copy,
    reset_options,
)
from testbed.models import check_model_name, load_model
from testbed.plant import SAMPLE_DT
from testbed.sensed import SensedLegBatch
from testbed.tasks import TaskWeight, TrackingTask

__all__ = ["KneeTrackingVectorEnv"]

_PER_ENV_ATTRS = ("np_random", "np_random_seed")
_KEEP = object()  # reset options without "faults": keep each sub-env's own


class KneeTrackingVectorEnv(VectorEnv):
    """N tracking envs in one process, stepped together (see the module docstring).

    Args:
        num_envs: Number of sub-envs N (>= 1).
        model: Leg model name.
        estimator: An estimator object (deep-copied once; its ``batch(N)`` streams, or N copies of it
            if it has none), or None (oracle mode).
        target: As :class:`testbed.envs.KneeTrackingEnv`.
        faults: A schedule, a callable drawing one per episode from the episode's generator, None, or
            a list of N of those (one per sub-env).
        episode_seconds: Episode length; sub-envs truncate after ``round(episode_seconds / 0.1)`` steps.
        max_episode_steps: A shorter time limit in steps (as ``gym.make(..., max_episode_steps=...)``).
        leg_seed: The physical leg of every sub-env (its sensors).
        ctrl_cost_weight: Weight of the effort cost.
        action_rate_weight: Weight of the action-rate (smoothness) cost, 0 for none.
        warmup_steps: Babbling steps before each episode (>= 0).
        feedback: ``estimate`` or ``truth`` (see :class:`testbed.envs.EstimatorInLoop`).
        autoreset_mode: A :class:`gymnasium.vector.AutoresetMode` (or its value string).
        legs_per_world: Legs per PyBullet client (see :class:`testbed.plant.LegBatch`).
        render_mode: None only (this env does not render).
    """

    def __init__(
        self,
        num_envs: int,
        model: str = "original",
        estimator: Any = None,
        *,
        target: str | np.ndarray = "waypoints",
        faults: Any = None,
        episode_seconds: float = 30.0,
        max_episode_steps: int | None = None,
        leg_seed: int = 0,
        ctrl_cost_weight: float = 0.05,
        action_rate_weight: float = 0.0,
        warmup_steps: int = 50,
        feedback: str = "estimate",
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        legs_per_world: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(
                f"the batched vector env does not render (render_mode={render_mode!r}); for frames use "
                "gym.make_vec(..., vectorization_mode='sync', render_mode='rgb_array')"
            )
        self.num_envs = n = int(num_envs)
        self.spec_model = spec = load_model(check_model_name(model))
        self.model = model
        self.episode_steps = episode_steps(episode_seconds)
        self.max_episode_steps = _time_limit(self.episode_steps, max_episode_steps)
        self.task = TrackingTask(
            spec,
            target,
            episode_steps=self.episode_steps,
            ctrl_cost_weight=ctrl_cost_weight,
            action_rate_weight=action_rate_weight,
        )
        self.target_kind = target
        self.faults = _per_env_faults(faults, n)
        self.warmup_steps = check_warmup(warmup_steps)
        self.feedback = check_feedback(feedback)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {
            "render_modes": [],
            "render_fps": int(round(1 / SAMPLE_DT)),
            "autoreset_mode": self.autoreset_mode,
        }
        self.render_mode = None
        self.estimator = own_copy(estimator, spec)
        self.sensed = SensedLegBatch(spec, n, leg_seed, legs_per_world=legs_per_world)
        streams = None if self.estimator is None else estimator_streams(self.estimator, n)
        self.loop = EstimatorInLoop(
            streams, n, self.sensed.n_joints, self.sensed.n_muscles, self.sensed.n_sensors, feedback
        )
        self.single_action_space = self.task.action_space()
        self.single_observation_space = self.task.observation_space()
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._targets = np.zeros((n, self.episode_steps + 1, self.sensed.n_joints))
        self._k = np.zeros(n, dtype=np.int64)  # steps into each sub-env's episode
        self._started = np.zeros(n, dtype=bool)
        self._ended = np.zeros(n, dtype=bool)  # truncated at the last step: autoreset pending
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._rng_seeds: list[int | None] = [None] * n

    # ---------------------------------------------------------------------------------- gym API
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every sub-env (or those of ``options["reset_mask"]``); see the module docstring."""
        self._check_open("reset")
        options = dict(options) if options is not None else None
        mask = None if options is None else options.pop("reset_mask", None)
        target, faults = reset_options(options or None, _KEEP)
        seeds = _seed_list(seed, self.num_envs)
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(_check_mask(mask, self.num_envs))
        for i in rows:
            if seeds[i] is not None:
                self._rngs[i], self._rng_seeds[i] = seeding.np_random(seeds[i])
        self._start(rows, target, faults)
        targets, terms = self._targets[:, 0].copy(), self.task.zero_terms(self.num_envs)
        info = self._info(targets, terms)
        return self._observations(), _with_masks(info, None if mask is None else rows, self.num_envs)

    def step(self, actions: Any):
        """Step every sub-env (a pending autoreset resets instead, in ``NEXT_STEP`` mode)."""
        self._check_open("step")
        if not self._started.all():
            raise error.ResetNeeded(
                f"sub-env(s) {np.flatnonzero(~self._started).tolist()} were never reset; call reset()"
            )
        n, m = self.num_envs, self.sensed.n_muscles
        actions = np.asarray(actions)
        if actions.shape != (n, m):
            raise ValueError(f"actions must have shape ({n}, {m}) (sub-envs x muscles), got {actions.shape}")
        if self.autoreset_mode == AutoresetMode.DISABLED and self._ended.any():
            raise error.ResetNeeded(
                f"sub-env(s) {np.flatnonzero(self._ended).tolist()} ended (autoreset_mode DISABLED); reset them "
                "with reset(options={'reset_mask': mask})"
            )
        resetting = self._ended.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, dtype=bool)
        stepped = np.flatnonzero(~resetting)
        targets = self._targets[:, 0].copy()
        rewards, terms = np.zeros(n), self.task.zero_terms(n)
        if stepped.size:
            self._advance(stepped, check_actions(actions[stepped], m, stepped.size), targets, rewards, terms)
        if resetting.any():
            self._start(np.flatnonzero(resetting), None, _KEEP)
            targets[resetting] = self._targets[resetting, 0]
        truncated = np.zeros(n, dtype=bool)
        truncated[stepped] = self._k[stepped] >= self.max_episode_steps
        terminated = np.zeros(n, dtype=bool)
        obs, info = self._observations(), _with_masks(self._info(targets, terms), None, n)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and truncated.any():
            obs, info = self._reset_same_step(np.flatnonzero(truncated), obs, info)
            self._ended[:] = False
        else:
            self._ended = truncated | terminated
        return obs, rewards, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """Disconnect the PyBullet worlds."""
        self.sensed.close()

    # ------------------------------------------------------------------------------ attributes
    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each sub-env's generator (seeded from entropy the first time, as a single env's)."""
        for i, rng in enumerate(self._rngs):
            if rng is None:
                self._rngs[i], self._rng_seeds[i] = seeding.np_random()
        return tuple(self._rngs)

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        """Each sub-env's last seed (as :attr:`gymnasium.Env.np_random_seed`)."""
        self.np_random  # noqa: B018 - seeds any sub-env that has no generator yet
        return tuple(self._rng_seeds)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """One value per sub-env, as :meth:`gymnasium.vector.SyncVectorEnv.get_attr` (the sub-envs share
        every attribute of this class but their generators, so most come back N times)."""
        value = getattr(self, name)
        return tuple(value) if name in _PER_ENV_ATTRS else (value,) * self.num_envs

    ctrl_cost_weight = TaskWeight()  # the effort cost's weight
    action_rate_weight = TaskWeight()  # the action-rate cost's weight

    def set_attr(self, name: str, values: Any) -> None:
        """Set a shared attribute: one value, or N equal values (sub-envs here cannot differ in one)."""
        if isinstance(values, (list, tuple)):
            if len(values) != self.num_envs:
                raise ValueError(f"give one value or {self.num_envs} (one per sub-env), got {len(values)}")
            if any(v is not values[0] and v != values[0] for v in values):
                raise ValueError(
                    f"the sub-envs of a batched vector env share {name!r}; they cannot take different values"
                )
            values = values[0]
        setattr(self, name, values)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """An attribute of every sub-env; methods are refused (the sub-envs are rows, not objects)."""
        value = getattr(self, name)
        if callable(value):
            raise TypeError(
                f"{name!r} is a method of the vector env, not of separate sub-envs; call vector_env.{name}(...) once"
            )
        return (value,) * self.num_envs

    def __deepcopy__(self, memo: dict) -> KneeTrackingVectorEnv:
        raise TypeError(
            "KneeTrackingVectorEnv cannot be deep-copied: it owns PyBullet worlds that the copy would share; "
            "make another one with the same arguments (vector_env.spec for a registered id)"
        )

    def __reduce__(self):
        raise TypeError(
            "KneeTrackingVectorEnv cannot be pickled: it owns PyBullet worlds; pickle what builds it (the env id, "
            "num_envs and keyword arguments) and make it again in the other process"
        )

    # ----------------------------------------------------------------------------------- inner
    def _check_open(self, what: str) -> None:
        if self.closed:
            raise error.ClosedEnvironmentError(f"{what}() on a closed KneeTrackingVectorEnv; make a new one")

    def _rng(self, i: int) -> np.random.Generator:
        if self._rngs[i] is None:
            self._rngs[i], self._rng_seeds[i] = seeding.np_random()
        return self._rngs[i]

    def _start(self, rows: np.ndarray, target: Any, faults: Any) -> None:
        """New episodes of the sub-envs ``rows``: each one's draws, the legs' reset and warm-up."""
        draws = [
            draw_episode(
                self._rng(i), self.task, self.faults[i] if faults is _KEEP else faults, target, self.warmup_steps
            )
            for i in rows
        ]
        self._targets[rows] = np.stack([d.targets for d in draws])
        seeds = [d.seed for d in draws]
        self.sensed.reset(rows, seeds, [d.schedule for d in draws], noise_seeds=seeds)
        sel = _selection(rows, self.num_envs)
        self.loop.reset(sel, self.sensed.joint_angles()[rows])
        warmup = np.stack([d.warmup for d in draws], axis=1)  # (W, k, M)
        for u in warmup:
            reading = self.sensed.step(u, sel)
            self.loop.update(sel, u, reading.readings, self.sensed.joint_angles()[rows])
        self.loop.mark(sel)
        self._k[rows] = 0
        self._started[rows] = True
        self._ended[rows] = False

    def _advance(self, rows: np.ndarray, u: np.ndarray, targets: np.ndarray, rewards: np.ndarray, terms: dict) -> None:
        """One step of the sub-envs ``rows``: their targets, rewards and reward terms filled in."""
        sel = _selection(rows, self.num_envs)
        target = self._targets[rows, np.minimum(self._k[rows], self.episode_steps)]
        previous = self.loop.u[rows]  # fancy indexing: a copy, taken before update writes u
        self.loop.mark(sel)
        reading = self.sensed.step(u, sel)
        true = self.sensed.joint_angles()[rows]
        self.loop.update(sel, u, reading.readings, true)
        self._k[rows] += 1
        reward, step_terms = self.task.rewards(true, target, u, previous)
        targets[rows], rewards[rows] = target, reward
        for key, value in step_terms.items():
            terms[key][rows] = value

    def _observations(self) -> np.ndarray:
        loop, k = self.loop, np.minimum(self._k, self.episode_steps)
        target = self._targets[np.arange(self.num_envs), k]
        return self.task.observe(target, loop.shown, loop.previous, loop.u, loop.zeroed)

    def _info(self, targets: np.ndarray, terms: dict[str, Any]) -> dict[str, Any]:
        loop = self.loop
        return self.task.info(
            self._k * SAMPLE_DT,
            targets,
            self.sensed.joint_angles(),
            loop.estimate.copy(),
            terms,
            loop.y.copy(),
            self.sensed.fault_mask().copy(),
            loop.zeroed.copy(),
        )

    def _reset_same_step(self, done: np.ndarray, obs: np.ndarray, info: dict[str, Any]):
        """SAME_STEP autoreset: the ended sub-envs' last observation and info moved to ``final_*``, then reset."""
        n = self.num_envs
        final_obs = np.full(n, None, dtype=object)
        for i in done:
            final_obs[i] = obs[i].copy()
        final_info = _with_masks({k: v.copy() for k, v in info.items() if not k.startswith("_")}, done, n)
        self._start(done, None, _KEEP)
        fresh, fresh_info = self._observations(), self._info(self._targets[:, 0].copy(), self.task.zero_terms(n))
        obs[done] = fresh[done]
        for key, value in fresh_info.items():
            info[key][done] = value[done]
        mask = np.zeros(n, dtype=bool)
        mask[done] = True
        info.update({"final_obs": final_obs, "_final_obs": mask, "final_info": final_info, "_final_info": mask.copy()})
        return obs, info


def _selection(rows: np.ndarray, n: int) -> np.ndarray | None:
    """None when ``rows`` is every sub-env in order (the batches' fast path), else ``rows``."""
    return None if rows.size == n else rows


def _with_masks(info: dict[str, Any], rows: np.ndarray | None, n: int) -> dict[str, Any]:
    """Gymnasium's vector info: each key's array and its ``_key`` mask (rows None: every sub-env)."""
    mask = np.ones(n, dtype=bool)
    if rows is not None:
        mask[:] = False
        mask[rows] = True
    out: dict[str, Any] = {}
    for key, value in info.items():
        value = np.asarray(value)
        if rows is not None:
            value = value.copy()
            value[~mask] = 0
        out[key] = value
        out[f"_{key}"] = mask.copy()
    return out


def _seed_list(seed: Any, n: int) -> list[int | None]:
    """Seeds per sub-env as :meth:`gymnasium.vector.SyncVectorEnv.reset` reads ``seed``."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(
            f"If seeds are passed as a list the length must match num_envs={n} but got length={len(seeds)}."
        )
    return seeds


def _check_mask(mask: Any, n: int) -> np.ndarray:
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
        raise ValueError(f"options['reset_mask'] must be a numpy bool array of shape ({n},), got {mask!r}")
    if not mask.any():
        raise ValueError("options['reset_mask'] must reset at least one sub-env")
    return mask


def _per_env_faults(faults: Any, n: int) -> list[Any]:
    if isinstance(faults, (list, tuple)):
        if len(faults) != n:
            raise ValueError(f"faults as a list needs one entry per sub-env ({n}), got {len(faults)}")
        return [check_faults(f) for f in faults]
    return [check_faults(faults)] * n


def _autoreset_mode(mode: Any) -> AutoresetMode:
    try:
        return mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
    except ValueError:
        valid = ", ".join(m.value for m in AutoresetMode)
        raise ValueError(f"unknown autoreset_mode {mode!r}; valid: {valid}") from None


def _time_limit(steps: int, max_episode_steps: Any) -> int:
    if max_episode_steps is None:
        return steps
    if (
        isinstance(max_episode_steps, bool)
        or not isinstance(max_episode_steps, (int, np.integer))
        or max_episode_steps < 1
    ):
        raise ValueError(f"max_episode_steps must be an int >= 1, got {max_episode_steps!r}")
    return min(steps, int(max_episode_steps))
