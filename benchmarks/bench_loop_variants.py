"""Weigh estimator variants side by side: open loop, in the loop and by frequency response (issue 11).

Every variant is an artifact (``NAME=PATH``), ``NAME=ridge`` (the reference of
`bench_loop_accuracy.py`) or ``NAME=ridge-u`` (the same ridge with the excitation history as input
too). All numbers are on **validation** data (this is a selection tool):

- open loop: the babbling trials of `splits.VALIDATION_TRIALS` (10 x 100 s, data seed 7, faults from
  seed 7), knee RMSE with fault detection for Normal and each paper fault on 30 % (Table 2's cells),
  Normal and Offset without detection, the detector's Offset-30 % F1 and healthy false alarms;
- in the loop: `bench_loop_accuracy.py`'s episodes on the first N seeds of `splits.VALIDATION_EPISODES`
  (waypoints and sine): estimate RMSE of the PID through the estimate (its gains) healthy and worst of
  the four faults, with the oracle's stiff gains, and on the oracle loop's trajectories; tracking RMSE;
  false alarms in the loop; the LSTM's mu-hat error on the healthy readings of the loop's own and the
  oracle loop's trajectories, beside its error on the babbling trials;
- the frequency response up to 0.7 Hz (lowest and highest gain, largest lag) and at 1 Hz.

Writes the `loop-variants` section of benchmarks/RESULTS.md (or `--section`).

    python benchmarks/bench_loop_variants.py --variant shipped=testbed/data/estimator_original.pt \\
        --variant ridge=ridge [--seeds 3] [--no-write]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from bench_loop_accuracy import reference_ridge

from _results import machine, today, update_section
from policies.pid import load_gains
from testbed import splits
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import PAPER_FAULTS, evaluate, paper_scenarios, summarize
from testbed.experiments.loop_accuracy import (
    LOOP_FAULTS,
    LoopResults,
    LoopSetup,
    frequency_goal,
    frequency_table,
    mu_error,
    run_loop_benchmark,
)
from testbed.experiments.training import load_estimator

LOOP_TARGETS = ("waypoints", "sine")
FREQS = (0.1, 0.3, 0.5, 0.6, 0.7, 1.0)
FREQ_SEED = 199


def open_loop_row(name: str, ol: dict[str, float]) -> str:
    cells = " | ".join(f"{ol[f]:.2f}" for f in ("normal", *PAPER_FAULTS))
    mu = "—" if np.isnan(ol["mu_rmse"]) else f"{ol['mu_rmse']:.3f}"
    return (
        f"| {name} | {cells} | {ol['normal_nofd']:.2f} / {ol['offset_nofd']:.2f} | {ol['offset_f1']:.3f} | "
        f"{100 * ol['false_alarms']:.2f} % | {mu} |"
    )


def loop_row(name: str, res: LoopResults, freq: list) -> str:
    """One variant's loop and frequency cells."""

    def m(loop: str, target: str, fault: str = "none", metric: str = "estimate_rmse") -> float:
        return res.mean((name, loop, True, target, fault), metric)[0]

    def pair(loop: str, metric: str = "estimate_rmse") -> str:
        return f"{m(loop, 'waypoints', metric=metric):.2f} / {m(loop, 'sine', metric=metric):.2f}"

    worst = max(m("estimate", "waypoints", f) for f in LOOP_FAULTS[1:])
    mu = f"{m('estimate', 'waypoints', metric='mu_rmse'):.3f} / {m('shadow', 'sine', metric='mu_rmse'):.3f}"
    fa = [s.false_alarms for t in LOOP_TARGETS for s in res.scores.get((name, "estimate", True, t, "none"), [])]
    lo, hi, lag = frequency_goal(freq)
    gentle, stiff = m("estimate", "waypoints", metric="tracking_rmse"), m("stiff", "waypoints", metric="tracking_rmse")
    track = f"{gentle:.2f} / {stiff:.2f}"
    return (
        f"| {name} | {pair('estimate')} | {worst:.2f} | {pair('stiff')} | {pair('shadow')} | {track} | "
        f"{100 * np.mean(fa):.2f} % | {lo:.2f}-{hi:.2f} / {lag:.0f} | {freq[-1][2]:.2f} / {freq[-1][3]:+.0f} | {mu} |"
    )


def open_loop(estimator, trials, fault_seed: int) -> dict[str, float]:
    """Table-2 cells with detection, Normal/Offset without, Offset F1 and healthy false alarms."""
    scenarios = [s for s in paper_scenarios() if s.name != "consecutive"]
    results = evaluate(estimator, trials, scenarios, fault_seed=fault_seed)
    table = summarize(results)
    out = {f"{s.name}": table[(s.name, True)][0] for s in scenarios}
    out["normal_nofd"] = table[("normal", False)][0]
    out["offset_nofd"] = table[("offset", False)][0]
    out["offset_f1"] = float(
        np.nanmean([r.detection["f1"] for r in results if r.fault_detection and r.scenario == "offset"])
    )
    mus = [
        mu_error(
            getattr(estimator.estimate(r.u, r.readings), "mu", None),
            r.readings,
            np.zeros(r.readings.shape, bool),
            np.arange(len(r.readings)) >= 50,
        )
        for r in trials
    ]
    out["mu_rmse"] = float(np.mean(mus))
    out["false_alarms"] = float(
        np.nanmean([r.detection["false_alarm_rate"] for r in results if r.fault_detection and r.scenario == "normal"])
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="original")
    ap.add_argument("--variant", action="append", required=True, help="NAME=PATH or NAME=ridge")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--section", default="loop-variants")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    start = time.perf_counter()
    trial_set = splits.VALIDATION_TRIALS
    seeds = splits.VALIDATION_EPISODES.first(args.seeds)
    splits.check_selection(
        episodes=(*seeds, 199),
        data_seeds=[trial_set.data_seed],
        fault_seeds=[trial_set.fault_seed],
        what="bench_loop_variants",
    )
    variants = {}
    for spec in args.variant:
        name, _, path = spec.partition("=")
        if path in ("ridge", "ridge-u"):
            variants[name] = reference_ridge(args.model, f"runs/data/{args.model}", use_inputs=path == "ridge-u")
        else:
            variants[name] = load_estimator(path, args.model)
    dataset = DatasetConfig(
        args.model, seed=trial_set.data_seed, eval_trials=trial_set.trials, eval_seconds=trial_set.seconds
    )
    trials = build_datasets(
        dataset, f"runs/data/{args.model}_validation", progress=False, purposes=("evaluation",)
    ).evaluation
    gains = {source: load_gains(args.model, source) for source in ("estimate", "oracle")}
    setup = LoopSetup(args.model)
    no_detector = tuple(n for n, e in variants.items() if not hasattr(e, "lstm"))
    res = run_loop_benchmark(setup, variants, gains, seeds, targets=LOOP_TARGETS, no_detector=no_detector)
    rows_ol, rows_loop = [], []
    for name, est in variants.items():
        rows_ol.append(open_loop_row(name, open_loop(est, trials, trial_set.fault_seed)))
        rows_loop.append(loop_row(name, res, frequency_table(setup, est, FREQS, seed=FREQ_SEED)))
    command = " ".join(f"--variant {v}" for v in args.variant)
    lines = [
        "## Estimator variants for closed-loop motion (issue 11, validation data)",
        "",
        f"- Date: {today()}; machine: {machine()} (shared with other jobs)",
        f"- Command: `python benchmarks/bench_loop_variants.py {command} --seeds {args.seeds}` "
        f"({(time.perf_counter() - start) / 60:.1f} min)",
        f"- Open loop: `splits.VALIDATION_TRIALS` ({trial_set.trials} x {trial_set.seconds:g} s, data seed "
        f"{trial_set.data_seed}, faults from seed {trial_set.fault_seed}), knee RMSE [deg] after 50 steps, "
        "faults on 30 %.",
        f"- In the loop: 30 s episodes on seeds {', '.join(map(str, seeds))}, faults on 30 % from 10 s, scored "
        "10-30 s; PID gains of `policies/pid_gains.toml` (the estimate's; `stiff` = the oracle's, kp 6). "
        f"Frequency response as in `bench_loop_accuracy.py` (episode seed {FREQ_SEED}).",
        "",
        "Open loop (with fault detection unless noted):",
        "",
        "| variant | Normal | Lost | Stretch | Offset | Deviation | without detection: Normal / Offset | "
        "Offset F1 | healthy false alarms | LSTM mu-hat RMSE, healthy babbling [kOhm] |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows_ol,
        "",
        "In the loop and by frequency (estimate RMSE [deg] unless noted; waypoints / sine):",
        "",
        "| variant | PID on the estimate, healthy | worst fault (waypoints) | stiff gains, healthy | "
        "oracle loop's trajectories | tracking: estimate's gains / stiff | false alarms in the loop | "
        "gain up to 0.7 Hz / largest lag [deg] | 1 Hz gain / phase | LSTM mu-hat RMSE [kOhm]: own loop (waypoints) "
        "/ oracle loop (sine) |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows_loop,
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        update_section(args.section, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
