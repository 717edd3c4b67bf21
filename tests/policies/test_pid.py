import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.pid import PIDController, PIDGains, load_gains, muscle_map
from testbed.envs import KneeTrackingEnv


def test_muscle_map_signs():
    np.testing.assert_array_equal(muscle_map("original"), [[-1], [1], [-1], [1]])  # RF LB VI SB
    six = muscle_map("six_muscle")  # rows RF LB VI SB IL GM; columns hip, knee
    np.testing.assert_array_equal(six, [[1, -1], [-1, 1], [0, -1], [0, 1], [1, 0], [-1, 0]])


@pytest.mark.parametrize("model", ["original", "rflb"])
def test_oracle_pid_reaches_and_holds_a_step(model):
    """A 70 deg step (30 -> 100 deg) settles within 2 deg in under 4 s and then holds within 0.5 deg."""
    target = np.radians([[30.0]] * 100 + [[100.0]] * 200)
    env = KneeTrackingEnv(model, target=target, episode_seconds=30.0)
    pid = PIDController(model)
    obs, _ = env.reset(seed=0)
    errors = []
    for _ in range(300):
        obs, _, _, _, info = env.step(pid.act(obs))
        errors.append(info["tracking_error_deg"][0])
    after = np.array(errors[100:])
    settle = (np.nonzero(after > 2.0)[0].max() + 1) * 0.1
    assert settle < 4.0, settle
    assert after[-100:].max() < 0.5


@settings(max_examples=200, deadline=None)
@given(
    obs=st.lists(st.floats(-5, 5), min_size=8, max_size=8),
    co=st.floats(0.0, 0.99),
    kp=st.floats(0, 100),
)
def test_excitations_always_in_unit_interval(obs, co, kp):
    pid = PIDController("original", PIDGains((kp,), (kp,), (kp,), co))
    for _ in range(3):
        u = pid.act(np.array(obs, dtype=np.float32))
        assert u.shape == (4,) and np.all(u >= 0.0) and np.all(u <= 1.0)


def test_antiwindup_stops_the_integrator_in_saturation():
    pid = PIDController("original", PIDGains((1.0,), (1.0,), (0.0,), 0.2))
    for _ in range(1000):  # an unreachable target: error 1 half-range for 100 s
        c = pid.command(np.array([1.0]), np.array([0.0]), np.array([0.0]))
    assert c[0] == pytest.approx(0.8)  # saturated at max(co, 1 - co)
    assert pid._integral[0] < 1.0  # held once saturated, instead of growing to 100
    pid.reset()
    assert pid._integral[0] == 0.0


def test_predict_batches_like_sb3():
    pid = PIDController("original")
    obs = np.zeros((3, 8), np.float32)
    actions, state = pid.predict(obs)
    assert actions.shape == (3, 4) and state is None


def test_bad_gains():
    with pytest.raises(ValueError, match="co_contraction"):
        PIDGains((1.0,), (1.0,), (1.0,), 1.0)
    with pytest.raises(ValueError, match="tracks 1 joint"):
        PIDController("original", PIDGains((1.0, 1.0), (1.0, 1.0), (1.0, 1.0), 0.2))
    assert load_gains("six_muscle").kp == (6.0, 6.0)
