"""Estimators and detector settings side by side, open loop, on the validation trials (a selection tool).

Each ``--variant NAME=SOURCE[+option=value...]`` is an estimator: SOURCE is ``shipped`` (the model's
shipped artifact) or an artifact path, and the options are detection options set on it
(``GracefulDegradationEstimator.with_options``), e.g. ``hold=shipped+backoff_hold=10`` or
``nofd=shipped+fault_detection=false``. On the model's validation trials (`splits.VALIDATION_TRIALS`)
it scores what `bench_world.py` scores (the same code, `testbed.experiments.world`): Normal and the
paper's four faults on 30 % (Separate), the faults beyond the paper's on 30 %, the Offset sweep 50-90 %
(original), and the held and loaded trials; knee RMSE [deg], mean over trials, and for the paper's
faults the recall and precision of what was removed (counted as `bench_world.py` counts them).

    python benchmarks/bench_open_loop_variants.py --variant shipped=shipped \\
        --variant hold10=shipped+backoff_hold=10 [--model original] [--section NAME] [--no-write]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from _results import machine, today, update_section
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import world as W
from testbed.experiments.evaluation import extra_scenarios, paper_scenarios, sweep_scenarios
from testbed.experiments.training import load_estimator
from testbed.splits import check_selection, trial_set

SCENARIOS = ("normal", "lost", "stretch", "offset", "deviation", "drift", "stuck", "intermittent", "gain_loss",
             "noise_burst")  # fmt: skip
SWEEP = (50, 60, 70, 80, 90)


def _value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    except ValueError:
        return text


def parse_variant(spec: str, model: str):
    """``NAME=SOURCE[+option=value...]`` -> (name, artifact path, options)."""
    name, sep, rest = spec.partition("=")
    if not sep or not name or not rest:
        raise ValueError(f"--variant takes NAME=SOURCE[+option=value...], got {spec!r}")
    source, *opts = rest.split("+")
    path = DATA_DIR / f"estimator_{model}.pt" if source == "shipped" else Path(source)
    options = {}
    for opt in opts:
        key, sep, val = opt.partition("=")
        if not sep:
            raise ValueError(f"detection option {opt!r} of {spec!r} is not option=value")
        options[key] = _value(val)
    return name, path, options


def score(model: str, variants: list, data: Path, progress: bool) -> dict[str, dict[str, float]]:
    """Every variant's cells (see the module docstring) on the validation trials."""
    ts = trial_set("validation")
    check_selection(data_seeds=[ts.data_seed], fault_seeds=[ts.fault_seed], what="bench_open_loop_variants")
    config = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trials = build_datasets(config, data, workers=1, progress=progress, purposes=("evaluation",)).evaluation
    scenarios = paper_scenarios() + extra_scenarios() + (sweep_scenarios()[1:] if model == "original" else [])
    world = {kind: W.world_trials(W.WorldConfig(model, kind), ts, data, progress=progress) for kind in W.WORLD_KINDS}
    out = {}
    for name, path, options in variants:
        est = load_estimator(path, model).with_options(**options)
        # One variant at a time: scenario_rows shares the first variant's LSTM prediction among all.
        rows = W.scenario_rows({name: est}, trials, scenarios, ts.fault_seed, progress=progress)
        cells = {s: W.mean_of(rows, "rmse", -1, scenario=s) for s in {r["scenario"] for r in rows}}
        for s in ("lost", "stretch", "offset", "deviation", "noise_burst"):
            cells[f"{s}_recall"] = W.mean_of(rows, "recall", scenario=s)
            cells[f"{s}_precision"] = W.mean_of(rows, "precision", scenario=s)
        for kind, recs in world.items():
            wr = W.world_rows({name: est}, recs, kind, progress=progress)
            cells[f"{kind}_during"] = W.mean_of(wr, "rmse_during")
            cells[f"{kind}_rmse"] = W.mean_of(wr, "rmse")
            cells[f"{kind}_flagged"] = W.mean_of(wr, "flagged_during")
        out[name] = cells
        print(name, {k: round(v, 3) for k, v in sorted(cells.items())}, flush=True)
    return out


def table(model: str, out: dict) -> list[str]:
    sweep = model == "original"
    head = "| variant | " + " | ".join(s.replace("_", " ") for s in SCENARIOS)
    head += (" | " + " | ".join(f"offset {p} %" for p in SWEEP) if sweep else "") + " | held, during | loaded |"
    n = len(SCENARIOS) + (len(SWEEP) if sweep else 0) + 2
    lines = [head, "|---|" + "---|" * n]
    for name, c in out.items():
        cells = [c.get(s, float("nan")) for s in SCENARIOS]
        cells += [c.get(f"offset_{p}", float("nan")) for p in SWEEP] if sweep else []
        cells += [c.get("hold_during", float("nan")), c.get("load_rmse", float("nan"))]
        lines.append(f"| {name} | " + " | ".join(f"{x:.2f}" for x in cells) + " |")
    lines += ["", "Recall / precision of what was removed:", ""]
    lines += ["| variant | lost | stretch | offset | deviation | noise burst |", "|---|---|---|---|---|---|"]
    for name, c in out.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{c[f'{s}_recall']:.3f} / {c[f'{s}_precision']:.3f}"
            for s in ("lost", "stretch", "offset", "deviation", "noise_burst")) + " |")  # fmt: skip
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="original")
    ap.add_argument("--variant", action="append", required=True, help="NAME=SOURCE[+option=value...]")
    ap.add_argument("--data", default=None, help="dataset cache folder (default: runs/data/<model>)")
    ap.add_argument("--section", default="open-loop-variants")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    try:
        variants = [parse_variant(v, args.model) for v in args.variant]
    except ValueError as exc:
        ap.error(str(exc))
    data = Path(args.data) if args.data else Path("runs/data") / args.model
    t0 = time.perf_counter()
    out = score(args.model, variants, data, not args.no_progress)
    ts = trial_set("validation")
    text = "\n".join(
        [
            f"## Estimators and detector settings open loop, {args.model}: validation trials",
            "",
            f"- Date: {today()}; machine: {machine()}; shared with other jobs; {time.perf_counter() - t0:.0f} s",
            "- Command: `python benchmarks/bench_open_loop_variants.py --model "
            + args.model
            + "".join(f" --variant {v}" for v in args.variant)
            + (f" --section {args.section}`" if args.section != "open-loop-variants" else "`"),
            f"- The {ts.name} trials ({ts.trials} x {ts.seconds:g} s, data seed {ts.data_seed}, fault seed "
            f"{ts.fault_seed}) and their held and loaded trials; knee RMSE [deg] after the first 50 steps, mean "
            "over trials; the faults on 30 % (Separate); recall over the readings the fault moved (beyond 3x the "
            "sensor noise), precision over all removed readings (`testbed.experiments.world`).",
            "",
            *table(args.model, out),
        ]
    )
    print(text)
    if not args.no_write:
        update_section(args.section, text)


if __name__ == "__main__":
    main()
