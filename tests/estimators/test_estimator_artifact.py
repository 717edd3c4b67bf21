import io

import numpy as np
import pytest
import torch

from estimators import ArtifactError, SensorLayout, load_artifact, save_artifact


@pytest.fixture(scope="module")
def saved(trained, tmp_path_factory):
    path = tmp_path_factory.mktemp("artifact") / "est.pt"
    save_artifact(path, trained.estimator, {"data_seeds": [1, 2], "model": "synthetic"})
    return path


def test_save_load_gives_identical_outputs(trained, saved):
    loaded = load_artifact(saved, expected_layout=trained.estimator.layout)
    test = trained.test
    y = test.y.copy()
    y[:, 3] *= 1.5
    a, b = trained.estimator.estimate(test.u, y), loaded.estimate(test.u, y)
    for f in ("angles", "mu", "sigma", "anomaly", "zeroed"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert loaded.joint_names == ("knee",) and loaded.config == trained.estimator.config
    assert loaded.metadata == {"data_seeds": [1, 2], "model": "synthetic"}
    assert loaded.versions["torch"] == torch.__version__ and loaded.versions["softleg_estimators_format"] == "1"
    loaded.reset()
    np.testing.assert_allclose(loaded.step(test.u[0], y[0]).angles, b.angles[0], atol=1e-5)


def test_saving_is_atomic_and_leaves_no_temporary_files(trained, tmp_path):
    path = tmp_path / "deep" / "est.pt"
    save_artifact(path, trained.estimator)
    save_artifact(path, trained.estimator)  # overwrite in place
    assert sorted(p.name for p in path.parent.iterdir()) == ["est.pt"]


def test_metadata_must_be_json(trained, tmp_path):
    with pytest.raises(ValueError, match="JSON"):
        save_artifact(tmp_path / "x.pt", trained.estimator, {"seed": object()})
    assert not (tmp_path / "x.pt").exists()


def _assert_one_line(exc_info, path, *words):
    text = str(exc_info.value)
    assert "\n" not in text and str(path) in text
    for w in words:
        assert w in text


def test_corrupt_truncated_empty_missing_and_foreign_files(saved, tmp_path):
    data = saved.read_bytes()
    cases = {
        "truncated.pt": data[: len(data) // 2],
        "corrupt.pt": bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)),
        "empty.pt": b"",
        "text.pt": b"hello, I am not an estimator\n",
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ArtifactError) as exc:
            load_artifact(tmp_path / name)
        _assert_one_line(exc, tmp_path / name)
    with pytest.raises(ArtifactError, match="empty"):
        load_artifact(tmp_path / "empty.pt")
    with pytest.raises(ArtifactError, match="no such"):
        load_artifact(tmp_path / "missing.pt")
    buf = io.BytesIO()
    torch.save({"state_dict": {"w": torch.zeros(2)}}, buf)
    (tmp_path / "foreign.pt").write_bytes(buf.getvalue())
    with pytest.raises(ArtifactError) as exc:
        load_artifact(tmp_path / "foreign.pt")
    _assert_one_line(exc, tmp_path / "foreign.pt", "not a softleg estimator artifact")


def test_other_format_version_and_broken_contents_are_refused(saved, tmp_path):
    payload = torch.load(saved, weights_only=True)
    payload["format_version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(ArtifactError) as exc:
        load_artifact(tmp_path / "future.pt")
    _assert_one_line(exc, tmp_path / "future.pt", "format version 99", "version 1")
    payload = torch.load(saved, weights_only=True)
    payload["tdfnn"] = {k: v for k, v in payload["tdfnn"].items() if "mlp.0" not in k}
    torch.save(payload, tmp_path / "broken.pt")
    with pytest.raises(ArtifactError) as exc:
        load_artifact(tmp_path / "broken.pt")
    _assert_one_line(exc, tmp_path / "broken.pt", "do not fit")


def test_mismatched_layout_names_both_layouts(saved):
    other = SensorLayout(("RF", "LB"), (20, 20))
    with pytest.raises(ArtifactError) as exc:
        load_artifact(saved, expected_layout=other)
    _assert_one_line(exc, saved, "RF:10, LB:10, VI:10, SB:10", "RF:20, LB:20")
    load_artifact(saved, expected_layout={"RF": 10, "LB": 10, "VI": 10, "SB": 10})  # same layout, other type
