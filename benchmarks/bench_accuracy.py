"""Open-loop accuracy of an estimator on the test sets, with 95 % intervals and computed verdicts (issues 4, 5, 15).

The shipped estimator is scored on the test sets of ``testbed/splits.py``: the paper's protocol
(``TEST_PAPER_TRIALS``, 5 x 100 s, mean ± sample std beside the paper's numbers) and the held-out
``TEST_TRIALS`` (20 x 100 s, mean [95 % t-interval]) on which the issue's goals get their verdicts (met,
missed, undecided). Scenarios: Normal, the paper's four faults on a random 30 % of the sensors
(Separate and Consecutive), the Offset sweep at 0, 50 and 80 %. Another artifact (``--artifact``) is a
candidate being compared: it is scored on the validation sets (and a test seed is refused). The grid
shares `softleg reproduce`'s task cache (``<data>/reproduce/tasks``), so after ``make results`` this
only re-reads. Writes the "accuracy" section of benchmarks/RESULTS.md.

    python benchmarks/bench_accuracy.py [--artifact path/to/estimator.pt] [--split validation] [--no-write]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _results import machine, scored_artifact, today, update_section
from testbed.experiments.evaluation import TrialTable, run_grid
from testbed.experiments.executors import make_executor
from testbed.experiments.goals import ORIGINAL_GOALS
from testbed.experiments.provenance import display_path, provenance_line
from testbed.experiments.reproduce import PAPER_TABLE2, PAPER_TABLE3, ReproduceConfig, estimator_ref, set_tasks
from testbed.experiments.stats import check

SCENARIOS = ("normal", "lost", "stretch", "offset", "deviation", "consecutive", "offset_50", "offset_80")


def paper_value(name: str) -> tuple[float, float] | None:
    if name in PAPER_TABLE2:
        return PAPER_TABLE2[name][:2]
    if name.startswith("offset_"):
        return PAPER_TABLE3.get(int(name.split("_")[1]))
    return None


def rows(t: TrialTable, paper: bool) -> list[str]:
    out = []
    for name in SCENARIOS:
        fd, nofd = t(name, True).interval(), t(name, False).interval()
        f1, fa = t(name, True, "f1").interval(), t(name, True, "false_alarm_rate").interval()
        ref = paper_value(name) if paper else None
        cells = [fd.fmt_std() if paper else fd.fmt(), nofd.fmt_std() if paper else nofd.fmt()]
        if ref is not None:
            cells = [f"{cells[0]} [{ref[0]}]", f"{cells[1]} [{ref[1]}]"]
        cells += ["—" if name == "normal" else f"{f1.mean:.3f}" if paper else f1.fmt(3)]
        cells += [f"{100 * fa.mean:.2f} %" if paper else fa.fmt(2, 100, " %")]
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--artifact", default=None, help="default: the shipped estimator (scored on test)")
    parser.add_argument("--split", choices=("test", "validation"), default=None)
    parser.add_argument("--data", default=None, help="trial cache (default runs/data/<model>, as softleg reproduce)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    artifact, split = scored_artifact(args.model, args.artifact, args.split)
    data = Path(args.data or f"runs/data/{args.model}")
    cfg = ReproduceConfig(args.model, split=split)  # validation: refuses test seeds (check_selection)
    ref = estimator_ref(args.model, None if args.artifact is None else artifact)
    parts = set_tasks(cfg, ref, data, progress=False)
    keep = {*SCENARIOS, "offset_0"}  # the sweep goals read 50 % and 80 % against 0 %
    tasks = {role: [t for t in part.tasks if t.scenario.name in keep] for role, part in parts.items()}
    with make_executor("local", args.workers) as executor:
        results, _ = run_grid(tasks["paper"] + tasks["heldout"], executor, data / "reproduce" / "tasks", progress=False)
    n = len(tasks["paper"])
    tables = {"paper": TrialTable(results[:n]), "heldout": TrialTable(results[n:])}
    sets = {role: parts[role].trial_set for role in tasks}
    measured = [r for r in check(ORIGINAL_GOALS, tables["heldout"]) if r.verdict != "not measured"]
    command = f"python benchmarks/bench_accuracy.py --model {args.model}"
    command += "" if args.artifact is None else f" --artifact {display_path(artifact)}"
    command += f" --split {args.split}" if args.split else ""
    lines = [
        "## Open-loop accuracy of the shipped estimator (issues 4, 5, 15)"
        if split == "test"
        else "## Open-loop accuracy of a candidate estimator on validation (not a test result)",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `{command}`",
        f"- {provenance_line([artifact])}",
        f"- Knee RMSE [deg], first 50 steps ignored; faults on a random 30 % of the sensors unless named otherwise. "
        f"Sets (`testbed/splits.py`): `{sets['paper'].name}` ({sets['paper'].trials} x 100 s, mean ± sample std, "
        f"the paper's numbers of Tables 2, 3 in brackets) and `{sets['heldout'].name}` ({sets['heldout'].trials} x "
        "100 s, mean [95 % t-interval]), on which the goals are judged.",
        "",
        f"**The paper's protocol ({sets['paper'].name})**",
        "",
        "| scenario | with fault detection | without | detector F1 | healthy false alarms |",
        "|---|---|---|---|---|",
        *rows(tables["paper"], paper=True),
        "",
        f"**Held-out {sets['heldout'].name} set**",
        "",
        "| scenario | with fault detection | without | detector F1 | healthy false alarms |",
        "|---|---|---|---|---|",
        *rows(tables["heldout"], paper=False),
        "",
        f"Goals on the held-out set (`testbed/experiments/goals.py`; all of them in `results/{args.model}/report.md`):",
        "",
        *(r.line() for r in measured),
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write and split == "test":
        update_section("accuracy", body)
    elif not args.no_write:
        print("(validation: RESULTS.md not written)")


if __name__ == "__main__":
    main()
