"""For any valid fault specification, the faulty recording keeps its shape and its untouched sensors.

Hypothesis draws schedules of one to four events: any built-in fault (or the Normal state) with any
parameters inside their documented ranges, a start anywhere in (or past) the run, an optional stop,
and either a fraction of the sensors or explicit sensor indices. Whatever it draws:

- ``raw``, ``readings`` and ``fault_mask`` keep the healthy recording's (T, S) shape, the mask is bool;
- every sensor no event chose reads bit for bit what it read healthy (raw and filtered);
- every chosen sensor reads bit for bit what it read healthy before its first fault starts;
- the mask is True exactly where an event is active on one of its sensors.
"""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from testbed.collect import record
from testbed.faults import FaultError, FaultSchedule, apply_faults, make_fault
from testbed.sensors import add_sensors

HEALTHY = add_sensors(record("original", 6.0, seed=11), seed=2)
HEALTHY_RAW, HEALTHY_READINGS = HEALTHY.raw.copy(), HEALTHY.readings.copy()
T, S = HEALTHY.readings.shape
# SOFTLEG_HYPOTHESIS_SCALE=10 runs ten times the examples (benchmarks/RESULTS.md reports such a run).
SCALE = float(os.environ.get("SOFTLEG_HYPOTHESIS_SCALE", "1"))
FAST = {"deadline": None, "phases": [Phase.explicit, Phase.reuse, Phase.generate, Phase.shrink]}
DURATION = HEALTHY.duration

finite = {"allow_nan": False, "allow_infinity": False}
PARAMS = {
    "lost": st.fixed_dictionaries({}),
    "stuck": st.fixed_dictionaries({}),
    "stretch": st.fixed_dictionaries({"max_stretch": st.floats(0.0, 10.0, **finite)}),
    "offset": st.fixed_dictionaries({"factor": st.floats(0.0, 1e6, **finite)}),
    "gain_loss": st.fixed_dictionaries({"gain": st.floats(0.0, 1e6, **finite)}),
    "drift": st.fixed_dictionaries({"rate": st.floats(-1.0, 1.0, **finite)}),
    "deviation": st.fixed_dictionaries({"max_deviation": st.floats(0.0, 1.0, **finite)}),
    "intermittent": st.fixed_dictionaries({"probability": st.floats(0.0, 1.0, **finite)}),
    "noise_burst": st.fixed_dictionaries({"std": st.floats(0.0, 1e3, **finite)}),
}


def overbooked(schedule: FaultSchedule) -> bool:
    """Whether events starting together ask for more sensors than are left (the documented refusal)."""
    taken: dict[float, int] = {}
    for e in schedule.events:
        if e.fault is None:
            continue
        used = taken.get(e.start, 0)
        if e.sensors is not None:
            taken[e.start] = used + len(e.sensors)  # an upper bound on the sensors they take away
        else:
            need = int(np.floor(e.fraction * S + 0.5 + 1e-9))
            if need > S - used:
                return True
            taken[e.start] = used + need
    return False


@st.composite
def events(draw):
    name = draw(st.sampled_from([None, *PARAMS]))
    fault = None if name is None else make_fault(name, **draw(PARAMS[name]))
    start = draw(st.one_of(st.floats(0.0, DURATION + 1.0, **finite), st.sampled_from([0.0, 2.0, 3.05])))
    stop = draw(st.one_of(st.none(), st.floats(0.01, DURATION, **finite).map(lambda d: start + d)))
    if fault is None:
        return (start, None, None, stop)
    if draw(st.booleans()):
        return (start, fault, draw(st.floats(0.0, 1.0, **finite)), stop)
    return (start, fault, draw(st.lists(st.integers(0, S - 1), unique=True, max_size=S)), stop)


@settings(max_examples=int(60 * SCALE), suppress_health_check=[HealthCheck.too_slow], **FAST)
@given(items=st.lists(events(), min_size=1, max_size=4), seed=st.integers(0, 2**32 - 1))
def test_any_valid_schedule_keeps_shape_and_untouched_sensors_bit_for_bit(items, seed):
    schedule = FaultSchedule(items)
    try:
        faulty = apply_faults(HEALTHY, schedule, seed=seed)
    except FaultError as exc:
        # The one documented refusal for valid events: fractions starting together ask for more than S.
        assert "ask for more than the 40 sensors" in str(exc)
        assert overbooked(schedule)
        return
    for name in ("raw", "readings"):
        arr = getattr(faulty, name)
        assert arr.shape == (T, S) and arr.dtype == HEALTHY.readings.dtype, name
    assert faulty.fault_mask.shape == (T, S) and faulty.fault_mask.dtype == bool
    assert faulty.sensor_counts == HEALTHY.sensor_counts

    resolved = faulty.meta["faults"]["events"]
    first_onset = np.full(S, np.inf)
    expected_mask = np.zeros((T, S), dtype=bool)
    for ev in resolved:
        cols = np.asarray(ev["sensors"], dtype=int)
        if cols.size:
            first_onset[cols] = np.minimum(first_onset[cols], ev["start"])
        stop = np.inf if ev["stop"] is None else ev["stop"]
        rows = (HEALTHY.time >= ev["start"] - 1e-9) & (HEALTHY.time < stop - 1e-9)
        expected_mask[np.ix_(rows, cols)] = True
    np.testing.assert_array_equal(faulty.fault_mask, expected_mask)

    untouched = np.isinf(first_onset)
    assert np.array_equal(faulty.raw[:, untouched], HEALTHY.raw[:, untouched])
    assert np.array_equal(faulty.readings[:, untouched], HEALTHY.readings[:, untouched])
    for s in np.flatnonzero(~untouched):
        before = HEALTHY.time < first_onset[s] - 1e-9
        assert np.array_equal(faulty.raw[before, s], HEALTHY.raw[before, s]), s
        assert np.array_equal(faulty.readings[before, s], HEALTHY.readings[before, s]), s
    # the healthy recording itself is never changed in place
    assert np.array_equal(HEALTHY.raw, HEALTHY_RAW) and np.array_equal(HEALTHY.readings, HEALTHY_READINGS)
    assert not HEALTHY.fault_mask.any()


@settings(max_examples=int(15 * SCALE), **FAST)
@given(fraction=st.floats(0.0, 1.0, **finite), seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(PARAMS)))
def test_same_seed_same_faulty_recording(fraction, seed, name):
    schedule = FaultSchedule([(1.0, name, fraction)])
    a, b = apply_faults(HEALTHY, schedule, seed=seed), apply_faults(HEALTHY, schedule, seed=seed)
    assert np.array_equal(a.raw, b.raw) and np.array_equal(a.fault_mask, b.fault_mask)
    assert int(a.fault_mask[-1].sum()) == int(np.floor(fraction * S + 0.5 + 1e-9))
