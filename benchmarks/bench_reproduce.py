"""Wall time of `softleg reproduce` per model, from empty caches (trials simulated, every task run).

Runs the real command in a subprocess for each model (and `--quick`), into a temporary folder, so the
committed reports are untouched. Writes the "reproduce" section of benchmarks/RESULTS.md with the
load average around each run: the goals are for this machine's 2 cores, which other jobs may share.

    python benchmarks/bench_reproduce.py [--models original,rflb,six_muscle] [--workers 2]
        [--estimator six_muscle=path/to/estimator.pt] [--no-quick] [--no-write]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _results import machine, today, update_section

GOALS = {"original": 20 * 60.0, "quick": 3 * 60.0, "all": 60 * 60.0}


def _run(cmd: list[str]) -> tuple[float, tuple[float, float], str]:
    load0 = os.getloadavg()[0]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    found = re.search(r"evaluated (\d+) tasks \((\d+) run", proc.stdout)
    tasks = f"{found[1]} ({found[2]} run)" if found else "?"
    return wall, (load0, os.getloadavg()[0]), tasks


def _short(path: str) -> str:
    """An artifact outside the package, as its run folder and name plus its digest."""
    from testbed.experiments.executors import file_digest

    return f"{Path(path).parent.name}/{Path(path).name} (sha256 {file_digest(path)[:12]})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="original,rflb,six_muscle")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--backend", default="local")
    parser.add_argument("--estimator", action="append", default=[], help="MODEL=PATH for a model not shipped")
    parser.add_argument("--no-quick", action="store_true")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    paths = dict(item.split("=", 1) for item in args.estimator)
    models = args.models.split(",")
    softleg = [sys.executable, "-m", "testbed.cli", "reproduce"]
    rows, walls = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(m, ["--model", m], m) for m in models]
        if not args.no_quick:
            runs.append(("quick", ["--model", "original", "--quick"], "original"))
        for label, flags, model in runs:
            extra = ["--estimator-path", paths[model]] if model in paths else []
            cmd = softleg + flags + extra
            cmd += ["--workers", str(args.workers), "--backend", args.backend]
            cmd += ["--out", f"{tmp}/{label}", "--data", f"{tmp}/data/{label}"]
            wall, (load0, load1), tasks = _run(cmd)
            walls[label] = wall
            goal = GOALS.get(label)
            verdict = "—" if goal is None else f"< {goal / 60:.0f} min: **{'met' if wall < goal else 'missed'}**"
            shown = " ".join(flags + (["--estimator-path", _short(paths[model])] if extra else []))
            rows.append(
                f"| `{shown}` | {tasks} | {wall / 60:.1f} min ({wall:.0f} s) | {load0:.1f} → {load1:.1f} | {verdict} |"
            )
            print(rows[-1], flush=True)
    total = sum(walls[m] for m in models)
    all_line = (
        f"- All three models: {total / 60:.1f} min in total (goal < 60 min: "
        f"**{'met' if total < GOALS['all'] else 'missed'}**)."
        if set(models) >= {"original", "rflb", "six_muscle"}
        else f"- Models timed: {', '.join(models)} ({total / 60:.1f} min in total)."
    )
    body = "\n".join(
        [
            "## `softleg reproduce` wall time (issue 5)",
            "",
            f"- Date: {today()}; machine: {machine()}",
            f"- Command: `python benchmarks/bench_reproduce.py --models {args.models} --workers {args.workers}"
            + "".join(f" --estimator {m}={_short(p)}" for m, p in paths.items())
            + "` (each run: `softleg reproduce --model M --workers "
            f"{args.workers} --backend {args.backend}` from empty trial and task caches, in a subprocess)",
            "- The machine was shared with other jobs (training runs and other sessions' work) during the "
            "measurement: the load average (1 min) around each run says how much; on an idle machine expect less.",
            "",
            "| run | tasks | wall time | load before → after | goal |",
            "|---|---|---|---|---|",
            *rows,
            "",
            all_line,
        ]
    )
    print(body)
    if not args.no_write:
        update_section("reproduce", body)


if __name__ == "__main__":
    main()
