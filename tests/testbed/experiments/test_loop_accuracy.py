"""The closed-loop accuracy benchmark's measurements and the loop training data."""

import numpy as np
import pytest

from policies.pid import load_gains
from testbed.experiments.artifacts import layout_for_model
from testbed.experiments.loop_accuracy import (
    LoopSetup,
    LoopTrace,
    frequency_goal,
    gain_phase,
    mu_error,
    run_loop_benchmark,
    run_pid_episode,
    score_trace,
    shadow_score,
)
from testbed.experiments.loop_data import Excitation, estimator_loop_episode, excited_loop_episode, multisine
from testbed.splits import TRAIN_EPISODES
from testbed.splits import TestSeedError as SeedError

SETUP = LoopSetup("original", seconds=4.0, onset=2.0)


class Constant:
    """An estimator that always says the same angle (and flags sensor 0 from step 10 on)."""

    def __init__(self, angle: float, layout):
        self.angle, self.layout = angle, layout
        self.t = 0

    def reset(self):
        self.t = 0

    def _out(self, n):
        zeroed = np.zeros((n, self.layout.n_sensors), bool)
        zeroed[:, 0] = np.arange(self.t, self.t + n) >= 10
        return type("E", (), {"angles": np.full((n, 1), self.angle), "zeroed": zeroed})

    def step(self, u, y):
        out = self._out(1)
        self.t += 1
        return type("E", (), {"angles": out.angles[0], "zeroed": out.zeroed[0]})

    def estimate(self, u, y):
        self.t = 0
        return self._out(len(u))

    def with_options(self, **_):
        return self


def test_gain_phase_of_a_known_sinusoid():
    t = np.arange(400) * 0.1
    true = 3.0 * np.sin(2 * np.pi * 0.5 * t) + 40.0
    est = 6.0 * np.sin(2 * np.pi * 0.5 * t - np.radians(30)) + 10.0
    gain, phase, amp = gain_phase(true, est, 0.5)
    assert gain == pytest.approx(2.0, rel=1e-9) and phase == pytest.approx(-30.0, abs=1e-6)
    assert amp == pytest.approx(3.0, rel=1e-9)
    rows = [(0.1, 10.0, 1.1, -5.0), (0.7, 3.0, 0.9, -44.0), (1.0, 1.0, 3.0, -170.0)]
    assert frequency_goal(rows) == (0.9, 1.1, 44.0)  # 1 Hz is past the goal's band


def test_score_trace_counts_only_after_the_onset():
    n, s = 40, 4
    time = (np.arange(n) + 1) * 0.1
    true = np.zeros((n, 1))
    target = np.full((n, 1), np.radians(2.0))
    mask = np.zeros((n, s), bool)
    mask[time > 2.0, 0] = True  # sensor 0 fails after the onset
    trace = LoopTrace(time, target, true, np.zeros((n, 4)), np.zeros((n, s)), mask)
    est = np.where(time[:, None] > 2.0, np.radians(3.0), np.radians(50.0))  # wild before the onset: ignored
    zeroed = np.zeros((n, s), bool)
    zeroed[time > 2.0, 0] = True
    zeroed[time > 3.5, 1] = True  # 5 false alarms among 20 x 3 healthy readings after the onset
    sc = score_trace(trace, est, zeroed, onset=2.0)
    assert sc.estimate_rmse == pytest.approx(3.0) and sc.tracking_rmse == pytest.approx(2.0)
    assert sc.false_alarms == pytest.approx(5 / 60) and sc.f1 == pytest.approx(2 * 0.8 / 1.8)  # precision 20/25


def test_mu_error_scores_the_healthy_finite_readings_after_the_onset():
    y = np.full((4, 3), 2.0)
    mu = y + 0.5
    mu[:, 2] = 100.0  # sensor 2 is faulty: its mu is not scored
    y[1, 0], y[2, 1] = np.nan, -1.0  # invalid readings are not scored either
    mu[0] = 50.0  # row 0 is before the onset
    mask = np.zeros((4, 3), bool)
    mask[:, 2] = True
    keep = np.arange(4) > 0
    assert mu_error(mu, y, mask, keep) == pytest.approx(0.5)
    assert np.isnan(mu_error(None, y, mask, keep))
    mu[3, 1] = 2.0 + 0.5 + 3.0  # one of the four scored readings is off by 3.5
    assert mu_error(mu, y, mask, keep) == pytest.approx(np.sqrt((3 * 0.25 + 3.5**2) / 4))


def test_pid_episodes_and_the_benchmark_grid():
    gains = {"estimate": load_gains("original", "estimate"), "oracle": load_gains("original", "oracle")}
    layout = layout_for_model("original")
    oracle = run_pid_episode(SETUP, None, gains["oracle"], target="sine", fault="lost", seed=100)
    assert oracle.estimate is None and oracle.true.shape == (40, 1) and oracle.readings.shape == (40, 40)
    counts = oracle.fault_mask.sum(axis=1)
    assert np.all(counts[oracle.time < 2.0 - 1e-9] == 0) and np.all(counts[oracle.time > 2.0] == 12)
    const = Constant(np.radians(70.0), layout)
    sc = shadow_score(const, oracle, SETUP.onset)
    keep = oracle.time > 2.0
    assert sc.estimate_rmse == pytest.approx(np.sqrt(np.mean((70.0 - np.degrees(oracle.true[keep, 0])) ** 2)))
    res = run_loop_benchmark(
        SETUP, {"c": const}, gains, (100,), targets=("sine",), faults=("none", "lost"), progress=False
    )
    keys = set(res.scores)
    assert ("c", "shadow", True, "sine", "lost") in keys and ("c", "stiff", True, "sine", "none") in keys
    assert ("c", "estimate", False, "waypoints", "lost") in keys  # without detection on waypoints by default
    # The constant estimate steers the loop to nowhere in particular; its error is still what it says.
    own = res.scores[("c", "estimate", True, "sine", "none")][0]
    assert own.estimate_rmse > 1.0 and own.false_alarms > 0  # sensor 0 "flagged" while healthy
    assert res.mean(("c", "shadow", True, "sine", "lost"), "estimate_rmse")[0] == pytest.approx(sc.estimate_rmse)


def test_loop_training_data_is_seeded_from_the_training_episodes():
    seed = TRAIN_EPISODES.seeds[3]
    a = excited_loop_episode("original", seed, seconds=3.0)
    b = excited_loop_episode("original", seed, seconds=3.0)
    assert a.u.shape == (30, 4) and a.readings.shape == (30, 40) and a.angles.shape == (30, 1)
    np.testing.assert_array_equal(a.readings, b.readings)
    assert not np.array_equal(a.u, excited_loop_episode("original", seed + 1, seconds=3.0).u)
    with pytest.raises(ValueError, match="TRAIN_EPISODES"):
        excited_loop_episode("original", 100, seconds=3.0)
    with pytest.raises((ValueError, SeedError)):
        estimator_loop_episode("original", None, load_gains("original", "oracle"), 5000, seconds=3.0)
    oracle = estimator_loop_episode("original", None, load_gains("original", "oracle"), seed, seconds=3.0)
    assert oracle.angles.shape == (30, 1) and np.all((oracle.u >= 0) & (oracle.u <= 1))


def test_multisine_peak_and_band():
    rng = np.random.default_rng(0)
    x = multisine(3000, 2, rng, Excitation(band=(0.2, 0.4), components=3, amplitude=(0.3, 0.3)))
    assert np.abs(x).max(axis=0) == pytest.approx([0.3, 0.3])
    spectrum = np.abs(np.fft.rfft(x[:, 0] * np.hanning(3000))) ** 2
    f = np.fft.rfftfreq(3000, 0.1)
    assert spectrum[(f >= 0.19) & (f <= 0.41)].sum() > 0.95 * spectrum.sum()
    with pytest.raises(ValueError, match="band"):
        Excitation(band=(0.5, 6.0))


def test_faulted_dagger_episode_records_the_healthy_twin_readings():
    """With the true angle fed back, the motion does not depend on the sensors: a faulted episode's
    recorded readings are then exactly those of the same seed without the fault, while the loop
    itself read the faulted ones."""
    from testbed.experiments.loop_data import dagger_fault
    from testbed.faults import FaultSchedule

    seed = TRAIN_EPISODES.seeds[5]
    gains = load_gains("original", "oracle")
    healthy = estimator_loop_episode("original", None, gains, seed, seconds=3.0)
    stretch = FaultSchedule([(1.0, "stretch", 0.3)])
    faulted = estimator_loop_episode("original", None, gains, seed, seconds=3.0, faults=stretch)
    np.testing.assert_array_equal(faulted.readings, healthy.readings)
    np.testing.assert_array_equal(faulted.angles, healthy.angles)
    schedule = dagger_fault(seed)
    assert schedule == dagger_fault(seed) and schedule != dagger_fault(seed + 1)
    (event,) = schedule.events
    assert 7.5 <= event.start <= 22.5 and event.fraction == 0.3
    assert event.fault.name in ("lost", "stretch", "offset", "deviation")


def test_dagger_fault_share_spreads_over_both_gains(monkeypatch):
    from testbed.experiments import loop_data, training

    calls = []
    monkeypatch.setattr(loop_data, "estimator_loop_episode", lambda *a, faults=None, **k: calls.append(faults))
    cfg = training.TrainConfig(dagger_rounds=1, dagger_seconds=240.0, dagger_faults=0.5)
    training.dagger_episodes(cfg, None, 0)
    assert [f is not None for f in calls] == [False, False, True, True, False, False, True, True]
    with pytest.raises(ValueError, match="dagger_faults"):
        training.TrainConfig(dagger_faults=1.5)
