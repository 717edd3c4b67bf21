"""Closed-loop accuracy of an estimator artifact (issue 11), with the ridge baseline as a reference row.

For every target kind of the env (steps, sine, waypoints), healthy and with each paper fault on 30 %
of the sensors from 10 s (scored 10-30 s, the tracking grid's protocol):

- estimate RMSE on the PID loop's own trajectories (PID on the estimate, the estimate's gains of
  `policies/pid_gains.toml`), with fault detection and (waypoints) without;
- estimate RMSE on trajectories of the PID on the true angle (oracle gains; the estimator fed the same
  excitations and readings: open-loop error on closed-loop motion);
- the PID on the estimate with the oracle's stiff gains (healthy): can the loop be stiff?
- the tracking RMSE of those loops, the detector's healthy false alarms in the loop and F1 under faults;
- the frequency response of estimate / true angle, 0.1-1.5 Hz (open-loop sinusoidal antagonist drive
  about a flexed posture, as `benchmarks/diagnose_loop.py` measures it).

Episode seeds come from `testbed.splits`: `--episodes validation` (selection runs; the first N of
`VALIDATION_EPISODES`, 100, 101, ...) or `--episodes test` (reports; the first N of `TEST_EPISODES`).
The reference row is `estimators.baselines.RidgeEstimator` fitted on the babbling the shipped estimator
is trained on (the proprioception and LSTM training sets of data seed 0, readings only, 20 steps,
ridge 1e-4): the issue's reference. Writes the `loop-accuracy-<episodes>` section of
benchmarks/RESULTS.md and `benchmarks/figures/loop_accuracy_<episodes>.png`.

    python benchmarks/bench_loop_accuracy.py [--artifact PATH] [--episodes validation|test]
        [--seeds N] [--quick] [--no-reference] [--gains-file TOML] [--section NAME] [--no-write]

`--gains-file` scores an older estimator with the gains that were tuned for it; `--section` writes
another section (and figure), e.g. a reference row of that older estimator.

`--quick` (2 seeds) takes about 2 minutes on 2 cores; the default 5 seeds about 5.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from _results import machine, today, update_section
from estimators.baselines import RidgeEstimator
from policies.pid import GAINS_FILE, load_gains
from testbed import splits
from testbed.datasets import DatasetConfig, build_datasets
from testbed.envs import TARGET_KINDS
from testbed.experiments.artifacts import layout_for_model
from testbed.experiments.loop_accuracy import (
    LOOP_FAULTS,
    LoopResults,
    LoopSetup,
    frequency_goal,
    frequency_table,
    run_loop_benchmark,
)
from testbed.experiments.training import load_estimator
from testbed.models import load_model

FIGURES = Path(__file__).with_name("figures")
REFERENCE = "ridge (reference)"
FREQ_SEEDS = {"validation": 199, "test": 5019}  # one episode seed of each set for the sinusoidal drive


def reference_ridge(model: str, data_dir: str, use_inputs: bool = False) -> RidgeEstimator:
    """The issue's reference: ridge over 20 steps of the readings, fitted on the training babbling
    (``use_inputs``: over 20 steps of the excitations too)."""
    data = build_datasets(DatasetConfig(model), data_dir, progress=False, purposes=("proprioception", "lstm"))
    recs = data.train_val("proprioception")[0] + data.train_val("lstm")[0]
    spec = load_model(model)
    return RidgeEstimator.fit(
        [r.readings for r in recs],
        [r.angles for r in recs],
        layout_for_model(model),
        u=[r.u for r in recs],
        window=20,
        ridge=1e-4,
        use_inputs=use_inputs,
        joint_names=spec.joint_names,
        angle_limits=spec.limits,
    )


def _cell(res: LoopResults, key: tuple, metric: str = "estimate_rmse") -> str:
    m, s = res.mean(key, metric)
    return "—" if np.isnan(m) else f"{m:.2f} ± {s:.2f}"


def loop_tables(res: LoopResults, names: list[str], seeds: tuple[int, ...]) -> list[str]:
    """Markdown tables: estimate RMSE and tracking RMSE per (estimator, loop, target) x fault."""
    loops = [
        ("estimate", True, "PID on the estimate, with detection"),
        ("estimate", False, "PID on the estimate, without detection"),
        ("shadow", True, "PID on the true angle (estimator in the shadow), with detection"),
        ("stiff", True, "PID on the estimate, oracle's stiff gains, with detection"),
    ]
    head = "| estimator | loop | target | " + " | ".join(LOOP_FAULTS) + " |"
    rule = "|---|---|---|" + "---|" * len(LOOP_FAULTS)
    out = []
    for metric, title in (("estimate_rmse", "Estimate RMSE [deg]"), ("tracking_rmse", "Tracking RMSE [deg]")):
        out += [
            f"**{title}**, after the onset (10-30 s), mean ± std over seeds {seeds[0]}-{seeds[-1]}:",
            "",
            head,
            rule,
        ]
        for name in names:
            for loop, fd, label in loops:
                for target in TARGET_KINDS:
                    if not any(res.scores.get((name, loop, fd, target, f)) for f in LOOP_FAULTS):
                        continue
                    if metric == "tracking_rmse" and loop == "shadow" and name != names[0]:
                        continue  # the oracle loop's tracking does not depend on the estimator
                    cells = [_cell(res, (name, loop, fd, target, f), metric) for f in LOOP_FAULTS]
                    who = "(any)" if metric == "tracking_rmse" and loop == "shadow" else name
                    if name == REFERENCE:
                        label = label.replace(", with detection", " (no detector)")
                    out.append(f"| {who} | {label} | {target} | " + " | ".join(cells) + " |")
        out.append("")
    return out


def detection_table(res: LoopResults, names: list[str]) -> list[str]:
    """Healthy false alarms and F1 under faults, PID on the estimate with detection (all targets pooled)."""
    out = ["| estimator | healthy false alarms | " + " | ".join(f"F1 {f}" for f in LOOP_FAULTS[1:]) + " |"]
    out.append("|---|---|" + "---|" * (len(LOOP_FAULTS) - 1))
    for name in names:
        fa = [s.false_alarms for t in TARGET_KINDS for s in res.scores.get((name, "estimate", True, t, "none"), [])]
        f1 = []
        for f in LOOP_FAULTS[1:]:
            v = [s.f1 for t in TARGET_KINDS for s in res.scores.get((name, "estimate", True, t, f), [])]
            v = [x for x in v if np.isfinite(x)]
            f1.append(f"{np.mean(v):.3f}" if v else "—")
        out.append(f"| {name} | {100 * np.mean(fa):.2f} % | " + " | ".join(f1) + " |")
    return out


def mu_lines(res: LoopResults, names: list[str]) -> list[str]:
    """The LSTM's mu-hat error on the healthy readings of loop motion (what replaces a flagged reading)."""
    out = [
        "**LSTM mu-hat** RMSE against the healthy readings [kOhm], healthy episodes, after the onset "
        "(mean over seeds; the readings' own noise included):",
        "",
        "| estimator | loop | " + " | ".join(TARGET_KINDS) + " |",
        "|---|---|" + "---|" * len(TARGET_KINDS),
    ]
    for name in names:
        for loop, label in (("estimate", "PID on the estimate"), ("shadow", "PID on the true angle")):
            cells = [res.mean((name, loop, True, t, "none"), "mu_rmse")[0] for t in TARGET_KINDS]
            if all(np.isnan(cells)):
                continue
            out.append(f"| {name} | {label} | " + " | ".join(f"{c:.3f}" for c in cells) + " |")
    return out


def goals(res: LoopResults, name: str, freq: list) -> list[str]:
    """The issue's estimator goals, met or missed with the numbers."""

    def value(target: str, fault: str) -> float:
        return res.mean((name, "estimate", True, target, fault), "estimate_rmse")[0]

    def others(fault: str) -> str:
        return ", ".join(f"{t} {value(t, fault):.2f}" for t in TARGET_KINDS if t != "waypoints")

    # Judged on waypoints, the target of the measurement and of the tracking grid; the other
    # target kinds are quoted beside (steps make the fastest motion: a jump every few seconds).
    lines = []
    healthy = value("waypoints", "none")
    lines.append(
        f"- Estimate RMSE on the loop's own trajectories (waypoints), healthy, with detection: {healthy:.2f} deg "
        f"(goal <= 2.5): **{'met' if healthy <= 2.5 else 'missed'}** ({others('none')})."
    )
    for f in LOOP_FAULTS[1:]:
        v = value("waypoints", f)
        lines.append(
            f"- Same with {f} on 30 %: {v:.2f} deg (goal <= 3.5): **{'met' if v <= 3.5 else 'missed'}** ({others(f)})."
        )
    lo, hi, lag = frequency_goal(freq)
    ok = 0.8 <= lo and hi <= 1.25 and lag <= 45
    lines.append(
        f"- Frequency response up to 0.7 Hz: gain {lo:.2f}-{hi:.2f}, largest lag {lag:.0f} deg (goal gain within "
        f"0.8-1.25, lag <= 45 deg): **{'met' if ok else 'missed'}**."
    )
    fa = np.mean(
        [s.false_alarms for t in TARGET_KINDS for s in res.scores.get((name, "estimate", True, t, "none"), [])]
    )
    lines.append(
        f"- Healthy false alarms in the loop: {100 * fa:.2f} % (goal < 1 %): **{'met' if fa < 0.01 else 'missed'}**."
    )
    return lines


def plot(freqs: dict[str, list], path: Path, title: str) -> Path:
    """Gain and phase of estimate / true angle against frequency, one line per estimator."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.io import atomic_save

    fig, (ag, ap) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, rows in freqs.items():
        f = [r[0] for r in rows]
        ag.plot(f, [r[2] for r in rows], "o-", label=name)
        ap.plot(f, [r[3] for r in rows], "o-", label=name)
    for ax, band in ((ag, (0.8, 1.25)), (ap, (-45, 45))):
        ax.axhspan(*band, color="g", alpha=0.1, label="goal band")
        ax.axvline(0.7, color="k", lw=0.8, ls=":")
    ag.set_ylabel("gain estimate / true")
    ap.set_ylabel("phase [deg]")
    ap.set_xlabel("frequency [Hz]")
    ag.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="original")
    ap.add_argument("--artifact", default=None)
    ap.add_argument("--episodes", choices=("validation", "test"), default="validation")
    ap.add_argument("--seeds", type=int, default=5, help="episode seeds per cell")
    ap.add_argument("--quick", action="store_true", help="2 seeds (a few minutes)")
    ap.add_argument("--no-reference", action="store_true", help="skip the ridge reference row")
    ap.add_argument("--data", default=None, help="cache of the reference's training babbling")
    ap.add_argument("--gains-file", default=None, help="PID gains file (default: policies/pid_gains.toml)")
    ap.add_argument("--section", default=None, help="RESULTS.md section (default: loop-accuracy-<episodes>)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    section = args.section or f"loop-accuracy-{args.episodes}"
    torch.set_num_threads(1)
    start = time.perf_counter()
    artifact = args.artifact or f"testbed/data/estimator_{args.model}.pt"
    n = 2 if args.quick else args.seeds
    seeds = splits.episode_set(args.episodes).first(n)
    freq_seed = FREQ_SEEDS[args.episodes]
    if args.episodes == "validation":
        splits.check_selection(episodes=(*seeds, freq_seed), what="bench_loop_accuracy --episodes validation")
    estimators = {"estimator": load_estimator(artifact, args.model)}
    if not args.no_reference:
        estimators[REFERENCE] = reference_ridge(args.model, args.data or f"runs/data/{args.model}")
    gains_file = args.gains_file or GAINS_FILE
    gains = {source: load_gains(args.model, source, gains_file) for source in ("estimate", "oracle")}
    setup = LoopSetup(args.model)
    res = run_loop_benchmark(setup, estimators, gains, seeds, no_detector=(REFERENCE,))
    freqs = {name: frequency_table(setup, est, seed=freq_seed) for name, est in estimators.items()}
    names = list(estimators)
    lines = [
        f"## Closed-loop accuracy of the estimator ({args.episodes} episodes, issue 11)",
        "",
        f"- Date: {today()}; machine: {machine()} (shared with other jobs)",
        f"- Command: `python benchmarks/bench_loop_accuracy.py --artifact {artifact} --episodes {args.episodes} "
        f"--seeds {n}"
        + (f" --gains-file {args.gains_file}" if args.gains_file else "")
        + (f" --section {args.section}" if args.section else "")
        + f"` ({(time.perf_counter() - start) / 60:.1f} min)",
        f"- `estimator` = `{artifact}`; `{REFERENCE}` = `estimators.baselines.RidgeEstimator` over 20 steps of the "
        "readings, fitted on the training babbling (no fault detection). Episodes of 30 s, episode seeds "
        f"{', '.join(map(str, seeds))} (`splits.{args.episodes.upper()}_EPISODES`); the fault hits 30 % of the "
        "sensors at 10 s; every score is taken over 10-30 s. "
        f"PID gains: `{args.gains_file or 'policies/pid_gains.toml'}`.",
        "",
        *loop_tables(res, names, seeds),
        "**Detector in the loop** (PID on the estimate, with detection, the three targets pooled):",
        "",
        *detection_table(res, names),
        "",
        f"**Frequency response** of estimate / true angle (open loop, sinusoidal antagonist drive about a flexed "
        f"posture, 40 s per frequency, first 10 s left out, episode seed {freq_seed}):",
        "",
        "| frequency [Hz] | true amplitude [deg] | " + " | ".join(f"{nm}: gain / phase" for nm in names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for i, row in enumerate(freqs[names[0]]):
        cells = [f"{freqs[nm][i][2]:.2f} / {freqs[nm][i][3]:+.0f}" for nm in names]
        lines.append(f"| {row[0]:g} | {row[1]:.1f} | " + " | ".join(cells) + " |")
    if not args.no_write:
        png = plot(freqs, FIGURES / f"{section.replace('-', '_')}.png", f"{artifact}: estimate / true angle")
        lines += ["", f"![frequency response](figures/{png.name})"]
    lines += ["", *mu_lines(res, names), "", "Goals (issue 11) for `estimator`:", ""]
    lines += goals(res, "estimator", freqs["estimator"])
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        update_section(section, body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
