"""Open-loop accuracy of an estimator artifact on the paper's protocol (issue 4 and 5 goals).

5 trials x 100 s of babbling (new seeds, same leg), knee RMSE ignoring the first 50 steps, with and
without fault detection, faults on a random 30 % of the sensors (Separate and Consecutive) and the
Offset sweep points 50 % and 80 %; plus the detector's F1 and healthy false-alarm rate. Writes the
"accuracy" section of benchmarks/RESULTS.md.

    python benchmarks/bench_accuracy.py [--artifact testbed/data/estimator_original.pt] [--no-write]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from _results import machine, today, update_section
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import evaluate, paper_scenarios, summarize, sweep_scenarios
from testbed.experiments.training import load_estimator

PAPER = {  # Table 2 (Separate) and Table 3, original model: (with, without fault detection)
    "normal": (5.59, 4.30),
    "lost": (6.44, 5.10),
    "stretch": (7.50, 10.9),
    "offset": (7.03, 22.3),
    "deviation": (6.71, 11.7),
    "offset_50": (8.83, 31.6),
    "offset_80": (12.5, 33.9),
}


def _verdict(ok: bool) -> str:
    return "met" if ok else "missed"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--artifact", default=None, help="estimator artifact (default: the shipped one)")
    parser.add_argument("--data", default="runs/data/original")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(2)
    artifact = args.artifact or f"testbed/data/estimator_{args.model}.pt"  # how the report names it
    est = load_estimator(args.artifact or "shipped", args.model)  # the shipped one, wherever installed
    trials = build_datasets(DatasetConfig(args.model), args.data, progress=False, purposes=("evaluation",)).evaluation
    scenarios = paper_scenarios() + sweep_scenarios(fractions=(0.5, 0.8))
    results = evaluate(est, trials, scenarios)
    table = summarize(results)
    lines = [
        "## Open-loop accuracy of the shipped estimator (issues 4, 5)",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `python benchmarks/bench_accuracy.py --model {args.model}` on `{artifact}`",
        "- Knee RMSE [deg], mean ± std over 5 trials x 100 s, first 50 steps ignored; faults on a random 30 %"
        " of the sensors unless named otherwise. The paper's numbers (Tables 2, 3) in brackets.",
        "",
        "| scenario | with fault detection | without | detector F1 | healthy false alarms |",
        "|---|---|---|---|---|",
    ]
    for s in scenarios:
        fd, nofd = table[(s.name, True)], table[(s.name, False)]
        det = [r.detection for r in results if r.scenario == s.name and r.fault_detection]
        f1 = np.nanmean([d["f1"] for d in det]) if s.name != "normal" else float("nan")
        fa = np.nanmean([d["false_alarm_rate"] for d in det])
        paper = PAPER.get(s.name)
        pw = f" [{paper[0]}]" if paper else ""
        pn = f" [{paper[1]}]" if paper else ""
        f1s = "—" if np.isnan(f1) else f"{f1:.3f}"
        cells = [f"{fd[0]:.2f} ± {fd[1]:.2f}{pw}", f"{nofd[0]:.2f} ± {nofd[1]:.2f}{pn}", f1s, f"{100 * fa:.2f} %"]
        lines.append(f"| {s.name} | " + " | ".join(cells) + " |")
    normal_fd, normal_nofd = table[("normal", True)][0], table[("normal", False)][0]
    worst = max(table[(s, True)][0] for s in ("lost", "stretch", "offset", "deviation", "consecutive"))
    lines += [
        "",
        f"- Normal with fault detection {normal_fd:.2f} deg, {normal_fd - normal_nofd:+.2f} deg against without "
        f"(goal at most 3.0 and at most +0.3: **{_verdict(normal_fd <= 3.0 and normal_fd - normal_nofd <= 0.3)}**).",
        f"- Worst 30 % scenario with fault detection {worst:.2f} deg, {worst - normal_fd:+.2f} deg above Normal "
        f"(goal at most +1.0: **{'met' if worst - normal_fd <= 1.0 else 'missed'}**).",
        f"- Offset 30 % without fault detection {table[('offset', False)][0] - normal_nofd:+.2f} deg above Normal "
        f"(goal at least +5: **{'met' if table[('offset', False)][0] - normal_nofd >= 5 else 'missed'}**).",
        f"- Sweep with fault detection: 50 % {table[('offset_50', True)][0] - table[('normal', True)][0]:+.2f} deg, "
        f"80 % {table[('offset_80', True)][0] - table[('normal', True)][0]:+.2f} deg above 0 % (goals +1.5 and +4).",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        update_section("accuracy", body)


if __name__ == "__main__":
    main()
