import dataclasses
import json
import re

import numpy as np
import pytest

from testbed import splits
from testbed.cli import main
from testbed.collect import hold_mask
from testbed.experiments.ablations import (
    VOTE_VARIANTS,
    AblationConfig,
    detector_text,
    draw_holds,
    held_trials,
    run_ablations,
)
from testbed.experiments.tracking import shipped_estimator
from testbed.experiments.world import PAPER_RULE


def _tiny() -> AblationConfig:
    """The --quick miniature, cut further: one 20 s trial, one vote case on real faults, one scaling point."""
    return dataclasses.replace(
        AblationConfig.quick_config(),
        trials=1,
        trial_seconds=20.0,
        vote_faults=(("offset", 0.8),),
        scaling_seconds=(20.0,),
    )


def test_holds_are_seeded_inside_the_trial_and_apart():
    cfg = AblationConfig()
    a = draw_holds(cfg, np.random.default_rng([0, 1]))
    assert a == draw_holds(cfg, np.random.default_rng([0, 1]))
    assert a != draw_holds(cfg, np.random.default_rng([0, 2]))
    assert len(a) == cfg.holds_per_trial
    for (_, e0), (s1, _) in zip(a, a[1:], strict=False):
        assert e0 <= s1
    for s, e in a:
        assert 10.0 <= s and e <= cfg.trial_seconds and cfg.hold_seconds[0] - 0.1 <= e - s <= cfg.hold_seconds[1] + 0.1
    with pytest.raises(ValueError, match="do not fit"):
        draw_holds(dataclasses.replace(cfg, trial_seconds=20.0), np.random.default_rng(0))


def test_quick_report_tables_are_complete(tmp_path):
    cfg = _tiny()
    est = shipped_estimator("original")
    report = run_ablations(cfg, est, tmp_path / "out", tmp_path / "run", progress=False)
    text = report.read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| case")]
    cases = ("hold", "hold + offset 30 %", "offset 80 %")
    for case in cases:
        for variant in VOTE_VARIANTS:
            (row,) = [r for r in rows if r.startswith(f"| {case} | {variant} |")]
            cells = [c.strip() for c in row.strip("|").split("|")][2:]
            during, outside = cells[0], cells[1]
            assert re.match(r"\d+\.\d\d ± ", outside), row
            assert (during == "—") == (not case.startswith("hold")), row
    for scenario in ("normal", "lost", "stretch", "offset", "deviation", "offset_0", "offset_90"):
        (row,) = [r for r in rows if r.startswith(f"| {scenario} | ")]
        assert row.count("±") == 3, row
    (row,) = [r for r in rows if r.startswith("| 20 | ")]
    assert row.count("±") == 5 and "6 epochs" in row, row
    # The shipped estimator learned from closed-loop episodes too: no point of the babbling curve, a reference row.
    (ref,) = [r for r in rows if r.startswith("| shipped estimator (reference: ")]
    assert "+1200 s excited PID loops, +1200 s kinematic episodes, 1 DAgger round(s) of 600 s" in ref, ref
    assert ref.count("±") == 5, ref
    assert "## 4. The world acting on the leg (issue 13)" in text
    for case in ("hold", "load"):  # the world section: one row per case and detector, finite numbers
        for variant in ("detection", "without", "before", "paper + vote"):
            (row,) = [r for r in rows if r.startswith(f"| {case} | {variant} |")]
            assert re.match(
                r"\| \w+ \| [\w +]+ \| \d+\.\d\d \| \d+\.\d\d \| \d+\.\d\d \| [\d.]+ % \| [\d.]+ % \|$", row
            ), row
    for name in ("ablation_hold_trial", "ablation_meta_voting", "ablation_imputation", "ablation_scaling"):
        assert (tmp_path / "out" / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert f"]({name}.png)" in text
    # The detector is described from the estimator's own configuration, never typed by hand.
    assert f"`consensus_gate` {est.config.consensus_gate:g}" in text and detector_text(est) in text
    assert "Trials: the `validation` set of `testbed/splits.py`" in text and "A validation set: for choosing." in text
    assert re.search(
        r"Provenance: commit `[^`]+`; artifacts: `testbed/data/estimator_original.pt` sha256 `[0-9a-f]{64}`", text
    )
    stored = json.loads((tmp_path / "out" / "ablations.json").read_text())
    assert len(stored["meta_voting"]) == len(cases) * len(VOTE_VARIANTS)
    # A rerun reuses every cached study and the trained point: the same report.
    again = run_ablations(cfg, est, tmp_path / "out", tmp_path / "run", progress=False)
    assert again.read_text() == text
    # --no-train where no point was trained (a fresh machine's `make results`): the report without the curve.
    untrained = dataclasses.replace(cfg, scaling_seconds=(30.0,))
    bare = run_ablations(untrained, est, tmp_path / "bare", tmp_path / "run", train=False, progress=False).read_text()
    (row,) = [r for r in bare.splitlines() if r.startswith("| 30 | ")]
    assert "not trained in this run folder" in row and "±" not in row, row
    assert (tmp_path / "bare" / "ablation_scaling.png").read_bytes()[:4] == b"\x89PNG"


def test_held_trials_hold_the_knee_and_the_shipped_lstm_is_surprised(tmp_path):
    """The disturbance the vote is for: while held, the paper's per-sensor rule flags most sensors."""
    cfg = dataclasses.replace(_tiny(), trial_seconds=25.0, hold_seconds=(6.0, 6.0))
    (trial,) = held_trials(cfg, tmp_path, progress=False)
    held = hold_mask(trial)
    assert held.sum() == 60
    knee = np.degrees(trial.angles[:, 0])
    assert np.ptp(knee[held]) < 0.01 and np.ptp(knee[~held]) > 5.0
    est = shipped_estimator("original").with_options(**PAPER_RULE)
    out = est.estimate(trial.u, trial.readings)
    assert out.flagged_fraction[held][-20:].mean() > out.flagged_fraction[~held][50:].mean() + 0.2


def test_meta_voting_cancels_exactly_after_the_window_of_majorities():
    """Crafted readings: 60 % of the sensors far off for 7 steps, then 50 % (not a majority)."""
    from estimators import process_readings

    S, T = 10, 12
    mu, sigma = np.ones((T, S), np.float32), np.full((T, S), 0.01, np.float32)
    y = mu.copy()
    y[2:9, :6] = 5.0  # steps 2..8: 6 of 10 flagged
    y[9:, :5] = 5.0  # steps 9..: 5 of 10 flagged, not more than half
    p = process_readings(y, mu, sigma, meta_voting=True, vote_fraction=0.5, vote_window=5)
    assert p.cancelled.tolist() == [False] * 6 + [True] * 3 + [False] * 3  # steps 6, 7, 8
    assert not p.zeroed[6:9].any() and p.zeroed[2:6, :6].all() and p.zeroed[9:, :5].all()
    assert (p.flagged[2:9, :6]).all()  # the verdict is kept, only the zeroing is cancelled
    y[5, 0] = np.nan  # an invalid reading stays removed even while the vote cancels
    y[7, 0] = np.nan
    p = process_readings(y, mu, sigma, meta_voting=True, vote_fraction=0.5, vote_window=5)
    assert p.zeroed[7].tolist() == [True] + [False] * 9


@pytest.mark.parametrize(
    "argv, message",
    [
        (["ablate", "--trials", "0"], "must be > 0"),
        (["ablate", "--estimator-path", "/nonexistent/estimator.pt"], "no estimator artifact"),
        (["ablate", "--model", "octopus"], "invalid choice"),
    ],
)
def test_ablate_bad_input_exits_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1]


def test_ablations_choose_on_validation_and_refuse_test_seeds():
    cfg = AblationConfig()
    assert cfg.trial_set == "validation" and cfg.choosing and cfg.n_trials == splits.VALIDATION_TRIALS.trials
    cfg.check_selection()  # the default reads validation seeds only
    assert set(cfg.held_seeds()).isdisjoint(splits.TEST_TRIALS.babbling_seeds())
    assert not AblationConfig(trial_set="test").choosing  # a report, not a choice
    with pytest.raises(splits.TestSeedError, match="softleg ablate on the validation trials may not"):
        AblationConfig(fault_seed=splits.TEST_TRIALS.fault_seed).check_selection()
    with pytest.raises(ValueError, match="the validation trial set has 10 trials; 11 asked for"):
        AblationConfig(trials=11)
    legacy = AblationConfig(trial_set="legacy")  # the session-2 trials and held trials, seed for seed
    assert (legacy.data_seed, legacy.fault_base, legacy.held_seeds()[:2]) == (0, 0, [6000, 6001])


def test_a_scaling_point_of_another_recipe_or_lstm_is_trained_again_not_reused(tmp_path):
    from testbed.experiments.ablations import point_is_current, train_scaling_point
    from testbed.experiments.training import load_estimator

    cfg = _tiny()
    base = shipped_estimator("original")
    path, first = train_scaling_point(cfg, 20.0, base, tmp_path, progress=False)
    assert point_is_current(path, "original", cfg.train_config_for(20.0), base)
    again, second = train_scaling_point(cfg, 20.0, base, tmp_path, progress=False)
    assert again == path and second == first  # the same recipe and LSTM: reused, nothing trained
    other = dataclasses.replace(cfg, extra_masks=cfg.extra_masks + 5)
    assert not point_is_current(path, "original", other.train_config_for(20.0), base)
    path2, third = train_scaling_point(other, 20.0, base, tmp_path, progress=False)
    assert path2 == path and "seconds_this_run" in third
    assert load_estimator(path2, "original").metadata["train_config"]["extra_masks"] == cfg.extra_masks + 5
    # Another LSTM (here: rflb's shipped estimator's) makes the point stale too.
    assert not point_is_current(path2, "original", other.train_config_for(20.0), shipped_estimator("rflb"))
