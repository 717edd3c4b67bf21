"""stable-baselines3 on a gymnasium ``VectorEnv``: :class:`SB3VecEnv`, one line between the two APIs.

SB3 (2.x) trains on its own ``VecEnv`` API and wraps gymnasium *single* envs itself (``DummyVecEnv``,
``SubprocVecEnv``); it cannot take a gymnasium ``VectorEnv`` such as the batched tracking env
(:mod:`testbed.vector`). :class:`SB3VecEnv` is that adapter, for any gymnasium vector env::

    from policies.vec_env import SB3VecEnv
    venv = SB3VecEnv.make("softleg/KneeTracking-v0", 16, estimator="shipped")   # or SB3VecEnv(vector_env)
    PPO("MlpPolicy", venv).learn(50_000)

It gives what SB3's ``DummyVecEnv`` gives over N single envs, step for step: ``reset() -> obs`` (the
seeds of :meth:`seed` and the options of :meth:`set_options` used once), ``step_wait() -> (obs,
rewards, dones, infos)`` with float32 rewards, ``dones = terminated | truncated``, one info dict per
sub-env holding that sub-env's keys, ``TimeLimit.truncated``, and for a sub-env that ended its last
info with ``terminal_observation``, while ``obs`` already holds the next episode's first observation
(its reset info in ``reset_infos``). So SB3 needs the vector env to reset in the step that ends an
episode: ``autoreset_mode`` ``SAME_STEP`` (the final observation and info come from ``info``) or
``DISABLED`` (the adapter resets the ended sub-envs itself with ``reset_mask``). Gymnasium's default,
``NEXT_STEP``, is refused with the line that fixes it; :meth:`SB3VecEnv.make` asks for ``SAME_STEP``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

__all__ = ["SB3VecEnv"]

_FINAL = ("final_obs", "final_info")


class SB3VecEnv(VecEnv):
    """A gymnasium ``VectorEnv`` as an SB3 ``VecEnv`` (see the module docstring).

    Args:
        venv: A gymnasium vector env whose ``metadata["autoreset_mode"]`` is ``SAME_STEP`` or ``DISABLED``.

    Raises:
        ValueError: For a vector env in ``NEXT_STEP`` autoreset mode.
    """

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
        if mode == AutoresetMode.NEXT_STEP:
            raise ValueError(
                "SB3 resets an ended episode in the step that ends it; this vector env resets on the next step "
                "(autoreset_mode NEXT_STEP). Make it with autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP "
                "(gym.make_vec(..., autoreset_mode=...) for a vector entry point, vector_kwargs={'autoreset_mode': "
                "...} for sync/async), or use SB3VecEnv.make(env_id, num_envs, ...)"
            )
        self.venv, self.autoreset_mode = venv, mode
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    @classmethod
    def make(cls, env_id: str, num_envs: int, *, vectorization_mode: str | None = None, **kwargs: Any) -> SB3VecEnv:
        """``gym.make_vec(env_id, num_envs, ...)`` in ``SAME_STEP`` autoreset mode, as an SB3 VecEnv.

        Args:
            env_id: A registered id.
            num_envs: Sub-envs.
            vectorization_mode: As ``gym.make_vec`` (default: the id's vector entry point if it has
                one, else ``sync``).
            **kwargs: The env's keywords, as ``gym.make_vec`` takes them.
        """
        same = AutoresetMode.SAME_STEP
        spec = gym.spec(env_id)
        entry = vectorization_mode in (None, "vector_entry_point") and spec.vector_entry_point is not None
        if entry:
            venv = gym.make_vec(env_id, num_envs, vectorization_mode, autoreset_mode=same, **kwargs)
        else:
            venv = gym.make_vec(env_id, num_envs, vectorization_mode or "sync", {"autoreset_mode": same}, **kwargs)
        return cls(venv)

    # ------------------------------------------------------------------------------------ VecEnv
    def reset(self) -> VecEnvObs:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, infos = self.venv.reset(seed=seeds, options=self._one_options())
        self.reset_infos = _split(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions)")
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        dones = np.logical_or(terminated, truncated)
        out = _split(infos, self.num_envs)
        if dones.any():
            obs, out = self._ended(np.flatnonzero(dones), obs, infos, out)
        for i, info in enumerate(out):
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), dones, out

    def _ended(self, done: np.ndarray, obs: np.ndarray, infos: dict, out: list[dict]):
        """The ended sub-envs' last info (with ``terminal_observation``), their reset info kept aside."""
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            final_obs, final = infos["final_obs"], _split(infos["final_info"], self.num_envs)
            resets = out
        else:  # DISABLED: reset them here, as DummyVecEnv does
            final_obs, final = obs.copy(), out
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[done] = True
            fresh, reset_infos = self.venv.reset(options={"reset_mask": mask})
            obs = obs.copy()
            obs[done] = fresh[done]
            resets = _split(reset_infos, self.num_envs)
        out = list(out)
        for i in done:
            self.reset_infos[i] = resets[i]
            out[i] = {**final[i], "terminal_observation": final_obs[i]}
        return obs, out

    def _one_options(self) -> dict[str, Any] | None:
        """SB3 keeps options per sub-env; a gymnasium vector env takes one dict for all."""
        first = self._options[0]
        if any(o != first for o in self._options):
            raise ValueError("a gymnasium vector env takes one options dict for every sub-env; set_options(dict)")
        return first or None

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        values = self._per_env(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = list(self._get_indices(indices))
        if not hasattr(self.venv, "set_attr"):
            raise AttributeError(f"{type(self.venv).__name__} has no set_attr")
        if len(idx) == self.num_envs:
            self.venv.set_attr(attr_name, value)
        else:
            values = list(self._per_env(attr_name))
            for i in idx:
                values[i] = value
            self.venv.set_attr(attr_name, values)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        envs = getattr(self.venv, "envs", None)
        if envs is not None:  # gymnasium's SyncVectorEnv: real sub-env objects
            return [envs[i].get_wrapper_attr(method_name)(*method_args, **method_kwargs) for i in idx]
        values = self.venv.call(method_name, *method_args, **method_kwargs)
        return [values[i] for i in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        from stable_baselines3.common.env_util import is_wrapped

        envs = getattr(self.venv, "envs", None)
        idx = list(self._get_indices(indices))
        return [False] * len(idx) if envs is None else [is_wrapped(envs[i], wrapper_class) for i in idx]

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return list(self.venv.render())

    def _per_env(self, name: str) -> tuple[Any, ...]:
        get = getattr(self.venv, "get_attr", None)
        return tuple(get(name)) if callable(get) else (getattr(self.venv, name),) * self.num_envs


def _split(infos: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's vector info (arrays with ``_key`` masks) as one dict per sub-env, as DummyVecEnv gives."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_") or key in _FINAL:
            continue
        mask = infos.get(f"_{key}")
        rows = range(n) if mask is None else np.flatnonzero(mask).tolist()
        if isinstance(value, dict):
            for i, sub in zip(range(n), _split(value, n), strict=True):
                if i in rows:
                    out[i][key] = sub
            continue
        for i in rows:
            item = value[i]
            out[i][key] = item.item() if isinstance(item, np.generic) else item
    return out
