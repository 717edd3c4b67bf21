"""A short-window TDFNN handed over to the shipped one (issue 11): open loop, loop, frequency, the world.

    python benchmarks/bench_handover.py [--short PATH] [--holds 0,5,10,20] [--gains NAME=FILE ...]
        [--parts open,freq,world,loop,step] [--no-write]

Weighs the two-net estimator (``GracefulDegradationEstimator.short_tdfnn``) against the shipped `original`
estimator's 2 s TDFNN alone (its short net set aside: the row ``2 s net``, the estimator shipped before the
hand-over). The short net is the shipped artifact's own, or with ``--short`` the TDFNN of the artifact PATH: one
trained with the shipped recipe and a short window (the ``short/estimator.pt`` of ``softleg train ...
--short-window 3``, or that recipe's whole run with the window overridden), on the same data, so both nets share
one normaliser; that candidate is written to ``runs/handover/original_handover.pt``. Validation data only:

- ``open``: knee RMSE with detection on the held-out validation trials (Table 2's cells, Consecutive and its
  segments, the Offset sweep at 50 / 80 / 90 %), for each ``handover_hold`` of ``--holds``;
- ``freq``: the frequency response of the healthy estimate (``loop_accuracy.frequency_table``, seed 199);
- ``world``: the validation held and loaded trials (``testbed.experiments.world``), RMSE during and outside;
- ``loop``: the PID loop on the estimate, healthy and each 30 % paper fault from 10 s, tracking after the
  onset paired by episode against the 2 s net alone, on the tuning seeds 1000-1003 and on validation
  episodes 100-109 (``compare_pid_gains.py``'s set); the shipped gains, and each ``--gains`` file with the
  hand-over;
- ``step``: CPU time of the streaming ``step`` (median / p99 over the first validation trial, one thread).

The section ``handover`` of RESULTS.md is written only when every part ran.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from bench_world_loop import FAULTS, paired_table

from _results import chosen_parts, section, update_section
from estimators import load_artifact, save_artifact
from policies.pid import GAINS_FILE, PIDController, load_gains
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import tracking as T
from testbed.experiments import world as W
from testbed.experiments.evaluation import evaluate, paper_scenarios, sweep_scenarios
from testbed.experiments.loop_accuracy import LoopSetup, frequency_goal, frequency_table
from testbed.experiments.stats import Samples
from testbed.splits import check_validation_episodes, trial_set

PARTS = ("open", "freq", "world", "loop", "step")
EPISODES = {"tuning seeds 1000-1003": tuple(range(1000, 1004)), "validation 100-109": tuple(range(100, 110))}
FREQS = (0.1, 0.3, 0.5, 0.6, 0.7, 0.85, 1.0, 1.5)
OUT = Path("runs/handover/original_handover.pt")


def build(short_path: str | None) -> tuple:
    """(the shipped 2 s net alone, hand-over) estimators; a hand-over with another short net is also written to
    ``OUT``."""
    shipped = load_artifact(DATA_DIR / "estimator_original.pt")
    main = shipped.with_short_tdfnn(None)
    if short_path is None:
        if shipped.short_tdfnn is None:
            raise SystemExit("the shipped original estimator has no short net: pass --short PATH")
        return main, shipped
    short = load_artifact(short_path, expected_layout=main.layout)
    both = main.with_short_tdfnn(short.tdfnn)  # refuses a net trained with another normaliser
    save_artifact(OUT, both, {"short_source": str(short_path), "short_window": short.tdfnn.window})
    return main, both


def validation_trials(model: str = "original"):
    ts = trial_set("validation")
    cfg = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    data = build_datasets(cfg, Path(f"runs/data/{model}"), workers=1, progress=False, purposes=("evaluation",))
    return ts, data.evaluation


def open_loop(variants: dict, model: str = "original") -> list[str]:
    ts, trials = validation_trials(model)
    scen = paper_scenarios() + [s for s in sweep_scenarios() if s.name.endswith(("_50", "_80", "_90"))]
    table, names = {}, None
    for name, est in variants.items():
        cells: dict[str, list[float]] = {}
        for r in evaluate(est, trials, scen, fault_seed=ts.fault_seed, both=False):
            cells.setdefault(r.scenario, []).append(float(np.atleast_1d(r.rmse_deg)[-1]))
            for seg, v in r.segment_rmse_deg.items():
                cells.setdefault(f"C: {seg}", []).append(float(np.atleast_1d(v)[-1]))
        names = names or list(cells)
        table[name] = {n: float(np.mean(cells[n])) for n in names}
        print("open", name, " ".join(f"{table[name][n]:.2f}" for n in names), flush=True)
    base = next(iter(table))
    worst = {k: max(v[n] - table[base][n] for n in names) for k, v in table.items()}
    return [
        f"Open loop, knee RMSE with detection on the validation trials ({len(trials)} x {ts.seconds:g} s, fault seed "
        f"{ts.fault_seed}) [deg]; *C:* the Consecutive trial's segments; last column: the largest cell minus the "
        "first row's:",
        "",
        "| estimator | " + " | ".join(n.replace("_", " ") for n in names) + " | worst cell |",
        "|---|" + "---|" * (len(names) + 1),
        *(f"| {k} | " + " | ".join(f"{v[n]:.2f}" for n in names) + f" | {worst[k]:+.2f} |" for k, v in table.items()),
    ]


def frequency(variants: dict, model: str = "original") -> list[str]:
    lines = [
        "Frequency response of the healthy estimate (seed 199), gain / lag [deg] per frequency [Hz]:",
        "",
        "| estimator | " + " | ".join(f"{f:g}" for f in FREQS) + " | gain up to 0.7 Hz / largest lag |",
        "|---|" + "---|" * (len(FREQS) + 1),
    ]
    for name, est in variants.items():
        rows = frequency_table(LoopSetup(model=model), est, FREQS, seed=199)
        lo, hi, lag = frequency_goal(rows)
        cells = " | ".join(f"{r[2]:.2f} / {-r[3]:.0f}" for r in rows)
        lines.append(f"| {name} | {cells} | {lo:.2f}-{hi:.2f} / {lag:.0f} |")
        print(lines[-1], flush=True)
    return lines


def world(variants: dict, model: str = "original") -> list[str]:
    ts = trial_set("validation")
    lines = [
        "The world acting on the leg (validation held and loaded trials), knee RMSE with detection [deg]:",
        "",
        "| estimator | held: during / outside | loaded: during / outside |",
        "|---|---|---|",
    ]
    got: dict[str, list[str]] = {name: [] for name in variants}
    for kind in W.WORLD_KINDS:
        recs = W.world_trials(W.WorldConfig(model, kind), ts, Path(f"runs/data/{model}"), progress=False)
        rows = W.world_rows(variants, recs, kind, progress=False)
        for name in variants:
            rs = [r for r in rows if r["variant"] == name]
            got[name].append(
                f"{np.mean([r['rmse_during'] for r in rs]):.2f} / {np.mean([r['rmse_outside'] for r in rs]):.2f}"
            )
    lines += [f"| {name} | " + " | ".join(cells) + " |" for name, cells in got.items()]
    print("\n".join(lines[-len(got) :]), flush=True)
    return lines


def loop(pairs: dict, model: str = "original") -> list[str]:
    """``pairs``: name -> (estimator, gains file)."""
    lines = []
    for label, seeds in EPISODES.items():
        check_validation_episodes(seeds, what="bench_handover")
        track, error, per_episode = {}, {}, {}
        for name, (est, gains) in pairs.items():
            ctrl = PIDController(model, load_gains(model, "estimate", gains))
            for fault in FAULTS:
                rows = {}
                for s in seeds:
                    cfg = T.TrackConfig(model, "pid", "fd", fault, 0.3, seed=s)
                    ep = T.run_episode(cfg, est, ctrl)
                    after = ep.time > cfg.onset
                    err = float(np.degrees(np.sqrt(np.mean((ep.estimate[after] - ep.true[after]) ** 2))))
                    rows[s] = (ep.rmse_deg(cfg.onset)[-1], err)
                track[(fault, name)] = np.mean([r[0] for r in rows.values()])
                error[(fault, name)] = np.mean([r[1] for r in rows.values()])
                per_episode[(fault, name)] = Samples({s: r[0] for s, r in rows.items()}, name)
            print("loop", label, name, " ".join(f"{track[(f, name)]:.2f}" for f in FAULTS), flush=True)
        names = list(pairs)
        head = "| estimator, gains | " + " | ".join(FAULTS) + " |"
        lines += [
            f"PID loop, {label}: tracking after the onset / the estimate's own error there [deg]:",
            "",
            head,
            "|---|" + "---|" * len(FAULTS),
            *(
                f"| {n} | " + " | ".join(f"{track[(f, n)]:.2f} / {error[(f, n)]:.2f}" for f in FAULTS) + " |"
                for n in names
            ),
            "",
            *paired_table(per_episode, names),
            "",
        ]
    return lines[:-1]


def step_cost(variants: dict) -> list[str]:
    _, trials = validation_trials()
    trial = trials[0]
    lines = [
        f"CPU time of `step` [ms], median / p99 over the first validation trial ({len(trial.u)} steps) x 3 rounds, "
        "interleaved, one thread:",
        "",
        "| estimator | median | p99 |",
        "|---|---|---|",
    ]
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(3):
        for name, est in variants.items():
            est.reset()
            for t in range(len(trial.u)):
                t0 = time.process_time_ns()
                est.step(trial.u[t], trial.readings[t])
                times[name].append((time.process_time_ns() - t0) / 1e6)
    for name, ts in times.items():
        lines.append(f"| {name} | {np.median(ts):.3f} | {np.percentile(ts, 99):.3f} |")
    print("\n".join(lines[-len(times) :]), flush=True)
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", default=None, help="artifact whose TDFNN is the short net (default: shipped)")
    parser.add_argument("--holds", default="0,5,10,20", help="handover_hold values weighed open loop")
    parser.add_argument("--gains", action="append", default=[], help="NAME=FILE: more PID gains for the hand-over")
    parser.add_argument("--parts", default=",".join(PARTS))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    parts = chosen_parts(parser, args.parts, PARTS)
    torch.set_num_threads(1)
    shipped, both = build(args.short)
    hold = both.config.handover_hold
    pair = {"2 s net": shipped, f"hand-over (hold {hold})": both}
    blocks = []
    if "open" in parts:
        holds = [int(h) for h in args.holds.split(",") if h]
        blocks.append(open_loop({"2 s net": shipped, **{f"hand-over, hold {h}": both.with_options(handover_hold=h)
                                                        for h in holds}}))  # fmt: skip
    if "freq" in parts:
        blocks.append(frequency(pair))
    if "world" in parts:
        blocks.append(world(pair))
    if "loop" in parts:
        pairs = {"2 s net, shipped gains": (shipped, GAINS_FILE), "hand-over, shipped gains": (both, GAINS_FILE)}
        for spec in args.gains:
            name, sep, path = spec.partition("=")
            if not sep or not name or not path:
                parser.error(f"--gains takes NAME=FILE, got {spec!r}")
            pairs[f"hand-over, {name}"] = (both, path)
        blocks.append(loop(pairs))
    if "step" in parts:
        blocks.append(step_cost(pair))
    command = "python benchmarks/bench_handover.py" + ("" if args.short is None else f" --short {args.short}")
    command += "".join(f" --gains {g}" for g in args.gains)
    if args.holds != "0,5,10,20":
        command += f" --holds {args.holds}"
    text = section(
        "A short-window TDFNN handed over to the 2 s one (issue 11): validation",
        command,
        [
            "- The shipped `original` estimator's 2 s TDFNN with "
            + ("its own short net" if args.short is None else f"the TDFNN of `{args.short}` as its short net")
            + f" (window {both.short_tdfnn.window}); `handover_tau` {both.config.handover_tau:g} s, "
            f"`handover_rise` {both.config.handover_rise:g} s, `handover_hold` {hold} steps unless named. "
            "Validation data only."
        ],
        blocks,
    )
    print(text)
    if not args.no_write and parts == list(PARTS):
        update_section("handover", text)


if __name__ == "__main__":
    main()
