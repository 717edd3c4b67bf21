"""Files from elsewhere: every loader turns a truncated, empty, foreign or wrong-version file into one line.

The loaders: recordings (``Recording.load``), estimator artifacts (``load_artifact``), training
checkpoints (``train_lstm(checkpoint=..., resume=True)``) and SB3 policies (``load_policy``). Each gets
every generic crafted file (empty, text, random bytes, cuts of a valid file, a folder, the other
loaders' valid files, foreign npz/zip/torch files) and the crafted files particular to its format
(other format versions, broken headers). The error must be the loader's documented type, one line,
name the file and say what is wrong.
"""

from __future__ import annotations

import io
import json
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from estimators import ArtifactError, SensorLayout, load_artifact, train_lstm
from policies.sb3 import load_policy
from testbed import DATA_DIR
from testbed.collect import record
from testbed.recording import Recording, RecordingError
from testbed.sensors import add_sensors

ARTIFACT = DATA_DIR / "estimator_original.pt"
POLICY = DATA_DIR / "policy_ppo_original.zip"
REC = add_sensors(record("original", 2.0, seed=3), seed=0)


def _torch_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _zip_bytes(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _recording_bytes(header_change=None, header_raw: bytes | None = None, drop: str | None = None, **arrays) -> bytes:
    buf = io.BytesIO()
    path_arrays = {n: getattr(REC, n) for n in ("time", "u", "angles", "velocities", "lengths", "length_rates")}
    path_arrays["lengths_fine"] = REC.lengths_fine
    path_arrays.update(raw=REC.raw, readings=REC.readings, fault_mask=REC.fault_mask)
    path_arrays.update(arrays)
    if drop:
        path_arrays.pop(drop)
    header = {
        "format": "softleg-recording",
        "format_version": 1,
        "model": REC.model,
        "dt": REC.dt,
        "muscles": list(REC.muscles),
        "joints": list(REC.joints),
        "sensor_counts": list(REC.sensor_counts),
        "meta": {},
    }
    if header_change is not None:
        header = header_change(header)
    raw = header_raw if header_raw is not None else json.dumps(header).encode()
    np.savez(buf, header=np.frombuffer(raw, dtype=np.uint8), **path_arrays)
    return buf.getvalue()


def _valid_recording() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        return REC.save(Path(tmp) / "r.npz").read_bytes()


VALID = {"recording": _valid_recording(), "artifact": ARTIFACT.read_bytes(), "policy": POLICY.read_bytes()}

GENERIC = {
    "empty": b"",
    "text": b"hello, I am a text file\n",
    "random": np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes(),
    "json": json.dumps({"format": "softleg-recording"}).encode(),
    "foreign_npz": _npz_bytes(x=np.zeros(3)),
    "foreign_zip": _zip_bytes({"readme.txt": b"not a model"}),
    "foreign_torch_dict": _torch_bytes({"state_dict": {"w": torch.zeros(2)}}),
    "foreign_torch_list": _torch_bytes([1, 2, 3]),
}
for kind, data in VALID.items():
    GENERIC[f"{kind}_cut_10_bytes"] = data[:10]
    GENERIC[f"{kind}_cut_half"] = data[: len(data) // 2]
    GENERIC[f"{kind}_cut_last_byte"] = data[:-1]
    GENERIC[f"{kind}_valid"] = data

_art = torch.load(ARTIFACT, weights_only=True)
SPECIFIC = {
    "recording": {
        "version_99": _recording_bytes(lambda h: {**h, "format_version": 99}),
        "other_format": _recording_bytes(lambda h: {**h, "format": "someone-elses"}),
        "header_is_a_list": _recording_bytes(header_raw=b"[1, 2, 3]"),
        "header_is_a_number": _recording_bytes(header_raw=b"42"),
        "header_not_utf8": _recording_bytes(header_raw=b"\xff\xfe\x00{"),
        "header_not_json": _recording_bytes(header_raw=b"{format: recording"),
        "header_lacks_model": _recording_bytes(lambda h: {k: v for k, v in h.items() if k != "model"}),
        "header_dt_is_text": _recording_bytes(lambda h: {**h, "dt": "fast"}),
        "header_muscles_is_a_number": _recording_bytes(lambda h: {**h, "muscles": 4}),
        "header_meta_is_a_list": _recording_bytes(lambda h: {**h, "meta": [1]}),
        "header_counts_wrong": _recording_bytes(lambda h: {**h, "sensor_counts": [10, 10]}),
        "array_missing": _recording_bytes(drop="u"),
        "array_wrong_shape": _recording_bytes(u=np.zeros((5, 4))),
        "array_is_text": _recording_bytes(u=np.array(["a"] * 20)),
    },
    "artifact": {
        "version_99": _torch_bytes({**_art, "format_version": 99}),
        "version_missing": _torch_bytes({k: v for k, v in _art.items() if k != "format_version"}),
        "header_not_json": _torch_bytes({**_art, "header": "{not json"}),
        "header_is_a_number": _torch_bytes({**_art, "header": 7}),
        "header_is_a_list": _torch_bytes({**_art, "header": "[1, 2]"}),
        "weights_missing": _torch_bytes({k: v for k, v in _art.items() if k != "lstm"}),
        "weights_wrong_shape": _torch_bytes({**_art, "lstm": {k: v[:1] for k, v in _art["lstm"].items()}}),
        "normalizer_broken": _torch_bytes({**_art, "normalizer": {"y_scale": "x"}}),
    },
    "policy": {
        "data_missing": _zip_bytes({"policy.pth": b"", "_stable_baselines3_version": b"2.3.0"}),
        "data_not_json": _zip_bytes({"data": b"{nope", "policy.pth": b""}),
    },
    "checkpoint": {
        "version_99": _torch_bytes({"format": "softleg-estimators-checkpoint", "format_version": 99}),
        "other_trainer": _torch_bytes(
            {"format": "softleg-estimators-checkpoint", "format_version": 1, "kind": "tdfnn", "fingerprint": "{}"}
        ),
        "other_run": _torch_bytes(
            {"format": "softleg-estimators-checkpoint", "format_version": 1, "kind": "lstm", "fingerprint": "{}"}
        ),
    },
}
ERRORS = {"recording": RecordingError, "artifact": ArtifactError, "policy": ValueError, "checkpoint": ArtifactError}
# What each loader's message must say is wrong, by crafted file (regular expressions, matched on the message
# with the file's path removed, so a word in the file name never counts). Every case names its problem: a
# loader answering every refusal with one vague line ("cannot load") fails all of them.
NOUN = {
    "recording": "softleg recording",
    "artifact": "softleg estimator artifact",
    "policy": "ppo policy",
    "checkpoint": "softleg training checkpoint",
}
UNREADABLE = {
    "recording": r"not a (readable )?softleg recording \((no header\)|\w+Error|BadZipFile)",
    "artifact": r"not a readable softleg estimator artifact \(truncated, corrupt or foreign: \w+",
    "policy": r"not a loadable ppo policy \(truncated, corrupt or foreign: \w+",
    "checkpoint": r"not a readable softleg training checkpoint \(truncated, corrupt or foreign: \w+",
}
PROBLEMS = {
    ("artifact", "foreign_torch_dict"): r"not a softleg estimator artifact \(format None\)",
    ("artifact", "foreign_torch_list"): r"not a softleg estimator artifact \(holds a list, expected a dict\)",
    ("checkpoint", "foreign_torch_dict"): r"not a softleg training checkpoint of version 1",
    ("checkpoint", "artifact_valid"): r"not a softleg training checkpoint of version 1",
    ("checkpoint", "foreign_torch_list"): r"not a softleg training checkpoint \(holds a list, expected a dict\)",
    ("recording", "version_99"): r"recording format version 99 is not supported \(this softleg reads version 1\)",
    ("recording", "other_format"): r"not a softleg recording \(format 'someone-elses'\)",
    ("recording", "header_is_a_list"): r"corrupt recording header \(a list, not a mapping\)",
    ("recording", "header_is_a_number"): r"corrupt recording header \(a int, not a mapping\)",
    ("recording", "header_not_utf8"): r"corrupt recording header",
    ("recording", "header_not_json"): r"corrupt recording header",
    ("recording", "header_lacks_model"): r"recording header lacks field 'model'",
    ("recording", "header_dt_is_text"): r"of the wrong type \(could not convert string to float: 'fast'\)",
    ("recording", "header_muscles_is_a_number"): r"of the wrong type \('int' object is not iterable\)",
    ("recording", "header_meta_is_a_list"): r"recording header field 'meta' is not a mapping",
    ("recording", "header_counts_wrong"): r"field 'sensor_counts' has 2 entries for 4 muscles",
    ("recording", "array_missing"): r"recording lacks field\(s\) u",
    ("recording", "array_wrong_shape"): r"field 'u' has shape \(5, 4\), expected \(20, 4\)",
    ("recording", "array_is_text"): r"field 'u' has shape \(20,\), expected \(20, 4\)",
    ("artifact", "version_99"): r"estimator artifact format version 99 is not supported",
    ("artifact", "version_missing"): r"estimator artifact format version None is not supported",
    ("artifact", "header_not_json"): r"inconsistent estimator artifact \(JSONDecodeError",
    ("artifact", "header_is_a_number"): r"inconsistent estimator artifact \(TypeError",
    ("artifact", "header_is_a_list"): r"inconsistent estimator artifact \(TypeError",
    ("artifact", "weights_missing"): r"inconsistent estimator artifact \(KeyError: 'lstm'\)",
    (
        "artifact",
        "weights_wrong_shape",
    ): r"contents do not fit together \(RuntimeError: Error\(s\) in loading state_dict",
    ("artifact", "normalizer_broken"): r"inconsistent estimator artifact \(AttributeError",
    ("policy", "data_missing"): r"not a loadable ppo policy \(truncated, corrupt or foreign: EOFError\)",
    ("policy", "data_not_json"): r"not a loadable ppo policy \(truncated, corrupt or foreign: JSONDecodeError",
    ("checkpoint", "version_99"): r"not a softleg training checkpoint of version 1",
    ("checkpoint", "other_trainer"): r"checkpoint is for the tdfnn trainer, not the lstm trainer",
    ("checkpoint", "other_run"): r"checkpoint belongs to another run \(configuration, seed or data differ\)",
}


def expected_problem(kind: str, name: str) -> str:
    """The regular expression the message of crafted file ``name`` must match for loader ``kind``."""
    if name == "empty":
        return rf"^: file is empty, not a {NOUN[kind]}$"
    if name == "directory":
        return r"^: is a folder, not a (softleg )?(recording|estimator artifact|ppo policy|training checkpoint) file$"
    return PROBLEMS.get((kind, name), UNREADABLE[kind])


def message_faults(kind: str, name: str, path: Path, text: str) -> list[str]:
    """What is wrong with a loader's refusal message (empty: it is one line naming the file and the problem)."""
    faults = []
    if "\n" in text or len(text) >= 400:
        faults.append("not one short line")
    if str(path) not in text:
        faults.append("does not name the file")
    problem = text.replace(str(path), "")  # the file's name never counts as naming the problem
    if not re.search(expected_problem(kind, name), problem):
        faults.append(f"does not say the problem ({expected_problem(kind, name)!r})")
    return faults


def _synthetic():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 1, (200, 4))
    y = 30 + rng.uniform(0, 10, (200, 40))
    return u, y


def load(kind: str, path: Path):
    if kind == "recording":
        return Recording.load(path)
    if kind == "artifact":
        return load_artifact(path)
    if kind == "policy":
        return load_policy("ppo", "original", path)
    u, y = _synthetic()
    layout = SensorLayout(("RF", "LB", "VI", "SB"), (10,) * 4)
    return train_lstm(u, y, layout, "tiny", seed=0, checkpoint=path, resume=True, progress=False)


CASES = [
    (kind, name, data)
    for kind in ERRORS
    for name, data in {**GENERIC, **SPECIFIC.get(kind, {})}.items()
    if not (name == f"{kind}_valid")  # its own valid file loads
]
CASES += [(kind, "directory", None) for kind in ERRORS]


@pytest.mark.parametrize(("kind", "name", "data"), CASES, ids=[f"{k}-{n}" for k, n, _ in CASES])
def test_crafted_file_gives_one_line_error_naming_file_and_problem(tmp_path, kind, name, data):
    path = tmp_path / "crafted.bin"  # one neutral name: the message must say the problem itself
    if data is None:
        path.mkdir()
    else:
        path.write_bytes(data)
    with pytest.raises(ERRORS[kind]) as info:
        load(kind, path)
    text = str(info.value)
    assert not message_faults(kind, name, path, text), (message_faults(kind, name, path, text), text)


def test_a_vague_loader_fails_every_case():
    """The broken variants: a loader answering every refusal "cannot load", or always "file is empty"."""
    path = Path("/tmp/crafted.bin")
    vague = [(k, n) for k, n, _ in CASES if not message_faults(k, n, path, f"{path}: cannot load")]
    assert vague == []
    empty = [(k, n) for k, n, _ in CASES if not message_faults(k, n, path, f"{path}: file is empty, not a {NOUN[k]}")]
    assert {n for _, n in empty} == {"empty"}
