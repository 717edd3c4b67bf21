"""An output predictor in the style of PX4's EKF2 in place of the delay inverse (issue 11): open loop, frequency,
the world, the loop. Validation data only; the section ``output-predictor`` (``output-predictor-rflb``) of
RESULTS.md.

    python benchmarks/bench_output_predictor.py [--model original|rflb] [--params 3/1/0.3 ...]
        [--gains NAME=kp/ki/kd[/tau] ...] [--parts open,freq,world,loop] [--no-write]

The model's shipped estimator against :class:`estimators.PredictedEstimator`: the same detector and nets, whose
delayed-angle output an extended Kalman filter turns into the angle with a forward model of the knee
driven by the excitations (:class:`estimators.ExcitationModel`). The model is fitted on training data only: 80
excited PID loops of 30 s on training episode seeds 20100-20179 (``loop_data.excited_loop_episode``) and the
shipped training set's four 400 s LSTM babbling runs. Each ``--params`` is ``process/measurement/bias`` in
degrees, optionally ``/inverse`` to measure the estimator's own output (:class:`estimators.PredictorParams`).
Parts (``bench_handover.py``'s):

- ``open``: knee RMSE with detection on the validation trials (Table 2's cells, Consecutive and its segments,
  the Offset sweep at 50 / 80 / 90 %);
- ``freq``: the frequency response of the healthy estimate (seed 199);
- ``world``: the validation held and loaded trials, RMSE during and outside;
- ``loop``: the PID loop on the estimate, healthy and each 30 % paper fault from 10 s, on the tuning seeds
  1000-1003 and validation episodes 100-109, paired against the shipped estimator; the shipped estimate gains,
  and each ``--gains`` set (the ``[<model>.estimate]`` table with kp, ki, kd and the derivative filter
  replaced) on every predictor;
- ``wide``: the first predictor against the shipped estimator on 30 more validation episodes (1010-1039),
  healthy and Offset on 30 % from 10 s, paired; with the first ``--gains`` set (the shipped gains without one).

The section is written only when every part ran.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
import torch
from bench_handover import frequency, loop, open_loop, world

from _results import chosen_parts, section, update_section
from estimators import ExcitationModel, PredictedEstimator, PredictorParams, load_artifact
from policies.pid import GAINS_FILE, PIDController, load_gains
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import tracking as T
from testbed.experiments.loop_data import cached_episodes, excited_loop_episode
from testbed.experiments.stats import Samples
from testbed.io import atomic_write_text
from testbed.splits import check_validation_episodes

PARTS = ("open", "freq", "world", "loop", "wide")
WIDE_SEEDS = tuple(range(1010, 1040))
TRAIN_SEEDS = tuple(range(20100, 20180))
OUT = Path("runs/output_predictor")


def excitation_model(model: str) -> ExcitationModel:
    """The knee's forward model, fitted on training data (see the module docstring)."""
    episodes = cached_episodes(
        OUT / f"excited_loops_{model}.npz", lambda: [excited_loop_episode(model, s, seconds=30.0) for s in TRAIN_SEEDS]
    )
    data = build_datasets(
        DatasetConfig(model), Path(f"runs/data/{model}"), workers=1, progress=False, purposes=("lstm",)
    )
    pairs = [(e.angles, e.u) for e in episodes] + [(r.angles, r.u) for r in data.lstm]
    return ExcitationModel.fit(pairs)


def predictor_params(spec: str) -> PredictorParams:
    """``process/measurement/bias`` noise [deg], optionally ``/inverse`` (:class:`estimators.PredictorParams`)."""
    parts = spec.split("/")
    if len(parts) not in (3, 4):
        raise SystemExit(f"--params {spec}: expected process/measurement/bias[/delayed|inverse]")
    try:
        return PredictorParams(*(float(v) for v in parts[:3]), *parts[3:])
    except ValueError as exc:
        raise SystemExit(f"--params {spec}: {exc}") from None


def gains_file(model: str, name: str, spec: str) -> tuple[str, Path]:
    """A copy of the shipped gains file with ``[<model>.estimate]``'s kp, ki, kd (and derivative_tau) replaced."""
    values = [float(v) for v in spec.split("/")]
    if len(values) not in (3, 4):
        raise SystemExit(f"--gains {name}={spec}: expected kp/ki/kd or kp/ki/kd/tau")
    head, rest = GAINS_FILE.read_text().split(f"[{model}.estimate]", 1)
    for key, v in zip(("kp", "ki", "kd"), values, strict=False):
        rest = re.sub(rf"^{key} = \[.*\]$", f"{key} = [{v}]", rest, count=1, flags=re.M)
    if len(values) == 4:
        rest = re.sub(r"^derivative_tau = .*$", f"derivative_tau = {values[3]}", rest, count=1, flags=re.M)
    path = OUT / f"gains_{model}_{name}.toml"
    atomic_write_text(path, head + f"[{model}.estimate]" + rest)
    return f"{name} ({spec})", path


def wide(model: str, shipped, predictor, name: str, gains: tuple[str, Path] | None) -> list[str]:
    """Tracking after the onset on ``WIDE_SEEDS``, healthy and Offset, paired against the shipped estimator."""
    check_validation_episodes(WIDE_SEEDS, what="bench_output_predictor")
    label = gains[0] if gains else "shipped"
    lines = [
        f"PID loop on validation episodes {WIDE_SEEDS[0]}-{WIDE_SEEDS[-1]}, tracking after the onset [deg]: the "
        f"shipped estimator with the shipped gains against {name} with gains {label}; paired difference, mean "
        "[95 % t-interval]:",
        "",
        "| fault | shipped | predictor | predictor minus shipped |",
        "|---|---|---|---|",
    ]
    ctrls = [
        PIDController(model, load_gains(model, "estimate", p)) for p in (GAINS_FILE, gains[1] if gains else GAINS_FILE)
    ]
    for fault in ("none", "offset"):
        runs = []
        for est, ctrl in zip((shipped, predictor), ctrls, strict=True):
            runs.append({
                s: T.run_episode(T.TrackConfig(model, "pid", "fd", fault, 0.3, seed=s), est, ctrl).rmse_deg(10.0)[-1]
                for s in WIDE_SEEDS
            })  # fmt: skip
        a, b = (Samples(r, n) for r, n in zip(runs, ("shipped", "predictor"), strict=True))
        lines.append(f"| {fault} | {a.interval().mean:.2f} | {b.interval().mean:.2f} | {(b - a).interval().fmt()} |")
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--params", nargs="+", default=["3/1/0.3", "1/0.5/0.3"], help="process/measurement/bias [deg]")
    ap.add_argument("--gains", nargs="*", default=["kp3=3/0.1/0.4"], help="NAME=kp/ki/kd[/tau] estimate gains")
    ap.add_argument("--model", default="original", choices=("original", "rflb"))
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    parts = chosen_parts(ap, args.parts, PARTS)
    torch.set_num_threads(1)
    model = excitation_model(args.model)
    shipped = load_artifact(DATA_DIR / f"estimator_{args.model}.pt")
    if isinstance(shipped, PredictedEstimator):  # weigh against the delay inverse it was chosen against
        shipped = shipped.base
    variants: dict = {"shipped": shipped}
    for spec in args.params:
        p = predictor_params(spec)
        variants[f"predictor {spec}"] = PredictedEstimator(shipped, model, p)
    blocks = []
    if "open" in parts:
        blocks.append(open_loop(variants, args.model))
    if "freq" in parts:
        blocks.append(frequency(variants, args.model))
    if "world" in parts:
        blocks.append(world(variants, args.model))
    if "loop" in parts:
        pairs = {name: (est, GAINS_FILE) for name, est in variants.items()}
        for g in args.gains:
            name, spec = g.split("=", 1)
            label, path = gains_file(args.model, name, spec)
            for vname, est in variants.items():
                if vname != "shipped":
                    pairs[f"{vname}, gains {label}"] = (est, path)
        blocks.append(loop(pairs, args.model))
    if "wide" in parts:
        first = next(k for k in variants if k != "shipped")
        g = gains_file(args.model, *args.gains[0].split("=", 1)) if args.gains else None
        blocks.append(wide(args.model, shipped, variants[first], first, g))
    command = (
        "python benchmarks/bench_output_predictor.py"
        + ("" if args.model == "original" else f" --model {args.model}")
        + ("" if args.params == ap.get_default("params") else f" --params {' '.join(args.params)}")
        + ("" if args.gains == ap.get_default("gains") else f" --gains {' '.join(args.gains)}")
    )
    text = section(
        "An output predictor in the style of PX4's EKF2 in place of the delay inverse (issue 11): validation",
        command,
        [
            f"- The shipped `{args.model}` estimator against `estimators.PredictedEstimator` on it: the same detector "
            "and nets, an extended Kalman filter on their delayed-angle output with a forward model of the knee "
            "driven by the excitations (`estimators.ExcitationModel`: "
            f"{model.na} past angles, {model.nu} excitation lags, one-step residual "
            f"{np.degrees(model.residual[0]):.2f} deg on its fitting data: {len(TRAIN_SEEDS)} excited PID loops of "
            "30 s on training episode seeds 20100-20179 and the training set's LSTM babbling runs). *predictor "
            "a/b/c*: process / measurement / bias noise [deg] (`estimators.PredictorParams`). Validation data only."
        ],
        blocks,
    )
    print(text)
    if not args.no_write and parts == list(PARTS):
        update_section("output-predictor" + ("" if args.model == "original" else f"-{args.model}"), text)


if __name__ == "__main__":
    main()
