"""Every tuning or selection code path refuses a test seed, and its defaults are validation or training seeds.

Choose on validation, report on test (`testbed/splits.py`): PID tuning, the SB3 training envs and the
EvalCallback that picks a checkpoint, `softleg ablate` and `softleg reproduce --split validation` when run
for choosing, and the benchmarks when they score a candidate estimator.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from testbed import DATA_DIR, splits
from testbed.experiments.ablations import AblationConfig
from testbed.experiments.reproduce import ReproduceConfig

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
TEST_EPISODE = splits.TEST_EPISODES.seeds[0]


def _benchmark(name: str):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCHMARKS))


def test_pid_tuning_reads_validation_episodes_and_refuses_test_ones():
    tune = _benchmark("tune_pid")
    assert set(tune.TUNING_SEEDS) <= set(splits.VALIDATION_EPISODES.seeds)
    with pytest.raises(splits.TestSeedError, match="benchmarks/tune_pid.py may not read test episode seeds"):
        tune.score("original", None, None, seeds=(1000, TEST_EPISODE))  # refused before anything runs


def test_pid_tuning_starts_from_the_gains_the_file_holds(tmp_path):
    """A re-run of the tuner searches from the shipped estimate gains too, so it cannot end worse than them
    on its own score; gains it could not reproduce (no feedforward table at their co-contraction) are no start."""
    tune = _benchmark("tune_pid")
    text = (
        "[original.estimate]\nkp = [2.0]\nki = [0.1]\nkd = [0.4]\nco_contraction = 0.3\n"
        "derivative_tau = 0.2\nfeedforward_lead = 2.0\n"
    )
    (tmp_path / "g.toml").write_text(text)
    point = tune._current_point(tmp_path / "g.toml", "original", 1)
    assert point == {
        "kp": 2.0,
        "ki": 0.1,
        "kd": 0.4,
        "derivative_tau": 0.2,
        "co_contraction": 0.3,
        "feedforward_lead": 2.0,
    }
    assert set(point) == set(tune.START)
    (tmp_path / "g.toml").write_text(text.replace("co_contraction = 0.3", "co_contraction = 0.25"))
    assert tune._current_point(tmp_path / "g.toml", "original", 1) is None
    assert tune._current_point(tmp_path / "g.toml", "rflb", 1) is None  # no table for that model


def test_pid_gains_comparison_refuses_test_episodes(monkeypatch, capsys):
    compare = _benchmark("compare_pid_gains")
    monkeypatch.setattr(sys, "argv", ["compare_pid_gains.py", "--first", str(TEST_EPISODE), "--no-write"])
    with pytest.raises(SystemExit) as exit_info:
        compare.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"compare_pid_gains.py may not read test episode seeds [{TEST_EPISODE}, {TEST_EPISODE + 1}," in err
    monkeypatch.setattr(sys, "argv", ["compare_pid_gains.py", "--first", "195", "--no-write"])  # 195-204
    with pytest.raises(SystemExit) as exit_info:
        compare.main()
    assert exit_info.value.code == 2
    assert "episodes [200, 201, 202, 203, 204] are not validation episodes" in capsys.readouterr().err


def test_policy_training_and_its_checkpoint_choice_refuse_test_episodes():
    from policies.sb3 import PolicyTrainConfig, train_seeds, validation_seeds

    train, evaluation = train_seeds(PolicyTrainConfig(n_envs=2)), validation_seeds(8)
    assert set(train) <= set(splits.TRAIN_EPISODES.seeds) and set(evaluation) <= set(splits.VALIDATION_EPISODES.seeds)
    seed = (TEST_EPISODE - splits.TRAIN_EPISODES.seeds[0]) // 1000  # sub-env 0 would start from TEST_EPISODE
    with pytest.raises(splits.TestSeedError, match="SB3 policy training"):
        train_seeds(PolicyTrainConfig(n_envs=1, seed=seed))


def test_ablations_for_choosing_refuse_test_trials():
    AblationConfig().check_selection()
    with pytest.raises(splits.TestSeedError):
        AblationConfig(fault_seed=splits.TEST_PAPER_TRIALS.fault_seed).check_selection()


def test_a_validation_reproduce_refuses_test_trials():
    ReproduceConfig(split="validation").check_selection()
    with pytest.raises(splits.TestSeedError):
        ReproduceConfig(split="validation", fault_seed=splits.TEST_TRIALS.fault_seed).check_selection()


def test_benchmarks_score_a_candidate_on_validation_and_refuse_the_test_sets(tmp_path):
    results = _benchmark("_results")
    shipped = DATA_DIR / "estimator_original.pt"
    assert results.scored_artifact("original", None, None) == (shipped, "test")
    candidate = tmp_path / "estimator.pt"
    candidate.write_bytes(shipped.read_bytes())
    assert results.scored_artifact("original", str(candidate), None) == (candidate, "validation")
    with pytest.raises(SystemExit, match="not the shipped estimator"):
        results.scored_artifact("original", str(candidate), "test")
