"""`softleg reproduce`: the paper's open-loop experiments, side by side with the paper's numbers.

Builds (or reuses) the evaluation trials, takes the shipped estimator (or one given), runs Table 2
(Normal and the four faults on 30 % of the sensors, Separate and Consecutive), Table 3 (Offset on
0-90 %), with and without fault detection, adds the detector's precision, recall, F1, false alarms
and delay, and writes ``results/<model>/report.md`` with its figures (as the paper's Fig. 5, 6, 7).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import (
    PAPER_FAULTS,
    TrialResult,
    evaluate,
    paper_scenarios,
    summarize,
    sweep_scenarios,
)
from testbed.faults import FaultSchedule, apply_faults
from testbed.io import atomic_save, atomic_write_text

# The paper's Table 2 (original model): scenario -> (Separate fd, Separate nofd, Consecutive fd, Consecutive nofd)
PAPER_TABLE2 = {
    "normal": (5.59, 4.30, 8.37, 4.73),
    "lost": (6.44, 5.10, 6.50, 5.40),
    "stretch": (7.50, 10.9, 6.77, 11.9),
    "offset": (7.03, 22.3, 6.04, 15.5),
    "deviation": (6.71, 11.7, 6.78, 12.8),
}
# Table 4, RFLB column (the paper lists only the proposed method there): Separate fd, -, Consecutive fd, -
PAPER_TABLE4_RFLB = {
    "normal": (7.52, None, 9.38, None),
    "lost": (8.30, None, 10.0, None),
    "stretch": (9.74, None, 9.00, None),
    "offset": (9.13, None, 10.3, None),
    "deviation": (9.08, None, 8.83, None),
}
PAPER_SCENARIOS = {"original": PAPER_TABLE2, "rflb": PAPER_TABLE4_RFLB}
# Table 3: Offset percentage -> (fd, nofd)
PAPER_TABLE3 = {
    0: (5.53, 4.31),
    10: (5.91, 13.9),
    20: (6.17, 25.6),
    30: (6.39, 26.9),
    40: (8.30, 30.1),
    50: (8.83, 31.6),
    60: (10.8, 32.4),
    70: (11.9, 30.8),
    80: (12.5, 33.9),
    90: (20.5, 34.0),
}


@dataclass(frozen=True)
class ReproduceConfig:
    """One reproduction run.

    Attributes:
        model: Leg model (the paper's numbers are given for ``original``).
        trials: Evaluation trials (paper: 5).
        trial_seconds: Length of each trial (paper: 100 s).
        fault_seed: Seed of the fault draws.
        quick: A miniature (2 trials x 30 s, three sweep points) to check the pipeline end to end.
    """

    model: str = "original"
    trials: int = 5
    trial_seconds: float = 100.0
    fault_seed: int = 0
    quick: bool = False

    def dataset(self) -> DatasetConfig:
        trials, seconds = (2, 30.0) if self.quick else (self.trials, self.trial_seconds)
        return DatasetConfig(self.model, eval_trials=trials, eval_seconds=seconds)


def _fmt(mean_std: tuple[float, float]) -> str:
    if not np.isfinite(mean_std[0]):
        return "—"
    return f"{mean_std[0]:.2f} ± {mean_std[1]:.2f}"


def _num(value: float, pattern: str = "{:.3f}") -> str:
    return "—" if not np.isfinite(value) else pattern.format(value)


def reproduce(cfg: ReproduceConfig, estimator, out: str | os.PathLike, data_dir: str | os.PathLike) -> Path:
    """Run the experiments and write ``out/report.md`` (plus ``results.json`` and PNG figures)."""
    out = Path(out)
    trials = build_datasets(cfg.dataset(), data_dir, progress=True, purposes=("evaluation",)).evaluation
    main = paper_scenarios()
    fractions = (0.0, 0.5, 0.9) if cfg.quick else tuple(i / 10 for i in range(10))
    sweep = sweep_scenarios(fractions=fractions)
    results = evaluate(estimator, trials, main + sweep, fault_seed=cfg.fault_seed)
    table = summarize(results)
    rows = [_row(r) for r in results]
    atomic_write_text(out / "results.json", json.dumps(rows, indent=1))

    consecutive = _consecutive_segments(results)
    lines = [
        f"# Reproducing the paper: {cfg.model}",
        "",
        f"{len(trials)} trials x {trials[0].duration:.0f} s of babbling on the leg the estimator was trained on; knee "
        "RMSE in degrees, first 50 steps ignored, mean ± std over trials; the paper's numbers in brackets "
        "(Tables 2-3 for original, Table 4 for rflb). Command: `softleg reproduce --model "
        f"{cfg.model}{' --quick' if cfg.quick else ''}`.",
        "",
        "## Table 2: degradation scenarios (30 % of the sensors)",
        "",
        "| scenario | Separate, with fault detection | Separate, without | Consecutive, with | Consecutive, without |",
        "|---|---|---|---|---|",
    ]
    for name in ("normal", *PAPER_FAULTS):
        paper = PAPER_SCENARIOS.get(cfg.model, {}).get(name)
        cells = [_fmt(table[(name, True)]), _fmt(table[(name, False)])]
        cells += [
            _fmt(consecutive.get((name, True), (np.nan, np.nan))),
            _fmt(consecutive.get((name, False), (np.nan, np.nan))),
        ]
        if paper:
            cells = [c if p is None else f"{c} [{p}]" for c, p in zip(cells, paper, strict=True)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Consecutive run as a whole: {_fmt(table[('consecutive', True)])} with fault detection, "
        f"{_fmt(table[('consecutive', False)])} without.",
        "",
        "## Table 3: Offset on a growing share of the sensors",
        "",
        "| Offset [%] | with fault detection | without |",
        "|---|---|---|",
    ]
    for s in sweep:
        pct = int(s.name.rsplit("_", 1)[1])
        paper = PAPER_TABLE3.get(pct) if cfg.model == "original" else None
        fd, nofd = _fmt(table[(s.name, True)]), _fmt(table[(s.name, False)])
        if paper:
            fd, nofd = f"{fd} [{paper[0]}]", f"{nofd} [{paper[1]}]"
        lines.append(f"| {pct} | {fd} | {nofd} |")
    lines += [
        "",
        "## Fault detection (not in the paper)",
        "",
        "| scenario | precision | recall | F1 | healthy false alarms | mean detection delay [s] |",
        "|---|---|---|---|---|---|",
    ]
    for s in main + sweep:
        det = [r.detection for r in results if r.scenario == s.name and r.fault_detection]
        vals = [
            np.nanmean([d[k] for d in det]) if any(np.isfinite(d[k]) for d in det) else np.nan
            for k in ("precision", "recall", "f1", "false_alarm_rate", "detection_delay_s")
        ]
        if not np.isfinite(vals[1]):  # no faulty readings: precision means nothing
            vals[0] = np.nan
        cells = [_num(vals[0]), _num(vals[1]), _num(vals[2]), _num(100 * vals[3], "{:.2f} %"), _num(vals[4], "{:.2f}")]
        lines.append(f"| {s.name} | " + " | ".join(cells) + " |")
    figures = _figures(cfg, estimator, trials[0], table, sweep, out)
    lines += [""] + [f"![{p.stem}]({p.name})" for p in figures]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report


def _row(r: TrialResult) -> dict:
    return {
        "scenario": r.scenario,
        "trial": r.trial,
        "fault_detection": r.fault_detection,
        "rmse_deg": r.rmse_deg.tolist(),
        "detection": r.detection,
        "segments": {k: v.tolist() for k, v in r.segment_rmse_deg.items()},
    }


def _consecutive_segments(results: list[TrialResult]) -> dict[tuple[str, bool], tuple[float, float]]:
    """Mean ± std over trials of the knee RMSE in each 20 s state of the Consecutive run."""
    table: dict[tuple[str, bool], list[float]] = {}
    for r in results:
        if r.scenario == "consecutive":
            for name, v in r.segment_rmse_deg.items():
                table.setdefault((name, r.fault_detection), []).append(float(v[-1]))
    return {k: (float(np.mean(v)), float(np.std(v))) for k, v in table.items()}


def _figures(cfg, estimator, trial, table, sweep, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    names = ["normal", *PAPER_FAULTS]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(8, 4))
    for off, fd, label in ((-0.2, True, "with fault detection"), (0.2, False, "without")):
        m = [table[(n, fd)][0] for n in names]
        e = [table[(n, fd)][1] for n in names]
        ax.bar(x + off, m, 0.4, yerr=e, capsize=3, label=label)
    ax.set_xticks(x, names)
    ax.set_ylabel("knee RMSE [deg]")
    ax.set_title(f"{cfg.model}: Separate scenarios, 30 % of the sensors (as Fig. 5)")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "fig5_scenarios.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)

    pct = [int(s.name.rsplit("_", 1)[1]) for s in sweep]
    fig, ax = plt.subplots(figsize=(7, 4))
    for fd, label in ((True, "with fault detection"), (False, "without")):
        m = np.array([table[(s.name, fd)][0] for s in sweep])
        e = np.array([table[(s.name, fd)][1] for s in sweep])
        ax.errorbar(pct, m, yerr=e, marker="o", capsize=3, label=label)
    if cfg.model == "original":
        ax.plot(list(PAPER_TABLE3), [v[0] for v in PAPER_TABLE3.values()], "k--", lw=1, label="paper, with")
    ax.set_xlabel("sensors with Offset [%]")
    ax.set_ylabel("knee RMSE [deg]")
    ax.set_title(f"{cfg.model}: Offset sweep (as Fig. 7)")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "fig7_sweep.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)

    faulty = apply_faults(trial, FaultSchedule.consecutive(), seed=cfg.fault_seed * 1000)
    with_fd = estimator.estimate(faulty.u, faulty.readings)
    without = estimator.with_options(fault_detection=False).estimate(faulty.u, faulty.readings)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    a1.plot(trial.time, np.degrees(trial.angles[:, -1]), "k", lw=1.5, label="true knee")
    a1.plot(trial.time, np.degrees(with_fd.angles[:, -1]), lw=1, label="with fault detection")
    a1.plot(trial.time, np.degrees(without.angles[:, -1]), lw=1, alpha=0.7, label="without")
    for t in (20, 40, 60, 80):
        a1.axvline(t, color="grey", lw=0.5)
    a1.set_ylabel("knee [deg]")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title("Consecutive: Normal -> Lost -> Stretch -> Offset -> Deviation every 20 s (as Fig. 6)")
    truth, zeroed = faulty.fault_mask.T, with_fd.zeroed.T
    img = np.ones(truth.shape + (3,))
    img[truth & zeroed] = (0.1, 0.6, 0.1)
    img[truth & ~zeroed] = (0.9, 0.1, 0.1)
    img[~truth & zeroed] = (0.95, 0.7, 0.1)
    a2.imshow(img, aspect="auto", interpolation="nearest", extent=(trial.time[0], trial.time[-1], truth.shape[0], 0))
    a2.set_ylabel("sensor")
    a2.set_xlabel("time [s]")
    a2.set_title("zeroing mask: green = faulty & zeroed, red = missed, amber = false alarm", fontsize=9)
    fig.tight_layout()
    paths.append(out / "fig6_consecutive.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return paths
