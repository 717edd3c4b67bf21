"""Where a report came from: the git commit and the sha256 of every artifact it used (issue 15).

Every committed report carries one provenance line::

    Provenance: commit `1a2b3c4d5e6f`; artifacts: `testbed/data/estimator_original.pt` sha256 `<64 hex>`, ...

:func:`stated_digests` parses such lines back, and a test holds every committed report to the
artifacts shipped today (:func:`stale_artifacts`): a report made with an estimator, policy or gains
file that has since changed fails it until it is regenerated (``make results``).
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path

from testbed.experiments.executors import file_digest

#: The repository (or, installed, site-packages): shipped artifacts are named relative to it.
ROOT = Path(__file__).resolve().parents[2]
#: Outputs that reports themselves rewrite; changes there do not make the code "uncommitted".
OUTPUTS = ("results/", "benchmarks/RESULTS.md")
#: Where shipped artifacts live: a report naming a file here is held to that file's digest.
SHIPPED_DIRS = ("testbed/data/", "policies/")
_PAIR = re.compile(r"`([^`\s]+)` sha256 `([0-9a-f]{64})`")


@functools.cache
def git_commit(root: str | os.PathLike = ROOT) -> str:
    """The checkout's commit (12 hex digits), marked if the code differs from it.

    Modified and untracked (not ignored) files count; changes under :data:`OUTPUTS` do not: a report
    being regenerated rewrites them.
    """
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    changed = [line[3:] for line in status.stdout.splitlines() if line[3:] and not line[3:].startswith(OUTPUTS)]
    return head.stdout.strip() + (" + uncommitted changes" if changed else "")


def display_path(path: str | os.PathLike) -> str:
    """``path`` relative to the repository if inside it (shipped artifacts), else its folder and name.

    An artifact from elsewhere (a user's training run) is named by its run folder and file only: the
    digest identifies it, and a report must not depend on where a temporary folder happened to be.
    """
    p = Path(path).resolve()
    try:
        return p.relative_to(ROOT).as_posix()
    except ValueError:
        return f"{p.parent.name}/{p.name}"


def provenance_line(artifacts: Iterable[str | os.PathLike] | Mapping[str, str | os.PathLike]) -> str:
    """The report's provenance line: commit and the full sha256 of each artifact file."""
    paths = list(artifacts.values()) if isinstance(artifacts, Mapping) else list(artifacts)
    pairs = ", ".join(f"`{display_path(p)}` sha256 `{file_digest(p)}`" for p in dict.fromkeys(paths))
    return f"Provenance: commit `{git_commit()}`; artifacts: {pairs or 'none'}."


def stated_digests(text: str) -> list[tuple[str, str]]:
    """Every ``(path, sha256)`` pair a report states (in the provenance line's format)."""
    return _PAIR.findall(text)


def stale_artifacts(text: str, root: str | os.PathLike = ROOT) -> list[str]:
    """The shipped artifacts ``text`` names that no longer have that digest (or no longer exist).

    Only files under :data:`SHIPPED_DIRS` are checked; a user's own artifact is named by its digest
    but not held to a file.
    """
    out = []
    for path, digest in stated_digests(text):
        if not path.startswith(SHIPPED_DIRS):
            continue
        full = Path(root) / path
        actual = file_digest(full) if full.is_file() else "missing"
        if actual != digest:
            out.append(f"{path}: the report says sha256 {digest[:12]}, the file is {actual[:12]}")
    return out
