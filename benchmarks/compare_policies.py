"""SB3 policies side by side with the PID in the loop, on validation episodes (for choosing which policy ships).

Every controller runs the tracking grid's episodes on validation seeds (default 100-109): waypoints, the
shipped estimator with fault detection, healthy and each paper fault on 30 % of the sensors from 10 s.
Per controller and fault, means over the episodes after the onset: the tracking RMSE, the estimate's RMSE
(how well the estimator follows the motion this controller makes), the rms change of the excitations per
step, and each muscle's mean excitation (healthy episodes). A fault's cost is its tracking RMSE less the
healthy one; issue 14's goal is each policy cost within +0.5 deg of the PID's.

    python benchmarks/compare_policies.py --policy NAME=PATH [--policy ...] [--seeds 10] [--first 100]
        [--section policy-compare] [--no-write]

``pid`` (the shipped estimate gains) and ``shipped`` (``testbed/data/policy_ppo_original.zip``) are always
the first rows; a PATH is a ``policy.zip`` of `softleg train-policy` with its ``.vecnormalize.pkl``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from _results import machine, today, update_section
from testbed.experiments import tracking as T
from testbed.splits import check_validation_episodes

FAULTS = ("none", "lost", "stretch", "offset", "deviation")
MODEL = "original"


def score(controller, algo: str, seeds: tuple[int, ...], estimator, bar) -> dict[str, dict[str, float]]:
    """Per fault: tracking and estimate RMSE after the onset [deg], rms excitation change, mean excitations."""
    out = {}
    for fault in FAULTS:
        track, est, change, means = [], [], [], []
        for seed in seeds:
            cfg = T.TrackConfig(MODEL, algo, "fd", fault, 0.3, seed=seed)
            ep = T.run_episode(cfg, estimator, controller)
            after = ep.time >= cfg.onset
            track.append(float(np.mean(ep.rmse_deg(cfg.onset))))
            est.append(float(np.degrees(np.sqrt(np.mean((ep.estimate[after] - ep.true[after]) ** 2)))))
            change.append(float(np.sqrt(np.mean(np.diff(ep.action[after], axis=0) ** 2))))
            means.append(ep.action[after].mean(axis=0))
            bar.update()
        out[fault] = {
            "track": float(np.mean(track)),
            "estimate": float(np.mean(est)),
            "change": float(np.mean(change)),
            "muscles": np.mean(means, axis=0).tolist(),
        }
    return out


def _shown(path: str) -> str:
    """``path`` relative to the checkout when it lies inside it (reports name no machine's folders)."""
    root = Path(__file__).resolve().parents[1]
    full = Path(path).resolve()
    return str(full.relative_to(root)) if full.is_relative_to(root) else path


def report(rows: dict[str, dict], paths: dict[str, str], seeds: tuple[int, ...], command: str, minutes: float) -> str:
    from testbed.models import load_model

    muscles = load_model(MODEL).muscle_names
    pid = rows["pid"]
    lines = [
        "## SB3 policies against the PID in the loop (issue 14): validation episodes",
        "",
        f"- Date: {today()}; machine: {machine()}; {minutes:.1f} min",
        f"- Command: `{command}`",
        f"- Episodes: validation seeds {seeds[0]}-{seeds[-1]} (`splits.VALIDATION_EPISODES`), waypoints, 30 s, the "
        "shipped estimator with fault detection; faults on 30 % of the sensors from 10 s. Means over the episodes "
        "after the onset. Cost: a fault's tracking RMSE less the healthy one; the goal is each policy cost within "
        "+0.5 deg of the PID's.",
        "- Controllers: " + "; ".join(f"`{name}` {path}" for name, path in paths.items()),
        "",
        "**Tracking RMSE [deg] (fault cost)**",
        "",
        "| controller | " + " | ".join(FAULTS) + " | cost minus the PID's, worst |",
        "|---|" + "---|" * (len(FAULTS) + 1),
    ]
    for name, row in rows.items():
        healthy = row["none"]["track"]
        cells = [f"{healthy:.2f}"]
        worst = -np.inf
        for fault in FAULTS[1:]:
            cost = row[fault]["track"] - healthy
            worst = max(worst, cost - (pid[fault]["track"] - pid["none"]["track"]))
            cells.append(f"{row[fault]['track']:.2f} ({cost:+.2f})")
        lines.append(f"| {name} | " + " | ".join(cells) + (" | |" if name == "pid" else f" | {worst:+.2f} |"))
    lines += [
        "",
        "**The estimate's RMSE on the controller's own motion [deg], and the rms excitation change per step**",
        "",
        "| controller | " + " | ".join(FAULTS) + " | excitation change (healthy) |",
        "|---|" + "---|" * (len(FAULTS) + 1),
    ]
    for name, row in rows.items():
        cells = [f"{row[f]['estimate']:.2f}" for f in FAULTS]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {row['none']['change']:.3f} |")
    lines += [
        "",
        "**Mean excitation per muscle after the onset, healthy episodes**",
        "",
        "| controller | " + " | ".join(muscles) + " |",
        "|---|" + "---|" * len(muscles),
    ]
    for name, row in rows.items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.3f}" for v in row["none"]["muscles"]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", action="append", default=[], help="NAME=PATH of a PPO policy.zip (repeatable)")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first", type=int, default=100, help="first validation episode seed")
    parser.add_argument("--section", default="policy-compare", help="RESULTS.md section")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    pairs = [("pid", None), ("shipped", None)]
    for item in args.policy:
        name, sep, path = item.partition("=")
        if not sep or not name or not path or name in ("pid", "shipped"):
            parser.error(f"--policy takes NAME=PATH with a NAME other than pid and shipped, got {item!r}")
        pairs.append((name, path))
    seeds = tuple(range(args.first, args.first + args.seeds))
    try:
        check_validation_episodes(seeds, what="benchmarks/compare_policies.py")
        controllers = {
            name: T.load_controller("pid" if name == "pid" else "ppo", MODEL, path) for name, path in pairs
        }  # a bad file fails here, before the episodes
    except ValueError as err:
        parser.error(str(err))
    torch.set_num_threads(1)
    estimator = T.shipped_estimator(MODEL)
    t0 = time.perf_counter()
    rows = {}
    with tqdm(total=len(pairs) * len(FAULTS) * len(seeds), desc="policies", unit="episode") as bar:
        for name, _ in pairs:
            rows[name] = score(controllers[name], "pid" if name == "pid" else "ppo", seeds, estimator, bar)
    minutes = (time.perf_counter() - t0) / 60
    shown = {
        "pid": "the shipped estimate gains (`policies/pid_gains.toml`)",
        "shipped": "`testbed/data/policy_ppo_original.zip`",
    }
    shown.update({name: f"`{_shown(path)}`" for name, path in pairs[2:]})
    extra = "".join(f" --policy {name}={_shown(path)}" for name, path in pairs[2:])
    command = f"python benchmarks/compare_policies.py{extra} --seeds {args.seeds} --first {args.first}"
    if args.section != "policy-compare":
        command += f" --section {args.section}"
    text = report(rows, shown, seeds, command, minutes)
    print(text)
    if not args.no_write:
        update_section(args.section, text)


if __name__ == "__main__":
    main()
