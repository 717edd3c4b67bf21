"""The Offset sweep on more fault draws of the validation trials, per detection setting (issue 13).

Offsets of 70-90 % of the sensors cost the shipped detectors most, and the section ``sweep-oracle`` draws
each level once per trial. Here each level is drawn from several fault seeds of the validation trials
(``--fault-seeds``: never the test sets', :func:`testbed.splits.check_selection`), so that a muscle offset
whole (all of its sensors faulty: about one draw in ten at 90 % on ``rflb``) shows up, and the knee RMSE
(after the first 50 steps, as every table) is split into the first 25 s (the sweep's faults start at 0 s, so
this is the time a detector learns the offsets in) and the rest.

    python benchmarks/weigh_offset_anchor.py [--model rflb] [--levels 30,50,70,80,90] [--fault-seeds 7,70,71]
        [--variants shipped,without,offset_ref_max=0.4+offset_warm=60] [--no-write]

A variant is ``shipped``, ``without`` (no detection) or detection options joined by ``+``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_world import parse_options
from tqdm import tqdm

from _results import machine, today, update_section
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import SKIP_STEPS, sweep_scenarios, trial_fault_seed
from testbed.experiments.training import load_estimator
from testbed.faults import apply_faults
from testbed.splits import check_selection, trial_set

EARLY_STEPS = 250  # the first 25 s at 10 Hz


def variant(est, name: str):
    """The shipped estimator, without detection, or with detection options ``a=1+b=2``
    (:func:`bench_world.parse_options`)."""
    if name == "without":
        return est.with_options(fault_detection=False)
    try:
        return est.with_options(**parse_options(name))
    except ValueError as err:
        raise SystemExit(f"variant {name!r}: {err}") from None


def weigh(model: str, levels: list[int], fault_seeds: list[int], names: list[str], data: Path) -> dict:
    """``{(level, name): (T, 3) per draw: RMSE after the skip, in the first 25 s, after them}``."""
    ts = trial_set("validation")
    check_selection(data_seeds=[ts.data_seed], fault_seeds=fault_seeds, what="weigh_offset_anchor")
    cfg = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trials = build_datasets(cfg, data, workers=1, progress=False, purposes=("evaluation",)).evaluation
    est = load_estimator(DATA_DIR / f"estimator_{model}.pt", model)
    ests = {n: variant(est, n) for n in names}
    scenarios = {int(s.name.split("_")[1]): s for s in sweep_scenarios() if s.name.startswith("offset_")}
    missing = sorted(set(levels) - set(scenarios))
    if missing:
        raise SystemExit(f"no Offset sweep level {missing}; the sweep has {sorted(scenarios)}")
    out: dict = {(lv, n): [] for lv in levels for n in names}
    healthy = [est.healthy_prediction(trial.u) for trial in trials]  # the inputs alone: once per trial
    bar = tqdm(total=len(levels) * len(fault_seeds) * len(trials), desc=model, unit="trial")
    for level in levels:
        for fs in fault_seeds:
            for k, trial in enumerate(trials):
                faulty = apply_faults(trial, scenarios[level].schedule, seed=trial_fault_seed(fs, k))
                for name, e in ests.items():
                    angles = e.estimate(faulty.u, faulty.readings, healthy=healthy[k]).angles
                    err = np.degrees(angles - trial.angles)[:, -1]
                    spans = ((SKIP_STEPS, None), (SKIP_STEPS, EARLY_STEPS), (EARLY_STEPS, None))
                    rms = [np.sqrt(np.mean(err[a:b] ** 2)) for a, b in spans]
                    out[(level, name)].append(rms)
                bar.update()
    bar.close()
    return {key: np.array(v) for key, v in out.items()}


def table(levels: list[int], names: list[str], cell, results: dict) -> list[str]:
    """A markdown table: a row per level, a column per variant, each cell ``cell`` of its (draws, 3) array."""
    head = ["| Offset on | " + " | ".join(f"`{n}`" for n in names) + " |", "|---|" + "---|" * len(names)]
    return head + [f"| {lv} % | " + " | ".join(cell(results[(lv, n)]) for n in names) + " |" for lv in levels]


def report(args, results: dict, levels: list[int], names: list[str]) -> str:
    ts = trial_set("validation")
    n_draws = len(args.fault_seeds.split(",")) * ts.trials
    lines = [
        f"## The Offset sweep on {n_draws} fault draws per level, per detection setting (issue 13): validation, "
        f"`{args.model}`",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `python benchmarks/weigh_offset_anchor.py --model {args.model} --levels {args.levels} "
        f"--fault-seeds {args.fault_seeds} --variants {args.variants}`",
        f"- Validation trials ({ts.trials} x {ts.seconds:g} s, data seed {ts.data_seed}), each level's faults drawn "
        f"from fault seeds {args.fault_seeds} (trial k's from seed x 1000 + k; the sections' usual draw is seed 7). "
        f"Knee RMSE [deg] after the first {SKIP_STEPS} steps, mean [largest] over the draws; then the same split into "
        f"the first {EARLY_STEPS // 10} s (the faults start at 0 s) and the rest.",
        "",
        *table(levels, names, lambda r: f"{r[:, 0].mean():.2f} [{r[:, 0].max():.1f}]", results),
        "",
        f"First {EARLY_STEPS // 10} s / after them:",
        "",
        *table(levels, names, lambda r: f"{r[:, 1].mean():.2f} / {r[:, 2].mean():.2f}", results),
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="rflb", choices=("original", "rflb", "six_muscle"))
    parser.add_argument("--levels", default="30,50,70,80,90")
    parser.add_argument("--fault-seeds", default="7,70,71")
    parser.add_argument("--variants", default="shipped,without")
    parser.add_argument("--data", default=None, help="dataset cache (default runs/data/<model>)")
    parser.add_argument("--section", default=None, help="RESULTS.md section (default offset-anchor-<model>)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    levels = [int(v) for v in args.levels.split(",") if v]
    names = [n for n in args.variants.split(",") if n]
    seeds = [int(v) for v in args.fault_seeds.split(",") if v]
    results = weigh(args.model, levels, seeds, names, Path(args.data or f"runs/data/{args.model}"))
    text = report(args, results, levels, names)
    print(text)
    if not args.no_write:
        update_section(args.section or f"offset-anchor-{args.model}", text)


if __name__ == "__main__":
    main()
