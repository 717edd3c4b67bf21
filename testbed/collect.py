"""Data collection: drive a leg with motor babbling and record it at 10 Hz."""

from __future__ import annotations

import dataclasses

import numpy as np

from testbed import __version__
from testbed.babbling import BabblingParams, babble
from testbed.models import check_model_name, load_model
from testbed.plant import SAMPLE_DT, Leg
from testbed.recording import Recording
from testbed.sensed import SensedLeg, check_holds, check_loads, held_samples, load_per_sample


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

    The leg is driven through a bare :class:`testbed.sensed.SensedLeg` (no sensors); add them with
    :func:`testbed.sensors.add_sensors` (the same numbers as a :class:`SensedLeg` with sensors).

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
    holds, loads = check_holds(holds), check_loads(loads)
    load_per_sample(loads, n, load_model(model))  # a load that does not fit the model fails before any world
    posture_seq, babble_seq = np.random.SeedSequence(seed).spawn(2)
    if leg is not None and leg.model != model:
        raise ValueError(f"leg is a {leg.model} leg, asked to record {model}")
    with SensedLeg(model, sensor_seed=None, leg=leg) as sensed:
        sensed.reset(seed=int(posture_seq.generate_state(1)[0]))
        u = babble(sensed.n_muscles, n, np.random.default_rng(babble_seq), babbling) * sensed.spec.babbling_max
        rec = sensed.simulate(u, holds=holds, loads=loads, progress=progress, desc=f"babbling {model}")
    meta = {
        "seed": int(seed),
        "softleg_version": __version__,
        "babbling": {k: list(v) for k, v in dataclasses.asdict(babbling).items()},
        **rec.meta,
    }
    return rec.replace(meta=meta)


def hold_mask(recording: Recording) -> np.ndarray:
    """(T,) bool, True at the samples of ``recording`` during which the foot was held."""
    holds = [tuple(h) for h in recording.meta.get("holds", [])]
    return held_samples(holds, recording.n_steps, np.asarray(recording.time) - recording.dt)


def load_torques(recording: Recording) -> np.ndarray:
    """(T, J) external joint torque [N m] the world applied during each sample of ``recording``."""
    loads = [tuple(x) for x in recording.meta.get("loads", [])]
    start = np.asarray(recording.time) - recording.dt
    return load_per_sample(loads, recording.n_steps, load_model(recording.model), start)


def load_mask(recording: Recording) -> np.ndarray:
    """(T,) bool, True at the samples of ``recording`` during which a load was applied."""
    return np.any(load_torques(recording) != 0.0, axis=1)
