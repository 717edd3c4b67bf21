"""The CLI under bad input: --help everywhere, bad flags exit 2 in one line, missing files exit 1 in one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from testbed.cli import build_parser, main

SUBCOMMANDS = ("demo", "collect", "train", "calibrate", "track", "reproduce", "ablate", "train-policy")


def test_the_parser_has_exactly_these_subcommands():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert tuple(sub.choices) == SUBCOMMANDS


@pytest.mark.parametrize("command", ("", *SUBCOMMANDS))
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"] if command else ["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: softleg {command}".rstrip()) and "--help" in out


BAD_FLAGS = [
    (["demo", "--model", "octopus"], "argument --model: invalid choice: 'octopus'"),
    (["demo", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    (["collect"], "the following arguments are required: --out"),
    (["collect", "--seconds", "ten", "--out", "x.npz"], "argument --seconds: 'ten' is not a number"),
    (["collect", "--seconds", "0", "--out", "x.npz"], "argument --seconds: must be > 0, got 0"),
    (["collect", "--dataset", "paper", "--workers", "0", "--out", "d"], "argument --workers: must be > 0, got 0"),
    (["train", "--threads", "0"], "argument --threads: must be > 0, got 0"),
    (["train", "--threads", "1.5"], "argument --threads: '1.5' is not an integer"),
    (["train", "--config", "huge"], "argument --config: invalid choice: 'huge'"),
    (["train", "--extra-masks", "-1"], "argument --extra-masks: must be >= 0, got -1"),
    (["track", "--seconds", "0"], "argument --seconds: must be > 0, got 0"),
    (["track", "--seconds", "nan"], "argument --seconds: must be > 0, got nan"),
    (["track", "--onset", "-1"], "argument --onset: must be >= 0, got -1"),
    (["track", "--seeds", "0", "--grid"], "argument --seeds: must be > 0, got 0"),
    (["track", "--fault", "melted"], "argument --fault: invalid choice: 'melted'"),
    (["reproduce", "--trials", "x"], "argument --trials: invalid int value: 'x'"),
    (["train-policy", "--envs", "0"], "argument --envs: must be > 0, got 0"),
    (["train-policy", "--algo", "dqn"], "argument --algo: invalid choice: 'dqn'"),
    (["train-policy", "--action-rate-weight", "-1"], "argument --action-rate-weight: must be >= 0, got -1"),
    (["fly"], "argument command: invalid choice: 'fly'"),
]


@pytest.mark.parametrize(("argv", "message"), BAD_FLAGS, ids=[" ".join(a) for a, _ in BAD_FLAGS])
def test_bad_flags_exit_2_with_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    captured = capsys.readouterr()
    err = captured.err
    assert captured.out == "" and err.count("\n") == 1, err
    prog = "softleg" if argv[0] == "fly" or "--frobnicate" in argv else f"softleg {argv[0]}"  # top-level parser
    assert err.startswith(f"{prog}: error: {message}") and f"(see `{prog} --help`)" in err, err


def test_bad_flag_in_a_real_process_exits_2_without_usage_dump():
    proc = subprocess.run(
        [sys.executable, "-m", "testbed.cli", "track", "--seconds", "-5"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines()[-1].startswith("softleg track: error: argument --seconds")
    assert "usage:" not in proc.stderr and "Traceback" not in proc.stderr


def _missing(tmp_path):
    return {
        "track_estimator": (["track", "--estimator-path", str(tmp_path / "gone.pt"), "--seconds", "1"], "gone.pt"),
        "track_policy": (["track", "--controller", "ppo", "--policy", str(tmp_path / "gone.zip")], "gone.zip"),
        "reproduce_estimator": (["reproduce", "--estimator-path", str(tmp_path / "gone.pt")], "gone.pt"),
        "train_policy_estimator": (
            ["train-policy", "--estimator-path", str(tmp_path / "gone.pt"), "--out", str(tmp_path / "p")],
            "gone.pt",
        ),
        "track_folder_as_estimator": (["track", "--estimator-path", str(tmp_path), "--seconds", "1"], "folder"),
        "collect_onto_a_folder": (["collect", "--seconds", "1", "--out", str(tmp_path)], "is a folder"),
        "collect_less_than_a_sample": (
            ["collect", "--seconds", "0.04", "--out", str(tmp_path / "r.npz")],
            "at least one 0.1 s sample",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "track_estimator",
        "track_policy",
        "reproduce_estimator",
        "train_policy_estimator",
        "track_folder_as_estimator",
        "collect_onto_a_folder",
        "collect_less_than_a_sample",
    ],
)
def test_missing_input_exits_1_in_one_line_and_debug_shows_the_traceback(case, tmp_path, capsys):
    argv, word = _missing(tmp_path)[case]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"softleg {argv[0]}: error: ") and word in err[-1], err
    assert not any("Traceback" in line for line in err)
    with pytest.raises((ValueError, OSError)):
        main(["--debug", *argv])


def test_missing_input_in_a_real_process_has_no_traceback(tmp_path):
    argv = ["track", "--estimator-path", str(tmp_path / "gone.pt"), "--seconds", "1"]
    proc = subprocess.run([sys.executable, "-m", "testbed.cli", *argv], capture_output=True, text=True)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        f"softleg track: error: {tmp_path / 'gone.pt'}: no such softleg estimator artifact file"
    )
    debug = subprocess.run([sys.executable, "-m", "testbed.cli", "--debug", *argv], capture_output=True, text=True)
    assert debug.returncode == 1 and "Traceback (most recent call last)" in debug.stderr


def test_train_passes_every_flag_on(monkeypatch, tmp_path):
    import testbed.experiments.training as training

    seen = {}

    def fake(cfg, out, **kwargs):
        seen["cfg"] = cfg
        return out / "estimator.pt", {}

    monkeypatch.setattr(training, "train_estimator", fake)
    argv = ["train", "--config", "tiny", "--fast-seconds", "40", "--extra-masks", "7", "--lstm-seconds", "60"]
    argv += ["--proprioception-seconds", "30", "--lstm-epochs", "3", "--tdfnn-epochs", "4", "--out", str(tmp_path)]
    assert main(argv) == 0
    cfg = seen["cfg"]
    assert (cfg.fast_seconds, cfg.extra_masks, cfg.lstm_seconds, cfg.proprioception_seconds) == (40.0, 7, 60.0, 30.0)
    assert cfg.overrides == {"lstm_epochs": 3, "tdfnn_epochs": 4}
