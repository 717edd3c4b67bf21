import pytest

from testbed import splits
from testbed.datasets import DatasetConfig


def _babbling(trial_set):
    cfg = DatasetConfig("original", seed=trial_set.data_seed, eval_trials=trial_set.trials)
    return {run.seed for run in cfg.runs() if run.purpose == "evaluation"}


def test_trial_sets_name_the_dataset_runs_they_read():
    for t in splits.TRIAL_SETS.values():
        assert set(t.babbling_seeds()) == _babbling(t)


def test_the_three_sets_are_disjoint():
    train = {run.seed for run in DatasetConfig("original", seed=splits.TRAIN_DATA_SEED).runs()}
    train |= {
        run.seed
        for run in DatasetConfig(
            "original", seed=splits.TRAIN_DATA_SEED, fast_lstm_seconds=800, fast_proprioception_seconds=400
        ).runs()
        if "fast" in run.purpose
    }
    val = set().union(*(_babbling(t) for t in splits.TRIAL_SETS.values() if t.split == "validation"))
    test = set().union(*(_babbling(t) for t in splits.TRIAL_SETS.values() if t.split == "test"))
    # The legacy trials are the training data seed's own evaluation runs, never its training runs.
    train -= _babbling(splits.LEGACY_TRIALS)
    assert not train & val and not train & test and not val & test
    fault = [t.fault_seed for t in splits.TRIAL_SETS.values()]
    assert len(set(fault)) == len(fault)
    eps = {name: set(e.seeds) for name, e in splits.EPISODE_SETS.items()}
    assert not eps["train"] & eps["validation"] and not eps["train"] & eps["test"]
    assert not eps["validation"] & eps["test"]
    assert len(splits.TEST_TRIALS.babbling_seeds()) >= 20 and len(splits.TEST_EPISODES.seeds) >= 10


@pytest.mark.parametrize(
    "kwargs",
    [
        {"episodes": [1000, 5003]},
        {"data_seeds": [splits.TEST_TRIALS.data_seed]},
        {"fault_seeds": [splits.TEST_PAPER_TRIALS.fault_seed]},
        {"babbling_seeds": [splits.TEST_TRIALS.babbling_seeds()[-1]]},
    ],
)
def test_check_selection_refuses_test_seeds(kwargs):
    with pytest.raises(splits.TestSeedError, match="may not"):
        splits.check_selection(what="tuning", **kwargs)


def test_check_selection_accepts_validation_and_training_seeds():
    splits.check_selection(
        episodes=splits.VALIDATION_EPISODES.seeds[:50] + splits.TRAIN_EPISODES.seeds[:50],
        data_seeds=[splits.VALIDATION_TRIALS.data_seed, splits.LEGACY_TRIALS.data_seed],
        fault_seeds=[splits.VALIDATION_TRIALS.fault_seed],
        babbling_seeds=splits.VALIDATION_TRIALS.babbling_seeds(),
    )


def test_a_choice_reads_validation_episodes_only():
    splits.check_validation_episodes(range(1000, 1004), what="tuning")
    with pytest.raises(splits.TestSeedError, match="tuning may not read test episode seeds \\[5000\\]"):
        splits.check_validation_episodes([1000, 5000], what="tuning")
    with pytest.raises(ValueError, match=r"tuning: episodes \[20000, 20001\] are not validation episodes"):
        splits.check_validation_episodes([1000, 20000, 20001], what="tuning")  # training episodes


def test_unknown_set_names_are_errors():
    with pytest.raises(ValueError, match="unknown trial set 'tset'"):
        splits.trial_set("tset")
    with pytest.raises(ValueError, match="has 100 episode seeds, asked for 101"):
        splits.TEST_EPISODES.first(101)
