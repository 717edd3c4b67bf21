import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.pid import Feedforward, PIDController, PIDGains, load_gains, measure_feedforward, muscle_map
from testbed import splits
from testbed.envs import KneeTrackingEnv
from testbed.plant import Leg


def test_muscle_map_signs():
    np.testing.assert_array_equal(muscle_map("original"), [[-1], [1], [-1], [1]])  # RF LB VI SB
    six = muscle_map("six_muscle")  # rows RF LB VI SB IL GM; columns hip, knee
    np.testing.assert_array_equal(six, [[1, -1], [-1, 1], [0, -1], [0, 1], [1, 0], [-1, 0]])


# The oracle gains were tuned on a 30 -> 100 deg step from seed 0 (policies/pid_gains.toml); these steps,
# down and up, from validation episode seeds, are not the one they were tuned on.
UNTUNED_STEPS = [(120.0, 50.0, splits.VALIDATION_EPISODES.seeds[0]), (15.0, 85.0, splits.VALIDATION_EPISODES.seeds[1])]


@pytest.mark.parametrize("model", ["original", "rflb"])
@pytest.mark.parametrize(("start", "end", "seed"), UNTUNED_STEPS, ids=["down_120_50", "up_15_85"])
def test_oracle_pid_reaches_and_holds_a_step_it_was_not_tuned_on(model, start, end, seed):
    """A 70 deg step settles within 2 deg in under 4 s and then holds within 0.5 deg."""
    target = np.radians([[start]] * 100 + [[end]] * 200)
    env = KneeTrackingEnv(model, target=target, episode_seconds=30.0)
    pid = PIDController(model, source="oracle")
    obs, _ = env.reset(seed=seed)
    errors = []
    for _ in range(300):
        obs, _, _, _, info = env.step(pid.act(obs))
        errors.append(info["tracking_error_deg"][0])
    env.close()
    after = np.array(errors[100:])
    assert after[0] > 30.0  # the step is a step: far off when it comes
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
    assert load_gains("six_muscle", "oracle").kp == (6.0, 6.0)
    assert len(load_gains("six_muscle").kp) == 2  # one entry per tracked joint (hip, knee)
    with pytest.raises(ValueError, match="unknown feedback source 'truth'"):
        load_gains("original", "truth")
    with pytest.raises(ValueError, match="one-joint model"):
        measure_feedforward("six_muscle", np.array([10.0, 20.0]), 0.2)


def test_gains_file_holds_one_table_per_feedback_source(tmp_path):
    oracle, estimate = load_gains("original", "oracle"), load_gains("original", "estimate")
    assert oracle.feedforward is None and estimate.feedforward is not None
    assert estimate.kp[0] < oracle.kp[0]  # the loop through the estimate needs the gentler feedback
    path = tmp_path / "gains.toml"
    path.write_text(
        "[original]\nkp = [1.0]\nki = [0.5]\nkd = [0.0]\nco_contraction = 0.3\n[original.estimate]\nkp = [0.2]\n"
        "[rflb]\nkp = [2.0]\nki = [0.5]\nkd = [0.0]\nco_contraction = 0.3\n"
    )
    g = load_gains("original", "estimate", path)
    assert (g.kp, g.ki, g.co_contraction) == ((0.2,), (0.5,), 0.3)
    # No estimate table: the shared keys.
    assert load_gains("rflb", "estimate", path) == load_gains("rflb", "oracle", path)
    path.write_text("[original]\nkp = [1.0]\n")
    with pytest.raises(ValueError, match="lacks 'ki'"):
        load_gains("original", "oracle", path)


def test_stored_feedforward_is_a_monotone_map_inside_the_unit_interval():
    ff = load_gains("original", "estimate").feedforward
    u = np.asarray(ff.excitations)
    assert u.shape == (len(ff.angles_deg), 4) and np.all((u >= 0.0) & (u <= 1.0))
    w = muscle_map("original")[:, 0]
    # More flexion needs more flexor (LB, SB) and less extensor (RF, VI) excitation.
    assert np.all(np.diff(u[:, w > 0], axis=0) >= -1e-9) and np.all(np.diff(u[:, w < 0], axis=0) <= 1e-9)
    assert np.ptp(u[:, 1]) > 0.1  # it does move across the range
    for angle in np.radians([-10.0, 0.0, 77.7, 140.0, 200.0]):
        assert np.all((ff(angle) >= 0.0) & (ff(angle) <= 1.0))


def test_measured_feedforward_holds_the_leg_where_asked():
    ff = measure_feedforward("original", np.array([45.0, 95.0]), 0.2, settle_seconds=4.0, iterations=10)
    with Leg("original") as leg:
        for angle, u in zip(ff.angles_deg, ff.excitations, strict=True):
            leg.reset(seed=1, angles=np.radians([angle + 25.0]))  # from elsewhere: the hold does not depend on it
            for _ in range(60):
                leg.step(np.array(u))
            assert abs(np.degrees(leg.joint_angles()[0]) - angle) < 4.0


def test_feedforward_validation():
    with pytest.raises(ValueError, match="increasing"):
        Feedforward((10.0, 5.0), ((0.1,) * 4, (0.2,) * 4))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        Feedforward((0.0, 5.0), ((0.1,) * 4, (1.2,) * 4))
    with pytest.raises(ValueError, match="one row per angle"):
        Feedforward((0.0, 5.0, 10.0), ((0.1,) * 4, (0.2,) * 4))


@settings(max_examples=100, deadline=None)
@given(
    obs=st.lists(st.floats(-5, 5), min_size=8, max_size=8),
    kp=st.floats(0, 100),
    lead=st.floats(0, 10),
)
def test_excitations_with_feedforward_in_unit_interval(obs, kp, lead):
    ff = load_gains("original", "estimate").feedforward
    pid = PIDController("original", PIDGains((kp,), (kp,), (kp,), 0.2, 0.3, ff, lead))
    for k in range(3):
        u = pid.act(np.array(obs, dtype=np.float32) * (1 - 0.3 * k))
        assert u.shape == (4,) and np.all(u >= 0.0) and np.all(u <= 1.0)


def test_derivative_filter_smooths_the_rate():
    raw = PIDController("original", PIDGains((0.0,), (0.0,), (1.0,), 0.2))
    filtered = PIDController("original", PIDGains((0.0,), (0.0,), (1.0,), 0.2, derivative_tau=0.5))
    zero = np.zeros(1)
    for pid in (raw, filtered):
        pid.command(zero, zero, zero)  # start at rest
    c_raw = raw.command(zero, zero, np.array([1.0]))
    c_filt = filtered.command(zero, zero, np.array([1.0]))
    assert c_raw[0] == pytest.approx(-0.8)  # saturated at once
    assert -0.8 < c_filt[0] < 0  # the filter lets a sixth of the jump through (dt / (tau + dt))


def test_pid_through_the_shipped_estimator_settles_after_a_step():
    """With the estimate's gains (feedforward, gentle feedback), a 40 -> 100 deg step through the shipped
    estimator gets within 5 deg in under 6 s and tracks within 3.5 deg RMS over the last 10 s (the
    oracle's stiff gains through the same estimate oscillate near 0.6-0.8 Hz)."""
    from testbed.experiments.tracking import shipped_estimator

    target = np.radians([[40.0]] * 100 + [[100.0]] * 200)
    env = KneeTrackingEnv("original", shipped_estimator("original"), target=target, episode_seconds=30.0)
    pid = PIDController("original", source="estimate")
    obs, _ = env.reset(seed=0)
    errors = []
    for _ in range(300):
        obs, _, _, _, info = env.step(pid.act(obs))
        errors.append(info["tracking_error_deg"][0])
    env.close()
    after = np.array(errors[100:])
    settle = (np.nonzero(after > 5.0)[0].max() + 1) * 0.1
    assert settle < 6.0, settle
    assert np.sqrt(np.mean(after[-100:] ** 2)) < 3.5


def test_what_the_policies_cite_exists():
    """``policies.tune_pid`` was cited for years while the tuner lived in ``benchmarks/``: every module,
    attribute and benchmark script a policies file names must exist."""
    import importlib
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    cited = set()
    for path in (root / "policies").glob("*.py"):
        cited |= set(
            re.findall(r"\b(?:policies|testbed|estimators)(?:\.[A-Za-z_]\w*)+|benchmarks/\w+\.py", path.read_text())
        )
    assert "benchmarks/tune_pid.py" in cited  # pid.py names where its gains come from
    for name in sorted(cited):
        if name.startswith("benchmarks/"):
            assert (root / name).is_file(), name
            continue
        parts = name.split(".")
        for k in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
            try:
                obj = importlib.import_module(".".join(parts[:k]))
                break
            except ModuleNotFoundError:
                continue
        for attr in parts[k:]:
            assert hasattr(obj, attr), f"{name}: {'.'.join(parts[:k])} has no {attr}"
            obj = getattr(obj, attr)
