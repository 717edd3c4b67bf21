"""No stale report: every committed report names the commit and artifacts it was made from, and those are
the shipped ones (regenerate with `make results` when an estimator, policy or gains file changes)."""

from __future__ import annotations

from pathlib import Path

import pytest

from testbed.experiments.executors import file_digest
from testbed.experiments.provenance import ROOT, stale_artifacts, stated_digests

REPORTS = sorted(
    [*ROOT.glob("results/*/report.md"), *ROOT.glob("results/*/ablations.md"), ROOT / "results" / "table4.md"]
)
#: Sections of benchmarks/RESULTS.md generated from the shipped artifacts.
GENERATED = ("accuracy", "estimator", "ablations", "baselines")


def _section(name: str) -> str:
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    assert begin in text and end in text, f"benchmarks/RESULTS.md lacks the generated section {name!r}"
    return text.split(begin, 1)[1].split(end, 1)[0]


@pytest.mark.parametrize("report", REPORTS, ids=[str(p.relative_to(ROOT)) for p in REPORTS])
def test_committed_report_names_the_shipped_artifacts(report: Path):
    text = report.read_text()
    assert "Provenance: commit `" in text, f"{report} states no commit and artifacts"
    named = dict(stated_digests(text))
    assert any(p.startswith("testbed/data/estimator_") for p in named), f"{report} names no estimator"
    stale = stale_artifacts(text)
    assert not stale, f"{report} is stale (run `make results`): " + "; ".join(stale)


@pytest.mark.parametrize("name", GENERATED)
def test_generated_results_sections_name_the_shipped_artifacts(name: str):
    text = _section(name)
    assert "Provenance: commit `" in text and stated_digests(text), f"RESULTS.md section {name} has no provenance"
    stale = stale_artifacts(text)
    assert not stale, f"RESULTS.md section {name} is stale (run `make results`): " + "; ".join(stale)


def test_a_changed_artifact_makes_a_report_stale(tmp_path):
    shipped = "testbed/data/estimator_original.pt"
    good = file_digest(ROOT / shipped)
    assert stale_artifacts(f"Provenance: commit `x`; artifacts: `{shipped}` sha256 `{good}`.") == []
    old = "0" * 64
    (stale,) = stale_artifacts(f"Provenance: commit `x`; artifacts: `{shipped}` sha256 `{old}`.")
    assert stale.startswith(f"{shipped}: the report says sha256 000000000000, the file is {good[:12]}")
    # A shipped-looking name that never ships (SB3 A2C is no softleg algorithm).
    gone = f"Provenance: commit `x`; artifacts: `testbed/data/policy_a2c_original.zip` sha256 `{good}`."
    assert "the file is missing" in stale_artifacts(gone)[0]
    # A user's own artifact (outside the shipped folders) is named by digest, not held to a file.
    assert stale_artifacts(f"artifacts: `run/estimator.pt` sha256 `{old}`") == []
