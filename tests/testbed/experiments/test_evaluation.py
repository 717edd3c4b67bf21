import numpy as np
import pytest

from testbed.experiments.evaluation import detection_metrics, paper_scenarios, rmse_deg, summarize, sweep_scenarios


def test_rmse_ignores_the_first_50_steps():
    truth = np.zeros((100, 1))
    est = np.zeros((100, 1))
    est[:50] = 10.0  # huge errors during the warm-up do not count
    est[50:] = np.radians(2.0)
    np.testing.assert_allclose(rmse_deg(est, truth), [2.0])


def test_detection_metrics_by_hand():
    faulty = np.zeros((60, 4), bool)
    faulty[52:, 0] = True  # sensor 0 fails at step 52
    zeroed = np.zeros((60, 4), bool)
    zeroed[55:, 0] = True  # caught 3 steps later
    zeroed[58, 3] = True  # one false alarm
    m = detection_metrics(zeroed, faulty)
    # after the skipped 50 steps: faulty readings 8, caught 5, false alarms 1 of 10*4-8 = 32 healthy
    assert m["precision"] == pytest.approx(5 / 6)
    assert m["recall"] == pytest.approx(5 / 8)
    assert m["f1"] == pytest.approx(2 * (5 / 6) * (5 / 8) / (5 / 6 + 5 / 8))
    assert m["false_alarm_rate"] == pytest.approx(1 / 32)
    assert m["detection_delay_s"] == pytest.approx(0.3)
    assert m["undetected_onsets"] == 0


def test_scenarios_match_the_paper():
    names = [s.name for s in paper_scenarios()]
    assert names == ["normal", "lost", "stretch", "offset", "deviation", "consecutive"]
    sweep = sweep_scenarios()
    assert [s.name for s in sweep] == [f"offset_{p}" for p in range(0, 100, 10)]


def test_summarize_mean_and_std():
    from testbed.experiments.evaluation import TrialResult

    rs = [TrialResult("normal", k, True, np.array([v]), {}) for k, v in enumerate([1.0, 3.0])]
    assert summarize(rs)[("normal", True)] == pytest.approx((2.0, 2**0.5))  # the sample std (ddof=1)
