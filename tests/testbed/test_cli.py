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
