"""The ``softleg`` command line: one verb per job.

Errors a user can cause (unknown model, bad file, value out of range) print one line and exit with a
non-zero code; ``--debug`` shows the traceback. Bad flags exit 2 (argparse).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from testbed.models import MODELS


def _demo(args: argparse.Namespace) -> int:
    if not args.plant:
        from testbed.experiments.tracking import demo

        start = time.perf_counter()
        result = demo(args.out, args.model, seed=args.seed, gif=not args.no_gif)
        labels = {"fd": "with fault detection", "nofd": "without fault detection", "oracle": "true angle (oracle)"}
        print(f"{args.model}: PID tracks waypoints for 30 s; 30 % of the sensors go Offset at 10 s")
        for mode, label in labels.items():
            print(
                f"  {label:26s} tracking RMSE {result['rmse'][mode]:6.2f} deg "
                f"({result['rmse_after_onset'][mode]:.2f} deg after the onset)"
            )
        print(f"wrote {result['png']}" + (f" and {result['gif']}" if result["gif"] else ""))
        print(f"({time.perf_counter() - start:.0f} s)")
        return 0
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

        sizes = {
            name: getattr(args, name)
            for name in ("proprioception_seconds", "lstm_seconds", "run_seconds", "eval_trials", "eval_seconds")
            if getattr(args, name) is not None
        }
        config = DatasetConfig(args.model, leg_seed=args.leg_seed, seed=args.seed, **sizes)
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


def _train(args: argparse.Namespace) -> int:
    from testbed.experiments.training import TrainConfig, train_estimator

    out = Path(args.out or f"runs/train/{args.model}_{args.config}_leg{args.leg_seed}")
    if (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir()) and not args.resume:
        raise ValueError(f"{out} already holds checkpoints; pass --resume to continue, or choose another --out")
    cfg = TrainConfig(
        args.model,
        args.config,
        leg_seed=args.leg_seed,
        data_seed=args.data_seed,
        seed=args.seed,
        threads=args.threads,
        lstm_seconds=args.lstm_seconds,
        proprioception_seconds=args.proprioception_seconds,
        fast_seconds=args.fast_seconds,
        extra_masks=args.extra_masks,
        excited_seconds=args.excited_seconds,
        kinematic_seconds=args.kinematic_seconds,
        dagger_rounds=args.dagger_rounds,
        dagger_seconds=args.dagger_seconds,
        dagger_epochs=args.dagger_epochs,
        overrides={
            f"{net}_epochs": getattr(args, f"{net}_epochs")
            for net in ("lstm", "tdfnn")
            if getattr(args, f"{net}_epochs") is not None
        },
    )
    path, summary = train_estimator(cfg, out, data_dir=args.data, resume=args.resume)
    print(f"wrote {path}")
    for key, value in summary.items():
        print(f"  {key}: {value:.4g}" if isinstance(value, float) else f"  {key}: {value}")
    return 0


def _track(args: argparse.Namespace) -> int:
    from testbed import splits
    from testbed.experiments import tracking

    if args.grid:
        report = tracking.run_grid(
            args.model,
            args.out or "results/tracking",
            seeds=splits.TEST_EPISODES.first(args.seeds),  # the report's episodes: never a choice's (splits)
            target=args.target,
            controllers=tuple(args.controllers.split(",")),
            policy_dir=args.policy_dir,
            fraction=args.fraction,
            onset=args.onset,
            seconds=args.seconds,
            estimator_path=args.estimator_path,
        )
        print(f"wrote {report}")
        return 0
    cfg = tracking.TrackConfig(
        args.model,
        args.controller,
        args.estimator,
        args.fault,
        args.fraction,
        onset=args.onset,
        target=args.target,
        seconds=args.seconds,
        seed=args.seed,
    )
    estimator = None
    if args.estimator != "oracle":
        from testbed.experiments.artifacts import load_estimator

        estimator = load_estimator(args.estimator_path, args.model, fault_detection=args.estimator == "fd")
    controller = tracking.load_controller(
        args.controller, args.model, args.policy, tracking.feedback_source(args.estimator)
    )
    episode = tracking.run_episode(cfg, estimator, controller)
    out = Path(args.out or "runs/track")
    png = tracking.plot_episodes(
        {f"{args.controller} / {args.estimator}": episode},
        out / f"track_{args.model}_{args.controller}_{args.estimator}_{args.fault}.png",
        f"{args.model}: {args.controller}, estimator {args.estimator}, {args.fault} on "
        f"{100 * args.fraction:.0f} % from {args.onset:g} s",
    )
    rmse = ", ".join(f"{v:.2f}" for v in episode.rmse_deg())
    print(f"tracking RMSE {rmse} deg ({', '.join(f'{v:.2f}' for v in episode.rmse_deg(args.onset))} after onset)")
    print(f"wrote {png}")
    return 0


def _train_policy(args: argparse.Namespace) -> int:
    from policies.sb3 import PolicyTrainConfig, train_policy
    from testbed.artifacts import normalization_path

    if args.oracle and args.estimator_path is not None:
        raise UsageError("--oracle trains on the true angle; it takes no --estimator-path")
    cfg = PolicyTrainConfig(
        algo=args.algo,
        model=args.model,
        timesteps=args.timesteps,
        seed=args.seed,
        n_envs=args.envs,
        estimator=None if args.oracle else (args.estimator_path or "shipped"),
        residual=args.residual,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
    )
    out = Path(args.out or f"runs/policy/{args.model}_{cfg.name}_seed{args.seed}")
    path = train_policy(cfg, out, resume=args.resume)
    print(f"wrote {path} and {normalization_path(path).name}")
    print(f"best on validation: {out / 'best' / 'policy.zip'}; learning curve and report: {out / 'report.md'}")
    return 0


class UsageError(ValueError):
    """Bad command-line input found after parsing: one line on stderr, exit code 2 (as argparse)."""


def _reproduce(args: argparse.Namespace) -> int:
    from testbed.experiments.executors import BACKENDS, make_executor
    from testbed.experiments.reproduce import ReproduceConfig, reproduce_many

    if args.model != "all" and args.model not in MODELS:
        raise UsageError(f"unknown model {args.model!r}; valid models: {', '.join(MODELS)}, all")
    if args.backend not in BACKENDS:
        raise UsageError(f"unknown backend {args.backend!r}; valid backends: {', '.join(BACKENDS)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.address is not None and args.backend != "ray":
        raise UsageError("--address needs --backend ray")
    if args.trials is not None and args.trials < 1:
        raise UsageError(f"--trials must be at least 1, got {args.trials}")
    models = list(MODELS) if args.model == "all" else [args.model]
    paths: dict[str, str] = {}
    for item in args.estimator_path or []:
        model, sep, path = item.partition("=")
        if sep and model in MODELS:
            if model not in models:
                raise UsageError(f"--estimator-path {item}: {model} is not among the models run ({args.model})")
            paths[model] = path
        elif len(models) == 1:
            paths[models[0]] = item
        else:
            raise UsageError(f"with --model all, give --estimator-path as MODEL=PATH (got {item!r})")
    quick = "_quick" if args.quick else ""
    many = len(models) > 1
    # The committed reports are on test; a validation run (for choosing) goes elsewhere by default.
    base = Path(args.out or ("results" if args.split == "test" else "runs/validation"))

    def folder(model: str) -> Path:
        return base / f"{model}{quick}" if many or args.out is None else base

    try:
        cfgs = [ReproduceConfig(m, trials=args.trials, quick=args.quick, split=args.split) for m in models]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    with make_executor(args.backend, args.workers, args.address) as executor:
        reports = reproduce_many(
            cfgs,
            [folder(m) for m in models],
            [Path(args.data) / m if many and args.data else Path(args.data or f"runs/data/{m}") for m in models],
            estimator_paths=[paths.get(m) for m in models],
            executor=executor,
            run_dirs=[None if args.run_dir is None else Path(args.run_dir) / m for m in models],
            table4=base / f"table4{quick}.md" if many else None,
        )
    for report in reports:
        print(f"wrote {report}")
    if many:
        print(f"wrote {base / f'table4{quick}.md'}")
    return 0


def _ablate(args: argparse.Namespace) -> int:
    from testbed.experiments.ablations import AblationConfig, run_ablations
    from testbed.experiments.artifacts import load_estimator

    if args.estimator_path is not None and not Path(args.estimator_path).is_file():
        print(f"softleg ablate: error: no estimator artifact at {args.estimator_path}", file=sys.stderr)
        return 2
    try:
        base = AblationConfig.quick_config(args.model, args.set) if args.quick else AblationConfig(args.model, args.set)
        cfg = dataclasses.replace(
            base, threads=args.threads, **({} if args.trials is None else {"trials": args.trials})
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.estimator_path is None:
        est, name = load_estimator("shipped", args.model), "shipped"
    else:
        est, name = load_estimator(args.estimator_path, args.model), str(Path(args.estimator_path).resolve())
    suffix = "_quick" if args.quick else ""
    # The committed report is on test; a run for choosing (validation) goes elsewhere by default.
    out = Path(
        args.out or (f"results/{args.model}{suffix}" if not cfg.choosing else f"runs/{args.set}/{args.model}{suffix}")
    )
    run_dir = Path(args.run_dir or f"runs/ablations/{args.model}{suffix}")
    report = run_ablations(
        cfg, est, out, run_dir, estimator_name=name, estimator_path=args.estimator_path, train=not args.no_train
    )
    print(f"wrote {report}")
    return 0


def _number(kind: type, low: float, strict: bool):
    """An argparse type: a ``kind`` number above ``low`` (or at least ``low`` if not ``strict``)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}") from None
        if not (value > low if strict else value >= low) or value != value:
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low:g}, got {text}")
        return value

    parse.__name__ = f"{'positive' if strict else 'non-negative'} {kind.__name__}"
    return parse


_POS_INT, _NONNEG_INT = _number(int, 0, True), _number(int, 0, False)
_POS_FLOAT, _NONNEG_FLOAT = _number(float, 0.0, True), _number(float, 0.0, False)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (argparse prints the whole usage first): exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="softleg", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo", help="the leg tracks a target while 30 %% of its sensors fail: with and without fault detection"
    )
    demo.add_argument("--plant", action="store_true", help="instead: babble the leg and plot angle and forces")
    demo.add_argument("--no-gif", action="store_true", help="skip the GIF of the leg")
    demo.add_argument("--model", choices=MODELS, default="original")
    demo.add_argument("--seconds", type=_POS_FLOAT, default=60.0)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.set_defaults(func=_demo)

    collect = sub.add_parser(
        "collect",
        help="record motor babbling with sensors: one run (--seconds) or the paper's datasets (--dataset paper)",
    )
    collect.add_argument("--model", choices=MODELS, default="original")
    collect.add_argument("--seconds", type=_POS_FLOAT, help="duration of one recording")
    collect.add_argument("--dataset", choices=("paper",), help="build the paper's datasets into the --out folder")
    collect.add_argument("--seed", type=int, default=0, help="babbling seed (base seed for --dataset)")
    collect.add_argument("--leg-seed", type=int, default=0, help="the physical leg: fixes its sensors")
    collect.add_argument("--workers", type=_POS_INT, default=None, help="processes for --dataset (default: CPUs)")
    collect.add_argument("--proprioception-seconds", type=_POS_FLOAT, help="--dataset: TDFNN set (400 s)")
    collect.add_argument("--lstm-seconds", type=_POS_FLOAT, help="--dataset: LSTM set (1,600 s)")
    collect.add_argument("--run-seconds", type=_POS_FLOAT, help="--dataset: length of each cached run (400 s)")
    collect.add_argument("--eval-trials", type=_POS_INT, help="--dataset: evaluation trials (5)")
    collect.add_argument("--eval-seconds", type=_POS_FLOAT, help="--dataset: length of each trial (100 s)")
    collect.add_argument("--out", required=True, help="output .npz file, or folder with --dataset")
    collect.set_defaults(func=_collect)

    train = sub.add_parser("train", help="train the estimator (stochastic LSTM + TDFNN) on the paper's datasets")
    train.add_argument("--model", choices=MODELS, default="original")
    train.add_argument("--config", choices=("default", "paper", "tiny"), default="default")
    train.add_argument("--leg-seed", type=int, default=0, help="the physical leg whose sensors are learned")
    train.add_argument("--data-seed", type=int, default=0, help="base seed of the babbling runs")
    train.add_argument("--seed", type=int, default=0, help="network initialisation and shuffling")
    train.add_argument("--threads", type=_POS_INT, default=2, help="torch threads")
    train.add_argument("--data", default=None, help="dataset cache folder (default: <out>/data)")
    train.add_argument("--out", default=None, help="run folder (default: runs/train/<model>_<config>_leg<N>)")
    train.add_argument("--lstm-epochs", type=_POS_INT, default=None, help="override the configuration's LSTM epochs")
    train.add_argument("--tdfnn-epochs", type=_POS_INT, default=None, help="override the configuration's TDFNN epochs")
    train.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoints")
    train.add_argument(
        "--fast-seconds",
        type=_NONNEG_FLOAT,
        default=0.0,
        help="extra fast-babbling seconds per set, for closed-loop use (0: the paper's protocol)",
    )
    train.add_argument("--extra-masks", type=_NONNEG_INT, default=0, help="random masks added to the paper's mask bank")
    train.add_argument(
        "--excited-seconds",
        type=_NONNEG_FLOAT,
        default=0.0,
        help="episodes of a PID on the true angle with a multisine on its command, for both nets (0: none)",
    )
    train.add_argument(
        "--kinematic-seconds",
        type=_NONNEG_FLOAT,
        default=0.0,
        help="the sensors on synthetic joint trajectories up to 2 Hz, for the TDFNN (0: none)",
    )
    train.add_argument(
        "--dagger-rounds",
        type=_NONNEG_INT,
        default=0,
        help="rounds of recording the estimator in the loop and fine-tuning",
    )
    train.add_argument("--dagger-seconds", type=_NONNEG_FLOAT, default=0.0, help="loop seconds per DAgger round")
    train.add_argument("--dagger-epochs", type=_POS_INT, default=10, help="fine-tuning epochs per DAgger round")
    train.add_argument("--lstm-seconds", type=_POS_FLOAT, default=None, help="LSTM set duration (default: 1,600 s)")
    train.add_argument(
        "--proprioception-seconds", type=_POS_FLOAT, default=None, help="TDFNN set duration (default: 400 s)"
    )
    train.set_defaults(func=_train)

    from testbed.faults import FAULTS

    track = sub.add_parser("track", help="closed-loop tracking through the estimator, faults switched on mid-episode")
    track.add_argument("--model", choices=MODELS, default="original")
    track.add_argument("--controller", choices=("pid", "ppo", "sac", "residual_ppo", "residual_sac"), default="pid")
    track.add_argument("--estimator", choices=("fd", "nofd", "oracle"), default="fd")
    track.add_argument("--fault", choices=("none", *FAULTS), default="offset")
    track.add_argument("--fraction", type=float, default=0.3)
    track.add_argument("--onset", type=_NONNEG_FLOAT, default=10.0, help="fault onset [s]")
    track.add_argument("--target", choices=("steps", "sine", "waypoints"), default="waypoints")
    track.add_argument("--seconds", type=_POS_FLOAT, default=30.0)
    track.add_argument("--seed", type=int, default=0)
    track.add_argument("--policy", default=None, help="SB3 policy file (default: the shipped one)")
    track.add_argument("--estimator-path", default=None, help="estimator artifact (default: the shipped one)")
    track.add_argument("--grid", action="store_true", help="run controllers x estimators x faults x seeds")
    track.add_argument(
        "--seeds", type=_POS_INT, default=5, help="seeds of the grid: the first N of splits.TEST_EPISODES (at most 20)"
    )
    track.add_argument("--controllers", default="pid,ppo", help="comma-separated controllers of the grid")
    track.add_argument("--policy-dir", default=None, help="folder of policy_<algo>_<model>.zip for the grid")
    track.add_argument("--out", default=None, help="output folder")
    track.set_defaults(func=_track)

    rp = sub.add_parser("reproduce", help="the paper's Tables 2-4 and Figs. 5-7 beside the paper's numbers")
    # --model and --backend are checked in _reproduce, so a bad value is one line (exit 2), not the usage.
    rp.add_argument("--model", default="original", help=f"{', '.join(MODELS)} or all (default: original)")
    rp.add_argument(
        "--trials",
        type=int,
        default=None,
        help="trials of the held-out set (default: all of it, 20 on test); with --quick, of both sets (default 2)",
    )
    rp.add_argument(
        "--quick", action="store_true", help="a miniature of the whole pipeline (2 trials x 30 s per trial set)"
    )
    rp.add_argument(
        "--split",
        choices=("test", "validation"),
        default="test",
        help="the trial sets of testbed/splits.py: test (the reports; default) or validation (for choosing, "
        "written to runs/validation unless --out)",
    )
    rp.add_argument(
        "--estimator-path",
        action="append",
        help="estimator artifact (default: the shipped one); MODEL=PATH with --model all, repeatable",
    )
    rp.add_argument("--data", default=None, help="evaluation-trial cache (default: runs/data/<model>)")
    rp.add_argument(
        "--out", default=None, help="report folder (default: results/<model>; with --model all, the parent folder)"
    )
    rp.add_argument("--backend", default="local", help="where the grid runs: local (process pool) or ray")
    rp.add_argument("--workers", type=int, default=None, help="processes (local) or CPUs (local Ray); default: CPUs")
    rp.add_argument("--address", default=None, help="Ray cluster address (ray://host:10001, auto); needs --backend ray")
    rp.add_argument(
        "--run-dir",
        default=None,
        help="per-task result cache, so an interrupted run resumes (default: <data>/reproduce)",
    )
    rp.set_defaults(func=_reproduce)

    ab = sub.add_parser(
        "ablate",
        help="beyond the paper: meta-voting with the foot held, zeroing vs imputing, TDFNN data scaling",
    )
    ab.add_argument("--model", choices=MODELS, default="original")
    ab.add_argument("--quick", action="store_true", help="a miniature of all three studies (tiny TDFNNs)")
    ab.add_argument(
        "--set",
        choices=("validation", "test", "legacy"),
        default="validation",
        help="trial set of testbed/splits.py: validation (for choosing; default, written to runs/validation), "
        "test (the committed report in results/), legacy (the session-2 trials, validation)",
    )
    ab.add_argument("--trials", type=_POS_INT, default=None, help="evaluation trials (default: the set's; quick 2)")
    ab.add_argument("--estimator-path", default=None, help="estimator artifact (default: the shipped one)")
    ab.add_argument("--threads", type=_POS_INT, default=1, help="torch threads per training")
    ab.add_argument("--no-train", action="store_true", help="score only the data-scaling points already trained")
    ab.add_argument("--run-dir", default=None, help="cache and training folder (default: runs/ablations/<model>)")
    ab.add_argument(
        "--out", default=None, help="report folder (default: results/<model> for --set test, else runs/<set>/<model>)"
    )
    ab.set_defaults(func=_ablate)

    tp = sub.add_parser("train-policy", help="train a stable-baselines3 policy with the estimator in the loop")
    tp.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    tp.add_argument("--model", choices=MODELS, default="original")
    tp.add_argument("--timesteps", type=_POS_INT, default=1_000_000)
    tp.add_argument(
        "--envs", type=_POS_INT, default=None, help="sub-envs of the vector env, in this one process (16 PPO, 8 SAC)"
    )
    tp.add_argument("--seed", type=int, default=0)
    tp.add_argument("--oracle", action="store_true", help="train on the true angle instead of the estimator")
    tp.add_argument("--estimator-path", default=None, help="estimator artifact (default: the shipped one)")
    tp.add_argument(
        "--residual", action="store_true", help="learn a correction on top of the tuned PID (residual RL), not u itself"
    )
    tp.add_argument("--eval-freq", type=_POS_INT, default=25_000, help="validate every this many env steps")
    tp.add_argument("--eval-episodes", type=_POS_INT, default=8, help="validation episodes per evaluation")
    tp.add_argument("--checkpoint-freq", type=_POS_INT, default=100_000, help="checkpoint every this many env steps")
    tp.add_argument("--resume", action="store_true", help="continue from the run folder's last checkpoint")
    tp.add_argument("--out", default=None, help="run folder (default: runs/policy/<model>_<name>_seed<N>)")
    tp.set_defaults(func=_train_policy)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("softleg: interrupted", file=sys.stderr)
        return 130
    except UsageError as exc:
        print(f"softleg {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"softleg {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
