"""The tracking grid's report: 95 % intervals over episode seeds and the closed-loop goals (issue 15).

:func:`episode_row` turns one finished episode into the numbers the report needs (tracking RMSE after
the fault onset, the estimate's own RMSE there, the detector's false alarms on healthy readings);
:func:`write_report` turns the rows of a grid into ``report.md``: tables of mean [95 % t-interval]
over seeds, and every goal of :func:`testbed.experiments.goals.tracking_goals` judged on those
intervals, paired by seed where two rows are compared (every row of a grid runs on the same seeds).
The episode loop that produces the rows lives in :mod:`testbed.experiments.tracking`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from testbed import splits
from testbed.experiments.goals import tracking_goals
from testbed.experiments.provenance import display_path, provenance_line
from testbed.experiments.stats import Samples, check, goal_section
from testbed.io import atomic_write_text

#: The estimator's first 5 s (its LSTM warm-up, the 50 steps open-loop scoring skips) are not scored for
#: false alarms.
WARMUP_SECONDS = 5.0
#: Row fields a goal can ask for by metric name (``c(controller, estimator, fault, metric)``).
METRICS = {
    "rmse": "rmse_after_onset_deg",
    "rmse_whole": "rmse_deg",
    "estimate_rmse": "estimate_rmse_after_onset_deg",
    "false_alarms": "healthy_false_alarms",
}


def episode_row(controller: str, estimator: str, fault: str, seed: int, episode: Any, onset: float) -> dict:
    """The numbers of one episode the report and its goals read (JSON-able floats).

    ``episode`` is a :class:`testbed.experiments.tracking.Episode` (time, target, true, estimate,
    fault_mask, zeroed).
    """
    after = episode.time > onset
    err = episode.estimate[after, -1] - episode.true[after, -1]
    scored = episode.time > WARMUP_SECONDS
    healthy = ~np.asarray(episode.fault_mask, bool)[scored]
    zeroed = np.asarray(episode.zeroed, bool)[scored]
    # None, not NaN, where undefined (an episode shorter than the warm-up): rows go to JSON and must
    # compare equal after a round trip.
    alarms = float((zeroed & healthy).sum() / healthy.sum()) if healthy.any() else None
    return {
        "controller": controller,
        "estimator": estimator,
        "fault": fault,
        "seed": int(seed),
        "rmse_deg": float(episode.rmse_deg()[-1]),
        "rmse_after_onset_deg": float(episode.rmse_deg(onset)[-1]),
        "estimate_rmse_after_onset_deg": float(np.degrees(np.sqrt(np.mean(err**2)))) if err.size else None,
        "healthy_false_alarms": alarms,
    }


class GridTable:
    """The grid's rows as per-seed :class:`Samples`: ``table(controller, estimator, fault, metric)``.

    Raises:
        KeyError: For a cell the grid did not run (its goal reads "not measured").
    """

    def __init__(self, rows: Sequence[Mapping[str, Any]]) -> None:
        self._cells: dict[tuple[str, str, str], dict[int, Mapping[str, Any]]] = {}
        for r in rows:
            self._cells.setdefault((r["controller"], r["estimator"], r["fault"]), {})[int(r["seed"])] = r

    def __call__(self, controller: str, estimator: str, fault: str, metric: str = "rmse") -> Samples:
        cell = self._cells.get((controller, estimator, fault))
        if cell is None:
            raise KeyError(f"cell {controller}/{estimator}/{fault}")
        field = METRICS.get(metric)
        if field is None:
            raise KeyError(f"metric {metric}")
        values = {s: np.nan if r.get(field) is None else r[field] for s, r in cell.items()}
        return Samples(values, f"{controller}/{estimator}/{fault}")

    def fmt(self, *key: str, metric: str = "rmse", scale: float = 1.0, unit: str = "") -> str:
        try:
            return self(*key, metric=metric).interval().fmt(2, scale, unit)
        except KeyError:
            return "—"


def seed_set(seeds: Sequence[int]) -> str:
    """Which named episode set the seeds belong to (``test``, ``validation``...) or a note that they don't."""
    for s in splits.EPISODE_SETS.values():
        if set(seeds) <= set(s.seeds):
            first = tuple(seeds) == s.seeds[: len(seeds)]
            where = f"the first {len(seeds)} of" if first else f"{len(seeds)} seeds of"
            return f"{where} `splits.{s.name.upper()}_EPISODES` ({s.split} set)"
    return f"seeds {list(seeds)}, not all of one named set of `testbed/splits.py`"


def _table(t: GridTable, spec: Mapping[str, Any], metric: str, scale: float = 1.0, unit: str = "") -> list[str]:
    faults = spec["faults"]
    lines = ["| controller | estimator | " + " | ".join(faults) + " |", "|---|---|" + "---|" * len(faults)]
    for c in spec["controllers"]:
        for e in spec["estimators"]:
            if metric != "rmse" and e == "oracle":
                continue  # the oracle loop never reads the estimate
            cells = [t.fmt(c, e, f, metric=metric, scale=scale, unit=unit) for f in faults]
            lines.append(f"| {c} | {e} | " + " | ".join(cells) + " |")
    return lines


def write_report(
    out: str | os.PathLike,
    rows: Sequence[Mapping[str, Any]],
    spec: Mapping[str, Any],
    *,
    plots: Sequence[Path] = (),
    artifacts: Sequence[str | os.PathLike] = (),
) -> Path:
    """Write ``out/report.md`` from a grid's rows (:func:`episode_row`).

    Args:
        out: Report folder.
        rows: One row per episode.
        spec: The grid: ``model``, ``controllers``, ``estimators``, ``faults``, ``seeds``, ``fraction``,
            ``target``, ``seconds``, ``onset`` and (optional) ``estimator_path``, None for the shipped one.
        plots: Figures to embed.
        artifacts: Files the grid used (estimator, policies, gains file), for the provenance line.
    """
    t = GridTable(rows)
    model, seeds, onset, seconds = spec["model"], spec["seeds"], spec["onset"], spec["seconds"]
    pct = round(100 * spec["fraction"])
    flags = f" --fraction {spec['fraction']:g}" if pct != 30 else ""
    flags += f" --onset {onset:g}" if onset != 10.0 else ""
    flags += f" --seconds {seconds:g}" if seconds != 30.0 else ""
    flags += f" --target {spec['target']}" if spec["target"] != "waypoints" else ""
    own = spec.get("estimator_path")
    flags += f" --estimator-path {display_path(own)}" if own is not None else ""
    lines = [
        f"# Closed-loop tracking under sensor faults ({model})",
        "",
        provenance_line(list(artifacts)),
        "",
        f"Episodes: {seed_set(seeds)}; target: {spec['target']}, {seconds:g} s episodes; the fault hits {pct} % of "
        f"the sensors at {onset:g} s. Command: `softleg track --grid --model {model} --seeds {len(seeds)} "
        f"--controllers {','.join(spec['controllers'])}{flags}`. Every cell: mean [95 % t-interval] over the "
        f"{len(seeds)} seeds (`testbed/experiments/stats.py`); every row runs on the same seeds, so the goals "
        "compare rows paired by seed.",
        "",
        "`pid`: the gains of `policies/pid_gains.toml` for its feedback (the estimate's, with feedforward, "
        "for fd and nofd; the oracle's for the true angle). `ppo`/`sac`: pure SB3 policies. "
        "`residual_*`: residual RL, an SB3 correction (at most 0.1 per muscle) on top of the estimate's PID in "
        "every mode, not a pure RL controller.",
        "",
        f"## Tracking RMSE after the onset ({onset:g}-{seconds:g} s) [deg]",
        "",
        *_table(t, spec, "rmse"),
        "",
        f"## Estimate RMSE in the loop after the onset ({onset:g}-{seconds:g} s) [deg]: estimate against true angle",
        "",
        *_table(t, spec, "estimate_rmse"),
        "",
        f"## Healthy readings the detector removed in the loop (after the first {WARMUP_SECONDS:g} s)",
        "",
        *_table(t, spec, "false_alarms", 100.0, " %"),
    ]
    goals = check(tracking_goals(tuple(spec["controllers"]), spec["model"]), t)
    lines += goal_section(
        goals,
        "Goals",
        f"Judged on the 95 % t-interval over the {len(seeds)} seeds of each quantity (differences of two rows "
        "paired by seed): met when the whole interval is on the goal's side, missed when wholly on the other, "
        "undecided when it straddles the bound (`testbed/experiments/goals.py`). Issue 6's goals were typed by "
        "hand in `benchmarks/RESULTS.md` before; they are computed here now.",
    )
    lines += [""] + [f"![{p.stem}]({p.name})" for p in plots]
    report = Path(out) / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    return report
