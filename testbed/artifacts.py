"""Where trained artifacts are: the one resolver of the project for estimators and policies.

A reference to an artifact is one of:

- ``None`` or ``"shipped"``: the file shipped for the model, inside the installed package
  (``testbed/data/estimator_<model>.pt``, ``testbed/data/policy_<name>_<model>.zip``);
- ``"shipped:<model>"``: the shipped file of that model (the form the evaluation grid's tasks carry,
  resolved on each worker, so a Ray node with softleg installed elsewhere finds it);
- a path (``str`` or ``os.PathLike``) to a file.

A policy trained with observation normalisation has its ``VecNormalize`` statistics beside it
(:func:`normalization_path`: ``policy_ppo_original.vecnormalize.pkl`` next to ``policy_ppo_original.zip``).

Only paths are resolved here (this core module imports neither :mod:`estimators` nor
:mod:`policies`); loading lives with the code that can: ``testbed.experiments.artifacts.load_estimator``
and ``policies.sb3.load_policy`` both come through :func:`artifact_path`.
"""

from __future__ import annotations

import os
from pathlib import Path

from testbed import DATA_DIR

SHIPPED = "shipped"
SHIPPED_PREFIX = "shipped:"
KINDS = ("estimator", "policy")


def shipped_path(model: str, kind: str = "estimator", name: str | None = None) -> Path:
    """The shipped file of ``model``: its estimator, or its policy ``name`` (``ppo``, ``residual_ppo``...)."""
    if kind == "estimator":
        return DATA_DIR / f"estimator_{model}.pt"
    if kind == "policy":
        if not name:
            raise ValueError("a policy artifact needs its name (ppo, sac, residual_ppo, ...)")
        return DATA_DIR / f"policy_{name}_{model}.zip"
    raise ValueError(f"unknown artifact kind {kind!r}; valid: {', '.join(KINDS)}")


def normalization_path(policy: str | os.PathLike) -> Path:
    """Where a policy file's ``VecNormalize`` statistics are: ``<name>.vecnormalize.pkl`` beside ``<name>.zip``."""
    policy = Path(policy)
    return policy.with_name(f"{policy.stem}.vecnormalize.pkl")


def is_shipped(ref: str | os.PathLike | None) -> bool:
    """Whether ``ref`` names a shipped artifact rather than a file."""
    return ref is None or (isinstance(ref, str) and (ref == SHIPPED or ref.startswith(SHIPPED_PREFIX)))


def artifact_path(
    ref: str | os.PathLike | None,
    model: str | None,
    kind: str = "estimator",
    *,
    name: str | None = None,
    check: bool = True,
) -> Path:
    """The file an artifact reference names (see the module docstring).

    Args:
        ref: ``None``, ``"shipped"``, ``"shipped:<model>"`` or a path.
        model: The leg model the artifact is for (names the shipped file; None only for a path or a
            ``"shipped:<model>"`` reference).
        kind: ``estimator`` or ``policy``.
        name: For a policy, its name: ``ppo``, ``sac``, ``residual_ppo``, ``residual_sac``.
        check: Raise if nothing exists at the path.

    Raises:
        ValueError: One line naming the missing file and how to make one.
    """
    if isinstance(ref, str) and ref.startswith(SHIPPED_PREFIX):
        model = ref[len(SHIPPED_PREFIX) :]
    shipped = is_shipped(ref)
    if shipped and not model:
        raise ValueError(f"artifact reference {ref!r} needs a model to name the shipped file")
    path = shipped_path(model, kind, name) if shipped else Path(ref)
    if check and not path.exists():  # a folder or a broken file is for the loader to name
        raise ValueError(_missing(path, model, kind, name, shipped, ref))
    return path


def _missing(path: Path, model: str, kind: str, name: str | None, shipped: bool, ref) -> str:
    if kind == "policy":
        algo = (name or "").removeprefix("residual_")
        flag = " --residual" if name and name.startswith("residual_") else ""
        on = f" --model {model}" if model else ""
        return f"no {name} policy at {path}; train one with `softleg train-policy --algo {algo}{on}{flag}`"
    if shipped:
        return f"no shipped estimator for {model!r} ({path}); train one with `softleg train --model {model}`"
    return f"estimator artifact {ref} does not exist"
