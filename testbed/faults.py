"""Sensor faults at their physical place in the sensor chain, and fault schedules.

The fault protocol
------------------
A fault is a small frozen dataclass with named parameters, a class attribute ``name``, a class attribute
``stage`` saying where in the chain it acts, and one method::

    def apply(self, x, ctx: FaultContext) -> same type and shape as x

``apply`` receives the values of the faulty sensors at the instants the fault is active and returns the
faulty values. ``x`` depends on the stage:

- ``"length"``: (n, k) sensor lengths in m at fine instants (before the delay; the chain then
  recomputes strain, delay and resistance). Example: Stretch.
- ``"params"``: a :class:`testbed.sensors.ResistanceParams` with (n, k) ``b_quad`` and ``r_baseline`` at
  sample instants (the static strain-to-resistance map after the delay). Examples: Offset, Gain loss,
  Drift. The delay's ζ and ω_n are fixed per sensor and not faultable here.
- ``"reading"``: (n, k) raw resistance in kOhm after noise, at sample instants (the low-pass filter runs
  after it). Examples: Lost, Deviation, Stuck.

Rows are instants in time order (``ctx.t``), columns the event's sensors (``ctx.sensors``). In batch a
fault sees many rows at once, streaming one sample (or one interval of fine instants) at a time, and
the numbers must be the same: so per-event constants (a random factor per sensor, a value held since
onset) go through ``ctx.once(key, make)``, which runs ``make`` on the first call of the event only, and
per-instant randomness is drawn from ``ctx.rng`` with one draw per element of ``x`` (a Generator's
stream does not depend on how it is chunked). A new fault type needs no change here::

    @dataclass(frozen=True)
    class Saturate(Fault):
        ceiling: float = 60.0
        name: ClassVar[str] = "saturate"
        stage: ClassVar[str] = "reading"

        def apply(self, x, ctx):
            return np.minimum(x, self.ceiling)

    FaultSchedule([(10.0, Saturate(50.0), 0.2)])

Schedules
---------
A :class:`FaultSchedule` is a list of events (start time, fault, fraction of all sensors or explicit
sensor indices, optional stop). An event lasts until the next event with a *later* start takes over
(or until its explicit ``stop``): in Consecutive, the Lost sensors heal when the Stretch state starts.
Events that start together form one state and, when chosen by fraction, get disjoint sensors.
``round(fraction·S)`` (half up) sensors are chosen by a random permutation from the schedule's
Generator, so for one seed a 10 % set is inside the 20 % set (a sweep adds sensors, it does not
reshuffle them). A fault is active at instants ``start <= t < stop``, and the mask is True exactly
there; after a length fault ends, the reading still needs the sensor's own settling time (~3 s) and
the filter's few samples to recover.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from testbed.recording import Recording
from testbed.sensors import ResistanceParams, SensorConfig, sense_recording

Stage = Literal["length", "params", "reading"]
STAGES: tuple[str, ...] = ("length", "params", "reading")

_FAULTS_TAG = 0x46415554  # "FAUT": keeps fault draws apart from the sensor streams of the same seed
_EPS = 1e-9  # s; instants are compared with this slack so 20.0 s matches the sample at 19.999999999 s


class FaultError(ValueError):
    """A fault, schedule or mask request that cannot be used; the message says what is valid."""


def _round_half_up(x: float) -> int:
    return int(np.floor(x + 0.5 + 1e-9))


# ------------------------------------------------------------------------------------- protocol
@dataclass(eq=False)
class FaultContext:
    """What a fault's ``apply`` may know besides the values it changes.

    Attributes:
        t: (n,) instants of the rows of ``x``, s.
        onset: Start of the event, s.
        stop: End of the event (``inf`` if it never ends), s.
        sensors: (k,) global indices of the event's sensors (the columns of ``x``).
        rng: The event's own random stream.
        memory: Per-event storage that persists across calls (use :meth:`once`).
    """

    t: np.ndarray
    onset: float
    stop: float
    sensors: np.ndarray
    rng: np.random.Generator
    memory: dict[str, Any]

    @property
    def n_sensors(self) -> int:
        return int(self.sensors.shape[0])

    def once(self, key: str, make: Callable[[], Any]) -> Any:
        """The value stored under ``key`` for this event, made by ``make()`` on the first call."""
        if key not in self.memory:
            self.memory[key] = make()
        return self.memory[key]


@dataclass(frozen=True)
class Fault:
    """Base of all faults (see the module docstring for the protocol); subclass and define ``apply``."""

    name: ClassVar[str] = "fault"
    stage: ClassVar[str] = "reading"

    def apply(self, x: Any, ctx: FaultContext) -> Any:
        """Return the faulty values of ``x`` (same type and shape) at the instants ``ctx.t``."""
        raise NotImplementedError


def _check_range(fault: str, name: str, value: float, lo: float, hi: float, hi_open: bool = False) -> None:
    ok = np.isfinite(value) and lo <= value and (value < hi if hi_open else value <= hi)
    if not ok:
        bracket = ")" if hi_open else "]"
        raise FaultError(f"{fault}: {name} must be in [{lo}, {hi}{bracket}, got {value!r}")


@dataclass(frozen=True)
class Lost(Fault):
    """The reading is 0 (a ruptured sensor or a broken wire)."""

    name: ClassVar[str] = "lost"
    stage: ClassVar[str] = "reading"

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        return np.zeros_like(x)


@dataclass(frozen=True)
class Stretch(Fault):
    """The sensor is displaced and stretched: its length becomes ``L_s·(1 + s)``, ``s ~ U(0, max_stretch)``.

    ``s`` is drawn once per sensor at onset (kept as ``memory["stretch"]``); strain, delay and resistance
    follow from the new length.
    """

    max_stretch: float = 0.25
    name: ClassVar[str] = "stretch"
    stage: ClassVar[str] = "length"

    def __post_init__(self) -> None:
        _check_range("stretch", "max_stretch", self.max_stretch, 0.0, 10.0)

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        s = ctx.once("stretch", lambda: ctx.rng.uniform(0.0, self.max_stretch, size=ctx.n_sensors))
        return x * (1.0 + s)


@dataclass(frozen=True)
class Offset(Fault):
    """The baseline resistance is multiplied by ``factor`` (1.5: +50 %; self-healing, plastic deformation)."""

    factor: float = 1.5
    name: ClassVar[str] = "offset"
    stage: ClassVar[str] = "params"

    def __post_init__(self) -> None:
        _check_range("offset", "factor", self.factor, 0.0, 1e6)

    def apply(self, x: ResistanceParams, ctx: FaultContext) -> ResistanceParams:
        return ResistanceParams(b_quad=x.b_quad, r_baseline=x.r_baseline * self.factor)


@dataclass(frozen=True)
class GainLoss(Fault):
    """The sensitivity drops: ``b_quad`` is multiplied by ``gain`` (partial cracking of the conductor)."""

    gain: float = 0.5
    name: ClassVar[str] = "gain_loss"
    stage: ClassVar[str] = "params"

    def __post_init__(self) -> None:
        _check_range("gain_loss", "gain", self.gain, 0.0, 1e6)

    def apply(self, x: ResistanceParams, ctx: FaultContext) -> ResistanceParams:
        return ResistanceParams(b_quad=x.b_quad * self.gain, r_baseline=x.r_baseline)


@dataclass(frozen=True)
class Drift(Fault):
    """The baseline creeps: ``R_baseline·(1 + rate·(t - onset))``, ``rate`` in 1/s (0.005: +50 % in 100 s)."""

    rate: float = 0.005
    name: ClassVar[str] = "drift"
    stage: ClassVar[str] = "params"

    def __post_init__(self) -> None:
        _check_range("drift", "rate", self.rate, -1.0, 1.0)

    def apply(self, x: ResistanceParams, ctx: FaultContext) -> ResistanceParams:
        creep = 1.0 + self.rate * (ctx.t - ctx.onset)
        return ResistanceParams(b_quad=x.b_quad, r_baseline=x.r_baseline * creep[:, None])


@dataclass(frozen=True)
class Deviation(Fault):
    """The reading is scaled by ``1 + d``, ``d ~ U(-max_deviation, max_deviation)`` once per sensor.

    ``d`` is kept as ``memory["deviation"]``.
    """

    max_deviation: float = 0.5
    name: ClassVar[str] = "deviation"
    stage: ClassVar[str] = "reading"

    def __post_init__(self) -> None:
        _check_range("deviation", "max_deviation", self.max_deviation, 0.0, 1.0)

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        d = ctx.once("deviation", lambda: ctx.rng.uniform(-self.max_deviation, self.max_deviation, size=ctx.n_sensors))
        return x * (1.0 + d)


@dataclass(frozen=True)
class Stuck(Fault):
    """The reading freezes at its value at onset (the first raw sample under the fault)."""

    name: ClassVar[str] = "stuck"
    stage: ClassVar[str] = "reading"

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        held = ctx.once("held", lambda: x[0].copy())
        return np.broadcast_to(held, x.shape).copy()


@dataclass(frozen=True)
class Intermittent(Fault):
    """A loose contact: each sample drops to 0 independently with ``probability``."""

    probability: float = 0.1
    name: ClassVar[str] = "intermittent"
    stage: ClassVar[str] = "reading"

    def __post_init__(self) -> None:
        _check_range("intermittent", "probability", self.probability, 0.0, 1.0)

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        drop = ctx.rng.random(x.shape) < self.probability
        return np.where(drop, 0.0, x)


@dataclass(frozen=True)
class NoiseBurst(Fault):
    """Extra Gaussian noise (interference): std ``std`` as a fraction of the reading, on top of the 0.4 %."""

    std: float = 0.05
    name: ClassVar[str] = "noise_burst"
    stage: ClassVar[str] = "reading"

    def __post_init__(self) -> None:
        _check_range("noise_burst", "std", self.std, 0.0, 1e3)

    def apply(self, x: np.ndarray, ctx: FaultContext) -> np.ndarray:
        return x + self.std * x * ctx.rng.standard_normal(x.shape)


#: The built-in faults by name.
FAULTS: dict[str, type[Fault]] = {
    cls.name: cls for cls in (Lost, Stretch, Offset, Deviation, Drift, Stuck, Intermittent, GainLoss, NoiseBurst)
}


def make_fault(name: str, **params: Any) -> Fault:
    """A built-in fault by name, its parameters as keywords (for example ``make_fault("offset", factor=2)``).

    Raises:
        FaultError: For an unknown name (listing the valid names) or an unknown parameter (listing the
            fault's parameters).
    """
    if name not in FAULTS:
        raise FaultError(f"unknown fault {name!r}; valid faults: {', '.join(FAULTS)}")
    cls = FAULTS[name]
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise FaultError(
            f"fault {name!r} has no parameter(s) {', '.join(unknown)}; its parameters: {', '.join(valid) or 'none'}"
        )
    return cls(**params)


def _as_fault(fault: Fault | str | None) -> Fault | None:
    if fault is None or fault == "normal":
        return None
    if isinstance(fault, str):
        return make_fault(fault)
    stage = getattr(fault, "stage", None)
    if stage not in STAGES or not callable(getattr(fault, "apply", None)):
        raise FaultError(
            f"{fault!r} is not a fault: it needs a 'stage' in {STAGES} and an apply(x, ctx) method, or give "
            f"a name from: {', '.join(FAULTS)}"
        )
    return fault


def _name(fault: Any) -> str:
    """A fault's name for an error message (built only when one is raised: it walks the dataclass fields)."""
    return fault_spec(fault)["name"]


def fault_spec(fault: Any) -> dict[str, Any] | None:
    """A JSON-serializable description of a fault: its name and parameters."""
    if fault is None:
        return None
    spec: dict[str, Any] = {"name": getattr(fault, "name", type(fault).__name__)}
    if dataclasses.is_dataclass(fault):
        for f in dataclasses.fields(fault):
            value = getattr(fault, f.name)
            spec[f.name] = value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)
    return spec


# ------------------------------------------------------------------------------------- schedules
@dataclass(frozen=True)
class FaultEvent:
    """One fault switched on at ``start`` on a fraction of all sensors or on explicit sensors.

    Attributes:
        start: Start time, s from the beginning of the run.
        fault: A fault, a built-in fault name, or None (the Normal state: nothing fails).
        fraction: Fraction of all sensors, in [0, 1]; ``round(fraction·S)`` of them are chosen at random.
        sensors: Explicit sensor indices instead of a fraction.
        stop: End time, s; None means until the next event with a later start takes over.
    """

    start: float
    fault: Fault | str | None
    fraction: float | None = None
    sensors: tuple[int, ...] | None = None
    stop: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "fault", _as_fault(self.fault))
        if not (np.isfinite(self.start) and self.start >= 0):
            raise FaultError(f"event start must be a time >= 0 s, got {self.start!r}")
        if self.stop is not None and not self.stop > self.start:
            raise FaultError(f"event stop ({self.stop!r}) must be after its start ({self.start!r})")
        if self.fraction is not None and self.sensors is not None:
            raise FaultError("give an event either a fraction or explicit sensors, not both")
        if self.fraction is not None:
            if isinstance(self.fraction, bool) or not (np.isfinite(self.fraction) and 0 <= self.fraction <= 1):
                raise FaultError(f"fraction of sensors must be in [0, 1], got {self.fraction!r}")
            object.__setattr__(self, "fraction", float(self.fraction))
        if self.sensors is not None:
            idx = np.asarray(self.sensors)
            if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)) or (idx < 0).any():
                raise FaultError(f"event sensors must be non-negative sensor indices, got {self.sensors!r}")
            if len(set(idx.tolist())) != idx.size:
                raise FaultError(f"event sensors repeat an index: {self.sensors!r}")
            object.__setattr__(self, "sensors", tuple(int(i) for i in idx))
        if self.fault is not None and self.fraction is None and self.sensors is None:
            raise FaultError(f"event with fault {fault_spec(self.fault)['name']!r} needs a fraction or sensors")

    @classmethod
    def from_tuple(cls, item: Sequence[Any]) -> FaultEvent:
        """An event from ``(start, fault, fraction_or_sensors[, stop])``; a list gives sensor indices."""
        if not 2 <= len(item) <= 4:
            raise FaultError(f"an event is (start, fault, fraction or sensors[, stop]), got {item!r}")
        start, fault, which, stop = (*item, None, None)[:4]
        if which is None or isinstance(which, (float, int, np.floating, np.integer)) and not isinstance(which, bool):
            return cls(float(start), fault, fraction=None if which is None else float(which), stop=stop)
        return cls(float(start), fault, sensors=tuple(which), stop=stop)

    def to_dict(self) -> dict[str, Any]:
        return {
            "start": self.start,
            "fault": fault_spec(self.fault),
            "fraction": self.fraction,
            "sensors": None if self.sensors is None else list(self.sensors),
            "stop": self.stop,
        }


def _default_fractions() -> tuple[float, ...]:
    return tuple(i / 10 for i in range(10))


@dataclass(frozen=True)
class FaultSchedule:
    """Events in time; build with :meth:`separate`, :meth:`consecutive`, :meth:`sweep` or from a list.

    Attributes:
        events: :class:`FaultEvent` objects, or tuples ``(start, fault, fraction_or_sensors[, stop])``;
            kept sorted by start (stable).
    """

    events: tuple[FaultEvent, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if isinstance(self.events, FaultEvent):
            raise FaultError("FaultSchedule takes a list of events; wrap the single event in a list")
        events = [e if isinstance(e, FaultEvent) else FaultEvent.from_tuple(e) for e in self.events]
        object.__setattr__(self, "events", tuple(sorted(events, key=lambda e: e.start)))

    # ------------------------------------------------------------------------------ constructors
    @classmethod
    def normal(cls) -> FaultSchedule:
        """No faults (the masks are all False)."""
        return cls(())

    @classmethod
    def separate(cls, fault: Fault | str | None, fraction: float = 0.3) -> FaultSchedule:
        """One fault on a random ``fraction`` of the sensors for the whole run (paper 3.1, Separate)."""
        return cls((FaultEvent(0.0, fault, fraction=None if _as_fault(fault) is None else fraction),))

    @classmethod
    def consecutive(
        cls,
        period: float = 20.0,
        fraction: float = 0.3,
        order: Sequence[Fault | str | None] = (None, "lost", "stretch", "offset", "deviation"),
    ) -> FaultSchedule:
        """Every ``period`` s a new random ``fraction`` and the next state of ``order`` (paper 3.1).

        The previous state's faults end when the next starts; the last state lasts to the end.
        """
        if not (np.isfinite(period) and period > 0):
            raise FaultError(f"period must be a positive time in s, got {period!r}")
        events = []
        for i, fault in enumerate(order):
            f = _as_fault(fault)
            events.append(FaultEvent(i * period, f, fraction=None if f is None else fraction))
        return cls(tuple(events))

    @classmethod
    def sweep(cls, fault: Fault | str = "offset", fractions: Sequence[float] | None = None) -> list[FaultSchedule]:
        """One Separate schedule per fraction (paper 3.2: Offset on 0 %, 10 %, …, 90 %)."""
        fractions = _default_fractions() if fractions is None else tuple(fractions)
        return [cls.separate(fault, f) for f in fractions]

    @classmethod
    def from_list(cls, items: Iterable[Sequence[Any] | FaultEvent]) -> FaultSchedule:
        """A schedule from ``(start, fault, fraction_or_sensors[, stop])`` tuples or events."""
        return cls(tuple(items))

    def shifted(self, seconds: float) -> FaultSchedule:
        """The same schedule starting ``seconds`` later (for a run that begins with a warm-up)."""
        return FaultSchedule(
            tuple(
                dataclasses.replace(e, start=e.start + seconds, stop=None if e.stop is None else e.stop + seconds)
                for e in self.events
            )
        )

    # ------------------------------------------------------------------------------------ windows
    def windows(self) -> list[tuple[float, float]]:
        """``(start, stop)`` of every event: its explicit stop, else the next later start, else inf."""
        starts = sorted({e.start for e in self.events})
        out = []
        for e in self.events:
            if e.stop is not None:
                out.append((e.start, float(e.stop)))
                continue
            later = [s for s in starts if s > e.start]
            out.append((e.start, later[0] if later else float("inf")))
        return out

    def start(self, n_sensors: int, seed: int | np.random.Generator) -> FaultState:
        """Choose the sensors of every event and give each event its random stream.

        Args:
            n_sensors: Number of sensors S.
            seed: A non-negative int or a Generator; the same int gives the same choice.

        Returns:
            A fresh :class:`FaultState` (one per run: it keeps per-event memory).
        """
        if isinstance(seed, np.random.Generator):
            rng = seed
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0:
            rng = np.random.default_rng([int(seed), _FAULTS_TAG])
        else:
            raise FaultError(f"fault seed must be a non-negative int or a numpy Generator, got {seed!r}")
        active: list[_ActiveEvent] = []
        taken: dict[float, set[int]] = {}
        for event, (start, stop) in zip(self.events, self.windows(), strict=True):
            if event.fault is None:
                continue
            group = taken.setdefault(event.start, set())
            if event.sensors is not None:
                bad = [i for i in event.sensors if i >= n_sensors]
                if bad:
                    raise FaultError(f"event at {event.start} s names sensor(s) {bad}, but there are {n_sensors}")
                sensors = np.array(event.sensors, dtype=int)
            else:
                count = _round_half_up(event.fraction * n_sensors)
                candidates = np.array(sorted(set(range(n_sensors)) - group), dtype=int)
                if count > candidates.size:
                    raise FaultError(f"events starting at {event.start} s ask for more than the {n_sensors} sensors")
                sensors = np.sort(rng.permutation(candidates)[:count])
            group.update(sensors.tolist())
            child = np.random.default_rng([int(x) for x in rng.integers(0, 2**32, size=4)])
            active.append(_ActiveEvent(start, stop, event.fault, sensors, child))
        return FaultState(tuple(active), int(n_sensors))

    def to_dict(self) -> dict[str, Any]:
        return {"events": [e.to_dict() for e in self.events]}


# Built-in parameter faults that multiply one coefficient by a constant: (b_quad factor, r_baseline factor).
_CONSTANT_FACTORS: dict[type, Callable[[Fault], tuple[float | None, float | None]]] = {
    Offset: lambda f: (None, f.factor),
    GainLoss: lambda f: (f.gain, None),
}


@dataclass(eq=False)
class _ActiveEvent:
    start: float
    stop: float
    fault: Fault
    sensors: np.ndarray
    rng: np.random.Generator
    memory: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # The active instants [lo, hi): every test of whether the event acts compares with these.
        self.lo, self.hi = self.start - _EPS, self.stop - _EPS

    def rows(self, t: np.ndarray) -> tuple[int, int]:
        """The contiguous rows of sorted instants ``t`` where the event is active."""
        if t.shape[0] == 1:  # a stream's one sample: searchsorted's comparisons on a float, at a third of the cost
            x = t.item()
            return int(x < self.lo), int(x < self.hi)
        lo = int(t.searchsorted(self.lo, side="left"))  # the method: np.searchsorted's wrapper costs more
        hi = int(t.searchsorted(self.hi, side="left"))
        return lo, hi


class FaultState:
    """A schedule resolved for one run: chosen sensors, per-event streams and memory.

    Built by :meth:`FaultSchedule.start`; the sensor chain calls :meth:`apply` at each stage and
    :meth:`mask` per sample.
    """

    def __init__(self, events: tuple[_ActiveEvent, ...], n_sensors: int) -> None:
        self.events = events
        self.n_sensors = n_sensors
        self._stages = {e.fault.stage for e in events if e.sensors.size}
        self._windows = [(e.lo, e.hi) for e in events if e.sensors.size]  # each event's active instants
        # The parameter faults as constant factors of their sensors' coefficients, when every one of them is
        # a built-in Offset or Gain loss (exact types: a subclass may apply anything): one sample then needs
        # a multiplication per active event, not the general path's copies and checks.
        params = [e for e in events if e.fault.stage == "params" and e.sensors.size]
        self._factors = None
        if params and all(type(e.fault) in _CONSTANT_FACTORS for e in params):
            self._factors = [(e.lo, e.hi, e.sensors, *_CONSTANT_FACTORS[type(e.fault)](e.fault)) for e in params]

    def has_stage(self, stage: str) -> bool:
        """Whether any event acts at ``stage``."""
        return stage in self._stages

    def may_act(self, t0: float, t1: float) -> bool:
        """Whether an event may be active at an instant in [t0, t1]; False: :meth:`apply` and :meth:`mask`
        do nothing at any such instant, so a stream (one sample at a time) can skip them there."""
        return any(lo <= t1 and t0 < hi for lo, hi in self._windows)

    def apply(self, stage: str, values: Any, t: np.ndarray) -> None:
        """Apply every active event of ``stage`` in place.

        Args:
            stage: ``"length"``, ``"params"`` or ``"reading"``.
            values: (n, S) array, or a :class:`ResistanceParams` of (n, S) arrays for ``"params"``.
            t: (n,) sorted instants of the rows, s.
        """
        if stage == "params" and self._factors is not None and t.shape[0] == 1:
            x = t.item()  # one sample: each active event multiplies its sensors' coefficient in place
            for lo, hi, cols, b_factor, r_factor in self._factors:
                if lo <= x < hi:
                    if b_factor is not None:
                        values.b_quad[0, cols] *= b_factor
                    if r_factor is not None:
                        values.r_baseline[0, cols] *= r_factor
            return
        for event in self.events:
            if event.fault.stage != stage or not event.sensors.size:
                continue
            lo, hi = event.rows(t)
            if lo >= hi:
                continue
            cols = event.sensors
            ctx = FaultContext(t[lo:hi], event.start, event.stop, cols, event.rng, event.memory)
            if stage == "params":
                sub = ResistanceParams(values.b_quad[lo:hi, cols], values.r_baseline[lo:hi, cols])
                out = event.fault.apply(sub, ctx)
                if not isinstance(out, ResistanceParams):
                    raise FaultError(f"fault {_name(event.fault)!r} (stage 'params') must return ResistanceParams")
                values.b_quad[lo:hi, cols] = self._checked(event.fault, out.b_quad, sub.b_quad.shape)
                values.r_baseline[lo:hi, cols] = self._checked(event.fault, out.r_baseline, sub.r_baseline.shape)
            else:
                sub = values[lo:hi, cols]
                values[lo:hi, cols] = self._checked(event.fault, event.fault.apply(sub, ctx), sub.shape)

    @staticmethod
    def _checked(fault: Fault, out: Any, shape: tuple[int, ...]) -> np.ndarray:
        out = np.asarray(out, dtype=float)
        if out.shape != shape:
            raise FaultError(f"fault {_name(fault)!r} returned shape {out.shape}, expected {shape}")
        return out

    def mask(self, t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(n, S) bool: True where a sensor is under a fault at the sample instants ``t``.

        ``out``: an (n, S) bool array of False to mark in place (and return) instead of a new one.
        """
        out = np.zeros((t.shape[0], self.n_sensors), dtype=bool) if out is None else out
        for event in self.events:
            lo, hi = event.rows(t)
            out[lo:hi, event.sensors] = True
        return out

    def to_dict(self) -> list[dict[str, Any]]:
        """The resolved events (JSON-serializable): window, fault, chosen sensors, per-event draws.

        ``stop`` is None for an event that lasts to the end of the run.
        """

        def plain(value: Any) -> Any:
            return value.tolist() if isinstance(value, np.ndarray) else value

        return [
            {
                "start": e.start,
                "stop": None if np.isinf(e.stop) else e.stop,
                "fault": fault_spec(e.fault),
                "sensors": e.sensors.tolist(),
                "memory": {k: plain(v) for k, v in e.memory.items()},
            }
            for e in self.events
        ]


# ------------------------------------------------------------------------------------ recordings
def apply_faults(
    recording: Recording,
    schedule: FaultSchedule,
    seed: int | np.random.Generator,
    *,
    sensor_seed: int | None = None,
    l_min: Sequence[float] | np.ndarray | None = None,
    counts: int | Sequence[int] | None = None,
    noise_seed: int | None = None,
) -> Recording:
    """Recompute a recording's sensor readings with faults, and their true mask.

    The sensors (parameters and noise) are the recording's own, from ``meta['sensors']`` as written by
    :func:`testbed.sensors.add_sensors` (or from the keyword arguments for a plant-only recording), so
    every sensor a fault does not touch keeps bit-for-bit the readings of the healthy recording.

    Args:
        recording: A recording with ``lengths_fine`` (and normally sensors added).
        schedule: The faults.
        seed: Seed of the fault draws (which sensors fail, per-sensor factors, per-sample randomness);
            not the leg's seed.
        sensor_seed: The leg's seed, if the recording has no ``meta['sensors']``.
        l_min: Shortest muscle lengths, if neither ``meta['sensors']`` nor ``meta['l_min']`` has them.
        counts: Sensors per muscle, if the recording has none.
        noise_seed: Extra noise seed, if different from the recording's.

    Returns:
        The recording with faulty ``raw`` and ``readings``, ``fault_mask`` (T, S), and ``meta['faults']``
        describing the schedule, the seed and the chosen sensors.
    """
    config = SensorConfig.for_recording(recording, sensor_seed, l_min=l_min, counts=counts, noise_seed=noise_seed)
    return sense_recording(recording, config, schedule, seed)


# ---------------------------------------------------------------------------------- augmentation
#: Independent mask sets per model (paper 3.3: RFLB adds three more sets to the first).
