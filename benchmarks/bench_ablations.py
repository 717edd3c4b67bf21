"""Key figures of `softleg ablate` (meta-voting, imputation, data scaling) into benchmarks/RESULTS.md.

Reads the ``ablations.json`` that `softleg ablate --model original` writes beside its report (it
does not rerun the studies) and rewrites the "ablations" section of RESULTS.md.

    python benchmarks/bench_ablations.py [--json results/original/ablations.json] [--no-write]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from _results import machine, today, update_section

SCENARIOS = ("normal", "lost", "stretch", "offset", "deviation")


def _mean(rows: list[dict], field: str, **match) -> float:
    v = np.array([r[field] for r in rows if all(r[k] == x for k, x in match.items())], dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def summary(data: dict, command: str, provenance: str = "") -> str:
    vote, imp, scal, points = data["meta_voting"], data["imputation"], data["scaling"], data["scaling_points"]
    cfg = data["config"]
    trials = len({r["trial"] for r in imp})
    lines = [
        "## Ablations beyond the paper (issue 5)",
        "",
        f"- Date: {today()}; machine: {machine()}",
        f"- Command: `{command}` (report: `results/{cfg['model']}/ablations.md`), then "
        "`python benchmarks/bench_ablations.py`",
        *([f"- {provenance}"] if provenance else []),
        f"- Shipped estimator, trial set `{cfg.get('trial_set', 'legacy')}` (`testbed/splits.py`; "
        + ("a test set: reported, no default chosen on it" if cfg.get("trial_set") == "test" else "for choosing")
        + f"), {trials} trials x {cfg['trial_seconds']:g} s, knee RMSE [deg] after the first 50 steps, mean over "
        "trials (the report has the sample std and paired intervals).",
        "",
        "**Meta-voting, foot held** (`Leg.hold`: PyBullet fixed constraint on the tibia, "
        f"{cfg['holds_per_trial']} holds of {cfg['hold_seconds'][0]:g}-{cfg['hold_seconds'][1]:g} s per trial; "
        "*shipped*: per-muscle common mode removed first, *paper rule*: per-sensor 3-sigma test). "
        "Knee RMSE during the holds / outside them (healthy readings zeroed during the holds):",
        "",
    ]
    variants = list(dict.fromkeys(r["variant"] for r in vote))
    lines += ["| case | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for case in dict.fromkeys(r["case"] for r in vote):
        cells = []
        for variant in variants:
            m = {"case": case, "variant": variant}
            hold, out = _mean(vote, "rmse_hold", **m), _mean(vote, "rmse_outside", **m)
            zero = _mean(vote, "healthy_zeroed_hold", **m)
            cells.append(f"{out:.1f}" if not np.isfinite(hold) else f"{hold:.1f} / {out:.1f} ({100 * zero:.0f} %)")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    lines += ["", "**Imputation** (flagged readings zeroed vs replaced by the LSTM's mu, same nets):", ""]
    scen = list(dict.fromkeys(r["scenario"] for r in imp))
    lines += ["| scenario | " + " | ".join(scen) + " |", "|---|" + "---|" * len(scen)]
    for variant in ("zero", "mu"):
        lines.append(
            f"| {variant} | "
            + " | ".join(f"{_mean(imp, 'rmse', scenario=s, variant=variant):.2f}" for s in scen)
            + " |"
        )
    lines += [
        "",
        "**Data scaling** (TDFNN on more proprioception babbling, shipped LSTM; with detection, 30 % faults):",
        "",
    ]
    lines += ["| data [s] | " + " | ".join(SCENARIOS) + " | TDFNN training |", "|---|" + "---|" * (len(SCENARIOS) + 1)]
    for sec, meta in points.items():
        if not meta.get("trained"):
            per = meta.get("seconds_per_epoch")
            note = f"not re-run on these trials (not trained in the run folder: {meta.get('epochs_done')} epochs" + (
                f", {per:.0f} s per epoch so far)" if per else ")"
            )
            lines.append(f"| {sec} | " + " | ".join("—" for _ in SCENARIOS) + f" | {note} |")
            continue
        key = sec if sec == "shipped" else float(sec)  # "shipped": the reference row (not a point of the curve)
        cells = [f"{_mean(scal, 'rmse', seconds=key, scenario=s):.2f}" for s in SCENARIOS]
        what = f"{meta.get('seconds_tdfnn', float('nan')):.0f} s" + (" (shipped)" if meta.get("shipped") else "")
        label = f"shipped estimator ({meta['recipe']})" if sec == "shipped" else sec
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {what} |")
    lines += [
        "",
        "- TDFNN training: the epochs' wall times summed (trainings resumed after interruptions count each epoch "
        "once), measured on the shared 2-core machine while other jobs ran; the shipped estimator's from its own "
        "training run. The curve is babbling only; the shipped estimator also learned from closed-loop episodes "
        "and is its reference row.",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default="results/original/ablations.json")
    parser.add_argument("--command", default="softleg ablate --model original --set test --no-train")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    report = Path(args.json).with_name("ablations.md")
    line = (
        next((x for x in report.read_text().splitlines() if x.startswith("Provenance:")), "")
        if report.is_file()
        else ""
    )
    body = summary(json.loads(Path(args.json).read_text()), args.command, line)
    print(body)
    if not args.no_write:
        update_section("ablations", body)


if __name__ == "__main__":
    main()
