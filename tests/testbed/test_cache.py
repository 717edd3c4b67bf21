"""The one cache/resume helper: keyed entries, atomic writes, resume after a partial run, corrupt
entries recomputed with a warning that names the file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from testbed.cache import MISSING, ArrayStore, CacheWarning, JsonStore, RecordingStore, cached, load, save

JSON = JsonStore()


def _counting(values):
    calls = []

    def compute(i):
        calls.append(i)
        if values.get(i) == "boom":
            raise KeyboardInterrupt  # the job is stopped while computing piece i
        return {"piece": i, "square": i * i}

    return compute, calls


def test_an_entry_is_reused_for_its_key_and_recomputed_for_another(tmp_path):
    path = tmp_path / "a.json"
    calls = []
    compute = lambda: calls.append(1) or {"x": (1, 2)}  # noqa: E731
    assert cached(path, {"n": 1}, compute, JSON) == {"x": [1, 2]}  # as JSON reads it back
    assert cached(path, {"n": 1}, compute, JSON) == {"x": [1, 2]} and len(calls) == 1
    assert json.loads(path.read_text()) == {"key": {"n": 1}, "value": {"x": [1, 2]}}
    assert load(path, {"n": 2}, JSON) is MISSING
    cached(path, {"n": 2}, compute, JSON)
    assert len(calls) == 2 and json.loads(path.read_text())["key"] == {"n": 2}
    assert load(tmp_path / "none.json", {"n": 1}, JSON) is MISSING and load(None, 1, JSON) is MISSING


def test_a_job_stopped_midway_resumes_from_the_pieces_it_finished(tmp_path):
    compute, calls = _counting({3: "boom"})
    with pytest.raises(KeyboardInterrupt):
        for i in range(6):
            cached(tmp_path / f"piece{i}.json", {"i": i}, lambda i=i: compute(i), JSON)
    assert calls == [0, 1, 2, 3]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["piece0.json", "piece1.json", "piece2.json"]  # no temp
    compute, calls = _counting({})
    results = [cached(tmp_path / f"piece{i}.json", {"i": i}, lambda i=i: compute(i), JSON) for i in range(6)]
    assert calls == [3, 4, 5]
    assert results == [{"piece": i, "square": i * i} for i in range(6)]


@pytest.mark.parametrize("content", [b"", b'{"key": {"i": 0}, "val', b"\xff\xfe", b"[1, 2]", b'{"key": 1}'])
def test_a_corrupt_json_entry_is_recomputed_with_a_warning_naming_it(tmp_path, content):
    path = tmp_path / "piece0.json"
    path.write_bytes(content)
    with pytest.warns(CacheWarning, match=r"piece0\.json: unreadable cache entry, computing it again \(not a JSON"):
        assert cached(path, {"i": 0}, lambda: {"square": 0}, JSON) == {"square": 0}
    assert json.loads(path.read_text()) == {"key": {"i": 0}, "value": {"square": 0}}  # replaced whole


def test_unkeyed_json_holds_the_value_alone(tmp_path):
    store = JsonStore(keyed=False, indent=None)
    assert save(tmp_path / "k.json", None, {"a": 1.5}, store) == {"a": 1.5}
    assert (tmp_path / "k.json").read_text() == '{"a": 1.5}'
    assert load(tmp_path / "k.json", None, store) == {"a": 1.5}


def test_numpy_values_go_through_the_default_hook(tmp_path):
    store = JsonStore(default=lambda o: o.item())
    assert cached(tmp_path / "n.json", {"k": 1}, lambda: {"v": np.float64(0.25)}, store) == {"v": 0.25}


def test_array_entries_are_keyed_by_a_string_and_corrupt_ones_recomputed(tmp_path):
    store = ArrayStore(names=("a", "b"))
    path = tmp_path / "cell.npz"
    value = {"a": np.arange(3.0), "b": np.eye(2, dtype=bool)}
    save(path, "Config(seed=1)", value, store)
    got = load(path, "Config(seed=1)", store)
    assert got.keys() == {"a", "b"} and np.array_equal(got["a"], value["a"]) and got["b"].dtype == bool
    assert load(path, "Config(seed=2)", store) is MISSING
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.warns(CacheWarning, match=r"cell\.npz: unreadable cache entry, computing it again \(not an \.npz"):
        assert load(path, "Config(seed=1)", store) is MISSING
    np.savez(path, config=np.array("Config(seed=1)"), a=np.arange(3.0))  # an array missing
    with pytest.warns(CacheWarning, match="not an .npz cache entry"):
        assert load(path, "Config(seed=1)", store) is MISSING


def test_recordings_are_keyed_by_their_metadata(tmp_path):
    from testbed.collect import record

    rec = record("original", 0.5, 7)
    n = rec.n_steps
    store = RecordingStore(key_of=lambda r: (r.meta.get("seed"), r.n_steps))
    path = tmp_path / "run.npz"
    assert cached(path, (7, n), lambda: rec, store) is rec
    again = cached(path, (7, n), lambda: pytest.fail("recomputed"), store)
    assert np.array_equal(again.lengths, rec.lengths) and again.meta["seed"] == 7
    assert load(path, (8, n), store) is MISSING
    path.write_bytes(b"garbage")
    with pytest.warns(CacheWarning, match=r"run\.npz: unreadable cache entry"):
        assert load(path, (7, n), store) is MISSING
