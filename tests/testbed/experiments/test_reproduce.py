"""`softleg reproduce`: the whole open-loop pipeline in miniature, its tables, and its command line."""

import re

import numpy as np
import pytest

from testbed import splits
from testbed.cli import main
from testbed.experiments.evaluation import EXTRA_FAULTS, PAPER_FAULTS, TrialResult, TrialTable
from testbed.experiments.reproduce import (
    PAPER_TABLE4_SIX_HIP,
    PAPER_TABLE4_SIX_KNEE,
    ReproduceConfig,
    reproduce_many,
)
from testbed.experiments.training import TrainConfig, train_estimator


def _rows(section: str) -> dict[str, list[str]]:
    """Table rows of a markdown section: first cell -> the other cells."""
    out = {}
    for line in section.splitlines():
        if line.startswith("| ") and "---" not in line:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            out.setdefault(cells[0], cells[1:])
    return out


def _section(text: str, start: str, end: str | None) -> str:
    part = text.split(start, 1)[1]
    return part.split(end, 1)[0] if end else part


def _mean(cell: str) -> float:
    return float(cell.split("±")[0])


def test_quick_reproduce_writes_complete_tables_and_detection_helps_offset(tmp_path, capsys):
    out = tmp_path / "report"
    args = ["reproduce", "--quick", "--out", str(out), "--data", str(tmp_path / "data"), "--workers", "2"]
    assert main(args) == 0
    # (6 + 5 + 3) scenarios x 2 trials x 2 (with, without) x 2 trial sets (paper protocol, held-out)
    assert "evaluated 112 tasks (112 run, 0 cached)" in capsys.readouterr().out
    text = (out / "report.md").read_text()
    assert re.search(
        r"Provenance: commit `[^`]+`; artifacts: `testbed/data/estimator_original.pt` sha256 `[0-9a-f]{64}`", text
    )
    assert (
        "`test-paper`: 2 trials x 30 s (the first of its 5)" in text
        and "`test`: 2 trials x 30 s (the first of its 20)" in text
    )
    paper, heldout = _section(text, "## The paper's protocol", "## Held-out"), _section(text, "## Held-out", "## Goals")
    rows = _rows(_section(paper, "### Table 2", "### Table 3"))
    assert set(rows) == {"scenario", "normal", *PAPER_FAULTS}
    for name in ("normal", *PAPER_FAULTS):
        separate_fd, separate_nofd = rows[name][:2]
        assert "±" in separate_fd and "±" in separate_nofd, rows[name]
    held = _rows(_section(heldout, "### Table 2", "### Table 3"))
    for name in ("normal", *PAPER_FAULTS):
        assert re.fullmatch(r"-?\d+\.\d\d \[-?\d+\.\d\d, -?\d+\.\d\d\]", held[name][0]), held[name]
    table3 = _rows(_section(paper, "### Table 3", "### Beyond"))
    assert list(table3)[1:] == ["0", "50", "90"]
    assert _mean(rows["offset"][0]) < _mean(rows["offset"][1])  # fault detection lowers the Offset error

    beyond = _rows(_section(paper, "### Beyond the paper's faults", "### Fault detection"))
    assert list(beyond)[1:] == list(EXTRA_FAULTS)
    for name in EXTRA_FAULTS:
        params, fd, nofd, precision, recall, f1, alarms, delay = beyond[name]
        assert "±" in fd and "±" in nofd, beyond[name]
        for value in (precision, recall, f1):
            assert 0.0 <= float(value) <= 1.0, beyond[name]
        assert alarms.endswith(" %") and float(delay) >= 0.0, beyond[name]
    assert beyond["drift"][0] == "rate 0.005" and beyond["stuck"][0] == "—"
    world = _rows(_section(heldout, "### The world acting on the leg", "## Goals"))
    assert list(world)[1:] == ["foot held", "knee loaded"]
    assert "2.4-4.5 s" in heldout  # the 8-15 s events shrunk to fit the quick 30 s trials
    for case, cells in world.items():
        if case != "case":
            assert all(re.fullmatch(r"-?\d+\.\d\d \[-?\d+\.\d\d, -?\d+\.\d\d\]( %)?", c) for c in cells), cells
            assert cells[-1].endswith(" %") and float(cells[0].split()[0]) > 0.0
    goals = [line for line in _section(text, "## Goals", "Verdicts:").splitlines() if line.startswith("- [issue")]
    assert len(goals) >= 13
    assert sum("[issue 13] Foot held" in g or "[issue 13] Knee loaded" in g for g in goals) == 3
    assert all(re.search(r": (met|\*\*missed\*\*|\*undecided\*|not measured)[ .(]", g) for g in goals), goals
    for fig in ("fig5_scenarios.png", "fig6_consecutive.png", "fig7_sweep.png"):
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"

    # Run again: every task comes from the cache beside the data, and the report is the same.
    assert main(args) == 0
    assert "evaluated 112 tasks (0 run, 112 cached)" in capsys.readouterr().out
    assert (out / "report.md").read_text() == text
    assert len(list((tmp_path / "data" / "reproduce").glob("world_original_test_2x30s.json"))) == 1


def test_trial_counts_come_from_the_named_sets_and_quick_honours_trials():
    cfg = ReproduceConfig()
    assert (cfg.n_trials("paper"), cfg.n_trials("heldout"), cfg.seconds()) == (5, 20, 100.0)
    assert cfg.dataset("heldout").seed == splits.TEST_TRIALS.data_seed and cfg.fault_seed_of("paper") == 31
    quick = ReproduceConfig(trials=5, quick=True)  # --trials with --quick is honoured, not ignored
    assert (quick.n_trials("paper"), quick.n_trials("heldout"), quick.seconds()) == (5, 5, 30.0)
    assert ReproduceConfig(quick=True).n_trials("heldout") == 2
    val = ReproduceConfig(split="validation")
    assert (val.trial_set("paper"), val.trial_set("heldout")) == (splits.LEGACY_TRIALS, splits.VALIDATION_TRIALS)
    with pytest.raises(ValueError, match="the test trial set has 20 trials; 21 asked for"):
        ReproduceConfig(trials=21)
    with pytest.raises(ValueError, match="unknown split 'train'"):
        ReproduceConfig(split="train")


def test_a_validation_run_refuses_test_seeds():
    ReproduceConfig(split="validation").check_selection()  # its own seeds are validation seeds
    ReproduceConfig().check_selection()  # a test run is a report, not a choice
    with pytest.raises(splits.TestSeedError, match="softleg reproduce --split validation may not"):
        ReproduceConfig(split="validation", fault_seed=splits.TEST_TRIALS.fault_seed).check_selection()


@pytest.fixture(scope="module")
def six_muscle_estimator(tmp_path_factory):
    """A tiny six_muscle estimator: the report's layout, not its accuracy, is under test."""
    cfg = TrainConfig(
        "six_muscle",
        "tiny",
        lstm_seconds=20.0,
        proprioception_seconds=20.0,
        threads=1,
        overrides={"lstm_epochs": 1, "tdfnn_epochs": 1},
    )
    path, _ = train_estimator(cfg, tmp_path_factory.mktemp("six"), progress=False)
    return path


def test_two_models_through_one_grid_give_hip_and_knee_tables_and_table4(tmp_path, six_muscle_estimator):
    cfgs = [ReproduceConfig(m, trials=1, trial_seconds=10.0, paper_trials=1) for m in ("original", "six_muscle")]
    reports = reproduce_many(
        cfgs,
        [tmp_path / "original", tmp_path / "six_muscle"],
        [tmp_path / "data" / "original", tmp_path / "data" / "six_muscle"],
        estimator_paths=[None, six_muscle_estimator],
        table4=tmp_path / "table4.md",
        progress=False,
    )
    assert reports == [tmp_path / "original" / "report.md", tmp_path / "six_muscle" / "report.md"]
    six = reports[1].read_text()
    table = _section(six, "### Table 4", "### Table 3")
    header = next(line for line in table.splitlines() if line.startswith("| scenario"))
    assert header == (
        "| scenario | dataset | hip, with fault detection | hip, without | knee, with fault detection | knee, without |"
    )
    lines = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(lines) == 2 * (1 + len(PAPER_FAULTS))  # Separate and Consecutive per scenario
    offset = next(line for line in lines if line.startswith("| offset | Separate"))
    hip_fd, hip_nofd, knee_fd, knee_nofd = [c.strip() for c in offset.strip("|").split("|")][2:]
    assert hip_fd.endswith(f"[{PAPER_TABLE4_SIX_HIP['offset'][0]}]") and "±" in hip_fd
    assert knee_fd.endswith(f"[{PAPER_TABLE4_SIX_KNEE['offset'][0]}]") and "±" in knee_fd
    assert "[" not in hip_nofd and "±" in knee_nofd  # the paper gives no six_muscle numbers without detection
    sweep = _rows(_section(six, "### Table 3", "### Beyond"))
    assert list(sweep)[1:] == [str(p) for p in range(0, 100, 10)] and len(sweep["50"]) == 4
    beyond = _rows(_section(six, "### Beyond", "### Fault detection"))
    assert list(beyond)[1:] == list(EXTRA_FAULTS) and len(beyond["drift"]) == 1 + 4 + 5

    assert "Not run: 10 s trials leave no time after the warm-up for a hold or a load." in six
    t4 = (tmp_path / "table4.md").read_text()
    assert "| scenario | dataset | original | six_muscle (hip) | six_muscle (knee) |" in t4
    assert "The world acting on the leg" not in t4
    normal = next(line for line in t4.splitlines() if line.startswith("| normal | Separate"))
    assert re.search(r"\[5\.59\] \| .*\[8\.08\] \| .*\[7\.91\] \|$", normal), normal


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--backend", "dask"], "unknown backend 'dask'; valid backends: local, ray"),
        (["--model", "octopus"], "unknown model 'octopus'; valid models: original, rflb, six_muscle, all"),
        (["--model", "all", "--estimator-path", "x.pt"], "with --model all, give --estimator-path as MODEL=PATH"),
        (["--model", "rflb", "--estimator-path", "original=x.pt"], "original is not among the models run (rflb)"),
        (["--address", "auto"], "--address needs --backend ray"),
        (["--workers", "0"], "--workers must be at least 1, got 0"),
    ],
)
def test_bad_reproduce_input_is_one_line_and_exit_2(argv, message, capsys):
    assert main(["reproduce", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("softleg reproduce: error: ") and message in err


def test_missing_estimator_is_a_clear_error(tmp_path, capsys):
    args = ["reproduce", "--quick", "--estimator-path", str(tmp_path / "none.pt"), "--out", str(tmp_path)]
    assert main(args) == 1
    assert "none.pt does not exist" in capsys.readouterr().err


def _table(values: dict[tuple[str, bool], list[float]], joints=("knee",)) -> TrialTable:
    rows = [
        TrialResult(name, k, fd, np.array([v] * len(joints)), {"f1": 0.97, "false_alarm_rate": 0.001})
        for (name, fd), vs in values.items()
        for k, v in enumerate(vs)
    ]
    return TrialTable(rows, joints)


def test_open_loop_goals_are_judged_on_intervals():
    from testbed.experiments.goals import open_loop_goals
    from testbed.experiments.stats import check

    normal = [2.0, 2.5, 3.0, 2.2, 2.8]  # mean 2.5, but the interval reaches past 3.0
    t = _table(
        {
            ("normal", True): normal,
            ("normal", False): [v - 0.1 for v in normal],  # paired: exactly +0.1 on every trial
            ("offset", True): [v + 0.5 for v in normal],
            ("offset", False): [v + 7.0 for v in normal],
        }
    )
    results = {r.goal.text: r for r in check(open_loop_goals("original", ("knee",)), t)}
    assert results["Normal with fault detection"].verdict == "undecided"
    assert results["Normal, with minus without fault detection"].verdict == "met"
    assert results["Offset 30 % without fault detection, minus Normal without"].verdict == "met"
    assert results["Offset 30 %: detector F1"].verdict == "met"
    each = results["Each 30 % fault (Separate) with fault detection, minus Normal"]
    assert each.verdict == "not measured" and "no scenario lost with fault detection" in each.line()
    six = check(open_loop_goals("six_muscle", ("hip", "knee")), t)
    assert [r.goal.text.split(":")[0] for r in six] == ["hip", "hip", "knee", "knee"]


def test_table4_world_rows_are_per_trial_intervals_with_and_without_detection():
    from testbed.experiments.reproduce import _world_table4

    def rows(case, variant, values):
        return [{"case": case, "variant": variant, "trial": k, "rmse_during": v} for k, v in enumerate(values)]

    world = {
        "original": rows("hold", "detection", [1.0, 2.0]) + rows("hold", "without", [3.0, 3.0]),
        "rflb": [],  # not run (trials too short): left out
    }
    lines = _world_table4(world)
    assert lines[3] == "| case | original, with fault detection | original, without |"
    # mean 1.5, t(0.975, 1) = 12.706, std 0.7071 / sqrt(2) = 0.5: half-width 6.35
    assert lines[5] == "| foot held | 1.50 [-4.85, 7.85] | 3.00 [3.00, 3.00] |"
    assert lines[6] == "| knee loaded | — | — |"
    assert _world_table4({"rflb": []}) == []
