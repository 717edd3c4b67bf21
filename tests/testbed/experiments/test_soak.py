"""One hour of simulated closed-loop control (36,000 steps) with a new fault every minute.

Measured on the CI's kind of machine (2 cores, AMD EPYC): about 136 s of CPU for the run, so it is
part of ``make test`` (not marked slow); the whole suite stays well under CI's 15 minutes. No speed
is asserted here. ``benchmarks/bench_soak.py`` runs the same function and reports its figures.
"""

import numpy as np
import pytest
import torch

from testbed.experiments.soak import SOAK_FAULTS, soak, soak_schedule
from testbed.experiments.tracking import shipped_estimator


@pytest.fixture(scope="module")
def hour():
    torch.set_num_threads(1)
    return soak(shipped_estimator("original"), seconds=3600.0, seed=0)


def test_schedule_switches_every_minute_through_every_fault():
    sched = soak_schedule(3600.0)
    assert len(sched.events) == 60 and [e.start for e in sched.events] == [60.0 * i for i in range(60)]
    names = ["none" if e.fault is None else e.fault.name for e in sched.events]
    assert names[:10] == list(SOAK_FAULTS) and names == list(SOAK_FAULTS) * 6
    assert all(0.1 <= e.fraction <= 0.5 for e in sched.events if e.fault is not None)


def test_an_hour_runs_without_nan(hour):
    assert hour.steps == 36_000 and hour.finite
    assert len(hour.estimate_rmse_deg) == 6 and np.isfinite(hour.estimate_rmse_deg).all()


def test_the_lstm_state_does_not_drift(hour):
    # After an hour, the long-running estimator agrees with a fresh one on the last 5 minutes (after
    # the fresh one's 30 s warm-up): its state carries nothing from the distant past.
    assert hour.fresh_max_diff_deg < 0.1 and hour.fresh_mu_max_diff < 0.01
    assert hour.fresh_rmse_deg[0] == pytest.approx(hour.fresh_rmse_deg[1], abs=0.05)
    assert np.all(hour.lstm_h_max < 1.0)
    # Every 10-minute window holds the same cycle of faults: the last is no worse than the first by half.
    assert hour.estimate_rmse_deg[-1] < 1.5 * hour.estimate_rmse_deg[0]


def test_memory_stays_flat(hour):
    assert np.isfinite(hour.rss_after_warmup_mb) and hour.rss_growth_mb < 50.0
