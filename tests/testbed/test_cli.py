import subprocess
import sys

import pytest

from testbed.cli import main
from testbed.recording import Recording


def test_plant_demo_writes_plot_and_reports_range(tmp_path, capsys):
    assert main(["demo", "--plant", "--seconds", "5", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "knee:" in out and "deg covered" in out
    png = tmp_path / "plant_original.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_collect_writes_a_recording(tmp_path):
    path = tmp_path / "rec.npz"
    assert main(["collect", "--model", "rflb", "--seconds", "2", "--seed", "3", "--out", str(path)]) == 0
    rec = Recording.load(path)
    assert rec.model == "rflb" and rec.n_steps == 20 and rec.meta["seed"] == 3
    assert rec.sensor_counts == (20, 20) and rec.readings.shape == (20, 40)


def test_collect_needs_seconds_or_dataset(tmp_path, capsys):
    assert main(["collect", "--out", str(tmp_path / "x.npz")]) == 1
    assert "give --seconds" in capsys.readouterr().err


def test_bad_flags_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "testbed.cli", "demo", "--model", "octopus"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "invalid choice: 'octopus'" in proc.stderr


def test_value_errors_are_one_line_without_traceback(tmp_path, capsys):
    assert main(["track", "--fraction", "2", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == "softleg track: error: fraction must lie in [0, 1], got 2.0"
    with pytest.raises(ValueError):
        main(["--debug", "track", "--fraction", "2", "--out", str(tmp_path)])


def test_closed_loop_demo_prints_three_errors_and_writes_plot_and_gif(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for label in ("with fault detection", "without fault detection", "true angle (oracle)"):
        assert label in out
    assert (tmp_path / "tracking_original.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "tracking_original.gif").read_bytes()[:3] == b"GIF"
    assert "| with fault detection |" in (tmp_path / "demo.md").read_text()


def test_closed_loop_demo_runs_a_shipped_sb3_policy(tmp_path, capsys):
    assert main(["demo", "--controller", "ppo", "--no-gif", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "original: PPO tracks waypoints" in out and out.count("tracking RMSE") == 3
    assert (tmp_path / "tracking_original_ppo.png").read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "tracking_original_ppo.gif").exists()


def test_train_policy_runs_on_the_vector_env_validates_and_resumes(tmp_path, capsys):
    import json

    out = tmp_path / "run"
    args = ["train-policy", "--oracle", "--envs", "2", "--eval-freq", "256", "--eval-episodes", "1"]
    args += ["--checkpoint-freq", "256", "--out", str(out)]
    assert main([*args, "--timesteps", "256"]) == 0
    cap = capsys.readouterr()
    assert f"wrote {out / 'policy.zip'} and policy.vecnormalize.pkl" in cap.out
    assert "ppo original" in cap.err and "256/256" in cap.err  # the tqdm bar over env steps
    assert main([*args, "--timesteps", "256"]) == 1
    assert "already holds checkpoints; pass --resume" in capsys.readouterr().err
    assert main([*args, "--timesteps", "512", "--resume"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] == 512 and summary["n_envs"] == 2 and len(summary["segments"]) == 2
    assert "seeds 100 of" in (out / "report.md").read_text()  # the first validation seed, splits.VALIDATION_EPISODES
    assert (out / "learning_curve.png").read_bytes()[:4] == b"\x89PNG" and (out / "best" / "policy.zip").is_file()
