"""The pieces of a `softleg train-policy` run folder: validation, checkpoints, learning curve, report.

:class:`ValidationCallback` is SB3's ``EvalCallback`` on fixed validation episodes: before every
evaluation the eval env is seeded with the same validation seeds (:data:`testbed.splits.VALIDATION_EPISODES`,
through ``check_selection``), so every checkpoint is scored on the same episodes, and the best one is
saved with its normalisation under ``best/``. Each evaluation adds a row to ``eval/curve.csv`` (steps,
wall time, mean and spread of the validation return, mean tracking RMSE), which a resumed run
continues and :func:`finish` turns into ``learning_curve.png``, ``summary.json`` and ``report.md``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

from testbed.io import atomic_save, atomic_write_text

CURVE_FIELDS = ("timesteps", "wall_seconds", "mean_return", "std_return", "rmse_deg", "best")


def checkpoints(folder: Path, algo: str) -> list[tuple[int, Path, Path | None, Path | None]]:
    """The CheckpointCallback files of ``algo`` in ``folder``: (steps, zip, normalisation, replay buffer), by steps."""
    out = []
    for path in folder.glob(f"{algo}_*_steps.zip") if folder.is_dir() else ():
        parts = path.stem.split("_")
        if len(parts) != 3 or not parts[1].isdigit():
            continue
        steps = int(parts[1])
        norm = folder / f"{algo}_vecnormalize_{steps}_steps.pkl"
        buffer = folder / f"{algo}_replay_buffer_{steps}_steps.pkl"
        out.append((steps, path, norm if norm.is_file() else None, buffer if buffer.is_file() else None))
    out.sort()
    if out and out[-1][2] is None:
        raise ValueError(
            f"{out[-1][1]}: its VecNormalize statistics ({algo}_vecnormalize_{out[-1][0]}_steps.pkl) are missing"
        )
    return out


def load_summary(out: Path) -> dict[str, Any]:
    path = out / "summary.json"
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a run summary ({exc})") from None


def read_curve(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _write_curve(path: Path, rows: list[dict[str, float]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, CURVE_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, buf.getvalue())


class _SaveBest(BaseCallback):
    """Save the model and its normalisation as ``best/policy.zip`` (called by the EvalCallback on a new best)."""

    def __init__(self, folder: Path) -> None:
        super().__init__()
        self.folder = folder

    def _on_step(self) -> bool:
        from policies.sb3 import save_policy

        save_policy(self.model, self.folder / "policy.zip")
        return True


class ValidationCallback(EvalCallback):
    """EvalCallback on the same validation episodes every time, with the tracking RMSE and a persistent curve.

    Args:
        eval_env: The eval env (``VecNormalize(training=False)`` over the run's env stack), one sub-env per seed.
        seeds: Consecutive validation episode seeds (already through ``splits.check_selection``).
        out: The run folder.
        eval_freq: Evaluate every this many callback calls (vector steps).
        name: The policy's name (for the log).
    """

    def __init__(self, eval_env, seeds: tuple[int, ...], out: Path, eval_freq: int, name: str) -> None:
        if eval_env.num_envs != len(seeds):
            raise ValueError(f"the eval env has {eval_env.num_envs} sub-envs for {len(seeds)} validation seeds")
        super().__init__(
            eval_env,
            callback_on_new_best=_SaveBest(out / "best"),
            n_eval_episodes=len(seeds),
            eval_freq=eval_freq,
            log_path=str(out / "eval"),
            deterministic=True,
            verbose=0,
        )
        self.seeds, self.name = seeds, name
        self.curve_path = out / "eval" / "curve.csv"
        self.rows = read_curve(self.curve_path)
        if self.rows:  # a resumed run: the best so far stays the one to beat
            self.best_mean_reward = max(r["mean_return"] for r in self.rows)
        self.wall_offset = self.rows[-1]["wall_seconds"] if self.rows else 0.0
        self.seconds = 0.0  # spent evaluating in this segment
        self._start = time.perf_counter()
        self._errors: dict[int, list[np.ndarray]] = {}
        self._rmse: list[float] = []

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return super()._on_step()
        self.eval_env.seed(self.seeds[0])  # sub-env i: seeds[0] + i, the same episodes every time
        self._errors, self._rmse = {}, []
        start = time.perf_counter()
        best = self.best_mean_reward
        keep_going = super()._on_step()
        self.seconds += time.perf_counter() - start
        returns = self.evaluations_results[-1]
        row = {
            "timesteps": float(self.num_timesteps),
            "wall_seconds": self.wall_offset + time.perf_counter() - self._start,
            "mean_return": float(np.mean(returns)),
            "std_return": float(np.std(returns)),
            "rmse_deg": float(np.mean(self._rmse)) if self._rmse else float("nan"),
            "best": float(self.best_mean_reward > best),
        }
        self.rows.append(row)
        _write_curve(self.curve_path, self.rows)
        self.logger.record("eval/tracking_rmse_deg", row["rmse_deg"])
        return keep_going

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        """Per validation episode: the RMSE of the true angle against its target (mean over joints), in deg."""
        i, info = locals_["i"], locals_["info"]
        if "tracking_error_deg" in info:
            self._errors.setdefault(i, []).append(np.asarray(info["tracking_error_deg"], dtype=float))
        if locals_["done"] and self._errors.get(i):
            errors = np.array(self._errors.pop(i))
            self._rmse.append(float(np.mean(np.sqrt(np.mean(errors**2, axis=0)))))
        super()._log_success_callback(locals_, globals_)


def progress_bar(total: int, desc: str) -> BaseCallback:
    """A tqdm bar over timesteps (SB3's own bar needs the optional rich package); starts where a resumed run is."""
    from tqdm.auto import tqdm

    class Bar(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, desc=desc, unit="step")

        def _on_step(self) -> bool:
            self.bar.n = self.num_timesteps
            if self.n_calls % 16 == 0:
                self.bar.refresh()
            return True

        def _on_training_end(self) -> None:
            self.bar.n = self.num_timesteps
            self.bar.close()

    return Bar()


def command(cfg, out: Path) -> str:
    """The `softleg train-policy` command line of ``cfg``."""
    parts = ["softleg train-policy", f"--algo {cfg.algo}", f"--model {cfg.model}", f"--timesteps {cfg.timesteps}"]
    parts += [f"--envs {cfg.envs}", f"--seed {cfg.seed}"]
    if cfg.estimator is None:
        parts.append("--oracle")
    elif cfg.estimator != "shipped":
        parts.append(f"--estimator-path {cfg.estimator}")
    if cfg.residual:
        parts.append("--residual")
    if cfg.centered_actions:
        parts.append("--centered-actions")
    elif cfg.algo == "ppo" and not cfg.residual:  # off where the default is on
        parts.append("--no-centered-actions")
    if cfg.action_rate_weight:
        parts.append(f"--action-rate-weight {cfg.action_rate_weight:g}")
    parts += [f"--eval-freq {cfg.eval_freq}", f"--eval-episodes {cfg.eval_episodes}"]
    parts += [f"--checkpoint-freq {cfg.checkpoint_freq}", f"--out {out}"]
    return " ".join(parts)


def finish(out: Path, cfg, history: dict[str, Any], segment: dict[str, Any], steps: int) -> dict[str, Any]:
    """Write ``summary.json``, ``learning_curve.png`` and ``report.md`` for the run so far (also after an interrupt)."""
    from policies.sb3 import write_json
    from testbed.io import machine

    segments = [*history.get("segments", []), segment]
    wall = sum(s["wall_seconds"] for s in segments)
    trained = sum(s["steps"] for s in segments)
    rows = read_curve(out / "eval" / "curve.csv")
    best = max(rows, key=lambda r: r["mean_return"]) if rows else None
    summary = {
        "config": dataclasses.asdict(cfg),
        "n_envs": cfg.envs,
        "command": command(cfg, out),
        "machine": machine(),
        "timesteps": int(steps),
        "segments": segments,
        "wall_seconds": wall,
        "steps_per_second": trained / wall if wall > 0 else float("nan"),
        "eval_seconds": sum(s.get("eval_seconds", 0.0) for s in segments),
        "best": best,
        "last": rows[-1] if rows else None,
        "finished": steps >= cfg.timesteps,
    }
    write_json(out / "summary.json", summary)
    if rows:
        plot_curve(rows, out / "learning_curve.png", f"{cfg.name} on {cfg.model}, {cfg.envs} envs")
    atomic_write_text(out / "report.md", _report(cfg, summary, rows))
    return summary


def plot_curve(rows: list[dict[str, float]], path: Path, title: str) -> None:
    """Validation return and tracking RMSE against training steps, the best checkpoint marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([r["timesteps"] for r in rows])
    best = int(np.argmax([r["mean_return"] for r in rows]))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    mean, std = np.array([r["mean_return"] for r in rows]), np.array([r["std_return"] for r in rows])
    top.plot(steps, mean, marker="o", ms=3)
    top.fill_between(steps, mean - std, mean + std, alpha=0.2)
    top.set_ylabel("validation return")
    bottom.plot(steps, [r["rmse_deg"] for r in rows], marker="o", ms=3, color="C1")
    bottom.set_ylabel("tracking RMSE [deg]")
    bottom.set_xlabel("training env steps")
    for ax in (top, bottom):
        ax.axvline(steps[best], color="k", ls=":", lw=1)
        ax.grid(alpha=0.3)
    top.set_title(f"{title} (dotted: the best checkpoint, chosen on validation)")
    fig.tight_layout()
    atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    plt.close(fig)


def _report(cfg, summary: dict[str, Any], rows: list[dict[str, float]]) -> str:
    lines = [
        f"# {cfg.name} on {cfg.model}",
        "",
        f"- Command: `{summary['command']}`",
        f"- Machine: {summary['machine']}; {cfg.envs} sub-envs in one process (the batched vector env), "
        "1 torch thread.",
        f"- Estimator in the loop: {cfg.estimator or 'none (oracle: the true angle)'}; random faults: {cfg.faults}; "
        f"VecNormalize (observations and rewards): {cfg.normalize}; action-rate weight: "
        f"{cfg.action_rate_weight:g}; centred actions: {cfg.centered_actions}.",
        f"- Steps: {summary['timesteps']:,} of {cfg.timesteps:,} "
        f"({'finished' if summary['finished'] else 'not finished'}), "
        f"in {len(summary['segments'])} segment(s); wall time {summary['wall_seconds'] / 60:.1f} min, "
        f"**{summary['steps_per_second']:.0f} env steps/s** over the whole loop (rollouts, updates and "
        f"{summary['eval_seconds'] / 60:.1f} min of validation).",
        f"- Validation: {cfg.eval_episodes} episodes (seeds {', '.join(map(str, _seeds(cfg)))} of "
        "`splits.VALIDATION_EPISODES`, the same every evaluation), every "
        f"{cfg.eval_freq:,} steps; `best/policy.zip` is the checkpoint with the best mean return there.",
    ]
    if rows:
        best = summary["best"]
        last = rows[-1]
        lines += [
            f"- Best: return {best['mean_return']:.2f} +- {best['std_return']:.2f}, tracking RMSE "
            f"{best['rmse_deg']:.2f} deg at {best['timesteps']:,.0f} steps; last: return {last['mean_return']:.2f}, "
            f"RMSE {last['rmse_deg']:.2f} deg at {last['timesteps']:,.0f} steps.",
            "",
            "![learning curve](learning_curve.png)",
            "",
            "| steps | wall [min] | validation return | tracking RMSE [deg] |",
            "|---|---|---|---|",
            *(
                f"| {r['timesteps']:,.0f} | {r['wall_seconds'] / 60:.1f} | {r['mean_return']:.2f} +- "
                f"{r['std_return']:.2f} | {r['rmse_deg']:.2f} |"
                for r in rows
            ),
        ]
    return "\n".join(lines) + "\n"


def _seeds(cfg) -> tuple[int, ...]:
    from policies.sb3 import validation_seeds

    return validation_seeds(cfg.eval_episodes)
