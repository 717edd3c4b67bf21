import numpy as np
import pytest

import testbed.datasets as datasets
from testbed.datasets import DatasetConfig, build_datasets, split

SMALL = DatasetConfig(
    "original",
    leg_seed=3,
    proprioception_seconds=4.0,
    lstm_seconds=8.0,
    run_seconds=4.0,
    eval_trials=2,
    eval_seconds=3.0,
)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    return cache, build_datasets(SMALL, cache, workers=1, progress=False)


def test_runs_and_counts(built):
    _, ds = built
    assert [r.n_steps for r in ds.proprioception] == [40]
    assert [r.n_steps for r in ds.lstm] == [40, 40]
    assert [r.n_steps for r in ds.evaluation] == [30, 30]
    seeds = [r.meta["seed"] for r in ds.proprioception + ds.lstm + ds.evaluation]
    assert len(set(seeds)) == len(seeds)  # every run babbles differently
    assert all(r.n_sensors == 40 and r.readings.shape == (r.n_steps, 40) for r in ds.evaluation)


def test_same_leg_same_sensors_fresh_noise(built):
    _, ds = built
    a, b = ds.lstm[0].meta["sensors"], ds.evaluation[0].meta["sensors"]
    assert a["seed"] == b["seed"] == 3  # the same physical leg everywhere
    assert a["noise_seed"] != b["noise_seed"]


def test_three_to_one_split(built):
    _, ds = built
    train, val = ds.train_val("lstm")
    assert [r.n_steps for r in train] == [30, 30] and [r.n_steps for r in val] == [10, 10]
    np.testing.assert_array_equal(np.concatenate([train[0].readings, val[0].readings]), ds.lstm[0].readings)
    with pytest.raises(ValueError, match="cannot split"):
        split(ds.lstm[0].slice(0, 1))


def test_cache_is_reused_and_a_missing_run_resumes(built, monkeypatch):
    cache, ds = built
    calls = []
    real = datasets.simulate_run

    def counting(config, run):
        calls.append(run)
        return real(config, run)

    monkeypatch.setattr(datasets, "simulate_run", counting)
    again = build_datasets(SMALL, cache, workers=1, progress=False)
    assert calls == []
    np.testing.assert_array_equal(again.lstm[1].readings, ds.lstm[1].readings)
    # A lost file and a truncated one are simulated again; nothing else is.
    victim = sorted(cache.glob("*lstm1*"))[0]
    victim.unlink()
    broken = sorted(cache.glob("*evaluation0*"))[0]
    broken.write_bytes(broken.read_bytes()[:100])
    resumed = build_datasets(SMALL, cache, workers=1, progress=False)
    assert sorted((r.purpose, r.index) for r in calls) == [("evaluation", 0), ("lstm", 1)]
    np.testing.assert_array_equal(resumed.lstm[1].readings, ds.lstm[1].readings)  # deterministic
    np.testing.assert_array_equal(resumed.evaluation[0].readings, ds.evaluation[0].readings)


def test_parallel_build_equals_serial(built, tmp_path):
    _, ds = built
    par = build_datasets(SMALL, tmp_path, workers=2, progress=False)
    for a, b in zip(par.lstm + par.evaluation, ds.lstm + ds.evaluation, strict=True):
        assert np.array_equal(a.readings, b.readings) and np.array_equal(a.angles, b.angles)


def test_bad_config():
    with pytest.raises(ValueError, match="valid models"):
        DatasetConfig("snake")
    with pytest.raises(ValueError, match="train_fraction"):
        DatasetConfig(train_fraction=1.0)


def test_fast_babbling_runs_for_the_closed_loop_estimator(tmp_path):
    cfg = DatasetConfig(
        "original",
        proprioception_seconds=2.0,
        lstm_seconds=2.0,
        run_seconds=2.0,
        eval_trials=1,
        eval_seconds=1.0,
        fast_proprioception_seconds=2.0,
        fast_lstm_seconds=4.0,
    )
    assert [r.purpose for r in cfg.runs()].count("lstm_fast") == 2
    ds = build_datasets(cfg, tmp_path, workers=1, progress=False, purposes=("proprioception", "proprioception_fast"))
    assert ds.lstm == [] and len(ds.proprioception_fast) == 1
    assert ds.proprioception_fast[0].meta["babbling"]["ramp"] == [0.1, 0.8]
    train, _ = ds.train_val("proprioception", with_fast=True)
    assert len(train) == 2
    with pytest.raises(ValueError, match="unknown purpose"):
        build_datasets(cfg, tmp_path, purposes=("holiday",))


def test_ctrl_c_during_a_parallel_build_sets_a_flag_read_between_waits_and_the_handler_comes_back():
    import os
    import signal

    before = signal.getsignal(signal.SIGINT)
    with datasets._deferred_sigint() as interrupted:
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt inside the block: the pool's locks stay free
        assert interrupted.wait(1.0)
    assert signal.getsignal(signal.SIGINT) is before
