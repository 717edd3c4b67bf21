"""The ``softleg`` command line: one verb per job.

Errors a user can cause (unknown model, bad file, value out of range) print one line and exit with a
non-zero code; ``--debug`` shows the traceback. Bad flags exit 2 (argparse).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from pathlib import Path

import numpy as np

from testbed.models import MODELS


def _check_shipped_policy(controller: str, model: str) -> None:
    """Before the demo's three episodes: a missing shipped policy is a wrong flag, said at once."""
    if controller == "pid":
        return
    from testbed.artifacts import artifact_path

    try:
        artifact_path(None, model, "policy", name=controller)
    except ValueError as exc:
        raise UsageError(f"--controller {controller} --model {model}: {exc}") from None


def _demo(args: argparse.Namespace) -> int:
    if not args.plant:
        from testbed.experiments.tracking import demo

        if args.seconds is not None:
            raise UsageError("--seconds only applies with --plant (the closed-loop demo is 30 s)")
        start = time.perf_counter()
        _check_shipped_policy(args.controller, args.model)
        result = demo(args.out, args.model, seed=args.seed, gif=not args.no_gif, controller=args.controller)
        labels = {"fd": "with fault detection", "nofd": "without fault detection", "oracle": "true angle (oracle)"}
        who = args.controller.upper()
        print(f"{args.model}: {who} tracks waypoints for 30 s; 30 % of the sensors go Offset at 10 s")
        for mode, label in labels.items():
            print(
                f"  {label:26s} tracking RMSE {result['rmse_after_onset'][mode]:5.2f} deg after the onset "
                f"({result['rmse'][mode]:.2f} over the whole episode, its approach included)"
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
    if args.no_gif:
        raise UsageError("--no-gif applies to the closed-loop demo; --plant writes no GIF")
    if args.controller != "pid":
        raise UsageError("--controller applies to the closed-loop demo; --plant babbles the leg")
    seconds = 60.0 if args.seconds is None else args.seconds
    with Leg(args.model) as leg:
        n = int(round(seconds / SAMPLE_DT))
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
    print(f"{args.model}: {seconds:.0f} s of motor babbling in {wall:.1f} s ({seconds / wall:.0f}x real time)")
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
    sizes = {name: getattr(args, name) for name in DATASET_FLAGS if getattr(args, name) is not None}
    if args.dataset == "paper":
        from testbed.datasets import DatasetConfig, build_datasets

        if args.seconds is not None:
            raise UsageError("--dataset paper sets its lengths with the --*-seconds flags; it takes no --seconds")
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

    if sizes or args.workers is not None:
        raise UsageError(f"{_flags([*sizes, *(['workers'] if args.workers else [])])} only apply with --dataset paper")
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
        **{name: getattr(args, name) for name in TRAIN_FLAGS},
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


def _calibrate(args: argparse.Namespace) -> int:
    from estimators import get_config, save_artifact
    from estimators.config import DETECTION_FIELDS
    from testbed import DATA_DIR
    from testbed.experiments.training import calibrate_estimator, load_estimator

    source = Path(args.estimator_path) if args.estimator_path else DATA_DIR / f"estimator_{args.model}.pt"
    estimator = load_estimator(source, args.model)
    estimator = calibrate_estimator(estimator, args.data or f"runs/data/{args.model}", progress=True)
    if args.detection == "default":
        preset = get_config("default")
        estimator = estimator.with_options(**{name: getattr(preset, name) for name in DETECTION_FIELDS})
    cal = estimator.calibration
    note = {
        "calibrated": f"peer calibration fitted on the artifact's training datasets (`softleg calibrate`), "
        f"detection {'options of the default preset' if args.detection == 'default' else 'options kept'}"
    }
    path = save_artifact(args.out or source, estimator, note)
    print(
        f"wrote {path}: peer calibration of {cal.n_sensors} sensors, {len(cal.postures)} postures "
        f"(radius {cal.posture_radius:g}, scale {cal.posture_scale:.3g})"
    )
    return 0


def _track(args: argparse.Namespace) -> int:
    from testbed import splits
    from testbed.experiments import tracking

    _check_track_mode(args)
    if args.grid:
        report = tracking.run_grid(
            args.model,
            args.out or "results/tracking",
            seeds=splits.TEST_EPISODES.first(args.seeds or 5),  # the report's episodes: never a choice's (splits)
            target=args.target,
            controllers=tuple((args.controllers or "pid,ppo").split(",")),
            policy_dir=args.policy_dir,
            fraction=args.fraction,
            onset=args.onset,
            seconds=args.seconds,
            estimator_path=args.estimator_path,
        )
        print(f"wrote {report}")
        return 0
    given = {name: getattr(args, name) for name in _SINGLE_RUN_ONLY if getattr(args, name) is not None}
    given.pop("policy", None)
    cfg = tracking.TrackConfig(
        args.model, fraction=args.fraction, onset=args.onset, target=args.target, seconds=args.seconds, **given
    )
    estimator = None
    if cfg.estimator != "oracle":
        from testbed.experiments.artifacts import load_estimator

        estimator = load_estimator(args.estimator_path, args.model, fault_detection=cfg.estimator == "fd")
    controller = tracking.load_controller(
        cfg.controller, args.model, args.policy, tracking.feedback_source(cfg.estimator)
    )
    episode = tracking.run_episode(cfg, estimator, controller)
    out = Path(args.out or "runs/track")
    png = tracking.plot_episodes(
        {f"{cfg.controller} / {cfg.estimator}": episode},
        out / f"track_{args.model}_{cfg.controller}_{cfg.estimator}_{cfg.fault}.png",
        f"{args.model}: {cfg.controller}, estimator {cfg.estimator}, {cfg.fault} on "
        f"{100 * args.fraction:.0f} % from {args.onset:g} s",
    )
    rmse = ", ".join(f"{v:.2f}" for v in episode.rmse_deg())
    print(f"tracking RMSE {rmse} deg ({', '.join(f'{v:.2f}' for v in episode.rmse_deg(args.onset))} after onset)")
    print(f"wrote {png}")
    return 0


# Flags of one `softleg track` run that the grid does not apply (it runs every estimator mode and fault),
# and the grid's own flags; a flag given in the other mode is refused, not ignored.
_SINGLE_RUN_ONLY = ("controller", "estimator", "fault", "seed", "policy")
_GRID_ONLY = ("seeds", "controllers", "policy_dir")


def _flags(names) -> str:
    return ", ".join("--" + name.replace("_", "-") for name in names)


def _check_track_mode(args: argparse.Namespace) -> None:
    if args.grid:
        given = [name for name in _SINGLE_RUN_ONLY if getattr(args, name) is not None]
        if given:
            raise UsageError(
                f"--grid runs every estimator mode and fault; it takes no {_flags(given)} "
                "(choose its controllers, seeds and policies with --controllers, --seeds and --policy-dir)"
            )
    else:
        given = [name for name in _GRID_ONLY if getattr(args, name) is not None]
        if given:
            raise UsageError(f"{_flags(given)} only apply with --grid")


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
        action_rate_weight=args.action_rate_weight,
        centered_actions=args.centered_actions,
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
    """argparse with a one-line error (argparse prints the whole usage first): exit 2; its flags may be
    added on first use (``add_flags``)."""

    def __init__(self, *args, add_flags=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._add_flags = add_flags

    def complete(self) -> _Parser:
        """Add the deferred flags (once); returns the parser."""
        add, self._add_flags = self._add_flags, None
        if add is not None:
            add(self)
        return self

    def parse_known_args(self, args=None, namespace=None):
        self.complete()
        return super().parse_known_args(args, namespace)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def _attribute_docs(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of a dataclass's Google-style docstring, one line each."""
    docs: dict[str, str] = {}
    lines = (cls.__doc__ or "").splitlines()
    start = next((i + 1 for i, line in enumerate(lines) if line.strip() == "Attributes:"), len(lines))
    name = None
    for line in lines[start:]:
        text = line.strip()
        if not text:
            break
        head, sep, rest = text.partition(": ")
        if sep and head.isidentifier() and line.startswith(" " * 8) and not line.startswith(" " * 9):
            name, docs[head] = head, rest
        elif name is not None:
            docs[name] += " " + text
    # Plain text for --help: ``x`` and :class:`a.B` as x and a.B.
    return {k: re.sub(r"(:\w+:)?`+([^`]+)`+", r"\2", v) for k, v in docs.items()}


def _add_config_flags(
    parser: argparse.ArgumentParser, cls: type, flags: dict[str, dict], skip: tuple[str, ...] = ()
) -> None:
    """One ``--flag`` per field of the config dataclass ``cls`` except ``skip``, so the command line
    cannot drift from the config: the help is the field's docstring entry, the default the field's
    (unless ``flags[name]`` sets one: ``None`` marks a flag whose use is checked), ``flags[name]`` adds
    the argparse type and choices. Every field not skipped needs an entry in ``flags``."""
    docs = _attribute_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        if f.name not in flags:
            raise TypeError(f"{cls.__name__}.{f.name} has no command-line flag: add it to the flags or to skip")
        kw = dict(flags[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kw.setdefault("default", default)
        help_text = docs.get(f.name, "").replace("%", "%%")
        if default is not None and not isinstance(default, bool):
            help_text += f" (default: {default})"
        parser.add_argument("--" + f.name.replace("_", "-"), help=help_text, **kw)


def _demo_flags(demo: argparse.ArgumentParser) -> None:
    demo.add_argument("--plant", action="store_true", help="instead: babble the leg and plot angle and forces")
    demo.add_argument("--no-gif", action="store_true", help="skip the GIF of the leg")
    demo.add_argument("--model", choices=MODELS, default="original")
    demo.add_argument("--seconds", type=_POS_FLOAT, help="--plant: seconds of babbling (60)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument(
        "--controller", choices=("pid", "ppo", "sac", "residual_ppo"), default="pid", help="the loop's controller"
    )
    demo.add_argument("--out", default="runs/demo", help="output folder")


#: Fields of DatasetConfig that `softleg collect --dataset paper` takes (the others: model, seeds).
DATASET_FLAGS = {
    "proprioception_seconds": {"type": _POS_FLOAT},
    "lstm_seconds": {"type": _POS_FLOAT},
    "run_seconds": {"type": _POS_FLOAT},
    "eval_trials": {"type": _POS_INT},
    "eval_seconds": {"type": _POS_FLOAT},
    "train_fraction": {"type": float},
    "fast_proprioception_seconds": {"type": _NONNEG_FLOAT},
    "fast_lstm_seconds": {"type": _NONNEG_FLOAT},
}
DATASET_SHARED = ("model", "leg_seed", "seed")  # also apply to one recording


def _collect_flags(collect: argparse.ArgumentParser) -> None:
    from testbed.datasets import DatasetConfig

    collect.add_argument("--model", choices=MODELS, default="original")
    collect.add_argument("--seconds", type=_POS_FLOAT, help="duration of one recording")
    collect.add_argument("--dataset", choices=("paper",), help="build the paper's datasets into the --out folder")
    collect.add_argument("--seed", type=int, default=0, help="babbling seed (base seed for --dataset)")
    collect.add_argument("--leg-seed", type=int, default=0, help="the physical leg: fixes its sensors")
    collect.add_argument("--workers", type=_POS_INT, default=None, help="processes for --dataset (default: CPUs)")
    # None: only the sizes given are passed, and they need --dataset.
    _add_config_flags(
        collect, DatasetConfig, {k: {**v, "default": None} for k, v in DATASET_FLAGS.items()}, skip=DATASET_SHARED
    )
    collect.add_argument("--out", required=True, help="output .npz file, or folder with --dataset")


#: argparse types of TrainConfig's fields (``overrides`` is --lstm-epochs / --tdfnn-epochs).
TRAIN_FLAGS = {
    "model": {"choices": MODELS},
    "config": {"choices": ("default", "paper", "tiny")},
    "leg_seed": {"type": int},
    "data_seed": {"type": int},
    "seed": {"type": int},
    "threads": {"type": _POS_INT},
    "lstm_seconds": {"type": _POS_FLOAT},
    "proprioception_seconds": {"type": _POS_FLOAT},
    "fast_seconds": {"type": _NONNEG_FLOAT},
    "extra_masks": {"type": _NONNEG_INT},
    "extra_mask_rate": {"type": _POS_FLOAT},
    "closed_loop_seconds": {"type": _NONNEG_FLOAT},
    "excited_seconds": {"type": _NONNEG_FLOAT},
    "kinematic_seconds": {"type": _NONNEG_FLOAT},
    "dagger_rounds": {"type": _NONNEG_INT},
    "dagger_seconds": {"type": _NONNEG_FLOAT},
    "dagger_epochs": {"type": _POS_INT},
    "dagger_faults": {"type": _NONNEG_FLOAT},
    "short_window": {"type": _NONNEG_INT},
}


def _train_flags(train: argparse.ArgumentParser) -> None:
    from testbed.experiments.training import TrainConfig

    _add_config_flags(train, TrainConfig, TRAIN_FLAGS, skip=("overrides",))
    train.add_argument("--data", default=None, help="dataset cache folder (default: <out>/data)")
    train.add_argument("--out", default=None, help="run folder (default: runs/train/<model>_<config>_leg<N>)")
    train.add_argument("--lstm-epochs", type=_POS_INT, default=None, help="override the configuration's LSTM epochs")
    train.add_argument("--tdfnn-epochs", type=_POS_INT, default=None, help="override the configuration's TDFNN epochs")
    train.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoints")


def _calibrate_flags(cal: argparse.ArgumentParser) -> None:
    cal.add_argument("--model", choices=MODELS, default="original")
    cal.add_argument("--estimator-path", default=None, help="estimator artifact (default: the shipped one)")
    cal.add_argument("--data", default=None, help="dataset cache folder (default: runs/data/<model>)")
    cal.add_argument("--out", default=None, help="artifact to write (default: overwrite the input)")
    cal.add_argument(
        "--detection",
        choices=("default", "keep"),
        default="default",
        help="default: also switch to the default preset's detection options (the peer test); keep: leave them",
    )


def _track_config_flags() -> dict[str, dict]:
    """argparse types of TrackConfig's fields; the single-run-only ones default to None (see _track)."""
    from testbed.envs import TARGET_KINDS
    from testbed.experiments import tracking

    flags = {
        "model": {"choices": MODELS},
        "controller": {"choices": tracking.CONTROLLERS},
        "estimator": {"choices": tracking.ESTIMATOR_MODES},
        "fault": {"choices": tracking.FAULT_CHOICES},
        "fraction": {"type": float},
        "onset": {"type": _NONNEG_FLOAT},
        "target": {"choices": TARGET_KINDS},
        "seconds": {"type": _POS_FLOAT},
        "seed": {"type": int},
    }
    for name in _SINGLE_RUN_ONLY:
        flags.get(name, {})["default"] = None
    return flags


def _track_flags(track: argparse.ArgumentParser) -> None:
    from testbed.experiments.tracking import TrackConfig

    _add_config_flags(track, TrackConfig, _track_config_flags())
    track.add_argument("--policy", default=None, help="SB3 policy file (default: the shipped one)")
    track.add_argument("--estimator-path", default=None, help="estimator artifact (default: the shipped one)")
    track.add_argument("--grid", action="store_true", help="run controllers x estimators x faults x seeds")
    track.add_argument(
        "--seeds", type=_POS_INT, help="seeds of the grid: the first N of splits.TEST_EPISODES (at most 100; 5)"
    )
    track.add_argument("--controllers", help="comma-separated controllers of the grid (pid,ppo)")
    track.add_argument("--policy-dir", default=None, help="folder of policy_<algo>_<model>.zip for the grid")
    track.add_argument("--out", default=None, help="output folder")


def _reproduce_flags(rp: argparse.ArgumentParser) -> None:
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


def _ablate_flags(ab: argparse.ArgumentParser) -> None:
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


def _train_policy_flags(tp: argparse.ArgumentParser) -> None:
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
    tp.add_argument(
        "--centered-actions",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="act in [-1, 1], mapped to excitations (a + 1) / 2, so an untrained policy drives each muscle at 0.5 "
        "(default: on for a pure PPO, off for SAC and residual)",
    )
    tp.add_argument(
        "--action-rate-weight",
        type=_NONNEG_FLOAT,
        default=0.0,
        help="weight of the reward's action-rate (smoothness) cost mean((u - u_prev)^2) (default 0: none)",
    )
    tp.add_argument("--resume", action="store_true", help="continue from the run folder's last checkpoint")
    tp.add_argument("--out", default=None, help="run folder (default: runs/policy/<model>_<name>_seed<N>)")


#: Subcommand -> (help, the function adding its flags, the function running it).
SUBCOMMANDS = {
    "demo": (
        "the leg tracks a target while 30 %% of its sensors fail: with and without fault detection",
        _demo_flags,
        _demo,
    ),
    "collect": (
        "record motor babbling with sensors: one run (--seconds) or the paper's datasets (--dataset paper)",
        _collect_flags,
        _collect,
    ),
    "train": ("train the estimator (stochastic LSTM + TDFNN) on the paper's datasets", _train_flags, _train),
    "calibrate": (
        "fit the peer test's calibration on an artifact's training datasets and write it into the artifact",
        _calibrate_flags,
        _calibrate,
    ),
    "track": ("closed-loop tracking through the estimator, faults switched on mid-episode", _track_flags, _track),
    "reproduce": ("the paper's Tables 2-4 and Figs. 5-7 beside the paper's numbers", _reproduce_flags, _reproduce),
    "ablate": (
        "beyond the paper: meta-voting with the foot held, zeroing vs imputing, TDFNN data scaling",
        _ablate_flags,
        _ablate,
    ),
    "train-policy": (
        "train a stable-baselines3 policy with the estimator in the loop",
        _train_policy_flags,
        _train_policy,
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``softleg`` parser: one subcommand per job, its flags declared by its ``_*_flags`` function."""
    parser = _Parser(prog="softleg", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add_flags, func) in SUBCOMMANDS.items():
        # The flags are added when the subcommand is parsed: a config dataclass's module (torch, pybullet)
        # is imported only by the subcommand that needs it, and `softleg --help` stays quick.
        sub.add_parser(name, help=help_text, add_flags=add_flags).set_defaults(func=func)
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
