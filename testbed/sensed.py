"""One physical leg with its soft sensors: the plant, the sensor array and the faults of a run.

:class:`SensedLeg` is what every user of the chain holds (dm_control's ``Physics``): the tracking env,
:func:`testbed.collect.record`, closed-loop data collection and the soak all drive the leg through it,
and nothing else wires a :class:`testbed.plant.Leg` to a :class:`testbed.sensors.SensorArray`::

    leg = SensedLeg("original", sensor_seed=0)          # the leg of seed 0: its sensors, for good
    leg.reset(seed=3, schedule=FaultSchedule([(10.0, "offset", 0.3)]))
    reading = leg.step(u)                               # raw, filtered readings, true fault mask
    leg.reset(seed=4)
    rec = leg.simulate(u_all)                           # the same chain over a whole run: a Recording

One seed per run: :meth:`SensedLeg.reset` draws the starting posture from ``seed`` and, unless told
otherwise, seeds the fault draws and the sensor noise with it too. Streaming (:meth:`~SensedLeg.step`)
and batch (:meth:`~SensedLeg.simulate`) run the same sensor code; a recording is sensed in batch, as
:func:`testbed.sensors.add_sensors` and :func:`testbed.faults.apply_faults` sense one from its file.

A leg made with ``sensor_seed=None`` has no sensors (the bare plant): its readings are empty and
:meth:`~SensedLeg.simulate` returns the mechanical columns only (what :func:`testbed.collect.record`
returns; add the sensors later with :func:`testbed.sensors.add_sensors`).

:class:`SensedLegBatch` is n sensed legs of one model stepped together (a vector env's legs): the
plant as a :class:`testbed.plant.LegBatch`, the sensors as a :class:`testbed.sensors.SensorBatch`,
each leg reset with its own seeds and schedule, and its numbers those of its own :class:`SensedLeg`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from testbed.faults import FaultSchedule
from testbed.models import ModelSpec, load_model
from testbed.plant import FINE_STEPS, SAMPLE_DT, Leg, LegBatch
from testbed.recording import Recording
from testbed.sensors import SensorBatch, SensorConfig, SensorParams, sense_recording

_EMPTY = np.zeros(0)


class SensedLegError(ValueError):
    """A call the sensed leg cannot serve in its current state, or bad input; the message says which."""


@dataclass(frozen=True, eq=False)
class Reading:
    """What the sensors said at the end of one 0.1 s step.

    Attributes:
        time: Time since the last reset, s (the sample instant).
        raw: (S,) raw resistance after noise and faults, kOhm.
        readings: (S,) causally low-pass filtered resistance, kOhm (what an estimator reads).
        fault_mask: (S,) bool, True where a sensor is under a fault at this sample.
    """

    time: float
    raw: np.ndarray
    readings: np.ndarray
    fault_mask: np.ndarray


def held_samples(holds: Sequence[tuple[float, float]], n: int, start: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: sample k (the interval from ``start[k]``, default k * dt) starts inside a hold."""
    start = np.arange(n) * SAMPLE_DT if start is None else start
    out = np.zeros(n, dtype=bool)
    for a, b in holds:
        out |= (start >= a - 1e-9) & (start < b - 1e-9)
    return out


def check_holds(holds: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Holds as (start, end) with plain floats, ``0 <= start < end``."""
    out = [(float(a), float(b)) for a, b in holds]
    if any(not (np.isfinite(a) and np.isfinite(b) and 0.0 <= a < b) for a, b in out):
        raise ValueError(f"holds must be (start, end) intervals with 0 <= start < end, got {out}")
    return out


def check_loads(loads: Sequence[Any]) -> list[tuple[float, float, float | list[float]]]:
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


def load_per_sample(loads: Sequence[Any], n: int, spec: ModelSpec, start: np.ndarray | None = None) -> np.ndarray:
    """(n, J) external torque of every sample: the sum of the loads whose interval holds its start."""
    joints = len(spec.joints)
    out = np.zeros((n, joints))
    for a, b, t in loads:
        torque = np.asarray(t, dtype=float)
        if torque.ndim == 0:
            torque = np.eye(joints)[-1] * float(torque)
        if torque.shape != (joints,):
            raise ValueError(f"a load of {t!r} on the {spec.name} model, which has {joints} joint(s)")
        out[held_samples([(a, b)], n, start)] += torque
    return out


class SensedLeg:
    """A leg, its sensors (drawn once from ``sensor_seed``) and the faults of the current run.

    Args:
        model: Model name or a loaded :class:`testbed.models.ModelSpec`.
        sensor_seed: The physical leg: fixes every sensor's parameters (use an estimator's training
            leg). None: no sensors (the bare plant).
        counts: Sensors per muscle (default: the model's ``sensors_per_muscle`` on every muscle).
        params: The sensor model's numbers (default :class:`testbed.sensors.SensorParams`).
        gui: Open the PyBullet GUI (needs a display).
        leg: An existing :class:`Leg` of the same model to drive instead of a new one (not closed by
            :meth:`close`).

    The getters (:meth:`joint_angles`, :meth:`muscle_lengths`, ...) read the plant's current state;
    a task reads the leg through them only.
    """

    def __init__(
        self,
        model: str | ModelSpec = "original",
        sensor_seed: int | None = 0,
        *,
        counts: Sequence[int] | None = None,
        params: SensorParams | None = None,
        gui: bool = False,
        leg: Leg | None = None,
    ) -> None:
        spec = model if isinstance(model, ModelSpec) else load_model(model)
        if leg is not None and leg.model != spec.name:
            raise SensedLegError(f"leg is a {leg.model} leg, asked for a sensed {spec.name} leg")
        self.spec = spec
        self.config: SensorConfig | None = None
        self.sensors = None
        if sensor_seed is not None:
            self.config = SensorConfig(
                seed=sensor_seed,
                counts=spec.sensor_counts if counts is None else tuple(counts),
                l_min=spec.l_min,
                params=SensorParams() if params is None else params,
            )
            self.sensors = self.config.array(spec.muscle_names)
        self._own = leg is None
        self.leg = Leg(spec, gui=gui) if leg is None else leg
        self._run: dict[str, Any] | None = None  # what the last reset started
        self._closed = False
        self._k = 0
        self._last: Reading | None = None

    # ---------------------------------------------------------------------------------- lifecycle
    @property
    def model(self) -> str:
        return self.spec.name

    @property
    def n_muscles(self) -> int:
        return self.leg.n_muscles

    @property
    def n_joints(self) -> int:
        return self.leg.n_joints

    @property
    def n_sensors(self) -> int:
        return 0 if self.config is None else self.config.n_sensors

    @property
    def sensor_counts(self) -> tuple[int, ...]:
        """Sensors on each muscle (empty for the bare plant)."""
        return () if self.config is None else self.config.counts

    @property
    def time(self) -> float:
        """Time since the last reset, s."""
        return self._k * SAMPLE_DT

    @property
    def last(self) -> Reading | None:
        """The reading of the last :meth:`step` (None right after a reset)."""
        return self._last

    @property
    def faults(self) -> Any:
        """The fault state of the run (chosen sensors, per-event draws), or None without a schedule."""
        return None if self.sensors is None else self.sensors.faults

    def close(self) -> None:
        """Disconnect the plant's PyBullet client (idempotent; a borrowed ``leg`` is left open)."""
        if self._own:
            self.leg.close()
        self._run = None
        self._closed = True

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def __enter__(self) -> SensedLeg:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __deepcopy__(self, memo: dict) -> SensedLeg:
        raise TypeError(
            "a SensedLeg cannot be copied: it owns a PyBullet world that a copy would share; "
            "make another SensedLeg with the same model and sensor_seed"
        )

    def __reduce__(self):
        raise TypeError(
            "a SensedLeg cannot be pickled: it owns a PyBullet world; pickle what builds it (model, "
            "sensor_seed) and make it again in the other process"
        )

    # ------------------------------------------------------------------------------------- a run
    def reset(
        self,
        seed: int | None = None,
        schedule: FaultSchedule | None = None,
        *,
        fault_seed: int | np.random.Generator | None = None,
        noise_seed: int | None = None,
        angles: np.ndarray | None = None,
    ) -> None:
        """Start a run: the leg at rest, the sensors' delay at rest at its muscle lengths.

        Args:
            seed: Draws the starting posture (uniform in the middle 80 % of each joint's range; see
                :meth:`testbed.plant.Leg.reset`); None starts at the reference posture.
            schedule: Faults switched on during the run (times in s from this reset), or None.
            fault_seed: Seed of the fault draws (which sensors, per-sensor factors); default ``seed``.
            noise_seed: Extra seed of the sensor noise (fresh noise per run of one leg); None: the
                leg's own noise stream.
            angles: (J,) starting joint angles instead of a drawn posture.
        """
        if self.closed:
            raise SensedLegError("this SensedLeg is closed; make a new one")
        if schedule is not None and not isinstance(schedule, FaultSchedule):
            raise TypeError(f"schedule must be a FaultSchedule or None, got {type(schedule).__name__}")
        if schedule is not None and self.sensors is None:
            raise SensedLegError("a fault schedule needs sensors; this leg has none (sensor_seed=None)")
        if fault_seed is None:
            fault_seed = seed
        self.leg.reset(seed=seed, angles=angles)
        lengths0 = self.leg.muscle_lengths()
        if self.sensors is not None:
            self.sensors.reset(lengths0, schedule=schedule, fault_seed=fault_seed, noise_seed=noise_seed)
        self._run = {"lengths0": lengths0, "schedule": schedule, "fault_seed": fault_seed, "noise_seed": noise_seed}
        self._k = 0
        self._last = None

    def step(self, u: np.ndarray) -> Reading:
        """Hold excitations ``u`` (M,) for one 0.1 s sample and read the sensors at its end.

        ``u`` is validated and clipped to [0, 1] as :meth:`testbed.plant.Leg.step` does.
        """
        self._check_run("step")
        self.leg.step(u)
        self._k += 1
        if self.sensors is None:
            reading = Reading(self.time, _EMPTY, _EMPTY, np.zeros(0, dtype=bool))
        else:
            raw, filtered = self.sensors.step(self.leg.lengths_fine)
            reading = Reading(self.time, raw, filtered, self.sensors.fault_mask)
        self._last = reading
        return reading

    def simulate(
        self,
        u: np.ndarray,
        *,
        holds: Sequence[tuple[float, float]] = (),
        loads: Sequence[Any] = (),
        progress: bool = False,
        desc: str | None = None,
    ) -> Recording:
        """Drive the leg from the last reset through every row of ``u`` and record it at 10 Hz.

        Args:
            u: (T, M) excitations, one row per 0.1 s sample.
            holds: (start, end) intervals [s] during which the foot is held fixed (:meth:`Leg.hold`)
                while the excitations go on; a sample whose interval starts inside one is held.
                Stored in ``meta["holds"]``.
            loads: (start, end, torque) intervals [s] during which the world applies an external
                torque [N m] (:meth:`Leg.apply_load`: a number loads the knee, a list one torque per
                joint; overlapping loads add up); a sample whose interval starts inside one is loaded.
                Stored in ``meta["loads"]``.
            progress: Show a progress bar.
            desc: The progress bar's label.

        Returns:
            The :class:`Recording`: mechanical columns, and with sensors the readings and fault mask of
            the run's schedule (sensed in batch: the same numbers as stepping). ``meta`` holds
            ``l_min``, ``l_max``, ``lengths0`` (and ``holds``, ``loads``, ``sensors``, ``faults``). Call
            :meth:`reset` before the next run.
        """
        run = self._check_run("simulate")
        if self._k:
            raise SensedLegError("simulate runs a whole recording from reset(); call reset() first")
        u = np.asarray(u, dtype=float)
        if u.ndim != 2 or u.shape[1] != self.n_muscles or u.shape[0] < 1:
            raise SensedLegError(f"u has shape {u.shape}, expected (T, {self.n_muscles}) with T >= 1")
        holds, loads = check_holds(holds), check_loads(loads)
        applied = load_per_sample(loads, u.shape[0], self.spec)
        rec = self._drive(u, holds, (loads, applied), progress, desc or f"simulating {self.model}")
        self._run = None  # the streaming sensor state is still at time 0: a new run needs a reset
        if self.config is None:
            return rec
        config = self.config.replace(lengths0=tuple(run["lengths0"]), noise_seed=run["noise_seed"])
        return sense_recording(rec, config, run["schedule"], run["fault_seed"] if run["schedule"] else None)

    def _drive(
        self, u: np.ndarray, holds: list, loads: tuple[list, np.ndarray], progress: bool, desc: str
    ) -> Recording:
        leg, n = self.leg, u.shape[0]
        loads, applied = loads
        held = held_samples(holds, n)
        lengths0 = self._run["lengths0"]
        M, J = leg.n_muscles, leg.n_joints
        angles, velocities = np.empty((n, J)), np.empty((n, J))
        lengths, rates = np.empty((n, M)), np.empty((n, M))
        fine = np.empty((n, FINE_STEPS, M))
        try:
            for k in tqdm(range(n), desc=desc, unit="sample", disable=not progress, leave=False):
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
        spec = self.spec
        meta: dict[str, Any] = {
            "l_min": spec.l_min.tolist(),
            "l_max": spec.l_max.tolist(),
            "lengths0": lengths0.tolist(),
            **({"holds": [list(h) for h in holds]} if holds else {}),
            **({"loads": [[a, b, t] for a, b, t in loads]} if loads else {}),
        }
        return Recording(
            model=spec.name,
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
            meta=meta,
        )

    def _check_run(self, what: str) -> dict[str, Any]:
        if self.closed:
            raise SensedLegError(f"{what}() on a closed SensedLeg; make a new one")
        if self._run is None:
            raise SensedLegError(f"call reset() before {what}()")
        return self._run

    # -------------------------------------------------------------------------------------- getters
    def joint_angles(self) -> np.ndarray:
        """(J,) joint angles [rad], in the model's joint order."""
        return self.leg.joint_angles()

    def joint_velocities(self) -> np.ndarray:
        """(J,) joint angular velocities [rad/s]."""
        return self.leg.joint_velocities()

    def muscle_lengths(self) -> np.ndarray:
        """(M,) muscle-tendon path lengths [m]."""
        return self.leg.muscle_lengths()

    def muscle_velocities(self) -> np.ndarray:
        """(M,) lengthening velocities [m/s]."""
        return self.leg.muscle_velocities()

    def excitations(self) -> np.ndarray:
        """(M,) excitations held during the last step."""
        return self.leg.excitations()

    def fault_mask(self) -> np.ndarray:
        """(S,) bool: the true fault mask of the last step (all False before the first step)."""
        if self._last is None:
            return np.zeros(self.n_sensors, dtype=bool)
        return self._last.fault_mask

    def render_rgb(self, width: int = 320, height: int = 320) -> np.ndarray:
        """An (height, width, 3) uint8 side view of the leg."""
        return self.leg.render_rgb(width, height)


@dataclass(frozen=True)
class ReadingBatch:
    """What the sensors of k legs said at the end of their step (one row per stepped leg).

    Attributes:
        time: (k,) each leg's time since its reset, s.
        raw: (k, S) raw resistance after noise and faults, kOhm.
        readings: (k, S) causally low-pass filtered resistance, kOhm.
        fault_mask: (k, S) bool, True where a sensor is under a fault at this sample.
    """

    time: np.ndarray
    raw: np.ndarray
    readings: np.ndarray
    fault_mask: np.ndarray


class SensedLegBatch:
    """n legs of one model with the sensors of one physical leg each, stepped together.

    Every leg is reset on its own (its starting posture, faults and noise from its own seeds, as
    :meth:`SensedLeg.reset`), and :meth:`step` advances any subset: a leg's readings are those of its
    own :class:`SensedLeg` (the plant and sensor batches keep each leg's numbers; see
    :class:`testbed.plant.LegBatch` for the one-joint models' shared bodies).

    Args:
        model: Model name or a loaded :class:`testbed.models.ModelSpec`.
        n: Number of legs (>= 1).
        sensor_seed: The physical leg every one of them is (its sensors' parameters).
        counts: Sensors per muscle (default: the model's ``sensors_per_muscle`` on every muscle).
        params: The sensor model's numbers (default :class:`testbed.sensors.SensorParams`).
        legs_per_world: Legs per PyBullet client (see :class:`testbed.plant.LegBatch`).
    """

    def __init__(
        self,
        model: str | ModelSpec = "original",
        n: int = 1,
        sensor_seed: int = 0,
        *,
        counts: Sequence[int] | None = None,
        params: SensorParams | None = None,
        legs_per_world: int | None = None,
    ) -> None:
        spec = model if isinstance(model, ModelSpec) else load_model(model)
        self.spec = spec
        self.config = SensorConfig(
            seed=sensor_seed,
            counts=spec.sensor_counts if counts is None else tuple(counts),
            l_min=spec.l_min,
            params=SensorParams() if params is None else params,
        )
        self.legs = LegBatch(spec, n, legs_per_world=legs_per_world)
        self.sensors = SensorBatch([self.config.array(spec.muscle_names) for _ in range(self.legs.n)])
        self._ready = np.zeros(self.legs.n, dtype=bool)
        self._k = np.zeros(self.legs.n, dtype=np.int64)
        self._closed = False

    @property
    def n(self) -> int:
        return self.legs.n

    @property
    def model(self) -> str:
        return self.spec.name

    @property
    def n_muscles(self) -> int:
        return self.legs.n_muscles

    @property
    def n_joints(self) -> int:
        return self.legs.n_joints

    @property
    def n_sensors(self) -> int:
        return self.config.n_sensors

    @property
    def time(self) -> np.ndarray:
        """(n,) each leg's time since its last reset, s."""
        return self._k * SAMPLE_DT

    def close(self) -> None:
        """Disconnect every PyBullet client (idempotent)."""
        self.legs.close()
        self._closed = True

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> SensedLegBatch:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __deepcopy__(self, memo: dict) -> SensedLegBatch:
        raise TypeError("a SensedLegBatch cannot be copied: it owns PyBullet worlds; make another one")

    def __reduce__(self):
        raise TypeError(
            "a SensedLegBatch cannot be pickled: it owns PyBullet worlds; make it again in the other process"
        )

    def reset(
        self,
        index: Any,
        seeds: Sequence[int | None],
        schedules: Sequence[FaultSchedule | None] | None = None,
        *,
        fault_seeds: Sequence[Any] | None = None,
        noise_seeds: Sequence[int | None] | None = None,
    ) -> None:
        """Start a run of some legs, each as :meth:`SensedLeg.reset` (``fault_seed`` defaults to its seed).

        Args:
            index: Which legs: None (all), an index, distinct indices or an (n,) bool mask.
            seeds: One seed per reset leg (its starting posture; None: the reference posture).
            schedules: None, or one schedule (or None) per reset leg.
            fault_seeds: None (each leg's seed), or one fault seed per reset leg.
            noise_seeds: None (the legs' own noise streams), or one noise seed (or None) per reset leg.
        """
        if self._closed:
            raise SensedLegError("this SensedLegBatch is closed; make a new one")
        idx = self.sensors._index(index)
        k = idx.size
        for name, values in (("seeds", seeds), ("schedules", schedules), ("fault_seeds", fault_seeds),
                             ("noise_seeds", noise_seeds)):  # fmt: skip
            if values is not None and len(values) != k:
                raise SensedLegError(f"{name} has {len(values)} entries for {k} reset legs")
        schedules = [None] * k if schedules is None else list(schedules)
        for sched in schedules:
            if sched is not None and not isinstance(sched, FaultSchedule):
                raise TypeError(f"a schedule must be a FaultSchedule or None, got {type(sched).__name__}")
        fault_seeds = list(seeds) if fault_seeds is None else list(fault_seeds)
        self.legs.reset(idx, seed=list(seeds))
        lengths0 = self.legs.muscle_lengths()[idx]
        self.sensors.reset(idx, lengths0, schedules, fault_seeds, noise_seeds)
        self._ready[idx] = True
        self._k[idx] = 0

    def step(self, u: np.ndarray, index: Any = None) -> ReadingBatch:
        """Hold excitations ``u`` (k, M) for one 0.1 s sample on some legs (default all) and read their sensors.

        ``u`` is validated and clipped to [0, 1] as :meth:`testbed.plant.LegBatch.step` does.
        """
        if self._closed:
            raise SensedLegError("step() on a closed SensedLegBatch; make a new one")
        idx = None if index is None else self.sensors._index(index)
        rows = slice(None) if idx is None else idx
        if not self._ready[rows].all():
            bad = np.flatnonzero(~self._ready) if idx is None else idx[~self._ready[idx]]
            raise SensedLegError(f"leg(s) {bad.tolist()} were never reset; call reset() first")
        self.legs.step(u, idx)
        fine = self.legs.lengths_fine if idx is None else self.legs.lengths_fine[idx]
        raw, filtered = self.sensors.step(fine, idx)
        self._k[rows] += 1
        return ReadingBatch(self._k[rows] * SAMPLE_DT, raw, filtered, self.sensors.fault_mask[rows])

    # -------------------------------------------------------------------------------------- getters
    def joint_angles(self) -> np.ndarray:
        """(n, J) joint angles [rad]."""
        return self.legs.joint_angles()

    def joint_velocities(self) -> np.ndarray:
        """(n, J) joint angular velocities [rad/s]."""
        return self.legs.joint_velocities()

    def muscle_lengths(self) -> np.ndarray:
        """(n, M) muscle-tendon path lengths [m]."""
        return self.legs.muscle_lengths()

    def fault_mask(self) -> np.ndarray:
        """(n, S) bool: each leg's true fault mask of its last step (all False since its reset).

        A new array after every step and reset: one handed out earlier is never overwritten.
        """
        return self.sensors.fault_mask
