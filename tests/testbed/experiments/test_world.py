"""Issue 13's trials and counts: held and loaded trials, the largest muscle moment, moved readings."""

import numpy as np
import pytest

from testbed.collect import load_mask, load_torques, record
from testbed.experiments import world as W
from testbed.sensors import add_sensors
from testbed.splits import TrialSet

SET = TrialSet("t", "validation", data_seed=7, fault_seed=7, trials=2, seconds=30.0)


def test_largest_muscle_moment_is_lb_at_its_widest_arm():
    from testbed.models import load_model

    spec = load_model("original")
    moment = W.max_muscle_moment(spec)
    assert 97.0 < moment < 98.5  # LB: 1,315 N x 0.0743 m
    at_reference = spec.muscles.f_max * np.abs(spec.moment_arms(spec.reference_posture)[:, 0])
    assert moment >= at_reference.max()


def test_world_events_are_seeded_apart_and_loads_alternate():
    cfg = W.WorldConfig("original", "load", event_seconds=(4.0, 6.0))
    a, b = W.world_events(cfg, 30.0, 1), W.world_events(cfg, 30.0, 2)
    assert a == W.world_events(cfg, 30.0, 1) and a != b
    (s0, e0, t0), (s1, e1, t1) = a["loads"]
    assert 10.0 <= s0 < e0 <= s1 < e1 <= 30.0 and 4.0 <= e0 - s0 <= 6.0
    assert t0 == -t1 and abs(abs(t0) - 0.3 * W.max_muscle_moment("original")) < 1e-3
    holds = W.world_events(W.WorldConfig("original", "hold", event_seconds=(4.0, 6.0)), 30.0, 1)["holds"]
    assert [h[:2] for h in a["loads"]] == [list(h) if isinstance(h, list) else h for h in holds]
    assert W.world_seeds(SET, "hold") == (76_000, 76_001) and W.world_seeds(SET, "load") == (77_000, 77_001)
    with pytest.raises(ValueError, match="do not fit"):
        W.draw_events(20.0, 2, (8.0, 15.0), np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown world trial kind"):
        W.WorldConfig("original", "push")


def test_world_trials_are_cached_and_loaded_as_asked(tmp_path, monkeypatch):
    cfg = W.WorldConfig("original", "load", event_seconds=(4.0, 6.0))
    short = TrialSet("t", "validation", data_seed=7, fault_seed=7, trials=1, seconds=22.0)
    (rec,) = W.world_trials(cfg, short, tmp_path, progress=False)
    loads = rec.meta["loads"]
    assert load_mask(rec).sum() == sum(round(10 * (b - a)) for a, b, _ in loads)
    assert set(np.unique(load_torques(rec))) == {0.0, loads[0][2], loads[1][2]}
    monkeypatch.setattr(W, "record", lambda *a, **k: pytest.fail("simulated again"))
    (again,) = W.world_trials(cfg, short, tmp_path, progress=False)
    np.testing.assert_array_equal(again.readings, rec.readings)


@pytest.fixture(scope="module")
def healthy():
    return add_sensors(record("original", 3.0, 5), 0, noise_seed=5)


def test_moved_counts_only_readings_beyond_three_noise_widths(healthy):
    y0 = healthy.readings
    y1, mask = y0.copy(), np.zeros(y0.shape, bool)
    mask[:, :4] = True
    y1[:, 0] *= 1.010  # inside 3 x 0.4 %: a fault that moved nothing
    y1[:, 1] *= 1.015  # beyond it
    y1[5:, 2] = 0.0  # dropped from sample 5 on (an intermittent contact)
    y1[:, 5] *= 1.5  # outside the fault mask: never counted as moved
    y1[7, 3] = np.nan
    moved = W.moved_mask(healthy, healthy.replace(readings=y1, fault_mask=mask))
    assert not moved[:, 0].any() and moved[:, 1].all() and not moved[:, 5].any()
    assert moved[:, 2].tolist() == [False] * 5 + [True] * (len(y0) - 5)
    assert moved[:, 3].tolist() == [k == 7 for k in range(len(y0))]


def test_moved_metrics_count_exactly():
    flagged = np.array([[1, 1, 0, 0], [1, 0, 1, 0], [0, 0, 0, 1]], bool)
    faulty = np.array([[1, 1, 1, 0], [1, 1, 1, 0], [1, 1, 1, 0]], bool)
    moved = np.array([[1, 0, 1, 0], [1, 1, 0, 0], [1, 0, 0, 0]], bool)
    m = W.moved_metrics(flagged, faulty, moved, skip=0)
    # flagged 5: 4 under a fault, 1 healthy; moved 5, of which flagged 2 ([0,0], [1,0])
    assert m["precision"] == 4 / 5 and m["recall"] == 2 / 5 and m["false_alarm_rate"] == 1 / 3
    assert m["moved_share"] == 5 / 9


def test_world_events_shrink_to_fit_short_trials_and_refuse_trials_inside_the_warm_up():
    from testbed.experiments.world import fitting_events

    assert fitting_events(100.0) == (8.0, 15.0)  # 2 shares of 45 s: the 8-15 s events fit
    assert fitting_events(30.0) == (2.4, 4.5)  # 2 shares of 10 s: scaled by 30 / 100
    assert fitting_events(14.0) == (1.1, 2.0)  # 2 shares of 2 s: 4.5 s would not fit, scaled to the share
    with pytest.raises(ValueError, match="10 s trial is too short for world events"):
        fitting_events(10.0)


def test_the_detector_before_issue_13_has_none_of_its_options_whatever_the_artifact_ships():
    from estimators.config import EstimatorConfig

    shipped = EstimatorConfig(peer_width=4.0, posture_prior=2.0, cusum_limit=20.0, offset_window=300, offset_jump=0.5)
    before = shipped.replace_fields(**W.BEFORE_ISSUE_13)
    assert before.peer_width == 0 and before.offset_window == 0 and before.cusum_limit == 0
    assert before.replace == "mu" and before.common_mode == "consensus"
