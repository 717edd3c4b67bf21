"""Determinism across the pipeline: collect -> train (tiny) -> evaluate, twice, on CPU.

Each run starts from empty folders (nothing cached is shared), in the same process, so anything drawn
from a global random state instead of the seeds would show up as a difference.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from testbed.experiments.reproduce import ReproduceConfig, reproduce
from testbed.experiments.training import TrainConfig, load_estimator, train_estimator
from testbed.recording import Recording


def pipeline(root: Path, data_seed: int, seed: int) -> dict:
    torch.set_num_threads(1)
    cfg = TrainConfig(
        "original",
        "tiny",
        data_seed=data_seed,
        seed=seed,
        lstm_seconds=60.0,
        proprioception_seconds=60.0,
        threads=1,
        overrides={"lstm_epochs": 3, "tdfnn_epochs": 3},
    )
    artifact, _ = train_estimator(cfg, root / "run", data_dir=root / "data", progress=False)
    est = load_estimator(artifact, "original")
    cfg = ReproduceConfig("original", trials=1, quick=True, fault_seed=seed)
    report = reproduce(cfg, root / "report", root / "eval", estimator_path=artifact, progress=False)
    files = sorted(p for p in (root / "report").iterdir())
    return {
        "data": {p.name: Recording.load(p) for p in sorted((root / "data").glob("*.npz"))},
        "weights": {f"{net}.{k}": v for net in ("lstm", "tdfnn") for k, v in getattr(est, net).state_dict().items()},
        "report": _mask_digests(report.read_text()),
        "files": {p.name: hashlib.sha256(_mask_digests(p.read_bytes())).hexdigest() for p in files},
    }


def _mask_digests(content):
    """The report names the artifact by its file digest; the artifact's metadata records training wall
    times, so two identical trainings write different bytes. Everything else must match."""
    if isinstance(content, bytes):
        return re.sub(rb"\b[0-9a-f]{12}([0-9a-f]{52})?\b", b"<digest>", content)
    return re.sub(r"\b[0-9a-f]{12}([0-9a-f]{52})?\b", "<digest>", content)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return {
        "a": pipeline(tmp_path_factory.mktemp("a"), data_seed=0, seed=0),
        "b": pipeline(tmp_path_factory.mktemp("b"), data_seed=0, seed=0),
        "c": pipeline(tmp_path_factory.mktemp("c"), data_seed=1, seed=1),
    }


def test_same_seeds_give_identical_data_weights_and_reports(runs):
    a, b = runs["a"], runs["b"]
    assert a["data"].keys() == b["data"].keys() and len(a["data"]) == 2
    for name in a["data"]:
        for field in ("u", "angles", "raw", "readings"):
            assert np.array_equal(getattr(a["data"][name], field), getattr(b["data"][name], field)), (name, field)
    assert a["weights"].keys() == b["weights"].keys()
    assert all(torch.equal(a["weights"][k], b["weights"][k]) for k in a["weights"])
    assert a["report"] == b["report"] and "± " in a["report"]
    # report.md, results.json and the figures, byte for byte
    assert a["files"] == b["files"] and {"report.md", "results.json"} <= set(a["files"]) and len(a["files"]) >= 5


def test_another_seed_gives_other_data_and_another_report(runs):
    a, c = runs["a"], runs["c"]
    assert set(a["data"]).isdisjoint(c["data"])  # run files are named by their babbling seeds
    for ra, rc in zip(a["data"].values(), c["data"].values(), strict=True):
        assert ra.n_steps == rc.n_steps and not np.array_equal(ra.u, rc.u)
        assert not np.array_equal(ra.readings, rc.readings)
    assert not all(torch.equal(a["weights"][k], c["weights"][k]) for k in a["weights"])
    assert a["report"] != c["report"]
