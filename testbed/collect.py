"""Data collection: drive a leg with motor babbling and record it at 10 Hz."""

from __future__ import annotations

import dataclasses

import numpy as np
from tqdm.auto import tqdm

from testbed import __version__
from testbed.babbling import BabblingParams, babble
from testbed.models import check_model_name, load_model
from testbed.plant import FINE_STEPS, SAMPLE_DT, Leg
from testbed.recording import Recording


def record(
    model: str,
    seconds: float,
    seed: int,
    *,
    babbling: BabblingParams | None = None,
    leg: Leg | None = None,
    progress: bool = False,
    holds: list[tuple[float, float]] | tuple = (),
    loads: list[tuple[float, float, float | list[float]]] | tuple = (),
) -> Recording:
    """Babble the leg for ``seconds`` and return the 10 Hz recording (mechanical columns only).

    Args:
        model: Model name.
        seconds: Duration; rounded down to whole 0.1 s samples.
        seed: Seeds the babbling and the starting posture (two independent streams of one
            ``numpy.random.SeedSequence``), so the same seed gives the same arrays bit for bit.
        babbling: Babbling ranges (defaults of :class:`BabblingParams`); each muscle's levels are
            further scaled by its ``babbling_max`` from the model file.
        leg: An existing leg of the same model to reuse (it is reset); a new one is made otherwise.
        progress: Show a progress bar.
        holds: (start, end) intervals [s] during which the foot is held fixed (:meth:`Leg.hold`)
            while the babbling goes on; a sample whose 0.1 s interval starts inside one is held.
            Stored in ``meta["holds"]``; :func:`hold_mask` gives the held samples.
        loads: (start, end, torque) intervals [s] during which the world applies an external torque
            [N m] (:meth:`Leg.apply_load`: a number loads the knee, a list one torque per joint;
            overlapping loads add up); a sample whose interval starts inside one is loaded. Stored in
            ``meta["loads"]``; :func:`load_mask` gives the loaded samples, :func:`load_torques` the
            torque of every sample.
    """
    check_model_name(model)
    if not np.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    babbling = babbling or BabblingParams()
    n = int(round(seconds / SAMPLE_DT, 6))
    if n < 1:
        raise ValueError(f"seconds must cover at least one {SAMPLE_DT:g} s sample, got {seconds}")
    holds = [(float(a), float(b)) for a, b in holds]
    if any(not (np.isfinite(a) and np.isfinite(b) and 0.0 <= a < b) for a, b in holds):
        raise ValueError(f"holds must be (start, end) intervals with 0 <= start < end, got {holds}")
    held = _held_samples(holds, n)
    loads = _check_loads(loads)
    applied = _load_per_sample(loads, n, model)
    posture_seq, babble_seq = np.random.SeedSequence(seed).spawn(2)
    own = leg is None
    leg = leg or Leg(model)
    if leg.model != model:
        raise ValueError(f"leg is a {leg.model} leg, asked to record {model}")
    try:
        leg.reset(seed=int(posture_seq.generate_state(1)[0]))
        lengths0 = leg.muscle_lengths()
        u = babble(leg.n_muscles, n, np.random.default_rng(babble_seq), babbling) * leg.spec.babbling_max
        M, J = leg.n_muscles, leg.n_joints
        angles, velocities = np.empty((n, J)), np.empty((n, J))
        lengths, rates = np.empty((n, M)), np.empty((n, M))
        fine = np.empty((n, FINE_STEPS, M))
        for k in tqdm(range(n), desc=f"babbling {model}", unit="sample", disable=not progress, leave=False):
            if held[k]:
                leg.hold()
            else:
                leg.release()
            if loads:
                leg.apply_load(applied[k])
            leg.step(u[k])
            angles[k], velocities[k] = leg.joint_angles(), leg.joint_velocities()
            fine[k] = leg.lengths_fine
            lengths[k], rates[k] = leg.lengths_fine[-1], leg.muscle_velocities()
    finally:
        leg.release()
        leg.apply_load(0.0)
        if own:
            leg.close()
    spec = leg.spec
    return Recording(
        model=model,
        dt=SAMPLE_DT,
        muscles=spec.muscle_names,
        joints=spec.joint_names,
        time=(np.arange(n) + 1) * SAMPLE_DT,
        u=u,
        angles=angles,
        velocities=velocities,
        lengths=lengths,
        length_rates=rates,
        lengths_fine=fine,
        meta={
            "seed": int(seed),
            "softleg_version": __version__,
            "babbling": {k: list(v) for k, v in dataclasses.asdict(babbling).items()},
            "l_min": spec.l_min.tolist(),
            "l_max": spec.l_max.tolist(),
            "lengths0": lengths0.tolist(),
            **({"holds": [list(h) for h in holds]} if holds else {}),
            **({"loads": [[a, b, t] for a, b, t in loads]} if loads else {}),
        },
    )


def _held_samples(holds: list[tuple[float, float]], n: int, start: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: sample k (the interval from ``start[k]``, default k * dt) starts inside a hold."""
    start = np.arange(n) * SAMPLE_DT if start is None else start
    out = np.zeros(n, dtype=bool)
    for a, b in holds:
        out |= (start >= a - 1e-9) & (start < b - 1e-9)
    return out


def hold_mask(recording: Recording) -> np.ndarray:
    """(T,) bool, True at the samples of ``recording`` during which the foot was held."""
    holds = [tuple(h) for h in recording.meta.get("holds", [])]
    return _held_samples(holds, recording.n_steps, np.asarray(recording.time) - recording.dt)


def _check_loads(loads) -> list[tuple[float, float, float | list[float]]]:
    """Loads as (start, end, torque) with plain floats (a list of floats for one torque per joint)."""
    out = []
    for item in loads:
        try:
            a, b, t = item
        except (TypeError, ValueError):
            raise ValueError(f"loads must be (start, end, torque) triples, got {item!r}") from None
        a, b = float(a), float(b)
        if not (np.isfinite(a) and np.isfinite(b) and 0.0 <= a < b):
            raise ValueError(f"loads must be (start, end, torque) intervals with 0 <= start < end, got {item!r}")
        torque = np.asarray(t, dtype=float)
        if torque.ndim > 1 or not np.all(np.isfinite(torque)):
            raise ValueError(f"a load's torque must be a finite number or one per joint, got {t!r}")
        out.append((a, b, float(torque) if torque.ndim == 0 else torque.tolist()))
    return out


def _load_per_sample(loads, n: int, model: str, start: np.ndarray | None = None) -> np.ndarray:
    """(n, J) external torque of every sample: the sum of the loads whose interval holds its start."""
    joints = len(load_model(model).joints)
    out = np.zeros((n, joints))
    for a, b, t in loads:
        torque = np.asarray(t, dtype=float)
        if torque.ndim == 0:
            torque = np.eye(joints)[-1] * float(torque)
        if torque.shape != (joints,):
            raise ValueError(f"a load of {t!r} on the {model} model, which has {joints} joint(s)")
        out[_held_samples([(a, b)], n, start)] += torque
    return out


def load_torques(recording: Recording) -> np.ndarray:
    """(T, J) external joint torque [N m] the world applied during each sample of ``recording``."""
    loads = [tuple(x) for x in recording.meta.get("loads", [])]
    return _load_per_sample(loads, recording.n_steps, recording.model, np.asarray(recording.time) - recording.dt)


def load_mask(recording: Recording) -> np.ndarray:
    """(T,) bool, True at the samples of ``recording`` during which a load was applied."""
    return np.any(load_torques(recording) != 0.0, axis=1)
