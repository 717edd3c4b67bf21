"""Shared by the benchmark scripts: the machine description and RESULTS.md section updates."""

from __future__ import annotations

import datetime
import re
import sys
from pathlib import Path

from testbed.io import machine  # noqa: F401  (the benchmarks import it from here)

RESULTS = Path(__file__).with_name("RESULTS.md")


def pin_to_core(cpu: int) -> bool:
    """Pin this process to core ``cpu`` (-1: leave it free); True if it is pinned (Linux only)."""
    import os

    if cpu < 0 or not hasattr(os, "sched_setaffinity"):
        return False
    os.sched_setaffinity(0, {cpu})
    return True


def cpu_flag(cpu: int) -> str:
    """The ``--cpu`` of a benchmark's command line as its report names it (nothing for the default core 0)."""
    return f" --cpu {cpu}" if cpu != 0 else ""


def plant_kernel() -> str:
    """The inner loop the plant's default ``kernel="compiled"`` runs on this install, as the reports name it."""
    from testbed import kernel_jit

    return "jit (numba)" if kernel_jit.available() else "generated"


def today() -> str:
    return datetime.date.today().isoformat()


def update_section(name: str, body: str) -> None:
    """Replace (or append) the section between `<!-- begin NAME -->` and `<!-- end NAME -->`."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from testbed.io import atomic_write_text

    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n"
    block = f"<!-- begin {name} -->\n{body.rstrip()}\n<!-- end {name} -->"
    pattern = re.compile(rf"<!-- begin {re.escape(name)} -->.*?<!-- end {re.escape(name)} -->", re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    atomic_write_text(RESULTS, text)


def section(title: str, command: str, notes: list[str], blocks: list[list[str]]) -> str:
    """A RESULTS.md section: its title, the date and machine, the command, more ``notes`` bullets, then the
    ``blocks`` of lines (tables and their captions), one blank line between blocks."""
    head = [f"## {title}", "", f"- Date: {today()}; machine: {machine()}", f"- Command: `{command}`", *notes, ""]
    return "\n".join([*head, *sum(([*b, ""] for b in blocks), [])[:-1]])


def chosen_parts(parser, spec: str, allowed: tuple[str, ...]) -> list[str]:
    """The comma-separated ``--parts`` of a benchmark, each one of ``allowed`` (else the parser's error)."""
    parts = [p for p in spec.split(",") if p]
    bad = sorted(set(parts) - set(allowed))
    if bad:
        parser.error(f"unknown part(s) {bad}; choose from {allowed}")
    return parts


def scored_artifact(model: str, artifact: str | None, split: str | None) -> tuple[Path, str]:
    """The estimator a benchmark scores and on which split (``test`` or ``validation``).

    The shipped estimator is reported on the test sets. Any other artifact is a candidate being compared
    (a choice), so it is scored on validation; asking for test with it is refused: test numbers of a
    candidate would be a choice made on the test set (copy it to ``testbed/data`` to ship it first).
    """
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from testbed import DATA_DIR

    shipped = DATA_DIR / f"estimator_{model}.pt"
    path = Path(artifact) if artifact else shipped
    is_shipped = path.resolve() == shipped.resolve()
    split = split or ("test" if is_shipped else "validation")
    if split == "test" and not is_shipped:
        raise SystemExit(
            f"{path} is not the shipped estimator: a candidate is compared on --split validation; the test sets "
            "score only what ships (testbed/data)"
        )
    return path, split
