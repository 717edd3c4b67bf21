"""The command line against the config dataclasses: every field has its flag, so the two cannot drift."""

from __future__ import annotations

import dataclasses

import pytest

from policies.sb3 import PolicyTrainConfig
from testbed.artifacts import shipped_path
from testbed.cli import build_parser, main
from testbed.datasets import DatasetConfig
from testbed.experiments.ablations import AblationConfig
from testbed.experiments.reproduce import ReproduceConfig
from testbed.experiments.tracking import TrackConfig
from testbed.experiments.training import TrainConfig


def _flags(command: str) -> dict[str, object]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    parser = sub.choices[command].complete()
    return {opt: a for a in parser._actions for opt in a.option_strings}


# Fields whose flag is named otherwise (ablate's --set; train-policy's --envs, and --estimator-path or --oracle).
RENAMED = {"trial_set": "--set", "n_envs": "--envs", "estimator": "--estimator-path"}


def _flag(name: str) -> str:
    return RENAMED.get(name, "--" + name.replace("_", "-"))


# (subcommand, config, fields deliberately without a flag of their own, and why)
DERIVED = [
    ("track", TrackConfig, ()),
    ("train", TrainConfig, ("overrides",)),  # --lstm-epochs and --tdfnn-epochs
    ("collect", DatasetConfig, ()),
]
# Declared by hand: the fields the command line leaves at the config's default.
HAND = [
    ("reproduce", ReproduceConfig, ("trial_seconds", "fault_seed", "fraction", "paper_trials")),
    ("ablate", AblationConfig, ("trial_seconds", "fault_seed", "holds_per_trial", "hold_seconds",
                                "vote_faults", "scaling_seconds", "train_config", "fast_seconds", "extra_masks")),
    ("train-policy", PolicyTrainConfig, ("faults", "episode_seconds", "normalize", "hyperparams")),
]  # fmt: skip


@pytest.mark.parametrize(("command", "config", "without"), DERIVED + HAND, ids=[c for c, _, _ in DERIVED + HAND])
def test_every_config_field_has_its_flag(command, config, without):
    flags = _flags(command)
    names = [f.name for f in dataclasses.fields(config)]
    assert set(without) <= set(names)
    missing = [n for n in names if n not in without and _flag(n) not in flags]
    assert missing == []
    assert [n for n in without if _flag(n) in flags] == []  # a field given a flag leaves the list


@pytest.mark.parametrize(("command", "config", "without"), DERIVED, ids=[c for c, _, _ in DERIVED])
def test_derived_flags_take_the_config_defaults_and_docstrings(command, config, without):
    flags = _flags(command)
    for f in dataclasses.fields(config):
        if f.name in without or f.name in ("model", "leg_seed", "seed") and command == "collect":
            continue
        action = flags[_flag(f.name)]
        assert action.default in (f.default, None), f.name
        assert action.help and "``" not in action.help, f.name
    if command == "track":
        assert flags["--seconds"].help == "Episode length. (default: 30.0)"


def test_train_builds_its_config_from_every_flag(tmp_path, monkeypatch):
    from testbed.experiments import training

    seen = {}
    monkeypatch.setattr(training, "train_estimator", lambda cfg, out, **kw: (seen.update(cfg=cfg), ("x", {}))[1])
    argv = ["train", "--out", str(tmp_path), "--extra-mask-rate", "0.4", "--closed-loop-seconds", "20"]
    assert main([*argv, "--threads", "1", "--tdfnn-epochs", "3"]) == 0
    assert seen["cfg"] == TrainConfig(extra_mask_rate=0.4, closed_loop_seconds=20.0, threads=1,
                                      overrides={"tdfnn_epochs": 3})  # fmt: skip


def test_collect_refuses_the_flags_of_the_other_mode(tmp_path, capsys):
    assert main(["collect", "--seconds", "1", "--eval-trials", "2", "--out", str(tmp_path / "r.npz")]) == 2
    assert capsys.readouterr().err == "softleg collect: error: --eval-trials only apply with --dataset paper\n"
    assert main(["collect", "--dataset", "paper", "--seconds", "3", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.endswith("error: --dataset paper sets its lengths with the --*-seconds flags; it takes no --seconds\n")
    assert err.count("\n") == 1


def test_the_parser_imports_no_config_module_until_a_subcommand_is_parsed():
    import subprocess
    import sys

    code = "import sys; from testbed.cli import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--seconds", "5"], "--seconds only applies with --plant (the closed-loop demo is 30 s)"),
        (["demo", "--plant", "--no-gif"], "--no-gif applies to the closed-loop demo; --plant writes no GIF"),
        (
            ["demo", "--plant", "--controller", "ppo"],
            "--controller applies to the closed-loop demo; --plant babbles the leg",
        ),
        (
            ["demo", "--model", "rflb", "--controller", "sac"],
            f"--controller sac --model rflb: no sac policy at {shipped_path('rflb', 'policy', 'sac')}; "
            "train one with `softleg train-policy --algo sac --model rflb`",
        ),
    ],
)
def test_demo_refuses_the_flags_of_the_other_mode(argv, message, tmp_path, capsys, monkeypatch):
    from testbed.experiments import tracking

    monkeypatch.setattr(tracking, "demo", lambda *a, **kw: pytest.fail("the demo ran"))
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"softleg demo: error: {message}\n"
