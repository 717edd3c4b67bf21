import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from testbed.models import MODELS, ModelFileError, load_model, load_model_file, model_dir

EXTENSORS, FLEXORS = ("RF", "VI"), ("LB", "SB")


@pytest.mark.parametrize("name", MODELS)
def test_lengths_near_l_ref_at_reference_posture(name):
    spec = load_model(name)
    ratio = spec.muscle_lengths(spec.reference_posture) / spec.muscles.l_ref
    assert np.all(np.abs(ratio - 1.0) < 0.10), dict(zip(spec.muscle_names, ratio.round(3), strict=True))


@pytest.mark.parametrize("name", MODELS)
def test_knee_moment_arm_signs_and_size_over_range(name):
    spec = load_model(name)
    knee = spec.joint_names.index("knee")
    grid = np.zeros((141, len(spec.joints)))
    grid[:, knee] = np.radians(np.arange(141))
    grid[:, :] += spec.reference_posture * (np.arange(len(spec.joints)) != knee)
    arms = spec.moment_arms(grid)[:, :, knee]
    for m, muscle in enumerate(spec.muscle_names):
        if muscle in EXTENSORS:
            assert np.all(arms[:, m] < -0.01), muscle  # extends: drives the knee angle down
        elif muscle in FLEXORS:
            assert np.all(arms[:, m] > 0.01), muscle
        else:
            assert np.all(arms[:, m] == 0.0), muscle  # does not cross the knee
        assert np.all(np.abs(arms[:, m]) < 0.10), muscle


def test_six_muscle_hip_moment_arms():
    spec = load_model("six_muscle")
    grid = np.stack([np.radians(np.linspace(-70, 70, 141)), np.full(141, 1.2)], axis=-1)
    arms = dict(zip(spec.muscle_names, spec.moment_arms(grid)[:, :, 0].T, strict=True))
    for flexor in ("RF", "IL"):
        assert np.all(arms[flexor] > 0.01), flexor
    for extensor in ("LB", "GM"):
        assert np.all(arms[extensor] < -0.01), extensor
    for knee_only in ("VI", "SB"):
        assert np.all(arms[knee_only] == 0.0)


def test_moment_arm_is_minus_length_derivative():
    spec = load_model("original")
    q = np.radians(np.linspace(5, 135, 27))[:, None]
    h = 1e-5
    numeric = -(spec.muscle_lengths(q + h) - spec.muscle_lengths(q - h)) / (2 * h)
    np.testing.assert_allclose(spec.moment_arms(q)[:, :, 0], numeric, atol=2e-4)


def test_patella_wrap_gives_constant_extensor_arm():
    spec = load_model("original")
    q = np.radians(np.linspace(0, 140, 50))[:, None]
    rf = spec.moment_arms(q)[:, spec.muscle_names.index("RF"), 0]
    np.testing.assert_allclose(rf, -0.045, atol=1e-3)  # the wrap radius in original.toml


def test_unknown_model_lists_valid_names():
    with pytest.raises(ValueError, match="original, rflb, six_muscle"):
        load_model("octopus")


def _broken(tmp_path, old, new):
    src = model_dir() / "original.toml"
    text = src.read_text()
    assert old in text
    (tmp_path / "original.urdf").write_text((model_dir() / "original.urdf").read_text())
    path = tmp_path / "original.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("f_max = 1335.0", "", r"muscle\[0\] \(RF\)\.f_max"),
        ("f_max = 1335.0", 'f_max = "big"', r"muscle\[0\] \(RF\)\.f_max' must be float"),
        ("l_ref = 0.46", "l_ref = -0.46", r"l_ref' must be positive"),
        ('body = "femur", at = [0.035', 'body = "femr", at = [0.035', r"unknown body 'femr'"),
        ('side = "anterior"', 'side = "left"', r"path\[1\]\.side' must be one of"),
        ("tau_act = 0.3", "", r"missing field 'activation\.tau_act'"),
        ("[hill]", "[hill\n", r"not valid TOML"),
    ],
)
def test_malformed_file_names_file_and_field(tmp_path, old, new, message):
    path = _broken(tmp_path, old, new)
    with pytest.raises(ModelFileError, match=message) as info:
        load_model_file(path)
    assert str(path) in str(info.value)


def test_non_editable_install_finds_model_files(tmp_path):
    """The URDF and data files ship as package data: an installed copy works from any folder."""
    target = tmp_path / "site"
    root = Path(__file__).resolve().parents[2]
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(target),
            str(root),
        ],
        check=True,
        capture_output=True,
    )
    code = "import testbed.models as m; s = m.load_model('six_muscle'); print(m.model_dir(), s.urdf.is_file())"
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, check=True, capture_output=True, text=True
    ).stdout
    where, found = out.split()
    assert found == "True"
    assert Path(where).resolve().is_relative_to(target.resolve())


def test_limits_are_the_papers():
    assert np.allclose(np.degrees(load_model("original").limits), [[0, 140]])
    assert np.allclose(np.degrees(load_model("six_muscle").limits), [[-70, 70], [0, 140]])
    assert math.isclose(load_model("rflb").sensors_per_muscle, 20)
    assert [load_model(m).augmentation_sets for m in MODELS] == [1, 4, 1]
