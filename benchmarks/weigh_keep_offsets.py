"""Keeping offset sensors less a running offset estimate instead of removing them (issue 13): validation.

``sweep-oracle`` found that the faulty sensors kept, each less its offset (the median of its reading
against the LSTM's healthy estimate over the whole trial: known sensors, non-causal), score 1.8-2.4 deg
at every Offset level, where removal cannot be better than no detection at 80-90 %. This weighs causal
versions of it in front of the shipped detector (the readings corrected, then the shipped estimator on
them, its own ``offset_window`` off: the *shipped* column), on the validation trials only.

Per muscle and step, the readings are standardised (``PeerCalibration``: the units the peer test
compares sensors in), and each sensor keeps ``B``, a running mean (the mean of the steps so far, an
exponential one after ``window`` steps) of its residual against the LSTM's prediction. A vote over the
``B`` of the muscle's sensors picks a reference group (each ``B`` a candidate, supported by the ``B``
within ``width`` of it, charged one vote per ``prior`` of ``|B|``: a small ``prior`` trusts the LSTM's
long-run level, a large one the majority). Every other sensor keeps ``D``, a running mean of its reading
less the reference group's median reading, and is corrected by
``D`` where ``|D| > tau`` after ``window / 2`` steps and the spread of its difference from the reference
is at most ``kappa`` times the reference's (a Lost or Stuck sensor does not keep the motion's shape);
with a finite ``jump`` a difference that far from ``D`` starts it afresh (a fault's onset, change or end).

The ``stats`` table says why no variant can be both right and safe: the LSTM's healthy residual averaged
over ``window`` steps against the size of the offset, in units of each sensor's healthy reading spread.

    python benchmarks/weigh_keep_offsets.py [--model original] [--variants majority,lstm,strong,jump]
        [--no-write]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from _results import machine, today, update_section
from estimators.detection import invalid_readings, keep_offsets
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import world as W
from testbed.experiments.evaluation import extra_scenarios, paper_scenarios, rmse_deg, sweep_scenarios, trial_fault_seed
from testbed.experiments.training import load_estimator
from testbed.faults import apply_faults
from testbed.splits import check_selection, trial_set

SWEEP = ("offset_40", "offset_50", "offset_60", "offset_70", "offset_80", "offset_90")


@dataclass(frozen=True)
class Variant:
    """One way to keep offset sensors (module docstring)."""

    window: int = 300
    width: float = 0.3
    tau: float = 0.3
    kappa: float = 3.0
    prior: float = 1.0
    min_ref: int = 2
    jump: float = float("inf")


VARIANTS = {
    "majority": Variant(prior=1.0),
    "lstm": Variant(prior=0.1),
    "strong": Variant(prior=0.02, min_ref=1),
    "jump": Variant(prior=0.02, min_ref=1, jump=0.5),
}


def variant(name: str) -> Variant:
    """A named variant, or one with fields changed: ``strong+window=500+tau=0.2``."""
    base, *changes = name.split("+")
    if base not in VARIANTS:
        raise SystemExit(f"unknown variant {base!r}; known: {sorted(VARIANTS)}")
    fields = {}
    for change in changes:
        key, _, value = change.partition("=")
        if key not in Variant.__dataclass_fields__:
            raise SystemExit(f"variant {name!r}: no field {key!r}; fields: {sorted(Variant.__dataclass_fields__)}")
        fields[key] = type(getattr(VARIANTS[base], key))(value)
    return replace(VARIANTS[base], **fields)


def keep(est, y: np.ndarray, mu: np.ndarray, v: Variant) -> tuple[np.ndarray, np.ndarray]:
    """``(readings, corrected)``: ``y`` (T, S) [kOhm] less the offsets :func:`estimators.detection.keep_offsets`
    takes off with ``v``'s settings: what the estimator's ``offset_window`` option does in front of its tests."""
    cal, nz = est.calibration, est.normalizer
    yn = nz.normalize_y(y)
    with np.errstate(invalid="ignore"):  # the invalid readings as process_readings marks them
        z = cal.standardize(np.where(invalid_readings(yn), np.nan, yn))
    shift, corrected, _ = keep_offsets(
        z, cal.standardize(nz.normalize_y(mu)), est.layout.slices(), window=v.window, width=v.width, tau=v.tau,
        kappa=v.kappa, prior=v.prior, min_ref=v.min_ref, jump=v.jump,
    )  # fmt: skip
    return np.where(corrected, y - nz.denormalize_y(shift * cal.std), y), corrected


def rolling_mean(x: np.ndarray, w: int) -> np.ndarray:
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    return (c[w:] - c[:-w]) / w


def stats(est, trials, ts, windows=(100, 300)) -> list[str]:
    """The LSTM's long-run healthy residual against the offsets' size (Offset 90 %), in sensor spreads: each
    sensor's, its muscle's median (the part all of a muscle's sensors share) and the sensor's less that median."""
    scenario = {s.name: s for s in sweep_scenarios()}["offset_90"]
    groups = est.layout.slices()
    lines = [
        "| window | healthy: p50 / p99 / max | healthy, the muscle's median: p99 / max | healthy less the muscle's "
        "median: p99 / max | offset sensors: p1 / p50 |",
        "|---|---|---|---|---|",
    ]
    runs = []  # per trial, once for every window: the faulty readings, the LSTM's mu, the spreads
    for k, trial in enumerate(trials):
        f = apply_faults(trial, scenario.schedule, seed=trial_fault_seed(ts.fault_seed, k))
        mu = est.estimate(f.u, f.readings, healthy=est.healthy_prediction(f.u)).mu
        runs.append((trial, f, mu, trial.readings.std(axis=0), np.asarray(f.fault_mask, bool)[-1]))
    for w in windows:
        healthy, common, own, offset = [], [], [], []
        for trial, f, mu, spread, fm in runs:
            level = rolling_mean((trial.readings - mu) / spread, w)
            median = np.concatenate([np.repeat(np.median(level[:, g], axis=1, keepdims=True), g.stop - g.start, 1)
                                     for g in groups], axis=1)  # fmt: skip
            healthy.append(np.abs(level).ravel())
            common.append(np.abs(median[:, [g.start for g in groups]]).ravel())
            own.append(np.abs(level - median).ravel())
            offset.append(np.abs(rolling_mean((f.readings - mu) / spread, w)[:, fm]).ravel())
        h, c, d, o = (np.concatenate(v) for v in (healthy, common, own, offset))

        def pct(x, q):
            return " / ".join(f"{v:.2f}" for v in np.percentile(x, q))

        lines.append(
            f"| {w} steps ({w / 10:g} s) | {pct(h, [50, 99, 100])} | {pct(c, [99, 100])} | {pct(d, [99, 100])} "
            f"| {pct(o, [1, 50])} |"
        )
    return lines


def run(model: str, names: list[str], data: Path, only: set[str] | None = None) -> tuple[dict, list[str]]:
    ts = trial_set("validation")
    check_selection(data_seeds=[ts.data_seed], fault_seeds=[ts.fault_seed], what="weigh_keep_offsets")
    cfg = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trials = build_datasets(cfg, data, workers=1, progress=False, purposes=("evaluation",)).evaluation
    # The variants correct the readings in front of the detector, so the detector itself must not keep offsets
    # already (rflb's artifact ships with offset_window): its column is the shipped detector without it.
    est = load_estimator(DATA_DIR / f"estimator_{model}.pt", model).with_options(offset_window=0)
    off = est.with_options(fault_detection=False)
    scenarios = [s for s in paper_scenarios() + extra_scenarios() + sweep_scenarios() if s.name in _rows(s)]
    scenarios = [s for s in scenarios if only is None or s.name in only]
    cells: dict[tuple[str, str], list[float]] = {}

    def add(row, col, value):
        cells.setdefault((row, col), []).append(value)

    bar = tqdm(total=len(trials) * len(scenarios), desc=model, unit="run")
    for k, trial in enumerate(trials):
        healthy = est.healthy_prediction(trial.u)
        for sc in scenarios:
            f = apply_faults(trial, sc.schedule, seed=trial_fault_seed(ts.fault_seed, k))
            shipped = est.estimate(f.u, f.readings, healthy=healthy)
            add(sc.name, "shipped", rmse_deg(shipped.angles, trial.angles))
            add(sc.name, "without", rmse_deg(off.estimate(f.u, f.readings, healthy=healthy).angles, trial.angles))
            fm = np.asarray(f.fault_mask, bool)[W.SKIP_STEPS :]
            for name in names:
                y, fixed = keep(est, f.readings, shipped.mu, variant(name))
                add(sc.name, name, rmse_deg(est.estimate(f.u, y, healthy=healthy).angles, trial.angles))
                fx = fixed[W.SKIP_STEPS :]
                add(sc.name, name + ":healthy", float((fx & ~fm).sum() / max(1, (~fm).sum())))
                add(sc.name, name + ":faulty", float((fx & fm).sum() / max(1, fm.sum())))
            bar.update()
    bar.close()
    for kind in [k for k in W.WORLD_KINDS if only is None or k in only]:
        for rec in W.world_trials(W.WorldConfig(model, kind), ts, data, progress=False):
            healthy = est.healthy_prediction(rec.u)
            during = W.event_mask(rec) & (np.arange(rec.n_steps) >= W.SKIP_STEPS)
            shipped = est.estimate(rec.u, rec.readings, healthy=healthy)
            add(kind, "shipped", _joints(shipped.angles, rec.angles, during))
            without = off.estimate(rec.u, rec.readings, healthy=healthy)
            add(kind, "without", _joints(without.angles, rec.angles, during))
            for name in names:
                y, fixed = keep(est, rec.readings, shipped.mu, variant(name))
                add(kind, name, _joints(est.estimate(rec.u, y, healthy=healthy).angles, rec.angles, during))
                add(kind, name + ":healthy", float(fixed[during].mean()))
                add(kind, name + ":faulty", float("nan"))
    return {key: np.mean(v, axis=0) for key, v in cells.items()}, stats(est, trials, ts)


def _joints(angles: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(J,) RMSE [deg] of every joint over the samples of ``mask``."""
    return np.array([W.masked_rmse_deg(angles, truth, mask, joint=j) for j in range(truth.shape[1])])


def _rows(scenario) -> tuple[str, ...]:
    return (scenario.name,) if scenario.kind != "sweep" or scenario.name in SWEEP else ()


def report(args, model: str, names: list[str], cells: dict, stat_lines: list[str]) -> str:
    ts = trial_set("validation")
    rows = list(dict.fromkeys(row for row, _ in cells))
    head = ["row", "shipped", *names, "without", "corrected: healthy / faulty readings [%]"]
    lines = [
        f"## Keeping offset sensors less a running offset (issue 13): validation, `{model}`",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `python benchmarks/weigh_keep_offsets.py --model {model} --variants {args.variants}`",
        f"- Validation trials ({ts.trials} x {ts.seconds:g} s, data and fault seed {ts.data_seed}); the shipped "
        "estimator on readings corrected in front of its detector (module docstring); knee RMSE [deg], mean over "
        "trials (holds and loads: during the events; two joints: hip / knee). Variants: "
        + "; ".join(f"*{n}* {variant(n)}" for n in names)
        + ".",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        share = " / ".join(
            f"{100 * cells[(row, n + ':healthy')]:.1f} / "
            + ("–" if np.isnan(cells[(row, n + ":faulty")]) else f"{100 * cells[(row, n + ':faulty')]:.0f}")
            for n in names
        )
        vals = " | ".join(_fmt(cells[(row, c)]) for c in ("shipped", *names, "without"))
        lines.append(f"| {row} | {vals} | {share} |")
    lines += [
        "",
        "The LSTM's healthy residual, averaged over a window, against the offsets' size (Offset 90 %, in each "
        "sensor's healthy reading spread; |mean residual| over all sensors and windows):",
        "",
        *stat_lines,
    ]
    return "\n".join(lines)


def _fmt(value) -> str:
    return " / ".join(f"{x:.2f}" for x in np.atleast_1d(value))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="original")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--data", default="runs/data", help="dataset cache root (one folder per model)")
    parser.add_argument("--section", default="keep-offsets")
    parser.add_argument("--rows", default="", help="only these rows (scenario or world names, comma-separated)")
    parser.add_argument("--stats-only", action="store_true", help="print the stats table only (nothing written)")
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    names = args.variants.split(",")
    for name in names:
        variant(name)  # refuse an unknown variant before the run
    torch.set_num_threads(1)
    if args.stats_only:
        ts = trial_set("validation")
        check_selection(data_seeds=[ts.data_seed], fault_seeds=[ts.fault_seed], what="weigh_keep_offsets")
        cfg = DatasetConfig(args.model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
        data = Path(args.data) / args.model
        trials = build_datasets(cfg, data, workers=1, progress=False, purposes=("evaluation",)).evaluation
        est = load_estimator(DATA_DIR / f"estimator_{args.model}.pt", args.model)
        print("\n".join(stats(est, trials, ts)))
        return
    only = set(args.rows.split(",")) if args.rows else None
    cells, stat_lines = run(args.model, names, Path(args.data) / args.model, only)
    body = report(args, args.model, names, cells, stat_lines)
    print(body)
    if not args.no_write:
        update_section(f"{args.section}-{args.model}" if args.model != "original" else args.section, body)


if __name__ == "__main__":
    main()
