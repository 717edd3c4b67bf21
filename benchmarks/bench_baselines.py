"""Today's figures of the open issues, re-measured on the held-out test sets (issue 15, for issues 11, 13, 14).

Reads what ``make results`` wrote (it reruns nothing): ``results/<model>/results.json`` of `softleg
reproduce` (the held-out ``TEST_TRIALS``, 20 x 100 s) and ``results/tracking/results.json`` of the tracking
grid (``TEST_EPISODES``), and writes the "baselines" section of benchmarks/RESULTS.md: every figure the
other issues quote as "today's", as mean [95 % t-interval], differences paired by trial or seed. It
refuses to write from a report whose artifacts are no longer the shipped ones (regenerate first).

    python benchmarks/bench_baselines.py [--results results] [--no-write]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from _results import machine, today, update_section
from testbed.experiments.evaluation import EXTRA_FAULTS, PAPER_FAULTS, TrialResult, TrialTable
from testbed.experiments.goals import tracking_goals
from testbed.experiments.provenance import stale_artifacts, stated_digests
from testbed.experiments.stats import check
from testbed.experiments.tracking_report import GridTable

MODELS = {"original": ("knee",), "rflb": ("knee",), "six_muscle": ("hip", "knee")}
HELD_OUT = "test"


def load_table(folder: Path, joints: tuple[str, ...]) -> TrialTable:
    rows = [TrialResult.from_dict(d) for d in json.loads((folder / "results.json").read_text())]
    return TrialTable([r for r in rows if r.trial_set == HELD_OUT], joints, HELD_OUT)


def _ci(t, *key, **kw) -> str:
    try:
        return t(*key, **kw).interval().fmt()
    except KeyError:
        return "—"


def table2(tables: dict[str, TrialTable]) -> list[str]:
    cols = [(m, j) for m, joints in MODELS.items() if m in tables for j in joints]
    head = " | ".join(f"{m}{f' {j}' if len(MODELS[m]) > 1 else ''} {w}" for m, j in cols for w in ("fd", "nofd"))
    lines = [f"| scenario | dataset | {head} |", "|---|---|" + "---|" * (2 * len(cols))]
    for name in ("normal", *PAPER_FAULTS):
        for dataset in ("Separate", "Consecutive"):
            scen, metric = ("consecutive", f"seg:{name}") if dataset == "Consecutive" else (name, "rmse")
            cells = [_ci(tables[m], scen, fd, metric, j) for m, j in cols for fd in (True, False)]
            lines.append(f"| {name} | {dataset} | " + " | ".join(cells) + " |")
    return lines


def sweep(t: TrialTable) -> list[str]:
    lines = [
        "| Offset [%] | with fault detection | without | with minus without | with: minus 0 % | without: minus 0 % |",
        "|---|---|---|---|---|---|",
    ]
    for p in range(0, 100, 10):
        s = f"offset_{p}"
        cells = [_ci(t, s, True), _ci(t, s, False), (t(s) - t(s, False)).interval().fmt()]
        cells += [(t(s, fd) - t("offset_0", fd)).interval().fmt() for fd in (True, False)]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines


def detection(t: TrialTable) -> list[str]:
    lines = [
        "| scenario | with fault detection | without | with minus without | precision | recall | F1 "
        "| healthy false alarms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in ("normal", *PAPER_FAULTS, *EXTRA_FAULTS):
        cells = [_ci(t, name, True), _ci(t, name, False), (t(name) - t(name, False)).interval().fmt()]
        no_faults = t(name, True, "recall").interval().n == 0  # no faulty readings: precision means nothing
        for m in ("precision", "recall", "f1"):
            iv = t(name, True, m).interval()
            cells.append("—" if iv.n == 0 or no_faults else iv.fmt(3))
        cells.append(t(name, True, "false_alarm_rate").interval().fmt(2, 100, " %"))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def tracking(folder: Path) -> list[str]:
    rows = json.loads((folder / "results.json").read_text())
    t = GridTable(rows)
    keys = sorted({(r["controller"], r["estimator"]) for r in rows}, key=lambda k: (k[0] != "pid", k))
    faults = list(dict.fromkeys(r["fault"] for r in rows))
    seeds = sorted({r["seed"] for r in rows})
    lines = [
        f"Tracking grid ({len(seeds)} seeds of `splits.TEST_EPISODES`, {seeds[0]}-{seeds[-1]}): tracking RMSE after "
        "the onset / estimate RMSE after the onset [deg], and healthy readings removed in the loop:",
        "",
        "| controller | estimator | " + " | ".join(faults) + " |",
        "|---|---|" + "---|" * len(faults),
    ]
    for c, e in keys:
        cells = []
        for f in faults:
            cell = t.fmt(c, e, f)
            if e != "oracle":
                alarms = t.fmt(c, e, f, metric="false_alarms", scale=100.0, unit=" %")
                cell += f" / {t.fmt(c, e, f, metric='estimate_rmse')}; {alarms}"
            cells.append(cell)
        lines.append(f"| {c} | {e} | " + " | ".join(cells) + " |")
    controllers = tuple(dict.fromkeys(r["controller"] for r in rows))
    return (
        lines
        + ["", "Closed-loop goals (from the grid's report):", ""]
        + [r.line() for r in check(tracking_goals(controllers), t)]
    )


def provenance(reports: list[Path]) -> str:
    pairs, stale = {}, []
    for report in reports:
        text = report.read_text()
        stale += [f"{report}: {s}" for s in stale_artifacts(text)]
        commit = text.split("Provenance: commit `", 1)[1].split("`", 1)[0] if "Provenance: commit `" in text else "?"
        pairs[str(report)] = commit
        for path, digest in stated_digests(text):
            pairs.setdefault(path, digest)
    if stale:
        raise SystemExit("stale reports (regenerate them with `make results` first):\n" + "\n".join(stale))
    commits = sorted({v for k, v in pairs.items() if k.endswith(".md")})
    artifacts = ", ".join(f"`{k}` sha256 `{v}`" for k, v in pairs.items() if not k.endswith(".md"))
    return f"Provenance: commit `{' / '.join(commits)}`; artifacts: {artifacts}."


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    root = Path(args.results)
    tables = {m: load_table(root / m, j) for m, j in MODELS.items() if (root / m / "results.json").is_file()}
    reports = [root / m / "report.md" for m in tables] + [root / "tracking" / "report.md"]
    lines = [
        "## Baselines on the held-out test sets (for issues 11, 13, 14)",
        "",
        f"- Date: {today()}; machine: {machine()}",
        "- Command: `make results` (then `python benchmarks/bench_baselines.py`, which reads `results/*/results.json` "
        "and reruns nothing)",
        f"- {provenance([r for r in reports if r.is_file()])}",
        f"- Open loop: the held-out `{HELD_OUT}` set (`splits.TEST_TRIALS`, 20 trials x 100 s, data and fault "
        "seed 32); "
        "mean [95 % t-interval] over trials, differences paired by trial; knee (and six_muscle hip) RMSE in degrees, "
        "first 50 steps ignored. These are the numbers the open issues' \"today's\" figures are read against "
        "(the paper-protocol tables on `test-paper` are in each `results/<model>/report.md`).",
        "",
        "**Table 2 (and Table 4) cells, 30 % of the sensors, with (fd) and without (nofd) fault detection**",
        "",
        *table2(tables),
    ]
    if "original" in tables:
        t = tables["original"]
        lines += ["", "**Offset sweep, original**", "", *sweep(t), ""]
        lines += ["**Detection on 30 % of the sensors, original** (Normal: false alarms only)", "", *detection(t)]
    if (root / "tracking" / "results.json").is_file():
        lines += ["", *tracking(root / "tracking")]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        update_section("baselines", body)


if __name__ == "__main__":
    main()
