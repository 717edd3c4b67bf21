"""The PID loop through the estimator under 30 % faults, per imputation of flagged readings (issue 13).

What a flagged reading becomes changes the closed loop more than the open-loop RMSE says: the LSTM's
mu (a free leg's prediction) damps the loop's 0.5 Hz ringing, the peers' reading does not. On the
validation episodes (for choosing ``replace``; the test episodes are the grid of ``make results``):

    python benchmarks/bench_world_loop.py [--model original] [--variants auto,peers,before,w6] [--seeds 6]
        [--first 1000] [--no-write]

A variant ``w<N>`` is the shipped estimator with the peer test's gate ``peer_width`` = N (its ``replace``
kept; ``w<N>-<replace>`` sets both); ``name=value`` sets detection options
(``peer_prior=0.5+peer_min=2``). ``--artifact NAME=PATH`` (repeatable) adds another trained estimator
as a variant NAME, as saved (for weighing retrained nets in the loop: issue 11). Besides tracking and
estimate error it counts the healthy readings the detector removed, and gives each variant's tracking minus
the first variant's, paired by episode, with its 95 % t-interval (per fault and over all five): two nets of one
recipe differ by some 0.4 deg here (RESULTS.md `short-window`), so a mean over a few episodes alone decides little.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from _results import machine, today, update_section
from testbed.experiments import tracking as T
from testbed.experiments.artifacts import load_estimator
from testbed.experiments.stats import Samples
from testbed.experiments.world import BEFORE_ISSUE_13
from testbed.splits import check_validation_episodes

FAULTS = ("none", "lost", "stretch", "offset", "deviation")


def variant(est, name: str):
    """The shipped estimator with ``replace`` = ``name``, the detector before issue 13 (``before``), or the
    peer test's gate width N (``w<N>``)."""
    if name == "before":
        return est.with_options(**BEFORE_ISSUE_13)
    if "=" in name:  # detection options, e.g. peer_prior=0.5 (several joined by "+")
        opts = dict(kv.split("=", 1) for kv in name.split("+"))
        return est.with_options(**{k: v if k == "replace" else float(v) for k, v in opts.items()})
    if name.startswith("w"):  # w<N> or w<N>-<replace>
        width, _, replace = name[1:].partition("-")
        return est.with_options(peer_width=float(width), **({"replace": replace} if replace else {}))
    return est.with_options(replace=name)


def paired_table(per_episode: dict[tuple[str, str], Samples], names: list[str]) -> list[str]:
    """Each variant's tracking minus the first variant's, paired by episode: mean [95 % t-interval] per fault,
    and over all five faults (each episode's mean over the faults)."""
    base = names[0]

    def overall(name: str) -> Samples:
        total = per_episode[(FAULTS[0], name)]
        for fault in FAULTS[1:]:
            total = total + per_episode[(fault, name)]
        return total * (1.0 / len(FAULTS))

    lines = [
        f"Tracking minus `{base}`'s, paired by episode [deg], mean [95 % t-interval] (negative: better):",
        "",
        "| variant | " + " | ".join(FAULTS) + " | all five |",
        "|---|" + "---|" * (len(FAULTS) + 1),
    ]
    for name in names[1:]:
        cells = [(per_episode[(f, name)] - per_episode[(f, base)]).interval().fmt() for f in FAULTS]
        cells.append((overall(name) - overall(base)).interval().fmt())
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original", choices=("original", "rflb", "six_muscle"))
    parser.add_argument("--variants", default="auto,peers,before")
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--first", type=int, default=1000, help="first episode seed (of the validation set)")
    parser.add_argument("--artifact", action="append", default=[], help="NAME=PATH: a trained estimator as a variant")
    parser.add_argument("--section", default="world-loop")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = tuple(range(args.first, args.first + args.seeds))
    try:
        check_validation_episodes(seeds, what="bench_world_loop")
    except ValueError as err:
        parser.error(str(err))
    model = args.model
    est = T.shipped_estimator(model)
    ctrl = T.load_controller("pid", model, source="estimate")
    names = [n for n in args.variants.split(",") if n]
    artifacts = {}
    for spec in args.artifact:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            parser.error(f"--artifact takes NAME=PATH, got {spec!r}")
        artifacts[name] = load_estimator(path, model)
        names.append(name)
    track, error, alarms, per_episode = {}, {}, {}, {}
    for fault in FAULTS:
        for name in names:
            e = artifacts[name] if name in artifacts else variant(est, name)
            rows = []
            for s in seeds:
                cfg = T.TrackConfig(model, "pid", "fd", fault, 0.3, seed=s)
                ep = T.run_episode(cfg, e, ctrl)
                after = ep.time > cfg.onset
                err = np.degrees(np.sqrt(np.mean((ep.estimate[after] - ep.true[after]) ** 2)))
                healthy = ~ep.fault_mask.astype(bool)
                rows.append((ep.rmse_deg(cfg.onset)[-1], err, 100 * np.mean(ep.zeroed.astype(bool)[healthy])))
            track[(fault, name)], error[(fault, name)], alarms[(fault, name)] = np.mean(rows, axis=0)
            per_episode[(fault, name)] = Samples({s: r[0] for s, r in zip(seeds, rows, strict=True)}, name)
            print(
                fault,
                name,
                f"tracking {track[(fault, name)]:.2f} estimate error {error[(fault, name)]:.2f}",
                flush=True,
            )
    head = "| variant | " + " | ".join(FAULTS) + " |"
    lines = [
        "## The PID loop per imputation of flagged readings (issue 13): validation episodes",
        "",
        f"- Date: {today()}; machine: {machine()}; shared with other jobs",
        "- Command: `python benchmarks/bench_world_loop.py"
        + (f" --model {model}" if model != "original" else "")
        + f" --variants {args.variants} --seeds {args.seeds} "
        f"--first {args.first}"
        + "".join(f" --artifact {a}" for a in args.artifact)
        + (f" --section {args.section}`" if args.section != "world-loop" else "`"),
        f"- `{model}`, PID on the estimate (fd), 30 % of the sensors faulty from the onset, validation episodes "
        f"{seeds[0]}-{seeds[-1]}; the shipped estimator with `replace` as named (*before*: the detector before "
        "issue 13, replace mu). Tracking RMSE of the true angle after the onset [deg], mean over episodes, and "
        "the estimate's own error there.",
        "",
        "Tracking:",
        "",
        head,
        "|---|" + "---|" * len(FAULTS),
        *(f"| {n} | " + " | ".join(f"{track[(f, n)]:.2f}" for f in FAULTS) + " |" for n in names),
        "",
        "Estimate error:",
        "",
        head,
        "|---|" + "---|" * len(FAULTS),
        *(f"| {n} | " + " | ".join(f"{error[(f, n)]:.2f}" for f in FAULTS) + " |" for n in names),
        "",
        "Healthy readings removed over the whole episode [%]:",
        "",
        head,
        "|---|" + "---|" * len(FAULTS),
        *(f"| {n} | " + " | ".join(f"{alarms[(f, n)]:.2f}" for f in FAULTS) + " |" for n in names),
    ]
    if len(names) > 1:
        lines += ["", *paired_table(per_episode, names)]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        update_section(args.section, text)


if __name__ == "__main__":
    main()
