"""Kill data collection, training and a tracking grid part-way; a rerun resumes and nothing is truncated.

Each job runs in its own process group (as a terminal runs a command) and gets SIGINT (Ctrl-C: the
whole group) or SIGKILL (a crash: the whole group, nothing can clean up) once it has saved some of
its work. Then:

- every file where a complete one is expected reads back completely (temporary files may be left by
  SIGKILL, under a hidden ``.*.tmp`` name no loader looks at);
- a rerun does only the work that was not saved (counted) and ends with exactly what an uninterrupted
  run gives (bit for bit).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import estimators.training as est_training
import testbed.datasets as datasets
import testbed.experiments.tracking as tracking
from estimators import load_artifact
from estimators.artifact import read_torch_file
from testbed.cli import main
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.training import TrainConfig, train_estimator
from testbed.recording import Recording

SOFTLEG = [sys.executable, "-m", "testbed.cli"]
ROOT = Path(__file__).resolve().parents[3]


def interrupt(cmd: list[str], ready, sig: int, timeout: float = 300.0) -> tuple[int, str]:
    """Start ``cmd`` in a new process group, send ``sig`` to the group once ``ready()``; (code, stderr)."""
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        # A shell's background job (`pytest &`, nohup) ignores SIGINT, and an ignored SIGINT is inherited
        # through exec: Python then never raises KeyboardInterrupt. Ctrl-C at a terminal is the case tested.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            assert proc.poll() is None, f"{cmd[3:5]} finished before it could be interrupted"
            assert time.monotonic() < deadline, "the job never got ready"
            time.sleep(0.01)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err


def check_exit(code: int, err: str, sig: int) -> None:
    if sig == signal.SIGINT:
        assert code == 130, err
        assert err.strip().splitlines()[-1] == "softleg: interrupted" and "Traceback" not in err, err
    else:
        assert code == -signal.SIGKILL


def complete_files(folder: Path) -> tuple[list[Path], list[Path]]:
    """(visible files, hidden temporaries) under ``folder``; every visible file must load whole."""
    visible, hidden = [], []
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        if path.name.startswith("."):
            assert path.name.endswith(".tmp"), path  # only the atomic writer's temporaries are hidden
            hidden.append(path)
            continue
        visible.append(path)
        if path.suffix == ".npz" and "cells" in path.parts:
            with np.load(path, allow_pickle=False) as npz:
                assert {"config", "time", "zeroed"} <= set(npz.files), path
                _ = [npz[k] for k in npz.files]
        elif path.suffix == ".npz":
            Recording.load(path)
        elif path.suffix in (".ckpt", ".pt"):
            assert read_torch_file(path, "file")["format_version"] == 1, path
        elif path.suffix == ".json":
            json.loads(path.read_text())
    return visible, hidden


def counting(monkeypatch, module, name: str) -> list:
    calls: list = []
    real = getattr(module, name)

    def wrapper(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)
    return calls


# -------------------------------------------------------------------------------- data collection
SIZES = {"proprioception_seconds": 50.0, "lstm_seconds": 100.0, "run_seconds": 10.0, "eval_trials": 1}
COLLECT_CONFIG = DatasetConfig("original", eval_seconds=10.0, **SIZES)
COLLECT_FLAGS = [f"--{k.replace('_', '-')}={v:g}" for k, v in SIZES.items()] + ["--eval-seconds=10"]


@pytest.mark.parametrize(("sig", "workers"), [(signal.SIGINT, 2), (signal.SIGKILL, 1)], ids=["sigint", "sigkill"])
def test_killed_collection_resumes_from_the_runs_it_saved(tmp_path, monkeypatch, sig, workers):
    total = len(COLLECT_CONFIG.runs())
    assert total == 16
    cmd = [*SOFTLEG, "collect", "--dataset", "paper", *COLLECT_FLAGS, f"--workers={workers}", "--out", str(tmp_path)]
    code, err = interrupt(cmd, lambda: len(list(tmp_path.glob("*.npz"))) >= 2, sig)
    check_exit(code, err, sig)
    saved, _ = complete_files(tmp_path)
    assert 2 <= len(saved) < total
    # what the killed process saved is exactly what it should have computed
    first = Recording.load(saved[0])
    run = next(r for r in COLLECT_CONFIG.runs() if r.filename(COLLECT_CONFIG) == saved[0].name)
    assert np.array_equal(first.readings, datasets.simulate_run(COLLECT_CONFIG, run).readings)

    calls = counting(monkeypatch, datasets, "simulate_run")
    ds = build_datasets(COLLECT_CONFIG, tmp_path, workers=1, progress=False)
    assert len(calls) == total - len(saved)  # only the missing runs
    assert len(ds.proprioception) == 5 and len(ds.lstm) == 10 and len(ds.evaluation) == 1
    assert len(complete_files(tmp_path)[0]) == total


# ------------------------------------------------------------------------------------------ training
TRAIN = TrainConfig(
    "original",
    "tiny",
    lstm_seconds=60.0,
    proprioception_seconds=60.0,
    threads=1,
    overrides={"lstm_epochs": 40, "tdfnn_epochs": 40},
)
TRAIN_FLAGS = ["--config=tiny", "--lstm-seconds=60", "--proprioception-seconds=60", "--threads=1"]
TRAIN_FLAGS += ["--lstm-epochs=40", "--tdfnn-epochs=40"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run = tmp_path_factory.mktemp("train")
    torch.set_num_threads(1)
    path, _ = train_estimator(TRAIN, run / "run", data_dir=run / "data", progress=False)
    return run / "data", path


def _epoch(path: Path) -> int:
    return int(read_torch_file(path, "checkpoint")["epoch"]) if path.is_file() else 0


@pytest.mark.parametrize(
    ("sig", "kill_in"), [(signal.SIGINT, "lstm"), (signal.SIGKILL, "tdfnn")], ids=["sigint", "sigkill"]
)
def test_killed_training_resumes_from_its_last_checkpoint(tmp_path, monkeypatch, uninterrupted, sig, kill_in):
    data, reference = uninterrupted
    run, ck = tmp_path / "run", tmp_path / "run" / "checkpoints"
    cmd = [*SOFTLEG, "train", *TRAIN_FLAGS, "--data", str(data), "--out", str(run)]
    code, err = interrupt(cmd, lambda: (ck / f"{kill_in}.ckpt").is_file(), sig)
    check_exit(code, err, sig)
    complete_files(run)
    assert not (run / "estimator.pt").exists()
    done = {net: _epoch(ck / f"{net}.ckpt") for net in ("lstm", "tdfnn")}
    assert done[kill_in] >= 1
    if kill_in == "lstm":
        assert done["lstm"] < 40 and done["tdfnn"] == 0
    else:
        assert done["lstm"] == 40 and done["tdfnn"] < 40

    assert main(["train", *TRAIN_FLAGS, "--data", str(data), "--out", str(run)]) == 1  # refuses without --resume
    epochs_run = counting(monkeypatch, est_training, "_lr")  # called once per epoch trained
    assert main(["train", *TRAIN_FLAGS, "--data", str(data), "--out", str(run), "--resume"]) == 0
    assert len(epochs_run) == (40 - done["lstm"]) + (40 - done["tdfnn"])
    a, b = load_artifact(run / "estimator.pt"), load_artifact(reference)
    for net in ("lstm", "tdfnn"):
        sa, sb = getattr(a, net).state_dict(), getattr(b, net).state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa), net


# ----------------------------------------------------------------------------------- tracking grid
GRID = {
    "controllers": ("pid",),
    "estimators": ("fd", "oracle"),
    "faults": ("none", "offset"),
    "seeds": (0, 1, 2),
    "seconds": 4.0,
    "onset": 1.0,
    "progress": False,
}
GRID_SCRIPT = (
    "import sys, torch; torch.set_num_threads(1)\n"
    "from testbed.experiments.tracking import run_grid\n"
    f"run_grid('original', sys.argv[1], **{GRID!r})\n"
)


@pytest.fixture(scope="module")
def one_thread():
    """Torch on one thread, as GRID_SCRIPT: its sums differ in the last digits with the thread count."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def grid_reference(tmp_path_factory, one_thread):
    out = tmp_path_factory.mktemp("grid")
    tracking.run_grid("original", out, **GRID)
    return json.loads((out / "results.json").read_text())


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["sigint", "sigkill"])
def test_killed_grid_resumes_from_the_episodes_it_saved(tmp_path, monkeypatch, grid_reference, sig):
    cells = tmp_path / "cells"
    code, _ = interrupt(
        [sys.executable, "-c", GRID_SCRIPT, str(tmp_path)], lambda: len(list(cells.glob("*.npz"))) >= 3, sig
    )
    assert code != 0
    saved = [p for p in complete_files(tmp_path)[0] if p.suffix == ".npz"]
    assert 3 <= len(saved) < 12 and not (tmp_path / "results.json").exists()
    episodes = counting(monkeypatch, tracking, "run_episode")
    tracking.run_grid("original", tmp_path, **GRID)
    assert len(episodes) == 12 - len(saved)
    assert json.loads((tmp_path / "results.json").read_text()) == grid_reference


def test_grid_refuses_cells_of_another_grid(tmp_path, grid_reference):
    tracking.run_grid("original", tmp_path, **{**GRID, "seeds": (0,), "faults": ("none",)})
    with pytest.raises(ValueError, match="holds episodes of another grid"):
        tracking.run_grid("original", tmp_path, **{**GRID, "seeds": (0,), "faults": ("none",), "seconds": 5.0})


def test_adding_a_controller_to_a_grid_runs_only_its_episodes(tmp_path, monkeypatch, one_thread):
    small = {**GRID, "seeds": (0,), "faults": ("none",)}
    tracking.run_grid("original", tmp_path, **small)
    first = json.loads((tmp_path / "results.json").read_text())
    episodes = counting(monkeypatch, tracking, "run_episode")
    tracking.run_grid("original", tmp_path, **{**small, "controllers": ("pid", "ppo")})
    assert [cfg.controller for cfg, *_ in episodes] == ["ppo", "ppo"]  # fd and oracle; pid's two are reused
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [r for r in rows if r["controller"] == "pid"] == first
    assert set(json.loads((tmp_path / "cells" / "grid.json").read_text())["policies_sha1"]) == {"ppo"}
    episodes.clear()
    tracking.run_grid("original", tmp_path, **small)  # the controller left out keeps its cells
    assert episodes == [] and json.loads((tmp_path / "results.json").read_text()) == first


def test_grid_refuses_cells_of_a_changed_policy_and_names_it(tmp_path):
    small = {**GRID, "seeds": (0,), "faults": ("none",), "estimators": ("fd",), "controllers": ("ppo",)}
    tracking.run_grid("original", tmp_path, **small)
    stamp_path = tmp_path / "cells" / "grid.json"
    stamp = json.loads(stamp_path.read_text())
    stamp["policies_sha1"]["ppo"] = "0" * 40  # the cells were run with another ppo policy file
    stamp_path.write_text(json.dumps(stamp))
    with pytest.raises(ValueError, match="differs in the ppo policy"):
        tracking.run_grid("original", tmp_path, **small)
    stamp_path.write_text("{not json")
    with pytest.raises(ValueError, match="is unreadable"):
        tracking.run_grid("original", tmp_path, **small)


def test_grid_refuses_cells_run_with_other_pid_gains(tmp_path, monkeypatch):
    import policies.pid

    tracking.run_grid("original", tmp_path, **{**GRID, "seeds": (0,), "faults": ("none",)})
    edited = tmp_path / "pid_gains.toml"  # a retuned gains file (here: the same gains, another file)
    edited.write_text(policies.pid.GAINS_FILE.read_text() + "\n# retuned\n")
    monkeypatch.setattr(policies.pid, "GAINS_FILE", edited)
    with pytest.raises(ValueError, match="holds episodes of another grid"):
        tracking.run_grid("original", tmp_path, **{**GRID, "seeds": (0,), "faults": ("none",)})


def test_grid_runs_on_one_torch_thread_and_restores_the_callers(tmp_path, monkeypatch):
    seen = []
    real = tracking.run_episode

    def spy(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(tracking, "run_episode", spy)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        tracking.run_grid("original", tmp_path, **{**GRID, "seeds": (0,), "faults": ("none",)})
        assert seen == [1, 1] and torch.get_num_threads() == 2  # fd and oracle, then the caller's 2 again
    finally:
        torch.set_num_threads(before)
