"""`softleg reproduce`: the whole open-loop pipeline in miniature, its tables, and its command line."""

import re

import pytest

from testbed.cli import main
from testbed.experiments.evaluation import EXTRA_FAULTS, PAPER_FAULTS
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
    assert "evaluated 56 tasks (56 run, 0 cached)" in capsys.readouterr().out  # (6 + 5 + 3) x 2 trials x 2
    text = (out / "report.md").read_text()
    rows = _rows(_section(text, "## Table 2", "## Table 3"))
    assert set(rows) == {"scenario", "normal", *PAPER_FAULTS}
    for name in ("normal", *PAPER_FAULTS):
        separate_fd, separate_nofd = rows[name][:2]
        assert "±" in separate_fd and "±" in separate_nofd, rows[name]
    table3 = _rows(_section(text, "## Table 3", "## Beyond"))
    assert list(table3)[1:] == ["0", "50", "90"]
    assert _mean(rows["offset"][0]) < _mean(rows["offset"][1])  # fault detection lowers the Offset error

    beyond = _rows(_section(text, "## Beyond the paper's faults", "## Fault detection"))
    assert list(beyond)[1:] == list(EXTRA_FAULTS)
    for name in EXTRA_FAULTS:
        params, fd, nofd, precision, recall, f1, alarms, delay = beyond[name]
        assert "±" in fd and "±" in nofd, beyond[name]
        for value in (precision, recall, f1):
            assert 0.0 <= float(value) <= 1.0, beyond[name]
        assert alarms.endswith(" %") and float(delay) >= 0.0, beyond[name]
    assert beyond["drift"][0] == "rate 0.005" and beyond["stuck"][0] == "—"
    for fig in ("fig5_scenarios.png", "fig6_consecutive.png", "fig7_sweep.png"):
        assert (out / fig).read_bytes()[:4] == b"\x89PNG"

    # Run again: every task comes from the cache beside the data, and the report is the same.
    assert main(args) == 0
    assert "evaluated 56 tasks (0 run, 56 cached)" in capsys.readouterr().out
    assert (out / "report.md").read_text() == text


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
    cfgs = [ReproduceConfig("original", trials=1, trial_seconds=10.0), ReproduceConfig("six_muscle", 1, 10.0)]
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
    table = _section(six, "## Table 4", "## Table 3")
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
    sweep = _rows(_section(six, "## Table 3", "## Beyond"))
    assert list(sweep)[1:] == [str(p) for p in range(0, 100, 10)] and len(sweep["50"]) == 4
    beyond = _rows(_section(six, "## Beyond", "## Fault detection"))
    assert list(beyond)[1:] == list(EXTRA_FAULTS) and len(beyond["drift"]) == 1 + 4 + 5

    t4 = (tmp_path / "table4.md").read_text()
    assert "| scenario | dataset | original | six_muscle (hip) | six_muscle (knee) |" in t4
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


def test_goal_lines_check_the_issue_goals_against_the_tables():
    from testbed.experiments.reproduce import goal_lines

    t = {("normal", True): (2.5, 0.1), ("normal", False): (2.3, 0.1), ("offset", False): (9.0, 1.0),
         ("offset_0", True): (2.5, 0.1), ("offset_50", True): (3.5, 0.1), ("offset_80", True): (7.0, 0.1)}  # fmt: skip
    for name, v in (("lost", 3.0), ("stretch", 3.4), ("offset", 4.0), ("deviation", 3.1)):
        t[(name, True)] = (v, 0.1)
    seg = {("lost", True): (2.9, 0.1)}
    text = "\n".join(goal_lines("original", {"knee": t}, {"knee": seg}, []))
    assert "Normal with fault detection 2.50 deg, +0.20 against without (at most 3.0 and +0.3): met" in text
    assert "worst offset Separate +1.50: **missed**" in text and "lost Consecutive +0.40" in text
    assert "Offset 30 % without fault detection +6.70 above Normal (at least +5): met" in text
    assert (
        "50 %: +1.00 above 0 % (at most +1.5): met" in text and "80 %: +4.50 above 0 % (at most +4): **missed**" in text
    )
    two = {"hip": dict(t), "knee": {**t, ("offset", True): (4.4, 0.1)}}
    lines = goal_lines("six_muscle", two, {}, [])
    assert lines[-2].startswith("- hip:") and lines[-2].endswith(": met.")
    assert lines[-1].startswith("- knee:") and "offset +1.90" in lines[-1] and lines[-1].endswith(": met.")
    two["knee"][("offset", True)] = (4.6, 0.1)
    assert goal_lines("six_muscle", two, {}, [])[-1].endswith(": **missed**.")
