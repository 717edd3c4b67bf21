import numpy as np
import pytest

from testbed.babbling import BabblingParams, babble
from testbed.collect import record
from testbed.models import MODELS, load_model
from testbed.plant import Leg

DIRECTIONS = {  # muscle -> {joint: sign of the angle change it causes alone}
    "RF": {"knee": -1},
    "VI": {"knee": -1},
    "LB": {"knee": +1},
    "SB": {"knee": +1},
    "IL": {"hip": +1},
    "GM": {"hip": -1},
}


@pytest.fixture(scope="module", params=MODELS)
def leg(request):
    with Leg(request.param) as leg:
        yield leg


def _run(leg, u, seconds, angles=None):
    leg.reset(angles=angles)
    out = []
    for _ in range(int(seconds * 10)):
        leg.step(u)
        out.append(leg.joint_angles())
    return np.degrees(np.array(out))


def test_each_muscle_alone_moves_its_joint_in_its_direction(leg):
    """Relative to the passive leg released from the same posture (passive springs move it too)."""
    start = leg.spec.reference_posture
    passive = _run(leg, np.zeros(leg.n_muscles), 1.0, start)[-1]
    for m, muscle in enumerate(leg.spec.muscle_names):
        u = np.zeros(leg.n_muscles)
        u[m] = 0.3
        q = _run(leg, u, 1.0, start)[-1]
        for joint, sign in DIRECTIONS[muscle].items():
            j = leg.spec.joint_names.index(joint)
            change = q[j] - passive[j]
            assert sign * change > 1.0, f"{muscle} moved {joint} by {change:.1f} deg"


def test_maximal_agonist_respects_joint_limits(leg):
    lo, hi = np.degrees(leg.spec.limits).T
    for m in range(leg.n_muscles):
        u = np.zeros(leg.n_muscles)
        u[m] = 1.0
        q = _run(leg, u, 3.0, leg.spec.reference_posture)
        assert np.all(q >= lo - 0.5) and np.all(q <= hi + 0.5), (leg.spec.muscle_names[m], q.min(0), q.max(0))


def test_passive_leg_settles_and_stays_finite(leg):
    leg.reset(seed=3)
    for _ in range(600):  # 60 s
        leg.step(np.zeros(leg.n_muscles))
    assert np.all(np.isfinite(leg.joint_angles())) and np.all(np.isfinite(leg.muscle_forces()))
    assert np.all(np.abs(leg.joint_velocities()) < 1e-3)
    lo, hi = leg.spec.limits.T
    assert np.all(leg.joint_angles() >= lo - 0.01) and np.all(leg.joint_angles() <= hi + 0.01)


def test_compiled_kernel_matches_numpy_reference():
    u = babble(4, 10, np.random.default_rng(5))
    with Leg("six_muscle") as fast, Leg("six_muscle", kernel="reference") as slow:
        u = babble(6, 10, np.random.default_rng(5))
        fast.reset(seed=2)
        slow.reset(seed=2)
        for k in range(10):
            fast.step(u[k])
            slow.step(u[k])
            np.testing.assert_allclose(fast.joint_angles(), slow.joint_angles(), atol=1e-9)
            np.testing.assert_allclose(fast.lengths_fine, slow.lengths_fine, atol=1e-9)
            np.testing.assert_allclose(fast.activations(), slow.activations(), atol=1e-12)


def test_lengths_fine_are_the_interval_samples():
    with Leg("original") as leg:
        leg.reset()
        leg.step(np.array([0.0, 1.0, 0.0, 0.0]))
        fine = leg.lengths_fine
        np.testing.assert_allclose(fine[-1], leg.muscle_lengths())
        assert np.all(np.diff(fine[:, 1]) < 0)  # LB shortens steadily while it flexes the knee


def test_same_seed_same_arrays_bit_for_bit():
    a = record("original", 5.0, seed=11)
    b = record("original", 5.0, seed=11)
    c = record("original", 5.0, seed=12)
    for name in ("u", "angles", "lengths", "lengths_fine", "length_rates"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.u, c.u)


def test_two_legs_in_one_process_do_not_interfere():
    u = babble(4, 30, np.random.default_rng(1))
    with Leg("original") as alone:
        alone.reset(seed=4)
        ref = []
        for k in range(30):
            alone.step(u[k])
            ref.append(alone.joint_angles())
    with Leg("original") as first, Leg("original") as second:
        first.reset(seed=4)
        second.reset(seed=9)
        got = []
        for k in range(30):
            first.step(u[k])
            second.step(u[29 - k])
            got.append(first.joint_angles())
    assert np.array_equal(np.array(ref), np.array(got))


def test_bad_excitations():
    with Leg("original") as leg:
        with pytest.raises(ValueError, match=r"shape \(4,\).*RF, LB, VI, SB"):
            leg.step(np.zeros(3))
        with pytest.raises(ValueError, match="finite"):
            leg.step(np.array([0.1, np.nan, 0.0, 0.0]))
        # Out of range is clipped to [0, 1]: 1.7 and -0.2 act exactly as 1 and 0.
        leg.reset()
        leg.step(np.array([1.7, -0.2, 0.0, 0.0]))
        clipped = leg.joint_angles()
        leg.reset()
        leg.step(np.array([1.0, 0.0, 0.0, 0.0]))
        assert np.array_equal(clipped, leg.joint_angles())
        assert np.array_equal(leg.excitations(), [1.0, 0.0, 0.0, 0.0])
        with pytest.raises(ValueError, match="outside the joint limits"):
            leg.reset(angles=np.radians([150.0]))


def test_unknown_model():
    with pytest.raises(ValueError, match="valid models: original, rflb, six_muscle"):
        Leg("hexapod")


@pytest.mark.parametrize("name", MODELS)
def test_babbling_explores_the_range(name):
    """400 s cover >= 90 % of each joint's range (1 deg bins), <= 15 % of the time within 2 deg of a limit."""
    rec = record(name, 400.0, seed=0)
    for j, (lo, hi) in enumerate(np.degrees(load_model(name).limits)):
        q = np.degrees(rec.angles[:, j])
        covered = (np.histogram(q, bins=np.arange(lo, hi + 1e-9, 1.0))[0] > 0).mean()
        near = ((q < lo + 2) | (q > hi - 2)).mean()
        assert covered >= 0.90 and near <= 0.15, (rec.joints[j], covered, near)


def test_babbling_is_seeded_and_ramps_and_holds():
    u1 = babble(4, 600, np.random.default_rng(3))
    u2 = babble(4, 600, np.random.default_rng(3))
    assert np.array_equal(u1, u2)
    assert u1.min() >= 0.0 and u1.max() <= 1.0
    steps = np.abs(np.diff(u1, axis=0))
    assert (steps < 1e-12).mean() > 0.2  # holds
    assert steps.max() < 1.0 / (0.5 / 0.1) + 1e-9  # ramps no faster than the shortest ramp allows
    with pytest.raises(ValueError, match="level range"):
        BabblingParams(level=(0.5, 1.5))


HOLD_BOUND_DEG = 0.01  # the held tibia may creep this much at most (measured: below 1e-4 deg)


@pytest.mark.parametrize("model", ["original", "six_muscle"])
def test_held_tibia_stays_put_while_every_muscle_pulls_fully(model):
    with Leg(model) as leg:
        leg.reset(seed=1)
        for _ in range(10):
            leg.step(np.full(leg.n_muscles, 0.2))  # moving when the hold starts
        assert np.abs(leg.joint_velocities()).max() > 0.0
        q0 = leg.joint_angles()
        leg.hold()
        assert leg.held
        drift, torque = 0.0, 0.0
        for m in range(leg.n_muscles):
            u = np.zeros(leg.n_muscles)
            u[m] = 1.0
            for _ in range(10):
                leg.step(u)
                drift = max(drift, np.degrees(np.abs(leg.joint_angles() - q0)).max())
            torque = max(torque, np.abs(leg.joint_torques()).max())
        assert drift < HOLD_BOUND_DEG, f"held {model} leg moved {drift:.4f} deg"
        assert torque > 5.0  # the muscles really pulled against the hold
        np.testing.assert_allclose(leg.lengths_fine, leg.lengths_fine[-1:].repeat(10, 0), atol=1e-6)
        leg.release()
        assert not leg.held
        for _ in range(10):
            leg.step(u)
        assert np.degrees(np.abs(leg.joint_angles() - q0)).max() > 1.0  # free again: the last muscle moves it


def test_compiled_kernel_matches_numpy_reference_while_held():
    with Leg("original") as fast, Leg("original", kernel="reference") as slow:
        u = babble(4, 12, np.random.default_rng(8))
        fast.reset(seed=4)
        slow.reset(seed=4)
        for k in range(12):
            for leg in (fast, slow):
                leg.hold() if 3 <= k < 8 else leg.release()
                leg.step(u[k])
            np.testing.assert_allclose(fast.joint_angles(), slow.joint_angles(), atol=1e-9)
            np.testing.assert_allclose(fast.lengths_fine, slow.lengths_fine, atol=1e-9)
            np.testing.assert_allclose(fast.activations(), slow.activations(), atol=1e-12)


def test_record_holds_the_foot_in_the_given_intervals_only():
    from testbed.collect import hold_mask

    rec = record("original", 6.0, seed=3, holds=[(1.0, 2.5), (4.0, 4.5)])
    held = hold_mask(rec)
    assert held.sum() == 15 + 5 and held[10] and not held[9] and held[24] and not held[25]
    q = np.degrees(rec.angles[:, 0])
    # within a hold the angle is the one at the hold's start (after sample 9 ends)
    assert np.abs(q[10:25] - q[9]).max() < HOLD_BOUND_DEG
    free = record("original", 6.0, seed=3)
    np.testing.assert_array_equal(free.angles[:10], rec.angles[:10])  # identical until the hold
    assert np.abs(np.degrees(free.angles[10:25, 0]) - q[9]).max() > 1.0  # the free leg moved meanwhile
    with pytest.raises(ValueError, match="holds"):
        record("original", 1.0, seed=3, holds=[(2.0, 1.0)])


# ------------------------------------------------------------------------------------------ loads
def _settle(leg, seconds=30.0):
    for _ in range(int(seconds * 10)):
        leg.step(np.zeros(leg.n_muscles))


@pytest.mark.parametrize("model", ["original", "six_muscle"])
def test_a_load_shifts_the_resting_leg_to_the_torque_balance(model):
    """Muscles off: at rest, the muscles' passive torques plus the load equal what gravity needs
    (PyBullet's inverse dynamics at zero velocity and acceleration), and the knee moves the load's way."""
    import pybullet as p

    with Leg(model) as leg:
        rest = {}
        for tau in (0.0, 1.0, -1.0):
            leg.reset()
            leg.apply_load(tau)
            _settle(leg)
            q = leg.joint_angles()
            assert np.abs(leg.joint_velocities()).max() < 1e-6
            zeros = [0.0] * leg.n_joints
            need = p.calculateInverseDynamics(leg._body, q.tolist(), zeros, zeros, physicsClientId=leg._client)
            passive = leg.joint_torques() - leg.spec.joint_stiffness * (q - leg.spec.joint_neutral)
            np.testing.assert_allclose(passive + leg.load, need, atol=1e-4)
            rest[tau] = np.degrees(q[-1])
        assert rest[1.0] > rest[0.0] + 2.0 and rest[-1.0] < rest[0.0] - 2.0, rest


def test_load_is_held_until_changed_and_reset_removes_it():
    with Leg("six_muscle") as leg:
        leg.apply_load(2.0)
        np.testing.assert_array_equal(leg.load, [0.0, 2.0])  # a number loads the knee
        leg.apply_load([1.0, -1.0])
        leg.step(np.zeros(6))
        np.testing.assert_array_equal(leg.load, [1.0, -1.0])
        leg.reset()
        np.testing.assert_array_equal(leg.load, [0.0, 0.0])
        with pytest.raises(ValueError, match="one per joint"):
            leg.apply_load([1.0, 2.0, 3.0])
        with pytest.raises(ValueError, match="finite"):
            leg.apply_load(np.nan)


def test_compiled_kernel_matches_numpy_reference_under_a_load():
    with Leg("six_muscle") as fast, Leg("six_muscle", kernel="reference") as slow:
        u = babble(6, 12, np.random.default_rng(9))
        fast.reset(seed=6)
        slow.reset(seed=6)
        for k in range(12):
            for leg in (fast, slow):
                leg.apply_load([3.0, -8.0] if 3 <= k < 8 else 0.0)
                leg.step(u[k])
            np.testing.assert_allclose(fast.joint_angles(), slow.joint_angles(), atol=1e-9)
            np.testing.assert_allclose(fast.lengths_fine, slow.lengths_fine, atol=1e-9)


def test_record_loads_the_knee_in_the_given_intervals_only():
    from testbed.collect import load_mask, load_torques

    rec = record("original", 5.0, seed=3, loads=[(1.0, 2.5, 20.0), (2.0, 3.0, -5.0)])
    free = record("original", 5.0, seed=3)
    mask = load_mask(rec)
    assert mask.sum() == 20 and mask[10] and not mask[9] and mask[29] and not mask[30]
    torques = load_torques(rec)[:, 0]
    assert torques[10] == 20.0 and torques[20] == 15.0 and torques[25] == -5.0 and torques[30] == 0.0
    assert rec.meta["loads"] == [[1.0, 2.5, 20.0], [2.0, 3.0, -5.0]]
    np.testing.assert_array_equal(free.angles[:10], rec.angles[:10])  # identical until the load
    assert (np.degrees(rec.angles[10:25, 0]) - np.degrees(free.angles[10:25, 0])).max() > 5.0  # flexed
    with pytest.raises(ValueError, match="loads"):
        record("original", 1.0, seed=3, loads=[(2.0, 1.0, 3.0)])
    with pytest.raises(ValueError, match="joint"):
        record("original", 1.0, seed=3, loads=[(0.0, 1.0, [1.0, 2.0])])
