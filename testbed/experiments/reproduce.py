"""`softleg reproduce`: the paper's open-loop experiments, side by side with the paper's numbers.

Builds (or reuses) the evaluation trials, takes the shipped estimator (or one given), runs Table 2
(Normal and the four faults on 30 % of the sensors, Separate and Consecutive), Table 3 (Offset on
0-90 %), the faults beyond the paper (Drift, Stuck, Intermittent, Gain loss, Noise burst on 30 %), with
and without fault detection, adds the detector's precision, recall, F1, false alarms and delay, and
writes ``results/<model>/report.md`` with its figures (as the paper's Fig. 5, 6, 7). A model with
several joints (``six_muscle``) gets a column per joint, as the paper's Table 4; several models at
once (``--model all``) also get the paper's Table 4 side by side in ``results/table4.md``.

The grid (models x scenarios x trials x with/without detection) runs through one executor
(``testbed.experiments.executors``): a local process pool by default, or Ray; each finished task is
cached in the run folder, so an interrupted run resumes and a repeated one only re-reads.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import (
    EXTRA_FAULTS,
    PAPER_FAULTS,
    SHIPPED_PREFIX,
    Scenario,
    TrialResult,
    extra_scenarios,
    grid_tasks,
    paper_scenarios,
    resolve_estimator_path,
    run_grid,
    summarize,
    sweep_scenarios,
)
from testbed.experiments.executors import file_digest
from testbed.faults import FaultSchedule, apply_faults, make_fault
from testbed.io import atomic_save, atomic_write_text
from testbed.models import load_model

# The paper's numbers, per model and joint: scenario -> (Separate fd, Separate nofd, Consecutive fd,
# Consecutive nofd); None where the paper gives none (Table 4 lists only the proposed method).
PAPER_TABLE2 = {
    "normal": (5.59, 4.30, 8.37, 4.73),
    "lost": (6.44, 5.10, 6.50, 5.40),
    "stretch": (7.50, 10.9, 6.77, 11.9),
    "offset": (7.03, 22.3, 6.04, 15.5),
    "deviation": (6.71, 11.7, 6.78, 12.8),
}
PAPER_TABLE4_RFLB = {
    "normal": (7.52, None, 9.38, None),
    "lost": (8.30, None, 10.0, None),
    "stretch": (9.74, None, 9.00, None),
    "offset": (9.13, None, 10.3, None),
    "deviation": (9.08, None, 8.83, None),
}
PAPER_TABLE4_SIX_HIP = {
    "normal": (8.08, None, 6.61, None),
    "lost": (8.21, None, 8.06, None),
    "stretch": (9.94, None, 11.0, None),
    "offset": (10.5, None, 8.81, None),
    "deviation": (9.35, None, 11.1, None),
}
PAPER_TABLE4_SIX_KNEE = {
    "normal": (7.91, None, 6.29, None),
    "lost": (8.11, None, 9.05, None),
    "stretch": (9.09, None, 7.71, None),
    "offset": (10.9, None, 7.74, None),
    "deviation": (8.83, None, 9.49, None),
}
PAPER_SCENARIOS = {
    "original": {"knee": PAPER_TABLE2},
    "rflb": {"knee": PAPER_TABLE4_RFLB},
    "six_muscle": {"hip": PAPER_TABLE4_SIX_HIP, "knee": PAPER_TABLE4_SIX_KNEE},
}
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
        model: Leg model (the paper's numbers: Tables 2-3 for ``original``, Table 4 for the others).
        trials: Evaluation trials (paper: 5).
        trial_seconds: Length of each trial (paper: 100 s).
        fault_seed: Seed of the fault draws.
        fraction: Share of the sensors that fail in the Separate and Consecutive scenarios (paper: 30 %).
        quick: A miniature (2 trials x 30 s, three sweep points) to check the pipeline end to end.
    """

    model: str = "original"
    trials: int = 5
    trial_seconds: float = 100.0
    fault_seed: int = 0
    fraction: float = 0.3
    quick: bool = False

    def dataset(self) -> DatasetConfig:
        trials, seconds = (2, 30.0) if self.quick else (self.trials, self.trial_seconds)
        return DatasetConfig(self.model, eval_trials=trials, eval_seconds=seconds)

    def scenarios(self) -> tuple[list[Scenario], list[Scenario], list[Scenario]]:
        """The paper's scenarios (with Consecutive), the faults beyond them, and the Offset sweep."""
        fractions = (0.0, 0.5, 0.9) if self.quick else tuple(i / 10 for i in range(10))
        return (
            paper_scenarios(self.fraction),
            extra_scenarios(self.fraction),
            sweep_scenarios(fractions=fractions),
        )

    def command(self) -> str:
        return f"softleg reproduce --model {self.model}" + (" --quick" if self.quick else "")


@dataclass
class _Prepared:
    cfg: ReproduceConfig
    estimator: str
    trials: list
    tasks: list
    out: Path
    run_dir: Path | None


def _fmt(mean_std: tuple[float, float]) -> str:
    if not np.isfinite(mean_std[0]):
        return "—"
    return f"{mean_std[0]:.2f} ± {mean_std[1]:.2f}"


def _num(value: float, pattern: str = "{:.3f}") -> str:
    return "—" if not np.isfinite(value) else pattern.format(value)


def _cell(value: str, paper: float | None) -> str:
    return value if paper is None else f"{value} [{paper}]"


def estimator_ref(model: str, estimator_path: str | os.PathLike | None) -> str:
    """The task reference of an estimator: the shipped one of ``model`` unless a path is given.

    Raises:
        ValueError: If the artifact does not exist.
    """
    from testbed.artifacts import artifact_path

    if estimator_path is None:
        try:
            artifact_path(None, model)
        except ValueError as exc:
            raise ValueError(f"{exc} and pass --estimator-path (or {model}=PATH with --model all)") from None
        return f"{SHIPPED_PREFIX}{model}"
    return str(artifact_path(estimator_path, model).resolve())


def _prepare(cfg, estimator, out, data_dir, run_dir, progress) -> _Prepared:
    dataset = cfg.dataset()
    trials = build_datasets(dataset, data_dir, progress=progress, purposes=("evaluation",)).evaluation
    paths = [Path(data_dir) / run.filename(dataset) for run in dataset.runs() if run.purpose == "evaluation"]
    main, extra, sweep = cfg.scenarios()
    tasks = grid_tasks(cfg.model, estimator, dataset, paths, main + extra + sweep, fault_seed=cfg.fault_seed)
    return _Prepared(cfg, estimator, trials, tasks, Path(out), None if run_dir == "" else Path(run_dir))


def default_run_dir(data_dir: str | os.PathLike) -> Path:
    """Where task results are cached by default: beside the trials they were computed on.

    The file names are digests of everything a result depends on, so runs with other estimators,
    seeds or sizes share the folder without ever reading each other's results.
    """
    return Path(data_dir) / "reproduce"


def reproduce(
    cfg: ReproduceConfig,
    out: str | os.PathLike,
    data_dir: str | os.PathLike,
    *,
    estimator_path: str | os.PathLike | None = None,
    executor=None,
    run_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> Path:
    """Run the experiments of one model and write ``out/report.md`` (plus ``results.json`` and figures).

    Args:
        cfg: What to run.
        out: Report folder.
        data_dir: Evaluation-trial cache.
        estimator_path: Estimator artifact (default: the shipped one of ``cfg.model``).
        executor: Where the grid runs (default: in this process); see ``testbed.experiments.executors``.
        run_dir: Folder of the per-task cache (default :func:`default_run_dir`); ``""`` caches nothing.
        progress: Show progress bars.
    """
    return reproduce_many(
        [cfg],
        [out],
        [data_dir],
        estimator_paths=[estimator_path],
        executor=executor,
        run_dirs=[run_dir],
        progress=progress,
    )[0]


def reproduce_many(
    cfgs: list[ReproduceConfig],
    outs: list[str | os.PathLike],
    data_dirs: list[str | os.PathLike],
    *,
    estimator_paths: list[str | os.PathLike | None] | None = None,
    executor=None,
    run_dirs: list[str | os.PathLike | None] | None = None,
    table4: str | os.PathLike | None = None,
    progress: bool = True,
) -> list[Path]:
    """Several models' grids through one executor (so the workers stay busy across models).

    Writes one report per model and, with ``table4``, the paper's Table 4 beside every model's numbers.
    Every estimator is checked before anything runs.
    """
    estimator_paths = estimator_paths or [None] * len(cfgs)
    run_dirs = run_dirs or [None] * len(cfgs)
    refs = [estimator_ref(c.model, p) for c, p in zip(cfgs, estimator_paths, strict=True)]
    prepared = [
        _prepare(c, ref, o, d, default_run_dir(d) if r is None else r, progress)
        for c, ref, o, d, r in zip(cfgs, refs, outs, data_dirs, run_dirs, strict=True)
    ]
    tasks = [t for p in prepared for t in p.tasks]
    caches = [None if p.run_dir is None else p.run_dir / "tasks" for p in prepared]
    desc = "evaluate " + ",".join(c.model for c in cfgs)
    start = time.perf_counter()
    results, ran = run_grid(
        tasks,
        executor,
        [c for p, c in zip(prepared, caches, strict=True) for _ in p.tasks],
        progress=progress,
        desc=desc,
    )
    wall = time.perf_counter() - start
    reports, per_model, i = [], {}, 0
    for p in prepared:
        mine = results[i : i + len(p.tasks)]
        i += len(p.tasks)
        per_model[p.cfg.model] = (p, mine)
        reports.append(_write_report(p, mine))
    if table4 is not None:
        _write_table4(Path(table4), per_model)
    if progress:
        where = executor.describe() if executor is not None else "this process"
        print(f"evaluated {len(tasks)} tasks ({ran} run, {len(tasks) - ran} cached) in {wall:.0f} s on {where}")
    return reports


# ---------------------------------------------------------------------------------------- reports
def _consecutive_segments(results: list[TrialResult], joint: int) -> dict[tuple[str, bool], tuple[float, float]]:
    """Mean ± std over trials of the RMSE of ``joint`` in each 20 s state of the Consecutive run."""
    table: dict[tuple[str, bool], list[float]] = {}
    for r in results:
        if r.scenario == "consecutive":
            for name, v in r.segment_rmse_deg.items():
                table.setdefault((name, r.fault_detection), []).append(float(v[joint]))
    return {k: (float(np.mean(v)), float(np.std(v))) for k, v in table.items()}


def _detection_cells(results: list[TrialResult], name: str) -> list[str]:
    det = [r.detection for r in results if r.scenario == name and r.fault_detection]
    vals = [
        np.nanmean([d[k] for d in det]) if any(np.isfinite(d[k]) for d in det) else np.nan
        for k in ("precision", "recall", "f1", "false_alarm_rate", "detection_delay_s")
    ]
    if not np.isfinite(vals[1]):  # no faulty readings: precision means nothing
        vals[0] = np.nan
    return [_num(vals[0]), _num(vals[1]), _num(vals[2]), _num(100 * vals[3], "{:.2f} %"), _num(vals[4], "{:.2f}")]


def _fault_params(name: str) -> str:
    import dataclasses

    fault = make_fault(name)
    params = [f"{f.name} {getattr(fault, f.name):g}" for f in dataclasses.fields(fault)]
    return ", ".join(params) or "—"


def _artifact_name(ref: str) -> str:
    """A short name for an estimator in a report: the file name, with its run folder if not shipped."""
    path = resolve_estimator_path(ref)
    return path.name if ref.startswith(SHIPPED_PREFIX) else f"{path.parent.name}/{path.name}"


def _write_report(p: _Prepared, results: list[TrialResult]) -> Path:
    cfg, out, trials = p.cfg, p.out, p.trials
    joints = load_model(cfg.model).joint_names
    paper = PAPER_SCENARIOS.get(cfg.model, {})
    main, extra, sweep = cfg.scenarios()
    tables = {j: summarize(results, joint=i) for i, j in enumerate(joints)}
    segments = {j: _consecutive_segments(results, i) for i, j in enumerate(joints)}
    atomic_write_text(out / "results.json", json.dumps([r.to_dict() for r in results], indent=1))
    pct = round(100 * cfg.fraction)
    source = {"original": "Tables 2-3", "rflb": "Table 4, RFLB", "six_muscle": "Table 4, 6-muscles"}.get(cfg.model)
    artifact = resolve_estimator_path(p.estimator)
    estimator = (
        f"{'shipped ' if p.estimator.startswith(SHIPPED_PREFIX) else ''}`{_artifact_name(p.estimator)}`, "
        f"sha256 {file_digest(artifact)[:12]}"
    )
    lines = [
        f"# Reproducing the paper: {cfg.model}",
        "",
        f"{len(trials)} trials x {trials[0].duration:.0f} s of babbling on the leg the estimator ({estimator}) "
        f"was trained on; {'/'.join(joints)} RMSE in degrees, first 50 steps ignored, mean ± std over trials"
        + (f"; the paper's numbers ({source}) in brackets" if paper else "")
        + f". Command: `{cfg.command()}"
        + ("" if p.estimator.startswith(SHIPPED_PREFIX) else f" --estimator-path {_artifact_name(p.estimator)}")
        + "`.",
        "",
    ]
    if len(joints) == 1:
        title = "Table 2" if cfg.model == "original" else "Table 2 (the paper's Table 4 for this model)"
        lines += [
            f"## {title}: degradation scenarios ({pct} % of the sensors)",
            "",
            "| scenario | Separate, with fault detection | Separate, without | Consecutive, with "
            "| Consecutive, without |",
            "|---|---|---|---|---|",
        ]
        j = joints[0]
        for name in ("normal", *PAPER_FAULTS):
            ref = paper.get(j, {}).get(name, (None,) * 4)
            cells = [
                _fmt(tables[j][(name, True)]),
                _fmt(tables[j][(name, False)]),
                _fmt(segments[j].get((name, True), (np.nan, np.nan))),
                _fmt(segments[j].get((name, False), (np.nan, np.nan))),
            ]
            lines.append(f"| {name} | " + " | ".join(_cell(c, r) for c, r in zip(cells, ref, strict=True)) + " |")
    else:
        head = " | ".join(f"{j}, with fault detection | {j}, without" for j in joints)
        lines += [
            f"## Table 4: degradation scenarios ({pct} % of the sensors), one column pair per joint",
            "",
            f"| scenario | dataset | {head} |",
            "|---|---|" + "---|" * (2 * len(joints)),
        ]
        for name in ("normal", *PAPER_FAULTS):
            for d, dataset in enumerate(("Separate", "Consecutive")):
                cells = []
                for j in joints:
                    ref = paper.get(j, {}).get(name, (None,) * 4)
                    if dataset == "Separate":
                        vals = tables[j][(name, True)], tables[j][(name, False)]
                    else:
                        nan = (np.nan, np.nan)
                        vals = segments[j].get((name, True), nan), segments[j].get((name, False), nan)
                    cells += [_cell(_fmt(vals[0]), ref[2 * d]), _cell(_fmt(vals[1]), ref[2 * d + 1])]
                lines.append(f"| {name} | {dataset} | " + " | ".join(cells) + " |")
    whole = ", ".join(
        f"{j}: {_fmt(tables[j][('consecutive', True)])} with fault detection, "
        f"{_fmt(tables[j][('consecutive', False)])} without"
        for j in joints
    )
    lines += ["", f"Consecutive run as a whole: {whole}.", ""]

    head = " | ".join(f"{j}, with fault detection | {j}, without" for j in joints) if len(joints) > 1 else None
    lines += [
        "## Table 3: Offset on a growing share of the sensors",
        "",
        f"| Offset [%] | {head or 'with fault detection | without'} |",
        "|---|" + "---|" * (2 * len(joints)),
    ]
    for s in sweep:
        share = int(s.name.rsplit("_", 1)[1])
        ref = PAPER_TABLE3.get(share) if cfg.model == "original" else None
        cells = []
        for j in joints:
            fd, nofd = _fmt(tables[j][(s.name, True)]), _fmt(tables[j][(s.name, False)])
            cells += [fd, nofd] if ref is None else [f"{fd} [{ref[0]}]", f"{nofd} [{ref[1]}]"]
        lines.append(f"| {share} | " + " | ".join(cells) + " |")

    rmse_head = (
        " | ".join(f"{j}, with | {j}, without" for j in joints) if len(joints) > 1 else "with fault detection | without"
    )
    lines += [
        "",
        f"## Beyond the paper's faults: Separate, {pct} % of the sensors",
        "",
        "Each fault of `testbed.faults` the paper does not test, with its default parameters, on the same trials "
        "and the same 30 % draw as the Separate table. Detection columns as in the next section.",
        "",
        f"| fault | parameters | {rmse_head} | precision | recall | F1 | healthy false alarms | "
        "mean detection delay [s] |",
        "|---|---|" + "---|" * (2 * len(joints) + 5),
    ]
    for s in extra:
        cells = []
        for j in joints:
            cells += [_fmt(tables[j][(s.name, True)]), _fmt(tables[j][(s.name, False)])]
        cells += _detection_cells(results, s.name)
        lines.append(f"| {s.name} | {_fault_params(s.name)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Fault detection (not in the paper)",
        "",
        "Precision and recall of the zeroed readings against the true fault mask (steps >= 50); false alarms as a "
        "share of healthy readings; delay from a fault's onset (or from step 50, for a fault already active "
        "then) to the sensor's first zeroing.",
        "",
        "| scenario | precision | recall | F1 | healthy false alarms | mean detection delay [s] |",
        "|---|---|---|---|---|---|",
    ]
    for s in main + sweep:
        lines.append(f"| {s.name} | " + " | ".join(_detection_cells(results, s.name)) + " |")
    lines += goal_lines(cfg.model, tables, segments, results)
    figures = _figures(p, tables, sweep)
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figures]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report


SCENARIOS_30 = ("lost", "stretch", "offset", "deviation")


def goal_lines(model: str, tables: dict, segments: dict, results: list[TrialResult]) -> list[str]:
    """The issue's accuracy goals, checked against this run's tables (met / missed with the numbers).

    ``original``: Normal with detection at most 3.0 deg and at most 0.3 above Normal without; every 30 %
    scenario (Separate and the Consecutive states) at most 1.0 above Normal; Offset without detection at
    least 5 above Normal; the sweep's 50 % / 80 % points at most 1.5 / 4 above 0 %; Offset's F1 at least
    0.95 and healthy false alarms under 1 %. Other models: every 30 % scenario at most 2.0 above Normal,
    per joint. Points a quick run lacks are skipped.
    """

    def verdict(ok: bool) -> str:
        return "met" if ok else "**missed**"

    def mean(table: dict, key: tuple[str, bool]) -> float:
        return table.get(key, (np.nan, np.nan))[0]

    lines = ["", "## Goals (issue 5)", ""]
    if model == "original":
        t, seg = tables[next(iter(tables))], segments[next(iter(segments))]
        normal, normal_nofd = mean(t, ("normal", True)), mean(t, ("normal", False))
        lines.append(
            f"- Normal with fault detection {normal:.2f} deg, {normal - normal_nofd:+.2f} against without "
            f"(at most 3.0 and +0.3): {verdict(normal <= 3.0 and normal - normal_nofd <= 0.3)}."
        )
        cells = [(f"{n} Separate", mean(t, (n, True))) for n in SCENARIOS_30]
        cells += [(f"{n} Consecutive", mean(seg, (n, True))) for n in SCENARIOS_30]
        cells = [(n, v) for n, v in cells if np.isfinite(v)]
        worst = max(cells, key=lambda c: c[1])
        lines.append(
            "- Every 30 % scenario with fault detection at most +1.0 above Normal: "
            + ", ".join(f"{n} {v - normal:+.2f}" for n, v in cells)
            + f"; worst {worst[0]} {worst[1] - normal:+.2f}: {verdict(worst[1] - normal <= 1.0)}."
        )
        off = mean(t, ("offset", False)) - normal_nofd
        lines.append(
            f"- Offset 30 % without fault detection {off:+.2f} above Normal (at least +5): {verdict(off >= 5)}."
        )
        zero = mean(t, ("offset_0", True))
        for pct, bound in ((50, 1.5), (80, 4.0)):
            v = mean(t, (f"offset_{pct}", True))
            if np.isfinite(v) and np.isfinite(zero):
                lines.append(
                    f"- Sweep with fault detection, {pct} %: {v - zero:+.2f} above 0 % (at most +{bound:g}): "
                    f"{verdict(v - zero <= bound)}."
                )
        det = [r.detection for r in results if r.scenario == "offset" and r.fault_detection]
        if det:
            f1 = float(np.nanmean([d["f1"] for d in det]))
            fa = float(np.nanmean([d["false_alarm_rate"] for d in det]))
            lines.append(f"- Offset 30 %: detector F1 {f1:.3f} (at least 0.95): {verdict(f1 >= 0.95)}; healthy false "
                         f"alarms {100 * fa:.2f} % (under 1 %): {verdict(fa < 0.01)}.")  # fmt: skip
    else:
        for j, t in tables.items():
            normal = mean(t, ("normal", True))
            cells = [(n, mean(t, (n, True)) - normal) for n in SCENARIOS_30]
            worst = max(cells, key=lambda c: c[1])
            lines.append(
                f"- {j}: every 30 % scenario (Separate) with fault detection at most +2.0 above Normal "
                f"({normal:.2f}): " + ", ".join(f"{n} {d:+.2f}" for n, d in cells) + f": {verdict(worst[1] <= 2.0)}."
            )
    return lines


def _write_table4(path: Path, per_model: dict[str, tuple[_Prepared, list[TrialResult]]]) -> None:
    """The paper's Table 4 layout (with fault detection) for every model run, the paper's numbers beside."""
    columns = []
    for model, (_, results) in per_model.items():
        joints = load_model(model).joint_names
        for i, j in enumerate(joints):
            columns.append((model, j, summarize(results, joint=i), _consecutive_segments(results, i)))
    head = " | ".join(f"{m} ({j})" if len(load_model(m).joint_names) > 1 else m for m, j, *_ in columns)
    own = "".join(
        f" --estimator-path {model}={_artifact_name(p.estimator)}"
        for model, (p, _) in per_model.items()
        if not p.estimator.startswith(SHIPPED_PREFIX)
    )
    lines = [
        "# Table 4: proprioception RMSE with different leg models",
        "",
        "With fault detection, mean ± std over trials in degrees; the paper's numbers in brackets (Table 2 for "
        "original, Table 4 for the others). Each model's full report is in its own folder. Command: "
        f"`softleg reproduce --model all{own}`.",
        "",
        f"| scenario | dataset | {head} |",
        "|---|---|" + "---|" * len(columns),
    ]
    for name in ("normal", *PAPER_FAULTS):
        for d, dataset in enumerate(("Separate", "Consecutive")):
            cells = []
            for model, j, table, seg in columns:
                ref = PAPER_SCENARIOS.get(model, {}).get(j, {}).get(name, (None,) * 4)[2 * d]
                val = table[(name, True)] if d == 0 else seg.get((name, True), (np.nan, np.nan))
                cells.append(_cell(_fmt(val), ref))
            lines.append(f"| {name} | {dataset} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Beyond the paper's faults ({', '.join(EXTRA_FAULTS)}): see each model's report.",
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _figures(p: _Prepared, tables, sweep) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.experiments.training import load_estimator

    cfg, out, trial = p.cfg, p.out, p.trials[0]
    joints = list(tables)
    paths = []
    names = ["normal", *PAPER_FAULTS, *EXTRA_FAULTS]
    x = np.arange(len(names))
    fig, axes = plt.subplots(len(joints), 1, figsize=(10, 3.6 * len(joints)), squeeze=False)
    for ax, j in zip(axes[:, 0], joints, strict=True):
        for off, fd, label in ((-0.2, True, "with fault detection"), (0.2, False, "without")):
            m = [tables[j][(n, fd)][0] for n in names]
            e = [tables[j][(n, fd)][1] for n in names]
            ax.bar(x + off, m, 0.4, yerr=e, capsize=3, label=label)
        ax.axvline(len(PAPER_FAULTS) + 0.5, color="grey", lw=0.5, ls="--")
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel(f"{j} RMSE [deg]")
        ax.legend()
    axes[0, 0].set_title(
        f"{cfg.model}: Separate scenarios, {round(100 * cfg.fraction)} % of the sensors (as Fig. 5; "
        "right of the line: beyond the paper)"
    )
    fig.tight_layout()
    paths.append(out / "fig5_scenarios.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)

    share = [int(s.name.rsplit("_", 1)[1]) for s in sweep]
    fig, axes = plt.subplots(1, len(joints), figsize=(7 * len(joints), 4), squeeze=False)
    for ax, j in zip(axes[0], joints, strict=True):
        for fd, label in ((True, "with fault detection"), (False, "without")):
            m = np.array([tables[j][(s.name, fd)][0] for s in sweep])
            e = np.array([tables[j][(s.name, fd)][1] for s in sweep])
            ax.errorbar(share, m, yerr=e, marker="o", capsize=3, label=label)
        if cfg.model == "original":
            ax.plot(list(PAPER_TABLE3), [v[0] for v in PAPER_TABLE3.values()], "k--", lw=1, label="paper, with")
        ax.set_xlabel("sensors with Offset [%]")
        ax.set_ylabel(f"{j} RMSE [deg]")
        ax.set_title(f"{cfg.model}: Offset sweep (as Fig. 7)")
        ax.legend()
    fig.tight_layout()
    paths.append(out / "fig7_sweep.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)

    estimator = load_estimator(resolve_estimator_path(p.estimator), cfg.model)
    faulty = apply_faults(trial, FaultSchedule.consecutive(fraction=cfg.fraction), seed=cfg.fault_seed * 1000)
    with_fd = estimator.estimate(faulty.u, faulty.readings)
    without = estimator.with_options(fault_detection=False).estimate(faulty.u, faulty.readings)
    fig, axes = plt.subplots(len(joints) + 1, 1, figsize=(11, 3 * (len(joints) + 1)), sharex=True)
    for i, (ax, j) in enumerate(zip(axes[:-1], joints, strict=True)):
        ax.plot(trial.time, np.degrees(trial.angles[:, i]), "k", lw=1.5, label=f"true {j}")
        ax.plot(trial.time, np.degrees(with_fd.angles[:, i]), lw=1, label="with fault detection")
        ax.plot(trial.time, np.degrees(without.angles[:, i]), lw=1, alpha=0.7, label="without")
        for t in (20, 40, 60, 80):
            ax.axvline(t, color="grey", lw=0.5)
        ax.set_ylabel(f"{j} [deg]")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title("Consecutive: Normal -> Lost -> Stretch -> Offset -> Deviation every 20 s (as Fig. 6)")
    truth, zeroed = faulty.fault_mask.T, with_fd.zeroed.T
    img = np.ones(truth.shape + (3,))
    img[truth & zeroed] = (0.1, 0.6, 0.1)
    img[truth & ~zeroed] = (0.9, 0.1, 0.1)
    img[~truth & zeroed] = (0.95, 0.7, 0.1)
    a2 = axes[-1]
    a2.imshow(img, aspect="auto", interpolation="nearest", extent=(trial.time[0], trial.time[-1], truth.shape[0], 0))
    a2.set_ylabel("sensor")
    a2.set_xlabel("time [s]")
    a2.set_title("zeroing mask: green = faulty & zeroed, red = missed, amber = false alarm", fontsize=9)
    fig.tight_layout()
    paths.append(out / "fig6_consecutive.png")
    atomic_save(paths[-1], lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return paths
