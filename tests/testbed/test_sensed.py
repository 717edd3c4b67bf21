"""The sensed leg: one leg, its sensors and the faults of a run, streaming and batch."""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle

import numpy as np
import pytest

from testbed.babbling import babble
from testbed.collect import record
from testbed.faults import FaultSchedule, apply_faults
from testbed.recording import Recording
from testbed.sensed import Reading, SensedLeg, SensedLegBatch, SensedLegError
from testbed.sensors import SensorConfig, SensorError, SensorParams, add_sensors

SCHEDULE = FaultSchedule([(1.0, "offset", 0.3), (2.0, "stretch", 0.2)])


def _u(n: int, seed: int = 0, model_muscles: int = 4) -> np.ndarray:
    return babble(model_muscles, n, np.random.default_rng(seed))


def test_simulate_is_record_plus_add_sensors_plus_apply_faults_bit_for_bit():
    # record() drives a bare SensedLeg; a SensedLeg with sensors gives the same recording with its readings.
    rec = record("original", 3.0, seed=5)
    with SensedLeg("original", sensor_seed=2) as leg:
        posture = int(np.random.SeedSequence(5).spawn(2)[0].generate_state(1)[0])
        leg.reset(posture, noise_seed=11)
        healthy = leg.simulate(rec.u)
        leg.reset(posture, SCHEDULE, fault_seed=4, noise_seed=11)
        faulty = leg.simulate(rec.u)
    by_hand = add_sensors(rec, 2, noise_seed=11)
    for name in ("angles", "lengths_fine", "raw", "readings", "fault_mask"):
        np.testing.assert_array_equal(getattr(healthy, name), getattr(by_hand, name))
    assert healthy.meta["sensors"] == by_hand.meta["sensors"]
    by_hand = apply_faults(by_hand, SCHEDULE, seed=4)
    for name in ("raw", "readings", "fault_mask"):
        np.testing.assert_array_equal(getattr(faulty, name), getattr(by_hand, name))
    assert faulty.meta["faults"] == by_hand.meta["faults"]
    # Offset on 12 sensors from 1 s, then Stretch on 8 others from 2 s (the next event takes over).
    assert [faulty.fault_mask[k].sum() for k in (8, 9, 18, 19, 29)] == [0, 12, 12, 8, 8]


def test_streaming_steps_equal_the_batch_recording():
    u = _u(40, seed=3)
    with SensedLeg("original", sensor_seed=1) as leg:
        leg.reset(7, SCHEDULE)
        steps = [leg.step(row) for row in u]
        leg.reset(7, SCHEDULE)
        rec = leg.simulate(u)
    assert all(isinstance(r, Reading) for r in steps)
    assert [r.time for r in steps] == pytest.approx(rec.time)
    np.testing.assert_allclose(np.array([r.raw for r in steps]), rec.raw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([r.readings for r in steps]), rec.readings, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.array([r.fault_mask for r in steps]), rec.fault_mask)
    assert rec.fault_mask[9].sum() == 12 and not rec.fault_mask[8].any()  # t = 1.0 s is row 9


def test_one_seed_fixes_posture_faults_and_noise_and_another_changes_them():
    u = _u(25, seed=1)

    def run(seed):
        with SensedLeg("original", sensor_seed=0) as leg:
            leg.reset(seed, SCHEDULE)
            return leg.simulate(u)

    a, b, c = run(3), run(3), run(4)
    for name in ("angles", "raw", "fault_mask"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.angles, c.angles) and not np.array_equal(a.fault_mask, c.fault_mask)


def test_bare_plant_has_no_readings():
    with SensedLeg("rflb", sensor_seed=None) as leg:
        leg.reset(0)
        reading = leg.step(np.full(2, 0.3))
        assert reading.raw.shape == (0,) and leg.n_sensors == 0 and leg.sensor_counts == ()
        leg.reset(0)
        rec = leg.simulate(np.full((5, 2), 0.3), holds=[(0.0, 0.2)])
    assert rec.raw is None and rec.sensor_counts is None and rec.meta["holds"] == [[0.0, 0.2]]
    with SensedLeg("rflb", sensor_seed=None) as leg, pytest.raises(SensedLegError, match="needs sensors"):
        leg.reset(0, SCHEDULE)


def test_sensor_counts_and_params_come_from_the_model_or_the_caller():
    assert SensedLeg("rflb").sensor_counts == (20, 20)
    leg = SensedLeg("six_muscle", sensor_seed=3, counts=(3,) * 6, params=SensorParams(noise=0.0))
    assert leg.n_sensors == 18 and leg.config.params.noise == 0.0 and leg.config.seed == 3
    leg.close()


def test_misuse_is_a_clear_error():
    leg = SensedLeg("original")
    with pytest.raises(SensedLegError, match=r"call reset\(\) before step\(\)"):
        leg.step(np.zeros(4))
    leg.reset(0)
    leg.step(np.zeros(4))
    with pytest.raises(SensedLegError, match="from reset"):
        leg.simulate(np.zeros((3, 4)))
    leg.reset(0)
    with pytest.raises(SensedLegError, match=r"expected \(T, 4\)"):
        leg.simulate(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="finite"):
        leg.step(np.array([0.1, np.nan, 0.1, 0.1]))
    with pytest.raises(TypeError, match="cannot be copied"):
        copy.deepcopy(leg)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(leg)
    leg.close()
    with pytest.raises(SensedLegError, match="closed"):
        leg.step(np.zeros(4))
    with pytest.raises(SensedLegError, match="closed"):
        leg.reset(0)


def test_sensor_config_round_trips_the_stored_dict(tmp_path):
    rec = add_sensors(record("original", 1.0, seed=2), 4, noise_seed=9)
    stored = Recording.load(rec.save(tmp_path / "r.npz")).meta["sensors"]
    config = SensorConfig.from_dict(stored)
    assert config.seed == 4 and config.noise_seed == 9 and config.counts == (10,) * 4
    assert config.to_dict() == stored and json.loads(json.dumps(config.to_dict())) == stored
    assert SensorConfig.for_recording(rec) == config
    assert dataclasses.replace(config, noise_seed=None).to_dict()["noise_seed"] is None
    with pytest.raises(SensorError, match="counts"):
        SensorConfig(seed=0, counts=(10, 0), l_min=(0.3, 0.3))
    with pytest.raises(SensorError, match=r"expected \(2,\)"):
        SensorConfig(seed=0, counts=(10, 10), l_min=(0.3,))
    with pytest.raises(SensorError, match="not a sensor configuration"):
        SensorConfig.from_dict({"seed": 1})


def test_a_sensed_leg_batch_gives_each_leg_the_readings_of_its_own_sensed_leg():
    """Three legs, each its seeds and schedule; leg 1 restarts mid-run while the others step on."""
    u = np.stack([_u(30, seed=i) for i in range(3)], axis=1)
    seeds, schedules = [3, 4, 5], [SCHEDULE, None, FaultSchedule([(0.5, "lost", 0.4)])]
    want = []
    for i in range(3):
        with SensedLeg("original", sensor_seed=1) as leg:
            leg.reset(seeds[i], schedules[i], noise_seed=seeds[i])
            rows = []
            for k in range(30):
                if i == 1 and k == 12:
                    leg.reset(40, SCHEDULE, noise_seed=40)
                rows.append(leg.step(u[k, i]))
            want.append(rows)
    with SensedLegBatch("original", 3, sensor_seed=1) as legs:
        with pytest.raises(SensedLegError, match=r"leg\(s\) \[0, 1, 2\] were never reset"):
            legs.step(u[0])
        legs.reset(None, seeds, schedules, noise_seeds=seeds)
        for k in range(30):
            if k == 12:
                legs.reset([1], [40], [SCHEDULE], noise_seeds=[40])
            got = legs.step(u[k])
            for i in range(3):
                w = want[i][k]
                assert got.time[i] == pytest.approx(w.time)
                for name in ("raw", "readings", "fault_mask"):
                    assert np.array_equal(getattr(got, name)[i], getattr(w, name)), (k, i, name)
        part = legs.step(u[0, [2]], index=[2])
        assert part.readings.shape == (1, legs.n_sensors) and legs.time.tolist() == pytest.approx([3.0, 1.8, 3.1])
        with pytest.raises(SensedLegError, match="seeds has 1 entries for 2 reset legs"):
            legs.reset([0, 1], [1])
    with pytest.raises(SensedLegError, match="closed"):
        legs.step(u[0])
