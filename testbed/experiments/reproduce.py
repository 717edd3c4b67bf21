"""`softleg reproduce`: the paper's open-loop experiments, side by side with the paper's numbers.

Which trials (:mod:`testbed.splits`): the paper's protocol (5 x 100 s) on ``TEST_PAPER_TRIALS`` for the
tables beside the paper's (mean ± sample std), and the larger held-out ``TEST_TRIALS`` (20 x 100 s) with
95 % t-intervals (:mod:`testbed.experiments.stats`), on which every goal of
:mod:`testbed.experiments.goals` gets its verdict: met, missed or undecided. ``split="validation"``
runs the same pipeline on the validation sets (``LEGACY_TRIALS`` and ``VALIDATION_TRIALS``), for
choosing; the committed reports are on test.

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

from testbed import splits
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments.evaluation import (
    EXTRA_FAULTS,
    PAPER_FAULTS,
    SHIPPED_PREFIX,
    Scenario,
    TrialResult,
    TrialTable,
    extra_scenarios,
    grid_tasks,
    paper_scenarios,
    resolve_estimator_path,
    run_grid,
    sweep_scenarios,
    trial_fault_seed,
)
from testbed.experiments.goals import open_loop_goals, world_goals
from testbed.experiments.provenance import provenance_line
from testbed.experiments.stats import Samples, check, goal_section
from testbed.experiments.world import world_samples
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


#: The two trial sets of each split: (the paper's protocol, the held-out set the verdicts are read on).
SPLIT_SETS = {"test": ("test-paper", "test"), "validation": ("legacy", "validation")}
ROLES = ("paper", "heldout")
QUICK_TRIALS, QUICK_SECONDS = 2, 30.0


@dataclass(frozen=True)
class ReproduceConfig:
    """One reproduction run: two trial sets of one split (see the module docstring).

    Attributes:
        model: Leg model (the paper's numbers: Tables 2-3 for ``original``, Table 4 for the others).
        trials: Trials of the held-out set (default: the whole set, 20 on test). With ``quick``, both
            sets take this many (default 2).
        trial_seconds: Length of each trial (default: 100 s as the paper; quick: 30 s).
        fault_seed: Base seed of the fault draws of both sets (default: each set's own).
        fraction: Share of the sensors that fail in the Separate and Consecutive scenarios (paper: 30 %).
        quick: A miniature (2 trials x 30 s per set, three sweep points) to check the pipeline end to end.
        split: ``test`` (the committed reports) or ``validation`` (the same pipeline, for choosing).
        paper_trials: Trials of the paper-protocol set (default: the paper's 5; quick: as ``trials``).
    """

    model: str = "original"
    trials: int | None = None
    trial_seconds: float | None = None
    fault_seed: int | None = None
    fraction: float = 0.3
    quick: bool = False
    split: str = "test"
    paper_trials: int | None = None

    def __post_init__(self) -> None:
        if self.split not in SPLIT_SETS:
            raise ValueError(f"unknown split {self.split!r}; valid: {', '.join(SPLIT_SETS)}")
        for name in ("trials", "paper_trials"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be at least 1, got {value}")
        if self.trial_seconds is not None and not self.trial_seconds > 0:
            raise ValueError(f"trial_seconds must be positive, got {self.trial_seconds}")
        for role in ROLES:
            s, n = self.trial_set(role), self.n_trials(role)
            if n > s.trials:
                raise ValueError(f"the {s.name} trial set has {s.trials} trials; {n} asked for")

    def trial_set(self, role: str) -> splits.TrialSet:
        """The :mod:`testbed.splits` set of ``role`` (``paper`` or ``heldout``)."""
        return splits.trial_set(SPLIT_SETS[self.split][ROLES.index(role)])

    def n_trials(self, role: str) -> int:
        """How many of the set's trials run (its first ones)."""
        given = self.trials if role == "heldout" else self.paper_trials
        if given is not None:
            return given
        if self.quick:
            return self.trials or QUICK_TRIALS
        return self.trial_set(role).trials

    def seconds(self) -> float:
        return self.trial_seconds or (QUICK_SECONDS if self.quick else 100.0)

    def fault_seed_of(self, role: str) -> int:
        return self.trial_set(role).fault_seed if self.fault_seed is None else self.fault_seed

    def dataset(self, role: str = "heldout") -> DatasetConfig:
        """The evaluation trials of ``role``'s set as a dataset configuration (its first ``n_trials``)."""
        s = self.trial_set(role)
        return DatasetConfig(self.model, seed=s.data_seed, eval_trials=self.n_trials(role), eval_seconds=self.seconds())

    def scenarios(self) -> tuple[list[Scenario], list[Scenario], list[Scenario]]:
        """The paper's scenarios (with Consecutive), the faults beyond them, and the Offset sweep."""
        fractions = (0.0, 0.5, 0.9) if self.quick else tuple(i / 10 for i in range(10))
        return (
            paper_scenarios(self.fraction),
            extra_scenarios(self.fraction),
            sweep_scenarios(fractions=fractions),
        )

    def check_selection(self) -> None:
        """A validation run is for choosing: refuse any test seed it would read (:mod:`testbed.splits`)."""
        if self.split == "validation":
            splits.check_selection(
                data_seeds=[self.trial_set(r).data_seed for r in ROLES],
                fault_seeds=[self.fault_seed_of(r) for r in ROLES],
                what="softleg reproduce --split validation",
            )

    def command(self) -> str:
        flags = [f"--model {self.model}"]
        flags += [f"--split {self.split}"] if self.split != "test" else []
        flags += ["--quick"] if self.quick else []
        flags += [f"--trials {self.trials}"] if self.trials is not None else []
        return "softleg reproduce " + " ".join(flags)


@dataclass
class _Part:
    """One trial set of a model's run: its trials and grid tasks."""

    role: str
    trial_set: splits.TrialSet
    trials: list
    tasks: list


@dataclass
class _Prepared:
    cfg: ReproduceConfig
    estimator: str
    parts: dict[str, _Part]
    out: Path
    run_dir: Path | None
    data_dir: Path

    @property
    def tasks(self) -> list:
        return [t for part in self.parts.values() for t in part.tasks]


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


def set_tasks(cfg: ReproduceConfig, estimator: str, data_dir: str | os.PathLike, *, progress: bool = True) -> dict:
    """Each trial set's grid of ``cfg`` (role -> :class:`_Part`: the set, its trials, its tasks).

    The trials are built (or loaded) in ``data_dir``; a validation run refuses test seeds first.
    Benchmarks reuse it to score a subset of the scenarios through the same task cache.
    """
    cfg.check_selection()
    main, extra, sweep = cfg.scenarios()
    parts = {}
    for role in ROLES:
        dataset, tset = cfg.dataset(role), cfg.trial_set(role)
        trials = build_datasets(dataset, data_dir, progress=progress, purposes=("evaluation",)).evaluation
        paths = [Path(data_dir) / run.filename(dataset) for run in dataset.runs() if run.purpose == "evaluation"]
        tasks = grid_tasks(
            cfg.model,
            estimator,
            dataset,
            paths,
            main + extra + sweep,
            fault_seed=cfg.fault_seed_of(role),
            trial_set=tset.name,
        )
        parts[role] = _Part(role, tset, trials, tasks)
    return parts


def _prepare(cfg, estimator, out, data_dir, run_dir, progress) -> _Prepared:
    parts = set_tasks(cfg, estimator, data_dir, progress=progress)
    return _Prepared(cfg, estimator, parts, Path(out), None if run_dir == "" else Path(run_dir), Path(data_dir))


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
    reports, per_model, world, i = [], {}, {}, 0
    for p in prepared:
        mine = {}
        for role, part in p.parts.items():
            mine[role] = results[i : i + len(part.tasks)]
            i += len(part.tasks)
        per_model[p.cfg.model] = (p, mine)
        world[p.cfg.model] = world_rows_of(p, progress)
        reports.append(_write_report(p, mine, world[p.cfg.model]))
    if table4 is not None:
        _write_table4(Path(table4), per_model, world)
    if progress:
        where = executor.describe() if executor is not None else "this process"
        print(f"evaluated {len(tasks)} tasks ({ran} run, {len(tasks) - ran} cached) in {wall:.0f} s on {where}")
    return reports


# ------------------------------------------------------------------------------ the world (issue 13)
def world_trial_set(cfg: ReproduceConfig) -> splits.TrialSet:
    """The held-out set as this run uses it (its first ``n_trials``, ``seconds`` long): the held and loaded
    trials are as many and as long, seeded from it (:func:`testbed.experiments.world.world_seeds`)."""
    import dataclasses

    return dataclasses.replace(cfg.trial_set("heldout"), trials=cfg.n_trials("heldout"), seconds=cfg.seconds())


def world_rows_of(p: _Prepared, progress: bool = True) -> list[dict]:
    """The held and loaded trials of the held-out set, with and without fault detection (cached in the run
    folder by estimator digest, code digest and trial set; the trials themselves beside the evaluation trials).

    A hold or a load is the world acting on a healthy leg: a detector that flags it replaces good readings by
    the prediction of a free leg (issue 13). Two events per trial, 8-15 s each (shorter in a quick run).
    """
    from testbed import cache
    from testbed.experiments import world as W
    from testbed.experiments.executors import file_digest
    from testbed.experiments.training import load_estimator

    cfg, tset = p.cfg, world_trial_set(p.cfg)
    artifact = resolve_estimator_path(p.estimator)
    try:
        lengths = W.fitting_events(tset.seconds)
    except ValueError:
        return []  # trials within the warm-up: the report says so
    key = {"artifact": file_digest(artifact), "code": W.code_digest(), "set": [tset.name, tset.trials, tset.seconds]}

    def compute() -> list[dict]:
        est = load_estimator(artifact, cfg.model)
        variants = {"detection": est, "without": est.with_options(fault_detection=False)}
        rows = []
        for kind in W.WORLD_KINDS:
            wcfg = W.WorldConfig(cfg.model, kind, event_seconds=lengths)
            rows += W.world_rows(
                variants, W.world_trials(wcfg, tset, p.data_dir, progress=progress), kind, progress=progress
            )
        return rows

    name = f"world_{cfg.model}_{tset.name}_{tset.trials}x{tset.seconds:g}s.json"
    return cache.cached(None if p.run_dir is None else p.run_dir / name, key, compute, cache.JsonStore())


WORLD_CASES = {"hold": "foot held", "load": "knee loaded"}


def _world_lines(p: _Prepared, rows: list[dict]) -> list[str]:
    """The held-out set's world table: knee RMSE during the events with and without detection (paired by
    trial), outside them, and the healthy readings flagged and removed during them."""
    from testbed.experiments.world import fitting_events, max_muscle_moment, world_samples

    tset = world_trial_set(p.cfg)
    title = "### The world acting on the leg: held and loaded trials (issue 13)"
    if not rows:
        return [title, "", f"Not run: {tset.seconds:g} s trials leave no time after the warm-up for a hold or a load."]
    lo, hi = fitting_events(tset.seconds)
    torque = 0.3 * max_muscle_moment(p.cfg.model)
    lines = [
        "### The world acting on the leg: held and loaded trials (issue 13)",
        "",
        f"{tset.trials} healthy trials x {tset.seconds:g} s of new babbling per case, seeded from the held-out set "
        f"(`testbed.experiments.world`): *foot held*, the tibia fixed twice per trial for {lo:g}-{hi:g} s "
        f"(`Leg.hold`); *knee loaded*, a knee torque of ±{torque:.1f} N m (30 % of the largest muscle's moment, "
        f"`Leg.apply_load`) twice per trial for {lo:g}-{hi:g} s, flexing then extending or the reverse. No sensor "
        "is faulty: every flagged reading is a false alarm. Knee RMSE [deg], mean [95 % interval] over trials; "
        "*with minus without* is paired by trial.",
        "",
        "| case | during the events, with fault detection | without | with minus without | outside the events, "
        "with | whole trial, with | healthy readings flagged during | removed during |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, label in WORLD_CASES.items():
        try:
            w = {f: world_samples(rows, case, "detection", f) for f in (
                "rmse_during", "rmse_outside", "rmse", "flagged_during", "removed_during")}  # fmt: skip
            nofd = world_samples(rows, case, "without", "rmse_during")
        except KeyError:
            continue
        cells = [w["rmse_during"].interval().fmt(), nofd.interval().fmt(), (w["rmse_during"] - nofd).interval().fmt()]
        cells += [w["rmse_outside"].interval().fmt(), w["rmse"].interval().fmt()]
        cells += [w[f].interval().fmt(2, 100.0, " %") for f in ("flagged_during", "removed_during")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


# ---------------------------------------------------------------------------------------- reports
def _std(s: Samples) -> str:
    return s.interval().fmt_std()


def _ci(s: Samples) -> str:
    return s.interval().fmt()


FORMATS = {"paper": _std, "heldout": _ci}


def _value(t: TrialTable, fmt, scenario: str, fd: bool, metric: str = "rmse", joint: str | int = -1) -> str:
    try:
        return fmt(t(scenario, fd, metric, joint))
    except KeyError:
        return "—"


def _cell(value: str, paper: float | None) -> str:
    return value if paper is None else f"{value} [{paper}]"


def _detection_cells(t: TrialTable, name: str, ci: bool) -> list[str]:
    """Precision, recall, F1, healthy false alarms and delay: means over trials (with ``ci``, intervals)."""
    out = []
    try:
        values = {m: t(name, True, m).interval() for m in DETECTION_COLUMNS}
    except KeyError:
        return ["—"] * len(DETECTION_COLUMNS)
    no_faults = values["recall"].n == 0  # no faulty readings: precision means nothing
    for m, iv in values.items():
        scale, digits, unit = (100.0, 2, " %") if m == "false_alarm_rate" else (1.0, 2 if m.endswith("_s") else 3, "")
        if (m == "precision" and no_faults) or iv.n == 0:
            out.append("—")
        elif ci:
            out.append(iv.fmt(digits, scale, unit))
        else:
            out.append(f"{scale * iv.mean:.{digits}f}{unit}")
    return out


DETECTION_COLUMNS = ("precision", "recall", "f1", "false_alarm_rate", "detection_delay_s")


def _fault_params(name: str) -> str:
    import dataclasses

    fault = make_fault(name)
    params = [f"{f.name} {getattr(fault, f.name):g}" for f in dataclasses.fields(fault)]
    return ", ".join(params) or "—"


def _artifact_name(ref: str) -> str:
    """A short name for an estimator in a report: the file name, with its run folder if not shipped."""
    path = resolve_estimator_path(ref)
    return path.name if ref.startswith(SHIPPED_PREFIX) else f"{path.parent.name}/{path.name}"


def _pair_head(joints: tuple[str, ...], with_word: str = "with fault detection") -> str:
    if len(joints) == 1:
        return f"{with_word} | without"
    return " | ".join(f"{j}, {with_word} | {j}, without" for j in joints)


def _table2(t: TrialTable, joints, model: str, fmt, paper: dict | None, pct: int) -> list[str]:
    """Table 2 (one joint) or the paper's Table 4 layout (a column pair per joint)."""
    names = ("normal", *PAPER_FAULTS)
    if len(joints) == 1:
        j, ref_of = joints[0], (paper or {}).get(joints[0], {})
        title = "Table 2" if model == "original" else "Table 2 (the paper's Table 4 for this model)"
        lines = [
            f"### {title}: degradation scenarios ({pct} % of the sensors)",
            "",
            "| scenario | Separate, with fault detection | Separate, without | Consecutive, with "
            "| Consecutive, without |",
            "|---|---|---|---|---|",
        ]
        for name in names:
            ref = ref_of.get(name, (None,) * 4) if paper is not None else (None,) * 4
            cells = [
                _value(t, fmt, name, True, joint=j),
                _value(t, fmt, name, False, joint=j),
                _value(t, fmt, "consecutive", True, f"seg:{name}", j),
                _value(t, fmt, "consecutive", False, f"seg:{name}", j),
            ]
            lines.append(f"| {name} | " + " | ".join(_cell(c, r) for c, r in zip(cells, ref, strict=True)) + " |")
        return lines
    lines = [
        f"### Table 4: degradation scenarios ({pct} % of the sensors), one column pair per joint",
        "",
        f"| scenario | dataset | {_pair_head(joints)} |",
        "|---|---|" + "---|" * (2 * len(joints)),
    ]
    for name in names:
        for d, dataset in enumerate(("Separate", "Consecutive")):
            cells = []
            for j in joints:
                ref = (paper or {}).get(j, {}).get(name, (None,) * 4) if paper is not None else (None,) * 4
                scen, metric = ("consecutive", f"seg:{name}") if d else (name, "rmse")
                vals = _value(t, fmt, scen, True, metric, j), _value(t, fmt, scen, False, metric, j)
                cells += [_cell(vals[0], ref[2 * d]), _cell(vals[1], ref[2 * d + 1])]
            lines.append(f"| {name} | {dataset} | " + " | ".join(cells) + " |")
    return lines


def _table3(t: TrialTable, joints, sweep: list[Scenario], fmt, paper: bool) -> list[str]:
    lines = [
        "### Table 3: Offset on a growing share of the sensors",
        "",
        f"| Offset [%] | {_pair_head(joints)} |",
        "|---|" + "---|" * (2 * len(joints)),
    ]
    for s in sweep:
        share = int(s.name.rsplit("_", 1)[1])
        ref = PAPER_TABLE3.get(share) if paper else None
        cells = []
        for j in joints:
            fd, nofd = _value(t, fmt, s.name, True, joint=j), _value(t, fmt, s.name, False, joint=j)
            cells += [fd, nofd] if ref is None else [f"{fd} [{ref[0]}]", f"{nofd} [{ref[1]}]"]
        lines.append(f"| {share} | " + " | ".join(cells) + " |")
    return lines


def _beyond(t: TrialTable, joints, extra: list[Scenario], fmt, ci: bool, pct: int) -> list[str]:
    rmse_head = _pair_head(joints, "with") if len(joints) > 1 else "with fault detection | without"
    lines = [
        f"### Beyond the paper's faults: Separate, {pct} % of the sensors",
        "",
        "Each fault of `testbed.faults` the paper does not test, with its default parameters, on the same trials "
        f"and the same {pct} % draw as the Separate table. Detection columns as in the next table.",
        "",
        f"| fault | parameters | {rmse_head} | precision | recall | F1 | healthy false alarms | "
        "mean detection delay [s] |",
        "|---|---|" + "---|" * (2 * len(joints) + 5),
    ]
    for s in extra:
        cells = [
            c for j in joints for c in (_value(t, fmt, s.name, True, joint=j), _value(t, fmt, s.name, False, joint=j))
        ]
        cells += _detection_cells(t, s.name, ci)
        lines.append(f"| {s.name} | {_fault_params(s.name)} | " + " | ".join(cells) + " |")
    return lines


def _detection(t: TrialTable, scenarios: list[Scenario], ci: bool) -> list[str]:
    lines = [
        "### Fault detection (not in the paper)",
        "",
        "Precision and recall of the removed readings against the true fault mask (steps >= 50); false alarms "
        "as a share of healthy readings; delay from a fault's onset (or from step 50, for a fault already active "
        "then) to the sensor's first removal. Means over trials" + (" with 95 % t-intervals." if ci else "."),
        "",
        "| scenario | precision | recall | F1 | healthy false alarms | mean detection delay [s] |",
        "|---|---|---|---|---|---|",
    ]
    return lines + [f"| {s.name} | " + " | ".join(_detection_cells(t, s.name, ci)) + " |" for s in scenarios]


def _set_text(p: _Prepared, role: str) -> str:
    cfg, part = p.cfg, p.parts[role]
    s = part.trial_set
    n, of = cfg.n_trials(role), f" (the first of its {s.trials})" if cfg.n_trials(role) < s.trials else ""
    return (
        f"`{s.name}`: {n} trials x {cfg.seconds():g} s{of}, babbling from data seed {s.data_seed}, "
        f"faults from seed {cfg.fault_seed_of(role)}"
    )


def _header(p: _Prepared, joints) -> list[str]:
    cfg = p.cfg
    artifact = resolve_estimator_path(p.estimator)
    own = "" if p.estimator.startswith(SHIPPED_PREFIX) else f" --estimator-path {_artifact_name(p.estimator)}"
    use = (
        "test sets, read by no choice (`testbed/splits.py`)"
        if cfg.split == "test"
        else "**validation** sets, for choosing (not a test result)"
    )
    return [
        f"# Reproducing the paper: {cfg.model}",
        "",
        provenance_line([artifact]),
        "",
        f"Trials ({use}): the paper's protocol on {_set_text(p, 'paper')}, for the tables beside the paper's "
        "numbers (mean ± sample std over trials); the held-out set "
        f"{_set_text(p, 'heldout')}, with 95 % t-intervals over trials (`testbed/experiments/stats.py`), on "
        "which every goal is judged. Both on the leg the estimator "
        f"(`{_artifact_name(p.estimator)}`) was trained on; {'/'.join(joints)} RMSE in degrees, first 50 steps "
        f"ignored. Command: `{cfg.command()}{own}`.",
    ]


def _part_lines(p: _Prepared, t: TrialTable, role: str, joints) -> list[str]:
    cfg = p.cfg
    main, extra, sweep = cfg.scenarios()
    pct, ci, fmt = round(100 * cfg.fraction), role == "heldout", FORMATS[role]
    paper = PAPER_SCENARIOS.get(cfg.model) if role == "paper" else None
    whole = ", ".join(
        f"{j}: {_value(t, fmt, 'consecutive', True, joint=j)} with fault detection, "
        f"{_value(t, fmt, 'consecutive', False, joint=j)} without"
        for j in joints
    )
    lines = _table2(t, joints, cfg.model, fmt, paper, pct)
    lines += ["", f"Consecutive run as a whole: {whole}.", ""]
    lines += _table3(t, joints, sweep, fmt, paper is not None and cfg.model == "original") + [""]
    lines += _beyond(t, joints, extra, fmt, ci, pct) + [""]
    return lines + _detection(t, main + sweep, ci)


def _write_report(p: _Prepared, results: dict[str, list[TrialResult]], world: list[dict]) -> Path:
    cfg, out = p.cfg, p.out
    joints = tuple(load_model(cfg.model).joint_names)
    tables = {role: TrialTable(rows, joints, p.parts[role].trial_set.name) for role, rows in results.items()}
    rows = [r.to_dict() for role in ROLES for r in results[role]]
    atomic_write_text(out / "results.json", json.dumps(rows, indent=1))
    source = {"original": "Tables 2-3", "rflb": "Table 4, RFLB", "six_muscle": "Table 4, 6-muscles"}.get(cfg.model)
    heldout = p.parts["heldout"].trial_set.name
    lines = _header(p, joints)
    lines += [
        "",
        f"## The paper's protocol ({p.parts['paper'].trial_set.name} set): mean ± sample std"
        + (f", the paper's numbers ({source}) in brackets" if source else ""),
        "",
    ]
    lines += _part_lines(p, tables["paper"], "paper", joints)
    lines += ["", f"## Held-out {heldout} set: mean [95 % interval] over {tables['heldout'].trials} trials", ""]
    lines += _part_lines(p, tables["heldout"], "heldout", joints)
    lines += [""] + _world_lines(p, world)
    goals = check(open_loop_goals(cfg.model, joints), tables["heldout"])
    goals += check(world_goals(cfg.model), lambda *a: world_samples(world, *a))
    lines += goal_section(
        goals,
        f"Goals, on the held-out {heldout} set",
        "Each goal's quantity over the held-out trials with its 95 % t-interval (differences of two rows paired "
        "by trial): met when the whole interval is on the goal's side, missed when wholly on the other, "
        "undecided when it straddles the bound (`testbed/experiments/goals.py`).",
    )
    figures = _figures(p, tables["heldout"], joints)
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figures]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report


def _table4_lines(columns, fmt, paper: bool) -> list[str]:
    head = " | ".join(f"{m} ({j})" if multi else m for m, j, multi, _ in columns)
    lines = [f"| scenario | dataset | {head} |", "|---|---|" + "---|" * len(columns)]
    for name in ("normal", *PAPER_FAULTS):
        for d, dataset in enumerate(("Separate", "Consecutive")):
            cells = []
            for model, j, _, t in columns:
                ref = PAPER_SCENARIOS.get(model, {}).get(j, {}).get(name, (None,) * 4)[2 * d] if paper else None
                scen, metric = ("consecutive", f"seg:{name}") if d else (name, "rmse")
                cells.append(_cell(_value(t, fmt, scen, True, metric, j), ref))
            lines.append(f"| {name} | {dataset} | " + " | ".join(cells) + " |")
    return lines


def _world_table4(world: dict[str, list[dict]]) -> list[str]:
    """Knee RMSE during the holds and loads of the held-out set, with and without detection, per model."""
    models = [m for m, rows in world.items() if rows]
    if not models:
        return []
    lines = [
        "## The world acting on the leg (held-out set, healthy sensors): knee RMSE during the events, "
        "mean [95 % interval]",
        "",
        "| case | " + " | ".join(f"{m}, with fault detection | {m}, without" for m in models) + " |",
        "|---|" + "---|" * (2 * len(models)),
    ]
    for case, label in WORLD_CASES.items():
        cells = []
        for m in models:
            for variant in ("detection", "without"):
                try:
                    cells.append(world_samples(world[m], case, variant, "rmse_during").interval().fmt())
                except KeyError:
                    cells.append("—")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return ["", *lines]


def _write_table4(
    path: Path,
    per_model: dict[str, tuple[_Prepared, dict[str, list[TrialResult]]]],
    world: dict[str, list[dict]] | None = None,
) -> None:
    """The paper's Table 4 layout (with fault detection) for every model run: the paper's protocol with the
    paper's numbers beside, then the held-out set with intervals."""
    columns = {role: [] for role in ROLES}
    for model, (_, results) in per_model.items():
        joints = tuple(load_model(model).joint_names)
        for role in ROLES:
            t = TrialTable(results[role], joints)
            columns[role] += [(model, j, len(joints) > 1, t) for j in joints]
    own = "".join(
        f" --estimator-path {model}={_artifact_name(p.estimator)}"
        for model, (p, _) in per_model.items()
        if not p.estimator.startswith(SHIPPED_PREFIX)
    )
    first = next(iter(per_model.values()))[0]
    split = first.cfg.split
    quick = " --quick" if first.cfg.quick else ""
    artifacts = [resolve_estimator_path(p.estimator) for p, _ in per_model.values()]
    lines = [
        "# Table 4: proprioception RMSE with different leg models",
        "",
        provenance_line(artifacts),
        "",
        "With fault detection, in degrees. Each model's full report (and its goals) is in its own folder. "
        f"Command: `softleg reproduce --model all{' --split ' + split if split != 'test' else ''}{quick}{own}`.",
        "",
        f"## The paper's protocol ({_set_text(first, 'paper')}): mean ± sample std, the paper's numbers in "
        "brackets (Table 2 for original, Table 4 for the others)",
        "",
        *_table4_lines(columns["paper"], _std, True),
        "",
        f"## Held-out set ({_set_text(first, 'heldout')}): mean [95 % interval]",
        "",
        *_table4_lines(columns["heldout"], _ci, False),
        *_world_table4(world or {}),
        "",
        f"Beyond the paper's faults ({', '.join(EXTRA_FAULTS)}) and the world's rows in full: see each model's report.",
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _errorbars(t: TrialTable, names: list[str], fd: bool, joint: str) -> tuple[list[float], list[list[float]]]:
    """Means and asymmetric 95 % interval error bars (NaN where a row is missing)."""
    means, lo, hi = [], [], []
    for n in names:
        try:
            iv = t(n, fd, "rmse", joint).interval()
        except KeyError:
            iv = None
        ok = iv is not None and iv.n >= 2
        means.append(iv.mean if iv is not None else np.nan)
        lo.append(iv.mean - iv.lo if ok else 0.0)
        hi.append(iv.hi - iv.mean if ok else 0.0)
    return means, [lo, hi]


def _save_png(fig, path: Path) -> Path:
    atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    return path


def _figures(p: _Prepared, t: TrialTable, joints) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg, out = p.cfg, p.out
    _, _, sweep = cfg.scenarios()
    heldout = f"held-out {p.parts['heldout'].trial_set.name} set, 95 % intervals"
    names = ["normal", *PAPER_FAULTS, *EXTRA_FAULTS]
    x = np.arange(len(names))
    fig, axes = plt.subplots(len(joints), 1, figsize=(10, 3.6 * len(joints)), squeeze=False)
    for ax, j in zip(axes[:, 0], joints, strict=True):
        for off, fd, label in ((-0.2, True, "with fault detection"), (0.2, False, "without")):
            m, e = _errorbars(t, names, fd, j)
            ax.bar(x + off, m, 0.4, yerr=e, capsize=3, label=label)
        ax.axvline(len(PAPER_FAULTS) + 0.5, color="grey", lw=0.5, ls="--")
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel(f"{j} RMSE [deg]")
        ax.legend()
    axes[0, 0].set_title(
        f"{cfg.model}: Separate scenarios, {round(100 * cfg.fraction)} % of the sensors (as Fig. 5; right of the "
        f"line: beyond the paper); {heldout}",
        fontsize=9,
    )
    fig.tight_layout()
    paths = [_save_png(fig, out / "fig5_scenarios.png")]
    plt.close(fig)

    share = [int(s.name.rsplit("_", 1)[1]) for s in sweep]
    fig, axes = plt.subplots(1, len(joints), figsize=(7 * len(joints), 4), squeeze=False)
    for ax, j in zip(axes[0], joints, strict=True):
        for fd, label in ((True, "with fault detection"), (False, "without")):
            m, e = _errorbars(t, [s.name for s in sweep], fd, j)
            ax.errorbar(share, m, yerr=e, marker="o", capsize=3, label=label)
        if cfg.model == "original":
            ax.plot(list(PAPER_TABLE3), [v[0] for v in PAPER_TABLE3.values()], "k--", lw=1, label="paper, with")
        ax.set_xlabel("sensors with Offset [%]")
        ax.set_ylabel(f"{j} RMSE [deg]")
        ax.set_title(f"{cfg.model}: Offset sweep (as Fig. 7); {heldout}", fontsize=9)
        ax.legend()
    fig.tight_layout()
    paths.append(_save_png(fig, out / "fig7_sweep.png"))
    plt.close(fig)
    return paths + [_consecutive_figure(p, joints)]


def _consecutive_figure(p: _Prepared, joints) -> Path:
    """The first paper-protocol trial under the Consecutive run, as the paper's Fig. 6, with the zeroing mask."""
    import matplotlib.pyplot as plt

    from testbed.experiments.training import load_estimator

    cfg, part = p.cfg, p.parts["paper"]
    trial = part.trials[0]
    estimator = load_estimator(resolve_estimator_path(p.estimator), cfg.model)
    schedule = FaultSchedule.consecutive(fraction=cfg.fraction)
    faulty = apply_faults(trial, schedule, seed=trial_fault_seed(cfg.fault_seed_of("paper"), 0))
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
    axes[0].set_title(
        f"Consecutive: Normal -> Lost -> Stretch -> Offset -> Deviation every 20 s (as Fig. 6); trial 0 of the "
        f"{part.trial_set.name} set"
    )
    truth, zeroed = faulty.fault_mask.T, with_fd.zeroed.T
    img = np.ones(truth.shape + (3,))
    img[truth & zeroed] = (0.1, 0.6, 0.1)
    img[truth & ~zeroed] = (0.9, 0.1, 0.1)
    img[~truth & zeroed] = (0.95, 0.7, 0.1)
    a2 = axes[-1]
    a2.imshow(img, aspect="auto", interpolation="nearest", extent=(trial.time[0], trial.time[-1], truth.shape[0], 0))
    a2.set_ylabel("sensor")
    a2.set_xlabel("time [s]")
    a2.set_title("removal mask: green = faulty & removed, red = missed, amber = false alarm", fontsize=9)
    fig.tight_layout()
    path = _save_png(fig, p.out / "fig6_consecutive.png")
    plt.close(fig)
    return path
