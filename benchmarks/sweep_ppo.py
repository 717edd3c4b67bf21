"""Which PPO settings `softleg train-policy` starts from (issue 14): short runs of each variant, on validation.

Each variant trains PPO for ``--timesteps`` (300k: the shipped run's validation curve is flat within
about 0.5 deg from there) on the batched vector env through the shipped estimator with random faults,
seed 0, validating every 50k steps on the first 10 ``VALIDATION_EPISODES`` (the train-policy
callback). The variants change one or two settings over ``previous`` (the defaults before this sweep:
``n_steps`` 128, ``batch_size`` 256, SB3's defaults otherwise); nothing here reads a test episode. A
variant whose run folder under ``--out`` already holds its last evaluation is not trained again, so an
interrupted sweep resumes where it stopped (a half-run variant from its last checkpoint).

    python benchmarks/sweep_ppo.py [--variants previous,lstd,...] [--timesteps 300000] [--out runs/sweep] [--no-write]

Writes the ``ppo-sweep`` section of RESULTS.md: validation return and tracking RMSE (whole episode) of
each variant at every evaluation, and the best.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from _results import machine, today, update_section
from policies import training_run
from policies.sb3 import PolicyTrainConfig, train_policy

PREVIOUS = {"n_steps": 128, "batch_size": 256, "policy_kwargs": {}}  # SB3 policy defaults, whatever HYPERPARAMS says
VARIANTS: dict[str, tuple[str, dict]] = {
    "previous": ("the defaults before this sweep", {}),
    "lstd": ("initial action noise std e^-1 (SB3: 1)", {"policy_kwargs": {"log_std_init": -1.0}}),
    "g995": ("gamma 0.995 (SB3: 0.99)", {"gamma": 0.995}),
    "net128": (
        "lstd and two hidden layers of 128 (SB3: 64)",
        {"policy_kwargs": {"log_std_init": -1.0, "net_arch": [128, 128]}},
    ),
    "lstd_g995": ("lstd and gamma 0.995", {"gamma": 0.995, "policy_kwargs": {"log_std_init": -1.0}}),
}


def curve(folder: Path) -> list[dict[str, float]]:
    return training_run.read_curve(folder / "eval" / "curve.csv")


def run(name: str, timesteps: int, out: Path) -> list[dict[str, float]]:
    folder = out / name
    rows = curve(folder)
    if rows and rows[-1]["timesteps"] >= timesteps:
        return rows
    cfg = PolicyTrainConfig(
        "ppo",
        "original",
        timesteps=timesteps,
        eval_freq=50_000,
        eval_episodes=10,
        checkpoint_freq=50_000,
        hyperparams={**PREVIOUS, **VARIANTS[name][1]},
        centered_actions=False,  # actions on the env's own box, as when the sweep ran
    )
    resume = bool(training_run.checkpoints(folder / "checkpoints", "ppo"))  # an interrupted variant goes on
    train_policy(cfg, folder, resume=resume, progress=True)
    return curve(folder)


def report(results: dict[str, list[dict[str, float]]], timesteps: int, command: str) -> str:
    steps = sorted({int(r["timesteps"]) for rows in results.values() for r in rows})
    lines = [
        "## Which PPO settings train-policy starts from (issue 14, validation)",
        "",
        f"- Date: {today()}; machine: {machine()}; shared with other trainings (wall times are not compared)",
        f"- Command: `{command}`",
        f"- Each variant: PPO for {timesteps:,} steps on 16 sub-envs of the batched vector env, through the shipped "
        "estimator with random faults, seed 0; validation return (higher is better) and tracking RMSE [deg, whole "
        "episode] on `VALIDATION_EPISODES` 100-109 every 50k steps. `previous` is `n_steps` 128, `batch_size` 256 "
        "and SB3's defaults otherwise; each variant changes what its row says.",
        "",
        "| variant | what changes | " + " | ".join(f"{s // 1000}k" for s in steps) + " | best return |",
        "|---|---|" + "---|" * len(steps) + "---|",
    ]
    for name, rows in results.items():
        by = {int(r["timesteps"]): r for r in rows}
        cells = [f"{by[s]['mean_return']:.2f} / {by[s]['rmse_deg']:.2f}" if s in by else "" for s in steps]
        best = max(rows, key=lambda r: r["mean_return"]) if rows else None
        tail = f"{best['mean_return']:.2f} at {int(best['timesteps']) // 1000}k" if best else ""
        lines.append(f"| {name} | {VARIANTS[name][0]} | " + " | ".join(cells) + f" | {tail} |")
    lines += ["", "Cells: validation return / tracking RMSE."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--timesteps", type=int, default=300_000)
    ap.add_argument("--out", default="runs/sweep")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    names = [n for n in args.variants.split(",") if n]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {', '.join(unknown)}; valid: {', '.join(VARIANTS)}")
    results = {name: run(name, args.timesteps, Path(args.out)) for name in names}
    command = f"python benchmarks/sweep_ppo.py --variants {','.join(names)} --timesteps {args.timesteps}"
    text = report(results, args.timesteps, command)
    print(text)
    if not args.no_write:
        update_section("ppo-sweep", text)


if __name__ == "__main__":
    main()
