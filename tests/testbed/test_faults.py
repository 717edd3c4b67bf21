"""Faults at their place in the chain, schedules (Separate, Consecutive, sweep) and masks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from estimators import SensorLayout
from testbed.faults import (
    FAULTS,
    Fault,
    FaultError,
    FaultEvent,
    FaultSchedule,
    Offset,
    apply_faults,
    make_fault,
)
from testbed.recording import Recording
from testbed.sensors import ResistanceParams, SensorArray, SensorParams, add_sensors

MUSCLES = ("RF", "LB", "VI", "SB")
L_MIN = np.array([0.40, 0.38, 0.22, 0.23])
LAYOUT = SensorLayout(MUSCLES, (10,) * 4)
S = 40
K = 10
QUIET = SensorParams(noise=0.0)
LEG = 7  # the leg's seed
ONSET = 10.0
ONSET_ROW = 99  # time[99] = 10.0 s


def lengths_fine(n_steps: int, moving: bool = True) -> np.ndarray:
    t = (np.arange(n_steps * K) + 1) / (10.0 * K)
    freq = np.array([0.11, 0.17, 0.23, 0.07]) if moving else np.zeros(4)  # below the 0.57 Hz resonance
    lengths = L_MIN + 0.03 + 0.03 * np.sin(2 * np.pi * freq * t[:, None] + np.arange(4))
    return lengths.reshape(n_steps, K, 4)


def plant_recording(n_steps: int, moving: bool = True) -> Recording:
    fine = lengths_fine(n_steps, moving)
    return Recording(
        model="original",
        dt=0.1,
        muscles=MUSCLES,
        joints=("knee",),
        time=(np.arange(n_steps) + 1) * 0.1,
        u=np.zeros((n_steps, 4)),
        angles=np.zeros((n_steps, 1)),
        velocities=np.zeros((n_steps, 1)),
        lengths=fine[:, -1],
        length_rates=np.zeros((n_steps, 4)),
        lengths_fine=fine,
        meta={"l_min": L_MIN.tolist()},
    )


HEALTHY = add_sensors(plant_recording(400), seed=LEG)
HEALTHY_QUIET = add_sensors(plant_recording(400), seed=LEG, params=QUIET)
COEFFS = SensorArray(MUSCLES, LAYOUT.counts, L_MIN, LEG).coefficients
STAGES = {
    "lost": "reading",
    "stretch": "length",
    "offset": "params",
    "deviation": "reading",
    "drift": "params",
    "stuck": "reading",
    "intermittent": "reading",
    "gain_loss": "params",
    "noise_burst": "reading",
}


def chosen(rec: Recording, event: int = 0) -> np.ndarray:
    return np.array(rec.meta["faults"]["events"][event]["sensors"])


# ------------------------------------------------------------------------------- names and checks
def test_every_named_fault_is_built_with_its_stage():
    assert set(FAULTS) == set(STAGES)
    for name, stage in STAGES.items():
        fault = make_fault(name)
        assert fault.name == name and fault.stage == stage
    assert make_fault("offset", factor=2.0).factor == 2.0


def test_unknown_fault_name_lists_the_valid_names():
    with pytest.raises(FaultError) as info:
        make_fault("melted")
    for name in STAGES:
        assert name in str(info.value)
    with pytest.raises(FaultError, match="valid faults: lost"):
        FaultSchedule.separate("melted", 0.3)
    with pytest.raises(FaultError, match="its parameters: factor"):
        make_fault("offset", gain=2.0)


@pytest.mark.parametrize("fraction", [-0.1, 1.01, float("nan")])
def test_fraction_outside_0_1_is_an_error(fraction):
    with pytest.raises(FaultError, match=r"\[0, 1\]"):
        FaultSchedule.separate("lost", fraction)
    with pytest.raises(FaultError, match=r"\[0, 1\]"):
        FaultSchedule.consecutive(fraction=fraction)
    with pytest.raises(FaultError, match=r"\[0, 1\]"):
        FaultSchedule([(5.0, "offset", fraction)])


def test_bad_events_and_parameters_are_errors():
    with pytest.raises(FaultError, match="not both"):
        FaultEvent(0.0, "lost", fraction=0.1, sensors=(1,))
    with pytest.raises(FaultError, match="needs a fraction or sensors"):
        FaultEvent(0.0, "lost")
    with pytest.raises(FaultError, match="after its start"):
        FaultEvent(5.0, "lost", fraction=0.1, stop=2.0)
    with pytest.raises(FaultError, match=">= 0"):
        FaultEvent(-1.0, "lost", fraction=0.1)
    with pytest.raises(FaultError, match="there are 40"):
        FaultSchedule([(0.0, "lost", [3, 40])]).start(S, 0)
    with pytest.raises(FaultError, match="not a fault"):
        FaultSchedule([(0.0, object(), 0.1)])
    with pytest.raises(FaultError, match="max_deviation"):
        make_fault("deviation", max_deviation=1.5)
    with pytest.raises(FaultError, match="probability"):
        make_fault("intermittent", probability=2.0)
    with pytest.raises(FaultError, match="more than the 40 sensors"):
        FaultSchedule([(0.0, "lost", 0.6), (0.0, "offset", 0.6)]).start(S, 0)


# --------------------------------------------------------------------- each fault, where and when
@pytest.mark.parametrize("name", sorted(STAGES))
def test_fault_changes_exactly_the_chosen_sensors_from_the_chosen_time(name):
    rec = apply_faults(HEALTHY, FaultSchedule([(0.0, None, None), (ONSET, name, 0.3)]), seed=5)
    faulty = chosen(rec)
    assert faulty.size == 12  # round(0.3 · 40)
    others = np.setdiff1d(np.arange(S), faulty)

    expected_mask = np.zeros((400, S), dtype=bool)
    expected_mask[ONSET_ROW:, faulty] = True
    np.testing.assert_array_equal(rec.fault_mask, expected_mask)

    # untouched sensors and the samples before onset: bit for bit the healthy recording
    np.testing.assert_array_equal(rec.raw[:, others], HEALTHY.raw[:, others])
    np.testing.assert_array_equal(rec.readings[:, others], HEALTHY.readings[:, others])
    np.testing.assert_array_equal(rec.raw[:ONSET_ROW], HEALTHY.raw[:ONSET_ROW])
    np.testing.assert_array_equal(rec.readings[:ONSET_ROW], HEALTHY.readings[:ONSET_ROW])
    # every chosen sensor reads differently after onset
    after = rec.raw[ONSET_ROW + 1 :, faulty] != HEALTHY.raw[ONSET_ROW + 1 :, faulty]
    assert after.any(axis=0).all()
    assert rec.meta["faults"]["seed"] == 5 and rec.meta["faults"]["events"][0]["fault"]["name"] == name


def faulty_quiet(name: str, **params) -> tuple[Recording, np.ndarray, slice]:
    rec = apply_faults(HEALTHY_QUIET, FaultSchedule([(ONSET, make_fault(name, **params), 0.3)]), seed=5)
    return rec, chosen(rec), slice(ONSET_ROW, None)


def test_lost_offset_gain_loss_and_drift_have_their_exact_size():
    rec, idx, on = faulty_quiet("lost")
    np.testing.assert_array_equal(rec.raw[on][:, idx], 0.0)

    rec, idx, on = faulty_quiet("offset")
    offset = rec.raw[on][:, idx] - HEALTHY_QUIET.raw[on][:, idx]
    np.testing.assert_allclose(offset, np.broadcast_to(0.5 * COEFFS.r_baseline[idx], offset.shape), rtol=1e-9)

    rec, idx, on = faulty_quiet("gain_loss", gain=0.4)
    rb = COEFFS.r_baseline[idx]
    np.testing.assert_allclose(rec.raw[on][:, idx] - rb, 0.4 * (HEALTHY_QUIET.raw[on][:, idx] - rb), rtol=1e-9)

    rec, idx, on = faulty_quiet("drift", rate=0.01)
    creep = 0.01 * (rec.time[on] - ONSET)[:, None] * rb
    np.testing.assert_allclose(rec.raw[on][:, idx] - HEALTHY_QUIET.raw[on][:, idx], creep, rtol=1e-6, atol=1e-9)


def test_deviation_scales_each_sensor_by_one_factor_within_50_percent():
    rec, idx, on = faulty_quiet("deviation")
    ratio = rec.raw[on][:, idx] / HEALTHY_QUIET.raw[on][:, idx]
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), rtol=1e-12)
    d = np.array(rec.meta["faults"]["events"][0]["memory"]["deviation"])
    np.testing.assert_allclose(ratio[0], 1 + d, rtol=1e-12)
    assert (np.abs(d) <= 0.5).all() and np.unique(d).size == idx.size


def test_stuck_holds_the_value_at_onset():
    rec = apply_faults(HEALTHY, FaultSchedule([(ONSET, "stuck", 0.3)]), seed=5)
    idx = chosen(rec)
    np.testing.assert_array_equal(rec.raw[ONSET_ROW:, idx], np.broadcast_to(HEALTHY.raw[ONSET_ROW, idx], (301, 12)))
    assert np.ptp(rec.readings[-100:, idx], axis=0).max() < 1e-6  # the filter settles on the held value


def test_intermittent_drops_to_zero_with_its_probability():
    rec = apply_faults(HEALTHY, FaultSchedule([(ONSET, make_fault("intermittent", probability=0.3), 0.3)]), seed=5)
    idx = chosen(rec)
    values = rec.raw[ONSET_ROW:, idx]
    dropped = values == 0.0
    n = dropped.size
    assert abs(dropped.mean() - 0.3) < 4 * np.sqrt(0.3 * 0.7 / n)
    np.testing.assert_array_equal(values[~dropped], HEALTHY.raw[ONSET_ROW:, idx][~dropped])


def test_noise_burst_adds_noise_of_its_std():
    rec, idx, on = faulty_quiet("noise_burst", std=0.05)
    rel = rec.raw[on][:, idx] / HEALTHY_QUIET.raw[on][:, idx] - 1
    assert abs(rel.std() / 0.05 - 1) < 4 / np.sqrt(2 * rel.size)


def test_stretch_recomputes_through_the_delay_with_the_longer_sensor():
    still = plant_recording(600, moving=False)  # constant lengths: the delayed strain settles exactly
    healthy = add_sensors(still, seed=LEG, params=QUIET)
    for onset in (0.0, 5.0):
        rec = apply_faults(healthy, FaultSchedule([(onset, "stretch", 0.3)]), seed=5)
        idx = chosen(rec)
        s = np.array(rec.meta["faults"]["events"][0]["memory"]["stretch"])
        assert ((s >= 0) & (s <= 0.25)).all()
        p = SensorParams()
        muscle = np.array(LAYOUT.sensor_muscle())[idx]
        ls = (p.rest_length + p.prestrain + (still.lengths[0] - L_MIN))[muscle] * (1 + s)
        eps = 100 * (ls - p.rest_length) / p.rest_length
        settled = COEFFS.b_quad[idx] * eps**2 + COEFFS.r_baseline[idx]
        np.testing.assert_allclose(rec.raw[-1, idx], settled, rtol=1e-9)
        if onset == 0.0:  # stretched from the start: the delay starts at rest, no transient
            np.testing.assert_allclose(rec.raw[0, idx], settled, rtol=1e-9)
        else:  # switched on later: the reading rises through the sensor's delay
            row = 49  # t = 5.0 s
            assert np.all(rec.raw[row + 2, idx] < settled)
            assert np.all(rec.raw[row + 2, idx] > healthy.raw[row + 2, idx])


# ------------------------------------------------------------------------------------- schedules
def test_consecutive_switches_every_20_s_in_the_papers_order():
    healthy = add_sensors(plant_recording(1000), seed=LEG, params=QUIET)
    rec = apply_faults(healthy, FaultSchedule.consecutive(), seed=3)
    events = rec.meta["faults"]["events"]
    assert [e["fault"]["name"] for e in events] == ["lost", "stretch", "offset", "deviation"]
    assert [(e["start"], e["stop"]) for e in events] == [
        (20.0, 40.0),
        (40.0, 60.0),
        (60.0, 80.0),
        (80.0, None),
    ]
    periods = [slice(0, 199), slice(199, 399), slice(399, 599), slice(599, 799), slice(799, 1000)]
    assert not rec.fault_mask[periods[0]].any()
    sets = []
    for i, rows in enumerate(periods[1:]):
        idx = np.array(events[i]["sensors"])
        assert idx.size == 12
        expected = np.zeros((rows.stop - rows.start, S), dtype=bool)
        expected[:, idx] = True
        np.testing.assert_array_equal(rec.fault_mask[rows], expected)
        sets.append(frozenset(idx.tolist()))
    assert len(set(sets)) > 1  # a new random 30 % each period

    raw, ref = rec.raw, healthy.raw
    lost, stretched, offset, deviated = (np.array(sorted(s)) for s in sets)
    np.testing.assert_array_equal(raw[periods[1]][:, lost], 0.0)
    healed = np.setdiff1d(lost, stretched)  # Lost ends when Stretch starts
    assert (raw[periods[2]][:, healed] > 20.0).all()
    assert (raw[periods[2]][30:, stretched] > ref[periods[2]][30:, stretched]).all()
    fresh = np.setdiff1d(offset, stretched)  # a sensor released from Stretch still settles through its delay
    shift = raw[periods[3]][:, fresh] - ref[periods[3]][:, fresh]
    np.testing.assert_allclose(shift, np.broadcast_to(0.5 * COEFFS.r_baseline[fresh], shift.shape), rtol=1e-9)
    released = np.setdiff1d(stretched, np.concatenate([offset, deviated]))
    np.testing.assert_allclose(raw[periods[4]][:, released], ref[periods[4]][:, released], rtol=1e-6)
    ratio = raw[periods[4]][:, deviated] / ref[periods[4]][:, deviated]  # 1e-8: what is left of a Stretch
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), rtol=1e-6)


def test_sweep_gives_nested_sets_of_round_fraction_sensors():
    schedules = FaultSchedule.sweep()
    assert len(schedules) == 10
    resolved = [s.start(S, 4).events for s in schedules]
    counts = [ev[0].sensors.size for ev in resolved]
    assert counts == [0, 4, 8, 12, 16, 20, 24, 28, 32, 36]
    for small, big in zip(resolved[1:], resolved[2:], strict=False):
        assert set(small[0].sensors) < set(big[0].sensors)
    none = apply_faults(HEALTHY, schedules[0], seed=4)
    assert not none.fault_mask.any()
    np.testing.assert_array_equal(none.raw, HEALTHY.raw)


def test_takeover_windows_and_disjoint_concurrent_events():
    schedule = FaultSchedule(
        [(30.0, "drift", 0.1), (0.0, "lost", 0.2), (0.0, "offset", 0.2), (10.0, "stuck", [1, 2], 50.0)]
    )
    assert [e.start for e in schedule.events] == [0.0, 0.0, 10.0, 30.0]
    assert schedule.windows() == [(0.0, 10.0), (0.0, 10.0), (10.0, 50.0), (30.0, float("inf"))]
    state = schedule.start(S, 1)
    lost, offset = state.events[0].sensors, state.events[1].sensors
    assert lost.size == offset.size == 8 and not set(lost) & set(offset)
    np.testing.assert_array_equal(state.events[2].sensors, [1, 2])


def test_may_act_is_false_only_where_no_event_changes_or_marks_anything():
    schedule = FaultSchedule([(1.0, "lost", 0.2, 1.05), (2.0, "drift", 0.2, 3.0), (5.0, "stuck", [1, 2])])
    state = schedule.start(S, 3)
    grid = np.round(np.arange(0, 7.0, 0.01), 10)
    for lo in range(0, grid.size - 10, 7):
        t = grid[lo : lo + 10]
        acts = state.mask(t).any()
        assert state.may_act(float(t[0]), float(t[-1])) or not acts, t[0]
    assert not state.may_act(0.0, 0.99) and not state.may_act(1.05, 1.99) and state.may_act(1.01, 1.04)
    assert state.may_act(3.0 - 2e-9, 3.0 - 2e-9) and not state.may_act(3.0, 4.9) and state.may_act(6.0, 6.0)
    out = np.zeros((1, S), dtype=bool)
    assert state.mask(np.array([5.5]), out) is out and out[0, [1, 2]].all() and out.sum() == 2


@dataclass(frozen=True)
class LoudOffset(Offset):
    """A user's subclass of a built-in fault: its own apply must run, not the built-in's factor."""

    def apply(self, x, ctx):
        return ResistanceParams(b_quad=x.b_quad, r_baseline=x.r_baseline + 1.0)


def test_one_sample_of_constant_parameter_faults_equals_the_general_path_bit_for_bit():
    rng = np.random.default_rng(3)
    b, r = rng.uniform(1.0, 2.0, (1, S)), rng.uniform(20.0, 40.0, (1, S))
    stacked = FaultSchedule([(1.0, "offset", 0.5, 4.0), (2.0, "gain_loss", 0.5), (2.5, "offset", [0, 1, 2])])
    for schedule, fast in ((stacked, True), (FaultSchedule([(1.0, "offset", 0.3), (2.0, "drift", 0.3)]), False)):
        one, many = schedule.start(S, 5), schedule.start(S, 5)
        assert (one._factors is not None) is fast
        t = np.round(np.arange(0.0, 6.0, 0.1), 10)
        rows = ResistanceParams(np.repeat(b, t.size, 0), np.repeat(r, t.size, 0))
        many.apply("params", rows, t)  # every instant at once: the general path
        for k, x in enumerate(t):
            row = ResistanceParams(b.copy(), r.copy())
            one.apply("params", row, t[k : k + 1])
            assert np.array_equal(row.b_quad[0], rows.b_quad[k]), x
            assert np.array_equal(row.r_baseline[0], rows.r_baseline[k]), x
    assert not np.array_equal(rows.r_baseline[-1], r[0])  # the faults acted
    sub = FaultSchedule([(1.0, LoudOffset(), [4])]).start(S, 0)
    row = ResistanceParams(b.copy(), r.copy())
    sub.apply("params", row, np.array([2.0]))
    assert sub._factors is None and row.r_baseline[0, 4] == r[0, 4] + 1.0


@dataclass(frozen=True)
class Saturate(Fault):
    """A user's own fault: the reading clips at a ceiling."""

    ceiling: float = 40.0
    name: ClassVar[str] = "saturate"
    stage: ClassVar[str] = "reading"

    def apply(self, x, ctx):
        return np.minimum(x, self.ceiling)


class Shrink:
    """A duck-typed fault (no base class) acting on the sensor length."""

    name = "shrink"
    stage = "length"

    def apply(self, x, ctx):
        return x * 0.99  # shorter, still taut (L_s >= 0.21 m > 0.20 m)


def test_user_defined_faults_need_no_library_change():
    schedule = FaultSchedule([(5.0, Saturate(40.0), [0, 3, 17], 15.0), (5.0, Shrink(), [20, 21], 15.0)])
    rec = apply_faults(HEALTHY, schedule, seed=0)
    window = (rec.time >= 5.0 - 1e-9) & (rec.time < 15.0 - 1e-9)
    np.testing.assert_array_equal(rec.raw[window][:, [0, 3, 17]], np.minimum(HEALTHY.raw[window][:, [0, 3, 17]], 40.0))
    np.testing.assert_array_equal(rec.raw[~window][:, [0, 3, 17]], HEALTHY.raw[~window][:, [0, 3, 17]])
    assert (rec.raw[window][5:, [20, 21]] < HEALTHY.raw[window][5:, [20, 21]]).all()
    np.testing.assert_array_equal(rec.fault_mask.any(axis=0).nonzero()[0], [0, 3, 17, 20, 21])
    np.testing.assert_array_equal(rec.fault_mask[:, 0], window)
    assert rec.meta["faults"]["events"][0]["fault"] == {"name": "saturate", "ceiling": 40.0}


@dataclass(frozen=True)
class _Halve(Fault):
    """Returns half the rows it is given: a broken user fault."""

    name: ClassVar[str] = "halve"
    stage: ClassVar[str] = "reading"

    def apply(self, x, ctx):
        return x[: len(x) // 2]


@dataclass(frozen=True)
class _NotParams(Fault):
    name: ClassVar[str] = "not_params"
    stage: ClassVar[str] = "params"

    def apply(self, x, ctx):
        return x.b_quad


def test_a_user_fault_returning_the_wrong_thing_is_named_in_the_error():
    state = FaultSchedule([(0.0, _Halve(), [1, 2])]).start(4, seed=0)
    with pytest.raises(FaultError, match=r"fault 'halve' returned shape \(2, 2\), expected \(4, 2\)"):
        state.apply("reading", np.ones((4, 4)), np.arange(4) * 0.1)
    state = FaultSchedule([(0.0, _NotParams(), [0])]).start(4, seed=0)
    params = ResistanceParams(np.ones((3, 4)), np.ones((3, 4)))
    with pytest.raises(FaultError, match="fault 'not_params' \\(stage 'params'\\) must return ResistanceParams"):
        state.apply("params", params, np.arange(3) * 0.1)


# ------------------------------------------------------------------------ streaming, seeds, errors
def test_streaming_with_a_schedule_equals_apply_faults():
    inf = float("inf")
    schedule = FaultSchedule(
        [
            (0.0, "stretch", 0.1, inf),
            (0.0, "intermittent", 0.1, inf),
            (3.05, "stuck", 0.1, inf),
            (3.05, "noise_burst", 0.1, 12.0),
            (6.0, "drift", 0.1, inf),
            (6.0, "deviation", 0.1, inf),
            (6.0, "gain_loss", 0.1, inf),
        ]
    )
    rec = HEALTHY.slice(0, 150)
    batch = apply_faults(rec, schedule, seed=9)
    array = SensorArray(MUSCLES, LAYOUT.counts, L_MIN, LEG)
    array.reset(rec.lengths_fine[0, 0], schedule=schedule, fault_seed=9)
    raw, filtered, mask = [], [], []
    for block in rec.lengths_fine:
        r, f = array.step(block)
        raw.append(r)
        filtered.append(f)
        mask.append(array.fault_mask.copy())
    np.testing.assert_allclose(np.array(raw), batch.raw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(filtered), batch.readings, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.array(mask), batch.fault_mask)
    at_end = [e["sensors"] for e in batch.meta["faults"]["events"] if e["stop"] is None]
    np.testing.assert_array_equal(batch.fault_mask[-1].nonzero()[0], np.unique(np.concatenate(at_end)))
    assert (batch.fault_mask.sum(axis=0) > 0).sum() > 12  # the test exercises several events


def test_faulty_recording_round_trips_through_its_file(tmp_path):
    schedule = FaultSchedule([(0.0, "deviation", 0.2, float("inf")), (20.0, "lost", [1, 2])])
    rec = apply_faults(HEALTHY, schedule, seed=2)
    loaded = Recording.load(rec.save(tmp_path / "faulty.npz"))
    np.testing.assert_array_equal(loaded.fault_mask, rec.fault_mask)
    np.testing.assert_array_equal(loaded.readings, rec.readings)
    assert loaded.meta["faults"] == rec.meta["faults"]
    assert SensorLayout.coerce(loaded) == LAYOUT
    again = apply_faults(loaded, schedule, seed=2)  # the file alone is enough to recompute it
    np.testing.assert_array_equal(again.raw, rec.raw)


def test_same_fault_seed_same_faults_and_another_seed_other_sensors():
    schedule = FaultSchedule.consecutive()
    a = apply_faults(HEALTHY, schedule, seed=1)
    b = apply_faults(HEALTHY, schedule, seed=1)
    np.testing.assert_array_equal(a.raw, b.raw)
    np.testing.assert_array_equal(a.readings, b.readings)
    c = apply_faults(HEALTHY, schedule, seed=2)
    assert not np.array_equal(chosen(a), chosen(c))


def test_apply_faults_on_a_plant_recording_needs_the_legs_seed():
    plant = plant_recording(100)
    with pytest.raises(ValueError, match="seed"):
        apply_faults(plant, FaultSchedule.separate("lost", 0.3), seed=1)
    direct = apply_faults(plant, FaultSchedule.separate("lost", 0.3), seed=1, sensor_seed=LEG)
    via = apply_faults(HEALTHY.slice(0, 100), FaultSchedule.separate("lost", 0.3), seed=1)
    np.testing.assert_array_equal(direct.raw, via.raw)
    with pytest.raises(ValueError, match="fault_seed"):
        SensorArray(MUSCLES, LAYOUT.counts, L_MIN, LEG).reset(L_MIN, schedule=FaultSchedule.consecutive())
