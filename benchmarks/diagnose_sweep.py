"""What a perfect detector would make of the Offset sweep (issue 13): the shipped detector against an oracle.

For each model and Offset fraction, on the validation trials (``testbed.splits``: never the test sets), the
shipped estimator's knee RMSE [deg] four ways: with its fault detection; without any; with exactly the
faulty readings removed by an oracle (they become invalid, NaN, which every variant removes) and no
detector besides; and the oracle's removal with the detector on as well. Also the share of readings the
shipped detector removed and the share of healthy readings among them (after the first 50 steps).

If the oracle's removal is worse than no detection, no detector that removes readings can be "never worse
than without" at that level: the estimator would have to use the faulty readings (an Offset keeps the
motion's shape), not drop them; the re-zeroed column says what that could give. Where the oracle is far
better than the shipped detector, the detector picks the wrong group of sensors. The *bets* columns say
which, per muscle and step with both faulty and healthy sensors (after step 50): the detector removed
most of the muscle's faulty readings and few of its healthy ones (*healthy*: it bet on the healthy group),
the reverse (*faulty*), neither (*nothing*: it kept both groups, as in a back-off) or parts of both
(*mixed*); "most" is over 70 %, "few" under 30 %.

    python benchmarks/diagnose_sweep.py [--models original,six_muscle] [--levels 30,50,70,80,90] [--no-write]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from _results import machine, today, update_section
from estimators import GracefulDegradationEstimator
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import rmse_deg, sweep_scenarios, trial_fault_seed
from testbed.experiments.training import load_estimator
from testbed.faults import apply_faults
from testbed.splits import trial_set

COLUMNS = ("detection", "detection, no output filter", "without", "oracle", "oracle + detector", "oracle, re-zeroed")
BETS = ("healthy", "faulty", "mixed", "nothing")


def bets(zeroed: np.ndarray, faulty: np.ndarray, groups: list[slice]) -> np.ndarray:
    """(4,) share of muscle-steps on which the detector bet on each of :data:`BETS` (see the module docstring)."""
    counts = np.zeros(len(BETS))
    for g in groups:
        z, f = zeroed[:, g], faulty[:, g]
        on_faulty = (z & f).sum(1) / np.maximum(f.sum(1), 1)
        on_healthy = (z & ~f).sum(1) / np.maximum((~f).sum(1), 1)
        most_f, most_h = on_faulty > 0.7, on_healthy > 0.7
        few_f, few_h = on_faulty < 0.3, on_healthy < 0.3
        label = np.select([most_f & few_h, most_h & few_f, few_f & few_h], [0, 1, 3], 2)
        both = f.any(1) & ~f.all(1)  # a step of a muscle with faulty and healthy sensors: a bet to make
        counts += np.bincount(label[both], minlength=len(BETS))
    return counts / max(counts.sum(), 1)


def unfiltered(est: GracefulDegradationEstimator) -> GracefulDegradationEstimator:
    """The shipped estimator with its output filter (the delay inverse) off: the TDFNN's delayed-angle output.

    Scored against the true angle it carries the sensors' delay (about 0.3 s), so it is worse than the
    filtered estimate on healthy motion; where it is better, the filter amplifies the TDFNN's jumps.
    """
    return GracefulDegradationEstimator(
        est.lstm, est.tdfnn, est.normalizer, est.layout, est.config.replace_fields(delay_inverse=False),
        joint_names=est.joint_names, angle_limits=est.angle_limits, calibration=est.calibration,
    )  # fmt: skip


def diagnose(model: str, levels: list[int], data: Path) -> dict[int, dict[str, float]]:
    """Per level: mean knee RMSE of the four variants and the shipped detector's removal shares."""
    ts = trial_set("validation")
    cfg = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trials = build_datasets(cfg, data, workers=1, progress=False, purposes=("evaluation",)).evaluation
    est = load_estimator(DATA_DIR / f"estimator_{model}.pt", model)
    off = est.with_options(fault_detection=False)
    raw_est = unfiltered(est)
    scenarios = {int(s.name.split("_")[1]): s for s in sweep_scenarios() if s.name.startswith("offset_")}
    missing = sorted(set(levels) - set(scenarios))
    if missing:
        raise SystemExit(f"no Offset sweep level {missing}; the sweep has {sorted(scenarios)}")
    out = {}
    bar = tqdm(total=len(levels) * len(trials), desc=model, unit="trial")
    for level in levels:
        acc: dict[str, list] = {k: [] for k in (*COLUMNS, "removed", "healthy removed", "bets")}
        for k, trial in enumerate(trials):
            healthy = est.healthy_prediction(trial.u)
            faulty = apply_faults(trial, scenarios[level].schedule, seed=trial_fault_seed(ts.fault_seed, k))
            y, fm = faulty.readings, faulty.fault_mask
            gone = np.where(fm, np.nan, y)  # the oracle: exactly the faulty readings, invalid
            r = est.estimate(faulty.u, y, healthy=healthy)
            for name, e, readings in (("without", off, y), ("oracle", off, gone), ("oracle + detector", est, gone)):
                acc[name].append(
                    float(rmse_deg(e.estimate(faulty.u, readings, healthy=healthy).angles, trial.angles)[-1])
                )
            acc["detection"].append(float(rmse_deg(r.angles, trial.angles)[-1]))
            raw = raw_est.estimate(faulty.u, y, healthy=healthy).angles
            acc["detection, no output filter"].append(float(rmse_deg(raw, trial.angles)[-1]))
            # Keep the faulty readings, minus each one's offset: the median of its reading against the LSTM's
            # healthy estimate after step 50 (the whole trial's: non-causal, an upper bound of what a
            # running estimate would give).
            bias = np.nan_to_num(np.median(np.where(fm, y - r.mu, np.nan)[50:], axis=0))
            angles = off.estimate(faulty.u, np.where(fm, y - bias, y), healthy=healthy).angles
            acc["oracle, re-zeroed"].append(float(rmse_deg(angles, trial.angles)[-1]))
            z, f = r.zeroed[50:], fm[50:]
            acc["removed"].append(float(z.mean()))
            acc["healthy removed"].append(float((z & ~f).sum() / max(1, (~f).sum())))
            acc["bets"].append(bets(z.astype(bool), f.astype(bool), est.layout.slices()))
            bar.update()
        out[level] = {key: np.mean(v, axis=0) for key, v in acc.items()}
    bar.close()
    return out


def report(args, results: dict[str, dict[int, dict[str, float]]]) -> str:
    ts = trial_set("validation")
    lines = [
        "## What a perfect detector would make of the Offset sweep (issue 13): validation",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `python benchmarks/diagnose_sweep.py --models {args.models} --levels {args.levels}`",
        f"- Validation trials ({ts.trials} x {ts.seconds:g} s, data seed {ts.data_seed}, faults from seed "
        f"{ts.fault_seed}); the shipped estimators; knee RMSE [deg], mean over trials. *oracle*: exactly the "
        "faulty readings removed (made invalid), no detector besides; *oracle + detector*: that and the shipped "
        "detector on the rest; *detection, no output filter*: the same with the delay inverse off (the TDFNN's "
        "delayed-angle output, scored against the true angle); *oracle, re-zeroed*: the faulty sensors known but "
        "kept, each minus its offset estimated as the median of its reading against the LSTM's healthy estimate "
        "after step 50 (over the whole trial: non-causal, an upper bound of a running estimate), no detector. "
        "*removed* / *healthy removed*: "
        "the shipped detector's share of all readings it "
        "removed, and of the healthy readings (after step 50). *bets*: the share of muscle-steps on which the "
        "detector removed the faulty group, the healthy one, parts of both or neither (module docstring).",
    ]
    for model, rows in results.items():
        lines += [
            "",
            f"### {model}",
            "",
            "| Offset on | detection | detection, no output filter | without | oracle | oracle + detector "
            "| oracle, re-zeroed | removed | healthy removed | bets: healthy / faulty / mixed / nothing |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {lv} % | " + " | ".join(f"{r[c]:.2f}" for c in COLUMNS)
            + f" | {100 * r['removed']:.0f} % | {100 * r['healthy removed']:.1f} % | "
            + " / ".join(f"{100 * b:.0f}" for b in r["bets"]) + " % |"
            for lv, r in rows.items()
        ]  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="original,six_muscle")
    parser.add_argument("--levels", default="30,50,70,80,90", help="Offset fractions [%%] of the sweep")
    parser.add_argument("--data", default="runs/data", help="dataset cache root (one folder per model)")
    parser.add_argument("--section", default="sweep-oracle")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    levels = [int(x) for x in args.levels.split(",")]
    results = {m: diagnose(m, levels, Path(args.data) / m) for m in args.models.split(",")}
    body = report(args, results)
    print(body)
    if not args.no_write:
        update_section(args.section, body)


if __name__ == "__main__":
    main()
