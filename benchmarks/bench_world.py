"""The world acting on the leg, most sensors failing alike, and subtle faults (issue 13).

Per model, on a named trial set (``--set validation`` to choose, ``--set test`` to report): the shipped
estimator with its detector ("detection"), without detection ("without") and with the detector it
had before issue 13 ("before": the LSTM's per-sensor test after each muscle's consensus, flagged
readings replaced by mu), on

- held trials (the foot fixed twice per trial for 8-15 s) and loaded trials (a knee torque of 30 % of
  the largest muscle's moment, twice per trial for 8-15 s, flexing then extending or the reverse);
- Normal, Lost, Stretch, Offset, Deviation on 30 % (Separate) and the Consecutive run (Table 2/4);
- the Offset sweep 0-90 % (Table 3; the paper sweeps `original` only, the reports sweep every model);
- Drift, Stuck, Intermittent, Gain loss, Noise burst on 30 %, with precision and recall counted on the
  readings the fault moved (``testbed.experiments.world.moved_mask``: beyond 3x the sensor noise).

    python benchmarks/bench_world.py --set validation [--models original,rflb,six_muscle] [--no-write]

``--compare shipped,peer_rough=1,...`` weighs detection settings of each shipped estimator (``--models``)
side by side instead (each ``name=value``, several joined by ``+``, as `bench_world_loop.py`'s
variants; ``shipped`` as it ships) on every row above, with the streaming step's CPU time of every
setting interleaved; validation only, written to the ``--section`` section (default
``detection-compare``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from _results import machine, today, update_section
from testbed import DATA_DIR
from testbed.datasets import DatasetConfig, build_datasets
from testbed.experiments import world as W
from testbed.experiments.evaluation import extra_scenarios, paper_scenarios, sweep_scenarios
from testbed.experiments.training import calibrate_estimator, load_estimator
from testbed.io import atomic_save, atomic_write_text
from testbed.models import load_model
from testbed.splits import check_selection, trial_set

PAPER = ("normal", "lost", "stretch", "offset", "deviation")
SUBTLE = ("drift", "stuck", "intermittent", "gain_loss", "noise_burst")
VARIANTS = ("detection", "without", "before")
FIGURES = Path(__file__).with_name("figures")
TIE = 0.005  # deg: "not worse" allows the tables' rounding (Normal with and without detection are equal)


def parse_options(name: str) -> dict:
    """Detection options of a ``--compare`` setting: ``shipped`` (none) or ``a=1+b=2`` (``replace`` and
    ``common_mode`` as text, every other option a number)."""
    if name == "shipped":
        return {}
    try:
        opts = dict(kv.split("=", 1) for kv in name.split("+"))
    except ValueError:
        raise SystemExit(f"a --compare setting is 'shipped' or name=value[+name=value], got {name!r}") from None
    return {k: v if k in ("replace", "common_mode") else float(v) for k, v in opts.items()}


def run_model(
    model: str, set_name: str, data: Path, progress: bool, options: dict | None = None, sweep: bool = True
) -> dict:
    """Every row of one model on one trial set (cached in ``data/world_<set>.json`` by artifact digest);
    ``options`` change the detection of the shipped estimator (cached apart, by the options); ``sweep``
    adds the Offset sweep (on by default, as every model's ``softleg reproduce`` report has it)."""
    from testbed.experiments.executors import file_digest

    artifact = DATA_DIR / f"estimator_{model}.pt"
    est = load_estimator(artifact, model)
    note = ""
    if est.calibration is None:
        est, note = calibrate_estimator(est, data), "calibrated on the fly (the artifact has no calibration)"
    if options:
        est = est.with_options(**options)
    ts = trial_set(set_name)
    if ts.split != "test":
        check_selection(data_seeds=[ts.data_seed], fault_seeds=[ts.fault_seed], what="bench_world")
    tag = "" if not options else "_" + "+".join(f"{k}={v}" for k, v in sorted(options.items()))
    tag += "_sweep" if sweep and model != "original" else ""
    cache = data / f"world_{set_name}{tag}.json"
    key = {"artifact": file_digest(artifact), "code": W.code_digest(), "set": set_name, "options": options or {}}
    if cache.is_file():
        stored = json.loads(cache.read_text())
        if stored.get("key") == key:
            return stored["value"] | {"latency_ms": _latency(W.study_variants(est), data, ts)}
    config = DatasetConfig(model, seed=ts.data_seed, eval_trials=ts.trials, eval_seconds=ts.seconds)
    trials = build_datasets(config, data, workers=1, progress=progress, purposes=("evaluation",)).evaluation
    variants = W.study_variants(est)
    if options:  # the detector before issue 13 does not change with the options: the shipped run has it
        del variants["before"]
    scenarios = paper_scenarios() + extra_scenarios() + (sweep_scenarios()[1:] if sweep else [])
    t0 = time.perf_counter()
    rows = W.scenario_rows(variants, trials, scenarios, ts.fault_seed, progress=progress)
    world = []
    for kind in W.WORLD_KINDS:
        recs = W.world_trials(W.WorldConfig(model, kind), ts, data, progress=progress)
        world += W.world_rows(variants, recs, kind, progress=progress)
    value = {"rows": rows, "world": world, "note": note, "seconds": time.perf_counter() - t0}
    atomic_write_text(cache, json.dumps({"key": key, "value": value}))
    return value | {"latency_ms": _latency(variants, data, ts)}


def _latency(variants: dict, data: Path, ts, steps: int = 2000) -> dict[str, list[float]]:
    """CPU time of one streaming step [ms], median and 99th percentile, per variant, interleaved step by
    step on the same healthy trial of the set (1 torch thread), so a loaded machine slows all alike."""
    from testbed.recording import Recording

    trial = Recording.load(next(data.glob(f"*_evaluation0_seed{ts.babbling_seeds()[0]}_*.npz")))
    for est in variants.values():
        est.reset()
    lat: dict[str, list[float]] = {name: [] for name in variants}
    for k in range(steps):
        for name, est in variants.items():
            t = time.thread_time()
            est.step(trial.u[k % trial.n_steps], trial.readings[k % trial.n_steps])
            lat[name].append(time.thread_time() - t)
    return {n: [float(np.median(v[100:]) * 1e3), float(np.percentile(v[100:], 99) * 1e3)] for n, v in lat.items()}


# ------------------------------------------------------------------------------------------ tables
def _cell(rows, variant, scenario, joint=-1, segment=None) -> float:
    if segment is None:
        return W.mean_of(rows, "rmse", joint, variant=variant, scenario=scenario)
    vals = [r["segments"][segment][joint] for r in rows if r["variant"] == variant and r["scenario"] == scenario
            and segment in r["segments"]]  # fmt: skip
    return float(np.mean(vals)) if vals else float("nan")


def table2(rows, joints: list[str]) -> tuple[list[str], dict]:
    """Separate and Consecutive cells per joint and variant: the markdown and the numbers."""
    head = "| scenario | joint | Separate: detection / without / before | Consecutive: detection / without / before |"
    lines = [head, "|---|---|---|---|"]
    cells = {}
    for s in PAPER:
        for j, joint in enumerate(joints):
            sep = [_cell(rows, v, s, j) for v in VARIANTS]
            con = [_cell(rows, v, "consecutive", j, s) for v in VARIANTS]
            cells[(s, joint)] = (sep, con)
            lines.append(f"| {s} | {joint} | " + " / ".join(f"{x:.2f}" for x in sep) + " | "
                         + " / ".join(f"{x:.2f}" for x in con) + " |")  # fmt: skip
    return lines, cells


def _swept(rows) -> bool:
    """Whether the rows hold the Offset sweep (its levels besides Normal and 30 %)."""
    return any(r["scenario"] == "offset_50" for r in rows)


def sweep_table(rows, joints: list[str] | None = None) -> tuple[list[str], dict]:
    """The Offset sweep: the markdown (one column per variant, or per joint and variant for a leg of
    several ``joints``) and the knee's numbers per level (with ``joints``: per level and joint)."""
    if joints is not None and len(joints) == 1:
        lines, knee = sweep_table(rows)
        return lines, {(p, joints[0]): v for p, v in knee.items()}
    many = joints is not None
    if many:
        head = "| Offset [%] | " + " | ".join(f"{j}: detection / without / before" for j in joints) + " |"
        lines = [head, "|---|" + "---|" * len(joints)]
    else:
        lines = ["| Offset [%] | detection | without | before |", "|---|---|---|---|"]
    out = {}
    for p in range(0, 100, 10):
        name = "normal" if p == 0 else f"offset_{p}"
        if not many:
            out[p] = vals = [_cell(rows, v, name) for v in VARIANTS]
            lines.append(f"| {p} | " + " | ".join(f"{x:.2f}" for x in vals) + " |")
            continue
        cells = []
        for j, joint in enumerate(joints):
            out[(p, joint)] = vals = [_cell(rows, v, name, j) for v in VARIANTS]
            cells.append(" / ".join(f"{x:.2f}" for x in vals))
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines, out


def subtle_table(rows, faults: tuple[str, ...] = SUBTLE) -> tuple[list[str], dict]:
    """Knee RMSE of every variant and what the detector removed, on 30 % of ``faults`` (the new
    detector's precision, recall, moved share and healthy false alarms, and the detector before's)."""
    lines = ["| fault | knee RMSE detection / without / before | precision | recall | moved share | "
             "healthy false alarms | precision / recall / false alarms before |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    out = {}
    for s in faults:
        rm = [_cell(rows, v, s) for v in VARIANTS]
        fields = ("precision", "recall", "moved_share", "false_alarm_rate")
        pr = [W.mean_of(rows, f, variant="detection", scenario=s) for f in fields]
        before = [W.mean_of(rows, f, variant="before", scenario=s) for f in ("precision", "recall", "false_alarm_rate")]
        out[s] = (rm, pr)
        lines.append(f"| {s} | " + " / ".join(f"{x:.2f}" for x in rm) + f" | {pr[0]:.3f} | {pr[1]:.3f} | "
                     f"{100 * pr[2]:.0f} % | {100 * pr[3]:.2f} % | {before[0]:.3f} / {before[1]:.3f} / "
                     f"{100 * before[2]:.2f} % |")  # fmt: skip
    return lines, out


def world_table(world) -> list[str]:
    return W.world_report_lines(world, "")


# ------------------------------------------------------------------------------------------- goals
def _verdict(ok: bool) -> str:
    return "met" if ok else "**missed**"


def goals(model: str, value: dict, joints: list[str]) -> list[str]:
    rows, world = value["rows"], value["world"]
    out = []
    _, t2 = table2(rows, joints)
    normal = {j: t2[("normal", j)][0][0] for j in joints}
    fa = W.mean_of(rows, "false_alarm_rate", variant="detection", scenario="normal")
    if model == "original":
        hold = [W.mean_of(world, f, case="hold", variant="detection") for f in ("rmse_during", "flagged_during")]
        out.append(
            f"- Foot held: knee RMSE during the holds {hold[0]:.2f} deg (<= 3.0: {_verdict(hold[0] <= 3.0)}), "
            f"healthy readings flagged during the holds {100 * hold[1]:.2f} % (<= 2 %: {_verdict(hold[1] <= 0.02)})."
        )
        load = [W.mean_of(world, f, case="load", variant="detection") for f in ("rmse", "rmse_during")]
        nofd = W.mean_of(world, "rmse_during", case="load", variant="without")
        out.append(
            f"- Knee loaded: RMSE {load[0]:.2f} deg over the trials (<= 3.0: {_verdict(load[0] <= 3.0)}); "
            f"during the loads {load[1]:.2f} deg (without detection {nofd:.2f}: the TDFNN's own error there)."
        )
        _, sw = sweep_table(rows)
        worse = [p for p, v in sw.items() if v[0] > v[1] + TIE]
        out.append(
            f"- Offset sweep with detection never worse than without: {_verdict(not worse)}"
            + (f" (worse at {', '.join(f'{p} %' for p in worse)})" if worse else "")
            + f"; 50 % {sw[50][0] - sw[0][0]:+.2f} deg above 0 % (<= +2.0: {_verdict(sw[50][0] - sw[0][0] <= 2.0)}), "
            f"80 % {sw[80][0] - sw[0][0]:+.2f} (<= +4.0: {_verdict(sw[80][0] - sw[0][0] <= 4.0)})."
        )
        _, sub = subtle_table(rows)
        for s, (rm, pr) in sub.items():
            ok = rm[0] <= rm[1] + TIE and pr[0] >= 0.95 and pr[1] >= 0.8
            out.append(
                f"- {s}: {rm[0]:.2f} deg with detection against {rm[1]:.2f} without, precision {pr[0]:.3f}, "
                f"recall {pr[1]:.3f} (not worse, >= 0.95, >= 0.8: {_verdict(ok)})."
            )
        deltas = [t2[(s, "knee")][0][0] - t2[(s, "knee")][0][2] for s in PAPER]
        out.append(
            "- Normal/Lost/Stretch/Offset/Deviation 30 % with detection against the detector before issue 13: "
            + ", ".join(f"{s} {d:+.2f}" for s, d in zip(PAPER, deltas, strict=True))
            + f" deg (each <= +0.3: {_verdict(max(deltas) <= 0.3)})."
        )
        out.append(f"- Healthy false alarms (Normal): {100 * fa:.2f} % (< 1 %: {_verdict(fa < 0.01)}).")
        lat = value["latency_ms"]
        out.append(
            "- Streaming step, CPU time (1 thread, interleaved, on this shared machine; the goal's p99 < 1 ms is "
            "judged by `bench_estimator.py` on an idle machine): "
            + "; ".join(f"{n} median {v[0]:.3f} p99 {v[1]:.3f} ms" for n, v in lat.items())
            + f" (detection {lat['detection'][0] / lat['before'][0]:.2f}x the detector before issue 13 at the median)."
        )
    else:
        worst = max(((t2[(s, j)][k][0] - normal[j], s, j, "Separate" if k == 0 else "Consecutive")
                     for s in PAPER[1:] for j in joints for k in (0, 1)), key=lambda x: x[0])  # fmt: skip
        out.append(
            f"- Every 30 % scenario with detection at most +2.0 deg above Normal: worst {worst[1]} {worst[3]} "
            f"{worst[2]} {worst[0]:+.2f}: {_verdict(worst[0] <= 2.0)}."
        )
    diffs = [(t2[(s, j)][k][0] - t2[(s, j)][k][1], s, j, "Separate" if k == 0 else "Consecutive")
             for s in PAPER for j in joints for k in (0, 1)]  # fmt: skip
    if model == "original":
        _, sw = sweep_table(rows)
        diffs += [(v[0] - v[1], f"Offset {p} %", "knee", "sweep") for p, v in sw.items()]
    worst = max(diffs, key=lambda x: x[0])
    out.append(
        "- No cell of Tables 2-4 more than +0.3 deg worse with detection than without"
        + ("" if model == "original" else " (the paper's Table 4: this model's scenarios)")
        + f": worst {worst[1]} {worst[3]} {worst[2]} {worst[0]:+.2f}: {_verdict(worst[0] <= 0.3)}."
    )
    if model != "original" and _swept(rows):
        # The paper sweeps `original` alone; this testbed's reports sweep every model (their Table 3).
        _, sw = sweep_table(rows, joints)
        cells = [(v[0] - v[1], p, j) for (p, j), v in sw.items()]
        worst = max(cells)
        worse = sorted({p for d, p, _ in cells if d > 0.3})
        out.append(
            "- The same reading on this testbed's Offset sweep of the model (Table 3 of its `softleg reproduce` "
            f"report; the paper sweeps `original` only): worst Offset {worst[1]} % {worst[2]} {worst[0]:+.2f}: "
            f"{_verdict(worst[0] <= 0.3)}"
            + (f" (more than +0.3 deg worse at {', '.join(f'{p} %' for p in worse)})." if worse else ".")
        )
    return out


# ------------------------------------------------------------------------------------------ figure
def figure(model: str, set_name: str, value: dict, joints: list[str], write: bool = True) -> Path:
    """The study's PNG for one model (its path; written only with ``write``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, world = value["rows"], value["world"]
    fig, axes = plt.subplots(1, 4, figsize=(19, 4))
    names = list(PAPER) + ["consecutive"] + list(SUBTLE)
    x = np.arange(len(names))
    for i, v in enumerate(VARIANTS):
        axes[0].bar(x + (i - 1) * 0.27, [_cell(rows, v, n) for n in names], 0.27, label=v)
    axes[0].set_xticks(x, names, rotation=45, ha="right", fontsize=8)
    axes[0].set_ylabel("knee RMSE [deg]")
    axes[0].set_title(f"{model}: faults on 30 % ({set_name})")
    axes[0].legend(fontsize=8)
    cases = ["hold", "load"]
    x = np.arange(len(cases))
    for i, v in enumerate(VARIANTS):
        axes[1].bar(
            x + (i - 1) * 0.27, [W.mean_of(world, "rmse_during", case=c, variant=v) for c in cases], 0.27, label=v
        )
        axes[3].bar(
            x + (i - 1) * 0.27,
            [100 * W.mean_of(world, "flagged_during", case=c, variant=v) for c in cases],
            0.27,
            label=v,
        )
    axes[1].set_xticks(x, ["foot held", "knee loaded"])
    axes[1].set_ylabel("knee RMSE during the events [deg]")
    axes[1].set_title("the world acting on the leg: error")
    axes[1].legend(fontsize=8)
    axes[3].set_xticks(x, ["foot held", "knee loaded"])
    axes[3].set_ylabel("healthy readings flagged during the events [%]")
    axes[3].set_title("the world acting on the leg: false alarms")
    axes[3].axhline(2.0, color="k", lw=0.8, ls="--")
    axes[3].legend(fontsize=8)
    if _swept(rows):  # the knee (the last joint) of every model
        _, sw = sweep_table(rows)
        for i, v in enumerate(VARIANTS):
            axes[2].plot(list(sw), [vals[i] for vals in sw.values()], marker="o", label=v)
        axes[2].set_xlabel("sensors with Offset [%]")
        axes[2].set_ylabel("knee RMSE [deg]")
        axes[2].set_title("Offset sweep (knee)")
        axes[2].legend(fontsize=8)
    else:
        axes[2].axis("off")
    fig.tight_layout()
    path = FIGURES / f"world_{model}_{set_name}.png"
    if write:
        FIGURES.mkdir(exist_ok=True)
        atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return path


def compare_lines(
    values: dict[str, dict], latency: dict[str, list[float]], joints: tuple[str, ...] = ("knee",)
) -> list[str]:
    """Every row of the study, one column per detection setting, and the detector off (the paper's
    faults once per joint of ``joints``, the model's joint names, the knee last)."""
    names = list(values)
    first = values[names[0]]["rows"]
    head = "| row | " + " | ".join(f"`{n}`" for n in names) + " | without |"
    out = [head, "|" + "---|" * (len(names) + 2)]

    def line(label, fn, without=None, fmt="{:.2f}"):
        cells = [fmt.format(fn(values[n])) for n in names]
        out.append(f"| {label} | " + " | ".join(cells) + f" | {'' if without is None else fmt.format(without)} |")

    def cell(v, scenario, segment=None, joint=-1):
        return _cell(v["rows"], "detection", scenario, joint=joint, segment=segment)

    others = list(enumerate(joints))[:-1]  # the joints besides the knee (the hip of a two-joint leg)

    line("Normal knee RMSE [deg]", lambda v: cell(v, "normal"), _cell(first, "without", "normal"))
    pct = "{:.2f} %"
    line("Normal healthy false alarms", lambda v: 100 * W.mean_of(v["rows"], "false_alarm_rate",
         variant="detection", scenario="normal"), fmt=pct)  # fmt: skip
    for s in PAPER[1:]:
        line(f"{s} 30 % knee", lambda v, s=s: cell(v, s), _cell(first, "without", s))
        line(f"{s} 30 % healthy false alarms", lambda v, s=s: 100 * W.mean_of(v["rows"], "false_alarm_rate",
             variant="detection", scenario=s), fmt=pct)  # fmt: skip
    for j, name in others:
        for s in PAPER:
            label = f"Normal {name} RMSE [deg]" if s == "normal" else f"{s} 30 % {name}"
            line(label, lambda v, s=s, j=j: cell(v, s, joint=j), _cell(first, "without", s, joint=j))
    for s in PAPER:
        line(f"Consecutive: {s} knee", lambda v, s=s: cell(v, "consecutive", s),
             _cell(first, "without", "consecutive", segment=s))  # fmt: skip
        for j, name in others:
            line(f"Consecutive: {s} {name}", lambda v, s=s, j=j: cell(v, "consecutive", s, joint=j),
                 _cell(first, "without", "consecutive", joint=j, segment=s))  # fmt: skip
    swept = _swept(first)
    for p in range(40, 100, 10) if swept else ():
        line(f"Offset sweep {p} % knee", lambda v, p=p: cell(v, f"offset_{p}"), _cell(first, "without", f"offset_{p}"))
        for j, name in others:
            line(f"Offset sweep {p} % {name}", lambda v, p=p, j=j: cell(v, f"offset_{p}", joint=j),
                 _cell(first, "without", f"offset_{p}", joint=j))  # fmt: skip
    for case, field in (("hold", "rmse_during"), ("load", "rmse"), ("load", "rmse_during")):
        line(f"{case}: knee {field}", lambda v, c=case, f=field: W.mean_of(v["world"], f, case=c, variant="detection"),
             W.mean_of(values[names[0]]["world"], field, case=case, variant="without"))  # fmt: skip
    for case in ("hold", "load"):
        line(f"{case}: healthy flagged during", lambda v, c=case: 100 * W.mean_of(v["world"], "flagged_during",
             case=c, variant="detection"), fmt=pct)  # fmt: skip
    for s in SUBTLE:
        line(f"{s} 30 % knee", lambda v, s=s: cell(v, s), _cell(first, "without", s))
        for f, fmt in (("precision", "{:.3f}"), ("recall", "{:.3f}")):
            line(f"{s} {f}", lambda v, s=s, f=f: W.mean_of(v["rows"], f, variant="detection", scenario=s), fmt=fmt)
        line(f"{s} healthy false alarms", lambda v, s=s: 100 * W.mean_of(v["rows"], "false_alarm_rate",
             variant="detection", scenario=s), fmt=pct)  # fmt: skip
    out.append("| step CPU time median / p99 [ms] | " + " | ".join(f"{latency[n][0]:.3f} / {latency[n][1]:.3f}"
               for n in names) + " | |")  # fmt: skip
    return out


def compare_figure(values: dict[str, dict], section: str, model: str, write: bool = True) -> Path:
    """Knee RMSE of every 30 % fault and the beyond-paper faults' recall and precision, per setting (the
    PNG's path; written only with ``write``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(values)
    first = values[names[0]]["rows"]
    faults = list(PAPER) + list(SUBTLE)
    levels = [p for p in range(0, 100, 10) if any(r["scenario"] == f"offset_{p}" for r in first)]
    fig, axes = plt.subplots(1, 4 if levels else 3, figsize=(22 if levels else 17, 4.2))
    width = 0.8 / (len(names) + 1)
    x = np.arange(len(faults))
    for i, n in enumerate(names):
        axes[0].bar(x + i * width, [_cell(values[n]["rows"], "detection", f) for f in faults], width, label=n)
    axes[0].bar(
        x + len(names) * width, [_cell(first, "without", f) for f in faults], width, label="without", color="0.7"
    )
    axes[0].set_xticks(x + 0.4 - width / 2, faults, rotation=45, ha="right", fontsize=8)
    axes[0].set_ylabel("knee RMSE [deg]")
    axes[0].set_ylim(0, 8)
    axes[0].set_title(f"{model}: 30 % faults (bars beyond 8 deg cut)")
    axes[0].legend(fontsize=7)
    x = np.arange(len(SUBTLE))
    for ax, field, goal in ((axes[1], "recall", 0.8), (axes[2], "precision", 0.95)):
        for i, n in enumerate(names):
            vals = [W.mean_of(values[n]["rows"], field, variant="detection", scenario=f) for f in SUBTLE]
            ax.bar(x + i * width, vals, width, label=n)
        ax.axhline(goal, color="k", lw=0.8, ls="--")
        ax.set_xticks(x + 0.4 - width, SUBTLE, rotation=45, ha="right", fontsize=8)
        ax.set_ylim(0.5 if field == "recall" else 0.9, 1.0)
        ax.set_ylabel(field)
        ax.set_title(f"beyond-paper faults: {field} (goal {goal:g})")
    if levels:  # most sensors failing alike: the Offset sweep (knee)
        ax = axes[3]
        for n in names:
            ax.plot(levels, [_cell(values[n]["rows"], "detection", f"offset_{p}") for p in levels], marker="o", label=n)
        without = [_cell(first, "without", f"offset_{p}") for p in levels]
        ax.plot(levels, without, marker="o", color="0.5", ls="--", label="without")
        ax.set_xlabel("sensors with Offset [%]")
        ax.set_ylabel("knee RMSE [deg]")
        ax.set_title(f"{model}: Offset sweep")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = FIGURES / f"{section}.png" if model == "original" else FIGURES / f"{section}_{model}.png"
    if write:
        FIGURES.mkdir(exist_ok=True)
        atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return path


def compare(args) -> None:
    """``--compare``: detection settings of the shipped estimators side by side on validation."""
    if args.set != "validation":
        raise SystemExit("--compare weighs settings (a choice): it runs on --set validation only")
    ts, names, models = trial_set(args.set), args.compare.split(","), args.models.split(",")
    shipped = {m: load_estimator(DATA_DIR / f"estimator_{m}.pt", m) for m in models}
    for n in names:  # an unknown or invalid option is one line, before any trial runs
        try:
            shipped[models[0]].with_options(**parse_options(n))
        except ValueError as err:
            raise SystemExit(f"--compare setting {n!r}: {err}") from None
    body = [
        f"## Detection settings compared on the {args.set} set (bench_world --compare)",
        "",
        f"- Date: {today()}; machine: {machine()}; shared with other jobs (latencies are upper bounds; the "
        "settings' steps are interleaved, so they compare with each other)",
        f"- Command: `python benchmarks/bench_world.py --set {args.set} --models {args.models} --compare "
        f"{args.compare} --section {args.section}`",
        f"- Each shipped estimator with each setting's detection options; trials and counting as in the "
        f"`world-{args.set}` section (knee RMSE [deg], mean over the {ts.trials} trials; recall on the readings "
        "the fault moved by more than 3x the sensor noise; healthy false alarms: readings of sensors without a "
        "fault removed).",
    ]
    for model in models:
        data = Path(args.data) / model
        # A choice weighs the sweep on every model: a setting can help the 30 % cells and hurt most-sensors-faulty.
        values = {
            n: run_model(model, args.set, data, not args.no_progress, parse_options(n), sweep=True) for n in names
        }
        latency = _latency({n: shipped[model].with_options(**parse_options(n)) for n in names}, data, ts)
        figure_path = compare_figure(values, args.section, model, write=not args.no_write)
        body += [
            "",
            f"### {model}",
            "",
            *compare_lines(values, latency, tuple(load_model(model).joint_names)),
            "",
            f"![{figure_path.stem}](figures/{figure_path.name})",
        ]

    text = "\n".join(body)
    print(text)
    if not args.no_write:
        update_section(args.section, text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=("validation", "test"), default="validation")
    parser.add_argument("--models", default="original,rflb,six_muscle")
    parser.add_argument("--data", default="runs/data", help="dataset cache root (one folder per model)")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--compare", default=None, help="detection settings to weigh, e.g. shipped,peer_rough=1")
    parser.add_argument("--section", default="detection-compare", help="RESULTS.md section of --compare")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.compare:
        compare(args)
        return
    ts = trial_set(args.set)
    body = [
        f"## The world acting on the leg, and faults of most sensors (issue 13): {args.set} set",
        "",
        f"- Date: {today()}; machine: {machine()}; shared with other jobs (times and latencies are upper bounds)",
        f"- Command: `python benchmarks/bench_world.py --set {args.set} --models {args.models}`",
        f"- Trials: the {ts.name} set ({ts.trials} x {ts.seconds:g} s, data seed {ts.data_seed}, fault seed "
        f"{ts.fault_seed}); held and loaded trials: as many, babbling seeds {ts.data_seed} x 10,000 + 6,000 / "
        "7,000 + k (2 events of 8-15 s each; loads of 30 % of the largest muscle's moment on the knee).",
        "- Shipped estimators; *detection*: as shipped (the peer test); *without*: no detection; *before*: the "
        "detector before issue 13. Knee RMSE [deg] after the first 50 steps, mean over trials. Precision and "
        "recall on what the detector removed, recall over the readings the fault moved by more than 3x the "
        "sensor noise (1.2 % of the healthy reading), precision over all removed readings (a removed reading "
        'of a faulty sensor is no false alarm). "Not worse" allows 0.005 deg (the tables\' rounding).',
    ]
    for model in args.models.split(","):
        data = Path(args.data) / model
        value = run_model(model, args.set, data, not args.no_progress)
        joints = list(load_model(model).joint_names)
        shipped = load_estimator(DATA_DIR / f"estimator_{model}.pt", model).config
        note = f"shipped detector: the peer test, `replace` {shipped.replace}" if shipped.peer_width > 0 else ""
        note = "; ".join(n for n in (note, value["note"]) if n)
        body += ["", f"### {model}" + (f" ({note})" if note else ""), ""]
        body += ["Held and loaded trials:", "", *world_table(value["world"]), ""]
        lines, _ = table2(value["rows"], joints)
        body += ["Faults on 30 % (Tables 2 and 4):", "", *lines, ""]
        if _swept(value["rows"]):
            title = "Offset sweep (Table 3" + ("" if model == "original" else "; not in the paper for this model") + ")"
            body += [f"{title}:", "", *sweep_table(value["rows"], joints)[0], ""]
        body += ["The paper's faults on 30 % (Separate), what the detectors removed:", ""]
        body += [*subtle_table(value["rows"], PAPER[1:])[0], ""]
        body += ["Faults beyond the paper's, 30 %:", "", *subtle_table(value["rows"])[0], ""]
        body += ["Goals (issue 13):", "", *goals(model, value, joints), ""]
        path = figure(model, args.set, value, joints, write=not args.no_write)
        body += [f"![{path.stem}](figures/{path.name})"]
    text = "\n".join(body)
    print(text)
    if not args.no_write:
        update_section(f"world-{args.set}", text)


if __name__ == "__main__":
    main()
