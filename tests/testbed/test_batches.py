"""LegBatch and SensorBatch: n legs stepped together give each leg the numbers of its own Leg / SensorArray."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.babbling import babble
from testbed.faults import FaultSchedule
from testbed.models import load_model
from testbed.plant import Leg, LegBatch
from testbed.sensors import SensorArray, SensorBatch, SensorError

WAIT = range(10, 16)  # leg 1 sits out these steps (a subset step), as a resetting leg's neighbours do
HOLD = range(20, 35)  # the even legs' feet are held here
LOAD = (5, 2, 0.4)  # from step 5 on, leg 2 carries 0.4 N m on its last joint


def _plan(n: int, t: int, m: int):
    u = np.stack([babble(m, t, np.random.default_rng(100 + i)) for i in range(n)], 1)
    active = [[i for i in range(n) if not (i == 1 and k in WAIT)] for k in range(t)]
    return u, active


def _alone(model: str, u: np.ndarray, active, hold=HOLD) -> list[dict]:
    out = []
    for i in range(u.shape[1]):
        with Leg(model) as leg:
            leg.reset(seed=i)
            rows = {"q": [], "fine": [], "a": []}
            for k in range(len(u)):
                if i not in active[k]:
                    continue
                leg.hold() if k in hold and i % 2 == 0 else leg.release()
                if (k, i) == LOAD[:2]:
                    leg.apply_load(LOAD[2])
                leg.step(u[k, i])
                rows["q"].append(leg.joint_angles())
                rows["fine"].append(leg.lengths_fine.copy())
                rows["a"].append(leg.activations())
            out.append({key: np.array(v) for key, v in rows.items()})
    return out


@pytest.mark.parametrize(
    ("model", "n", "per", "hold"),
    [("original", 6, 4, HOLD), ("original", 5, 5, ()), ("rflb", 3, 2, HOLD), ("six_muscle", 3, 1, HOLD)],
    ids=["original", "original-no-hold", "rflb", "six"],
)
def test_a_leg_batch_gives_each_leg_its_numbers_alone(model, n, per, hold):
    """Muscle lengths and activations bit for bit; angles too, but for an ulp at a joint stop while a
    leg of the same body is held (its constraint makes the shared solve iterate longer)."""
    m = load_model(model).muscles.n_muscles
    u, active = _plan(n, 45, m)
    want = _alone(model, u, active, hold)
    got = [{"q": [], "fine": [], "a": []} for _ in range(n)]
    with LegBatch(model, n, legs_per_world=per) as legs:
        legs.reset(seed=list(range(n)))
        for k in range(len(u)):
            even = np.arange(n) % 2 == 0
            legs.hold(even) if k in hold else legs.release(even)
            if k == LOAD[0]:
                legs.apply_load(LOAD[2], index=[LOAD[1]])
            legs.step(u[k, active[k]], index=active[k])
            q, a = legs.joint_angles(), legs.activations()
            for i in active[k]:
                got[i]["q"].append(q[i])
                got[i]["fine"].append(legs.lengths_fine[i].copy())
                got[i]["a"].append(a[i])
        assert legs.held.tolist() == [False] * n
        assert legs.load[LOAD[1], -1] == LOAD[2] and not np.delete(legs.load, LOAD[1], axis=0).any()
        steps = [sum(i in act for act in active) for i in range(n)]
        np.testing.assert_allclose(legs.time, np.array(steps) * 0.1, atol=1e-9)
    for i in range(n):
        assert np.array_equal(np.array(got[i]["fine"]), want[i]["fine"]), i
        assert np.array_equal(np.array(got[i]["a"]), want[i]["a"]), i
        q_tol = 0.0 if per == 1 or not hold else 1e-15
        np.testing.assert_allclose(np.array(got[i]["q"]), want[i]["q"], rtol=0, atol=q_tol, err_msg=str(i))
    assert np.ptp(want[0]["q"]) > 0.1  # the legs really moved


def test_leg_batch_getters_and_resets_match_single_legs():
    with LegBatch("original", 3, legs_per_world=3) as legs, Leg("original") as leg:
        legs.reset(seed=[4, 5, 6])
        legs.reset(1, angles=[0.7])
        leg.reset(angles=[0.7])
        u = np.array([[0.2, 0.0, 0.1, 0.0], [0.0, 0.5, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0]])
        legs.step(u)
        leg.step(u[1])
        assert legs.joint_angles().shape == (3, 1) and legs.muscle_lengths().shape == (3, 4)
        assert legs.joint_angles()[1, 0] == leg.joint_angles()[0] == legs.knee_angles()[1]
        assert np.array_equal(legs.muscle_lengths()[1], leg.muscle_lengths())
        assert np.array_equal(legs.joint_velocities()[1], leg.joint_velocities())
        assert np.array_equal(legs.excitations(), u) and np.array_equal(legs.activations()[1], leg.activations())


def test_a_shared_body_holds_only_the_moving_links_and_loads_silently(capfd):
    """The welded base links merge into the root (the numbers above are those of a leg alone), and the
    merge's chatter, which PyBullet prints from C, stays off the process's stdout."""
    import pybullet as p

    with LegBatch("original", 5, legs_per_world=4) as legs:
        shared = legs._worlds[0]
        names = [p.getJointInfo(shared.body, k, physicsClientId=shared.client)[1].decode() for k in range(4)]
        assert p.getNumJoints(shared.body, physicsClientId=shared.client) == 4
        assert sorted(names) == [f"knee_{i}" for i in range(4)]  # in the merge's order: found by name
    assert "merge" not in capfd.readouterr().out


def test_leg_batch_refuses_bad_input():
    with pytest.raises(ValueError, match="cannot share a PyBullet body"):
        LegBatch("six_muscle", 2, legs_per_world=2)
    with pytest.raises(ValueError, match="n >= 1"):
        LegBatch("original", 0)
    with pytest.raises(ValueError, match=r"legs_per_world must be an int in \[1, 32\]"):
        LegBatch("original", 2, legs_per_world=33)
    with LegBatch("original", 2) as legs:
        with pytest.raises(ValueError, match=r"u must have shape \(2, 4\)"):
            legs.step(np.zeros(4))
        with pytest.raises(ValueError, match=r"non-finite rows \[1\]"):
            legs.step(np.array([[0.1] * 4, [np.nan] * 4]))
        with pytest.raises(ValueError, match="repeat"):
            legs.step(np.zeros((2, 4)), index=[0, 0])
        with pytest.raises(ValueError, match=r"lie in \[0, 2\)"):
            legs.reset(2)
        with pytest.raises(ValueError, match="one seed per reset leg"):
            legs.reset(seed=[1, 2, 3])
        with pytest.raises(RuntimeError, match="step the batch"):
            legs._legs[0].step(np.zeros(4))  # a branch of a shared body never steps the world alone


# ---------------------------------------------------------------------------------------- sensors
SPEC = load_model("original")
MUSCLES, COUNTS = SPEC.muscle_names, (SPEC.sensors_per_muscle,) * SPEC.muscles.n_muscles
L_MIN = SPEC.l_min
SCHEDULES = [
    None,
    FaultSchedule([(0.5, "stretch", 0.2), (0.5, "offset", 0.2), (2.0, "drift", 0.1)]),
    FaultSchedule([(0.3, "lost", 0.1), (0.3, "deviation", 0.2), (1.0, "stuck", 0.1, 3.0), (1.5, "intermittent", 0.2)]),
    FaultSchedule([(0.0, "noise_burst", 0.3), (1.0, "gain_loss", 0.2)]),
]


def _lengths(n_legs: int, t: int) -> np.ndarray:
    """(T, n, K, M) muscle lengths above l_min, a different sweep per leg."""
    s = (np.arange(t * 10) + 1) / 100.0
    out = [
        L_MIN + 0.05 * (1 - np.cos(2 * np.pi * (0.3 + 0.1 * i) * s[:, None] + np.arange(4) + i)) for i in range(n_legs)
    ]
    return np.stack(out, 1).reshape(t, 10, n_legs, 4).transpose(0, 2, 1, 3)


def test_a_sensor_batch_gives_each_leg_its_own_arrays_readings():
    n, t = 4, 50
    lengths = _lengths(n, t)
    batch = SensorBatch.for_seeds(MUSCLES, COUNTS, L_MIN, [7, 8, 9, 10])
    batch.reset(None, lengths[0, :, 0], SCHEDULES, fault_seeds=[1, 2, 3, 4], noise_seeds=[5, None, 6, 7])
    alone = [SensorArray(MUSCLES, COUNTS, L_MIN, 7 + i) for i in range(n)]
    for i, a in enumerate(alone):
        a.reset(lengths[0, i, 0], SCHEDULES[i], fault_seed=i + 1, noise_seed=[5, None, 6, 7][i])
    handed_out, expected = [], []  # fault masks as returned (no copy): later steps must not change them
    for k in range(t):
        if k == 25:  # leg 2 starts over with other faults, the others carry on
            batch.reset([2], lengths[k, 2:3, 0], [SCHEDULES[1]], fault_seeds=[9])
            alone[2].reset(lengths[k, 2, 0], SCHEDULES[1], fault_seed=9)
        idx = [i for i in range(n) if not (i == 3 and 10 <= k < 20)]  # leg 3 sits out ten steps
        raw, filtered = batch.step(lengths[k, idx], index=None if len(idx) == n else idx)
        for j, i in enumerate(idx):
            r, f = alone[i].step(lengths[k, i])
            assert np.array_equal(raw[j], r) and np.array_equal(filtered[j], f), (k, i)
            assert np.array_equal(batch.fault_mask[i], alone[i].fault_mask), (k, i)
        handed_out.append(batch.fault_mask)
        expected.append(batch.fault_mask.copy())
    assert all(np.array_equal(a, b) for a, b in zip(handed_out, expected, strict=True))
    assert batch.fault_mask[1:].any() and not batch.fault_mask[0].any()
    assert batch.faults[0] is None and batch.faults[2].to_dict() == alone[2].faults.to_dict()


def test_streaming_raw_readings_equal_the_batch_run_bit_for_bit():
    """One sample at a time and 2048 at a time sum the delay's inputs differently in code, not in numbers."""
    lengths = _lengths(1, 60)[:, 0]
    array = SensorArray(MUSCLES, COUNTS, L_MIN, 3)
    out = array.simulate(lengths, schedule=SCHEDULES[2], fault_seed=1, noise_seed=2)
    array.reset(lengths[0, 0], SCHEDULES[2], fault_seed=1, noise_seed=2)
    raw = np.array([array.step(block)[0] for block in lengths])
    assert np.array_equal(raw, out.raw)


def test_sensor_batch_refuses_bad_input():
    with pytest.raises(SensorError, match="differs from array 0"):
        SensorBatch([SensorArray(MUSCLES, COUNTS, L_MIN, 0), SensorArray(MUSCLES, (5,) * len(MUSCLES), L_MIN, 0)])
    batch = SensorBatch.for_seeds(MUSCLES, COUNTS, L_MIN, [0, 1])
    lengths = _lengths(2, 2)
    with pytest.raises(SensorError, match=r"leg\(s\) \[0, 1\] were never reset"):
        batch.step(lengths[0])
    batch.reset([1], lengths[0, 1:, 0])
    with pytest.raises(SensorError, match=r"leg\(s\) \[0\] were never reset"):
        batch.step(lengths[0])
    with pytest.raises(SensorError, match=r"expected \(1, K, 4\)"):
        batch.step(lengths[0], index=[1])
    with pytest.raises(SensorError, match="schedules has 2 entries for 1 reset legs"):
        batch.reset([0], lengths[0, :1, 0], schedules=[None, None])
    with pytest.raises(SensorError, match=r"lengths0 has shape \(4,\), expected \(1, 4\)"):
        batch.reset([0], lengths[0, 0, 0])
