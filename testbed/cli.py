"""The ``softleg`` command line: one verb per job.

Errors a user can cause (unknown model, bad file, value out of range) print one line and exit with a
non-zero code; ``--debug`` shows the traceback. Bad flags exit 2 (argparse).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from testbed.models import MODELS


def _demo(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.babbling import babble
    from testbed.io import atomic_save
    from testbed.plant import SAMPLE_DT, Leg

    out = Path(args.out)
    with Leg(args.model) as leg:
        n = int(round(args.seconds / SAMPLE_DT))
        u = babble(leg.n_muscles, n, np.random.default_rng(args.seed))
        leg.reset(seed=args.seed)
        angles, forces = np.empty((n, leg.n_joints)), np.empty((n, leg.n_muscles))
        start = time.perf_counter()
        for k in range(n):
            leg.step(u[k])
            angles[k], forces[k] = leg.joint_angles(), leg.muscle_forces()
        wall = time.perf_counter() - start
        spec = leg.spec
    t = (np.arange(n) + 1) * SAMPLE_DT
    deg, limits = np.degrees(angles), np.degrees(spec.limits)
    print(
        f"{args.model}: {args.seconds:.0f} s of motor babbling in {wall:.1f} s ({args.seconds / wall:.0f}x real time)"
    )
    for j, name in enumerate(spec.joint_names):
        lo, hi = limits[j]
        covered = (np.histogram(deg[:, j], bins=np.arange(lo, hi + 1e-9, 1.0))[0] > 0).mean()
        print(
            f"  {name}: {deg[:, j].min():.1f} to {deg[:, j].max():.1f} deg covered "
            f"({100 * covered:.0f} % of the {lo:.0f} to {hi:.0f} deg range in 1 deg bins)"
        )
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for j, name in enumerate(spec.joint_names):
        axes[0].plot(t, deg[:, j], label=name)
    axes[0].set_ylabel("joint angle [deg]")
    axes[0].legend(loc="upper right")
    for m, name in enumerate(spec.muscle_names):
        axes[1].plot(t, u[:, m], label=name)
        axes[2].plot(t, forces[:, m], label=name)
    axes[1].set_ylabel("excitation u")
    axes[2].set_ylabel("muscle force [N]")
    axes[2].set_xlabel("time [s]")
    axes[1].legend(loc="upper right", ncol=len(spec.muscle_names))
    fig.suptitle(f"softleg {args.model}: motor babbling")
    fig.tight_layout()
    png = out / f"plant_{args.model}.png"
    atomic_save(png, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)
    print(f"wrote {png}")
    return 0


def _collect(args: argparse.Namespace) -> int:
    if args.dataset == "paper":
        from testbed.datasets import DatasetConfig, build_datasets

        config = DatasetConfig(args.model, leg_seed=args.leg_seed, seed=args.seed)
        start = time.perf_counter()
        ds = build_datasets(config, args.out, workers=args.workers)
        print(
            f"{args.model} datasets in {args.out} ({time.perf_counter() - start:.1f} s): "
            f"{len(ds.proprioception)} proprioception, {len(ds.lstm)} lstm, {len(ds.evaluation)} evaluation runs"
        )
        return 0
    from testbed.collect import record
    from testbed.sensors import add_sensors

    if args.seconds is None:
        raise ValueError("give --seconds for one recording, or --dataset paper for the paper's datasets")
    rec = add_sensors(record(args.model, args.seconds, args.seed, progress=True), args.leg_seed, noise_seed=args.seed)
    path = rec.save(args.out)
    print(f"wrote {path} ({rec.n_steps} samples, {rec.duration:.0f} s of {args.model}, {rec.n_sensors} sensors)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="softleg", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="babble the leg and plot its angle and muscle forces")
    demo.add_argument("--model", choices=MODELS, default="original")
    demo.add_argument("--seconds", type=float, default=60.0)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.set_defaults(func=_demo)

    collect = sub.add_parser(
        "collect",
        help="record motor babbling with sensors: one run (--seconds) or the paper's datasets (--dataset paper)",
    )
    collect.add_argument("--model", choices=MODELS, default="original")
    collect.add_argument("--seconds", type=float, help="duration of one recording")
    collect.add_argument("--dataset", choices=("paper",), help="build the paper's datasets into the --out folder")
    collect.add_argument("--seed", type=int, default=0, help="babbling seed (base seed for --dataset)")
    collect.add_argument("--leg-seed", type=int, default=0, help="the physical leg: fixes its sensors")
    collect.add_argument("--workers", type=int, default=None, help="processes for --dataset (default: CPUs)")
    collect.add_argument("--out", required=True, help="output .npz file, or folder with --dataset")
    collect.set_defaults(func=_collect)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("softleg: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"softleg {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
