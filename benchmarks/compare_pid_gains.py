"""Estimate gains side by side in the PID loop, on validation episodes (for choosing what `tune_pid.py` wrote).

`tune_pid.py` scores its candidates on the tuning seeds 1000-1003; before a new ``[<model>.estimate]`` table
ships it is weighed against the shipped one on other validation episodes (default 100-109): waypoints, the
shipped estimator with fault detection, healthy and each paper fault on 30 % of the sensors from 10 s (the
tracking grid's episodes, on validation seeds). Tracking RMSE after the onset, mean over the episodes.

    python benchmarks/compare_pid_gains.py --model original --gains new=runs/tune/pid_gains.toml [--seeds 10]
        [--first 100] [--section pid-retune-original] [--no-write]

``shipped`` (``policies/pid_gains.toml``) is always the first row.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from _results import machine, today, update_section
from policies.pid import GAINS_FILE, PIDController, load_gains
from testbed.experiments import tracking as T
from testbed.splits import check_validation_episodes

FAULTS = ("none", "lost", "stretch", "offset", "deviation")


def score(model: str, gains_file: str, seeds: tuple[int, ...], estimator, bar) -> dict[str, float]:
    """Mean tracking RMSE [deg] after the onset per fault of the PID with the estimate gains of ``gains_file``."""
    controller = PIDController(model, load_gains(model, "estimate", gains_file))
    out = {}
    for fault in FAULTS:
        errors = []
        for seed in seeds:
            episode = T.run_episode(T.TrackConfig(model, "pid", "fd", fault, 0.3, seed=seed), estimator, controller)
            errors.append(float(np.mean(episode.rmse_deg(episode.config.onset))))
            bar.update()
        out[fault] = float(np.mean(errors))
    return out


def _shown(path: str) -> str:
    """``path`` relative to the checkout when it lies inside it (reports name no machine's folders)."""
    root = Path(__file__).resolve().parents[1]
    full = Path(path).resolve()
    return str(full.relative_to(root)) if full.is_relative_to(root) else path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original", choices=("original", "rflb", "six_muscle"))
    parser.add_argument("--gains", action="append", default=[], help="NAME=PATH of a gains file (repeatable)")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first", type=int, default=100, help="first validation episode seed")
    parser.add_argument("--section", default=None, help="RESULTS.md section (default pid-retune-<model>)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    pairs = [("shipped", str(GAINS_FILE))]
    for item in args.gains:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            parser.error(f"--gains takes NAME=PATH, got {item!r}")
        pairs.append((name, path))
    for _, path in pairs:  # a bad file fails here, before the episodes
        load_gains(args.model, "estimate", path)
    seeds = tuple(range(args.first, args.first + args.seeds))
    try:
        check_validation_episodes(seeds, what="benchmarks/compare_pid_gains.py")
    except ValueError as err:
        parser.error(str(err))
    torch.set_num_threads(1)
    estimator = T.shipped_estimator(args.model)
    t0 = time.perf_counter()
    with tqdm(total=len(pairs) * len(FAULTS) * len(seeds), desc="PID gains", unit="episode") as bar:
        rows = {name: score(args.model, path, seeds, estimator, bar) for name, path in pairs}
    minutes = (time.perf_counter() - t0) / 60
    lines = [
        f"## Estimate gains weighed in the PID loop, `{args.model}` (validation)",
        "",
        f"- Date: {today()}; machine: {machine()}; 1 torch thread ({minutes:.1f} min)",
        f"- Command: `python benchmarks/compare_pid_gains.py --model {args.model} "
        + " ".join(f"--gains {n}={p}" for n, p in pairs[1:])
        + f" --seeds {args.seeds} --first {args.first}`",
        f"- Validation episodes {seeds[0]}-{seeds[-1]}, waypoints, the shipped estimator with fault detection, "
        "each paper fault on 30 % of the sensors from 10 s; tracking RMSE [deg] after the onset, mean over the "
        "episodes.",
        "",
        "| gains | file | " + " | ".join(FAULTS) + " | mean |",
        "|---|---|" + "---|" * (len(FAULTS) + 1),
    ]
    for name, path in pairs:
        cells = " | ".join(f"{rows[name][f]:.2f}" for f in FAULTS)
        lines.append(f"| {name} | `{_shown(path)}` | {cells} | {np.mean(list(rows[name].values())):.2f} |")
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        update_section(args.section or f"pid-retune-{args.model}", body)


if __name__ == "__main__":
    main()
