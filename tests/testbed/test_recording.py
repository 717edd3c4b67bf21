import numpy as np
import pytest

from testbed.collect import record
from testbed.recording import Recording, RecordingError


@pytest.fixture(scope="module")
def rec():
    return record("original", 3.0, seed=7)


def test_shapes_and_time_base(rec):
    assert rec.n_steps == 30 and rec.u.shape == (30, 4) and rec.angles.shape == (30, 1)
    assert rec.lengths_fine.shape == (30, 10, 4)
    np.testing.assert_allclose(rec.time, 0.1 * np.arange(1, 31))
    np.testing.assert_array_equal(rec.lengths_fine[:, -1], rec.lengths)
    assert rec.meta["seed"] == 7 and len(rec.meta["l_min"]) == 4


def test_save_load_round_trip(rec, tmp_path):
    path = rec.save(tmp_path / "r.npz")
    back = Recording.load(path)
    for name in ("time", "u", "angles", "velocities", "lengths", "length_rates", "lengths_fine"):
        assert np.array_equal(getattr(back, name), getattr(rec, name)), name
    assert back.meta == rec.meta and back.muscles == rec.muscles and back.raw is None
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]  # no temporary file left behind


def test_sensor_columns_slot_in(rec, tmp_path):
    raw = np.full((30, 40), 30.0)
    with_sensors = rec.replace(raw=raw, readings=raw, sensor_counts=(10, 10, 10, 10))
    back = Recording.load(with_sensors.save(tmp_path / "s.npz"))
    assert np.array_equal(back.raw, raw) and back.n_sensors == 40
    with pytest.raises(RecordingError, match=r"'raw' has shape \(30, 39\), expected \(30, 40\)"):
        rec.replace(raw=raw[:, :39], sensor_counts=(10, 10, 10, 10))
    with pytest.raises(RecordingError, match="without 'sensor_counts'"):
        rec.replace(raw=raw)


def test_failed_save_keeps_the_old_file(rec, tmp_path, monkeypatch):
    path = rec.save(tmp_path / "r.npz")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        rec.replace(u=rec.u * 0.5).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["r.npz"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "file is empty"),
        (b"hello, world", "not a readable softleg recording"),
        (None, "no header"),
    ],
)
def test_bad_files_give_one_line_errors(tmp_path, content, message):
    path = tmp_path / "bad.npz"
    if content is None:
        np.savez(path, x=np.zeros(3))
    else:
        path.write_bytes(content)
    with pytest.raises(RecordingError, match=message) as info:
        Recording.load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_truncated_file(rec, tmp_path):
    path = rec.save(tmp_path / "r.npz")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(RecordingError, match="not a readable softleg recording"):
        Recording.load(path)


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="no such recording file"):
        Recording.load(tmp_path / "nope.npz")
