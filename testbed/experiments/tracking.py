"""Closed-loop tracking experiments: a controller, the estimator in the loop, faults mid-episode.

`softleg track` runs one configuration; :func:`run_grid` runs controllers x estimators x faults x
seeds (by default the test episodes of :mod:`testbed.splits`) and
:func:`testbed.experiments.tracking_report.write_report` turns the grid into ``report.md`` with its
intervals, goals and plots. ``make demo`` is
:func:`demo`: one target, 30 % of the sensors failing mid-episode, run with fault detection, without
it, and with the true angle.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed import splits
from testbed.cache import MISSING, ArrayStore, load, save
from testbed.envs import TARGET_KINDS, KneeTrackingEnv
from testbed.experiments.rollout import rollout
from testbed.experiments.tracking_report import episode_row, write_report
from testbed.faults import FAULTS, FaultSchedule
from testbed.io import atomic_save, atomic_write_text
from testbed.models import MODELS

CONTROLLERS = ("pid", "ppo", "sac", "residual_ppo", "residual_sac")
ESTIMATOR_MODES = ("fd", "nofd", "oracle")
FAULT_CHOICES = ("none", *FAULTS)


@dataclass(frozen=True)
class TrackConfig:
    """One closed-loop run.

    Attributes:
        model: Leg model.
        controller: ``pid``, ``ppo``, ``sac``, or ``residual_ppo`` / ``residual_sac`` (residual RL: an
            SB3 correction on top of the PID, see :mod:`policies.residual`).
        estimator: ``fd`` (fault detection on), ``nofd`` (off) or ``oracle`` (true angle).
        fault: Fault name, or ``none``.
        fraction: Fraction of the sensors that fail.
        onset: Time the fault switches on [s from the episode start].
        target: ``steps``, ``sine`` or ``waypoints``.
        seconds: Episode length.
        seed: Episode seed (target, starting posture, noise, which sensors fail).
    """

    model: str = "original"
    controller: str = "pid"
    estimator: str = "fd"
    fault: str = "offset"
    fraction: float = 0.3
    onset: float = 10.0
    target: str = "waypoints"
    seconds: float = 30.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, valid in (
            ("model", MODELS),
            ("controller", CONTROLLERS),
            ("estimator", ESTIMATOR_MODES),
            ("fault", FAULT_CHOICES),
            ("target", TARGET_KINDS),
        ):
            if getattr(self, name) not in valid:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; valid: {', '.join(valid)}")
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"fraction must lie in [0, 1], got {self.fraction}")

    def schedule(self) -> FaultSchedule | None:
        if self.fault == "none" or self.fraction == 0.0:
            return None
        return FaultSchedule([(self.onset, self.fault, self.fraction)])


@dataclass
class Episode:
    """What one closed-loop run did, step by step."""

    config: TrackConfig
    time: np.ndarray
    target: np.ndarray  # (T, J) rad
    true: np.ndarray  # (T, J) rad
    estimate: np.ndarray  # (T, J) rad
    action: np.ndarray  # (T, M)
    fault_mask: np.ndarray  # (T, S)
    zeroed: np.ndarray  # (T, S)
    frames: list[np.ndarray] = field(default_factory=list)

    def rmse_deg(self, start: float = 0.0) -> np.ndarray:
        """Tracking RMSE per joint (true angle against target) from ``start`` s."""
        keep = self.time > start
        if not keep.any():
            return np.full(self.true.shape[1], np.nan)
        return np.degrees(np.sqrt(np.mean((self.true[keep] - self.target[keep]) ** 2, axis=0)))


def feedback_source(estimator_mode: str) -> str:
    """Which stored PID gains a run uses: ``oracle`` for the true angle, else ``estimate``."""
    return "oracle" if estimator_mode == "oracle" else "estimate"


def load_controller(name: str, model: str, path: str | os.PathLike | None = None, source: str = "estimate"):
    """A controller with a stable-baselines3-style ``predict``: the PID (gains for the feedback
    ``source``), a trained SB3 policy, or a residual SB3 policy on top of the PID."""
    if name == "pid":
        from policies.pid import PIDController

        return PIDController(model, source=source)
    from policies.sb3 import load_policy

    if name.startswith("residual_"):
        return load_policy(name.removeprefix("residual_"), model, path, residual=True)
    return load_policy(name, model, path)


def run_episode(cfg: TrackConfig, estimator: Any | None, controller: Any, *, frames_every: int = 0) -> Episode:
    """Run one episode (:func:`testbed.experiments.rollout.rollout`); ``estimator`` None means oracle."""
    env = KneeTrackingEnv(
        cfg.model,
        None if cfg.estimator == "oracle" else estimator,
        target=cfg.target,
        faults=cfg.schedule(),
        episode_seconds=cfg.seconds,
        render_mode="rgb_array" if frames_every else None,
    )
    try:
        r = rollout(env, controller, seed=cfg.seed, fields=_EPISODE_FIELDS, frames_every=frames_every)
    finally:
        env.close()
    return Episode(cfg, r.time, r.target, r.true, r.estimate, r.action, r["fault_mask"], r["zeroed"], r.frames)


_EPISODE_FIELDS = ("time", "target", "true_angles", "estimated_angles", "fault_mask", "zeroed")


def plot_episodes(episodes: dict[str, Episode], path: str | os.PathLike, title: str) -> Path:
    """Target, true angle and estimate over time for each run, with the fault onset and zeroing mask."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(episodes)
    first = episodes[names[0]]
    J = first.true.shape[1]
    fig, axes = plt.subplots(len(names) + 1, 1, figsize=(11, 2.6 * (len(names) + 1)), sharex=True)
    joint_names = ("knee",) if J == 1 else ("hip", "knee")
    for ax, name in zip(axes, names, strict=False):
        ep = episodes[name]
        for j in range(J):
            ax.plot(ep.time, np.degrees(ep.target[:, j]), "k--", lw=1, label=f"target ({joint_names[j]})")
            ax.plot(ep.time, np.degrees(ep.true[:, j]), lw=1.6, label=f"true {joint_names[j]}")
            if ep.config.estimator != "oracle":
                ax.plot(ep.time, np.degrees(ep.estimate[:, j]), lw=1, alpha=0.8, label=f"estimate {joint_names[j]}")
        if ep.config.fault != "none":
            ax.axvline(ep.config.onset, color="r", lw=1, ls=":", label="fault onset")
        ax.set_ylabel("angle [deg]")
        whole = ", ".join(f"{v:.2f}" for v in ep.rmse_deg())
        if ep.config.fault != "none" and ep.time[-1] > ep.config.onset:  # the start's approach is not tracking
            after = ", ".join(f"{v:.2f}" for v in ep.rmse_deg(start=ep.config.onset))
            ax.set_title(f"{name}: tracking RMSE {after} deg after the fault onset ({whole} whole run)", fontsize=10)
        else:
            ax.set_title(f"{name}: tracking RMSE {whole} deg", fontsize=10)
        ax.legend(loc="upper right", fontsize=7, ncol=4)
    fd = next((episodes[n] for n in names if episodes[n].config.estimator == "fd"), first)
    ax = axes[-1]
    truth, zeroed = fd.fault_mask.T, fd.zeroed.T
    img = np.zeros(truth.shape + (3,))
    img[truth & zeroed] = (0.1, 0.6, 0.1)  # faulty and removed
    img[truth & ~zeroed] = (0.9, 0.1, 0.1)  # faulty, missed
    img[~truth & zeroed] = (0.95, 0.7, 0.1)  # healthy, removed (false alarm)
    img[~truth & ~zeroed] = (1, 1, 1)
    ax.imshow(img, aspect="auto", interpolation="nearest", extent=(fd.time[0], fd.time[-1], truth.shape[0], 0))
    ax.set_ylabel("sensor")
    ax.set_xlabel("time [s]")
    ax.set_title("detector (fd run): green = faulty & zeroed, red = faulty & missed, amber = false alarm", fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    atomic_save(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return path


def save_gif(frames: list[np.ndarray], path: str | os.PathLike, fps: int = 5) -> Path | None:
    """Write frames as a GIF with Pillow (matplotlib's dependency); None if there are none."""
    if not frames:
        return None
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]

    def write(fh):
        images[0].save(fh, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)

    atomic_save(path, write)
    return Path(path)


def shipped_estimator(model: str):
    """The committed estimator artifact of ``model`` (``load_estimator("shipped", model)``)."""
    from testbed.experiments.artifacts import load_estimator

    return load_estimator("shipped", model)


def demo(
    out: str | os.PathLike = "runs/demo",
    model: str = "original",
    seed: int = 0,
    gif: bool = True,
    controller: str = "pid",
) -> dict:
    """The leg tracks waypoints while 30 % of its sensors go Offset at 10 s: fd, nofd and oracle.

    ``controller``: ``pid`` or a shipped SB3 policy (``ppo``, ``sac``, ``residual_ppo``): its file for ``model``
    must exist under ``testbed/data`` (today they ship for ``original``).
    """
    out = Path(out)
    estimator = shipped_estimator(model)
    episodes = {}
    for mode in ESTIMATOR_MODES:
        cfg = TrackConfig(model, controller, mode, "offset", 0.3, target="waypoints", seconds=30.0, seed=seed)
        est = estimator.with_options(fault_detection=(mode == "fd"))
        ctrl = load_controller(controller, model, source=feedback_source(mode))
        episodes[mode] = run_episode(cfg, est, ctrl, frames_every=2 if (gif and mode == "fd") else 0)
    labels = {"fd": "with fault detection", "nofd": "without fault detection", "oracle": "true angle (oracle)"}
    png = plot_episodes(
        {labels[m]: e for m, e in episodes.items()},
        out / f"tracking_{model}{'' if controller == 'pid' else '_' + controller}.png",
        f"softleg {model}: {controller.upper()} tracking, 30 % of sensors Offset from 10 s",
    )
    result = {m: float(e.rmse_deg()[-1]) for m, e in episodes.items()}
    result_after = {m: float(e.rmse_deg(start=e.config.onset)[-1]) for m, e in episodes.items()}
    gif_path = save_gif(episodes["fd"].frames, png.with_suffix(".gif")) if gif else None
    lines = [f"# softleg demo: {model}", "", f"![tracking]({png.name})", ""]
    lines += ["| estimator | tracking RMSE, whole episode [deg] | after the fault onset [deg] |", "|---|---|---|"]
    lines += [f"| {labels[m]} | {result[m]:.2f} | {result_after[m]:.2f} |" for m in ESTIMATOR_MODES]
    atomic_write_text(out / "demo.md", "\n".join(lines) + "\n")
    return {"rmse": result, "rmse_after_onset": result_after, "png": png, "gif": gif_path}


GRID_FAULTS = ("none", "lost", "stretch", "offset", "deviation")


def _sha1(path: Path | None) -> str | None:
    import hashlib

    return None if path is None else hashlib.sha1(Path(path).read_bytes()).hexdigest()


def run_grid(
    model: str,
    out: str | os.PathLike,
    *,
    controllers: tuple[str, ...] = ("pid", "ppo"),
    estimators: tuple[str, ...] = ESTIMATOR_MODES,
    faults: tuple[str, ...] = GRID_FAULTS,
    seeds: tuple[int, ...] = splits.TEST_EPISODES.first(5),
    fraction: float = 0.3,
    target: str = "waypoints",
    policy_dir: str | os.PathLike | None = None,
    seconds: float = 30.0,
    onset: float = 10.0,
    progress: bool = True,
    estimator_path: str | os.PathLike | None = None,
) -> Path:
    """Controllers x estimator modes x faults x seeds; writes ``report.md``, ``results.json`` and plots.

    ``estimator_path``: the estimator artifact of the fd and nofd rows (default: the shipped one).

    Every finished episode is saved at once under ``<out>/cells`` (atomically), and a rerun into the
    same folder runs only the episodes not saved yet: an interrupted grid resumes. The folder's
    ``cells/grid.json`` records what the cells were run with (model, fraction, target, episode length,
    estimator, PID gains and policy files); cells of another grid are refused, never mixed in. Another
    controller list is the same grid: adding a controller to a finished grid runs only its episodes.

    The episodes run on one torch thread whatever the machine: the nets are small (a second thread
    only contends, 10x slower on 2 shared cores), and a grid resumed on another machine or thread count
    must not mix episodes computed with other float reduction orders.
    """
    import json

    from tqdm.auto import tqdm

    from policies.pid import GAINS_FILE
    from testbed.artifacts import artifact_path
    from testbed.experiments.artifacts import load_estimator
    from testbed.experiments.evaluation import one_torch_thread

    out = Path(out)
    if not seeds:
        raise ValueError("the grid needs at least one seed")
    base = load_estimator(estimator_path, model)
    variants = {"fd": base, "nofd": base.with_options(fault_detection=False), "oracle": None}
    ctrls, policy_paths = _grid_controllers(model, controllers, estimators, policy_dir)
    stamp = {
        "model": model,
        "fraction": fraction,
        "target": target,
        "seconds": seconds,
        "onset": onset,
        "estimator_sha1": _sha1(artifact_path(estimator_path, model)),
        "policies_sha1": {name: _sha1(path) for name, path in policy_paths.items()},
        "gains_sha1": _sha1(GAINS_FILE),  # retuned PID gains make every PID cell stale
    }
    cells = out / "cells"
    _claim_cells(cells, stamp)
    rows = []
    examples: dict[str, Episode] = {}
    jobs = [(c, e, f, s) for c in controllers for e in estimators for f in faults for s in seeds]
    for c, e, f, s in tqdm(jobs, desc=f"tracking grid {model}", disable=not progress):
        cfg = TrackConfig(model, c, e, f, fraction, onset=onset, target=target, seconds=seconds, seed=s)
        cell = cells / f"{c}_{e}_{f}_seed{s}.npz"
        ep = _load_cell(cell, cfg)
        if ep is None:
            with one_torch_thread():
                ep = run_episode(cfg, variants[e], ctrls[c, e])
            _save_cell(cell, ep)
        rows.append(episode_row(c, e, f, s, ep, onset))
        if s == seeds[0] and f == "offset":
            examples[f"{c} / {e}"] = ep
    atomic_write_text(out / "results.json", json.dumps(rows, indent=1))
    plots = _plot_examples(out, model, controllers, examples, fraction, onset)
    spec = {"model": model, "controllers": controllers, "estimators": estimators, "faults": faults, "seeds": seeds,
            "fraction": fraction, "target": target, "seconds": seconds, "onset": onset,
            "estimator_path": estimator_path}  # fmt: skip
    policies = [policy_paths[n] for n in controllers if n in policy_paths]
    return write_report(
        out, rows, spec, plots=plots, artifacts=[artifact_path(estimator_path, model), *policies, GAINS_FILE]
    )


def _grid_controllers(
    model: str, controllers: tuple[str, ...], estimators: tuple[str, ...], policy_dir: str | os.PathLike | None
) -> tuple[dict[tuple[str, str], Any], dict[str, Path]]:
    """The grid's controller per (controller, estimator mode), and the policy file of each SB3 one."""
    from testbed.artifacts import artifact_path

    ctrls, policy_paths = {}, {}
    for name in controllers:
        path = None if policy_dir is None or name == "pid" else Path(policy_dir) / f"policy_{name}_{model}.zip"
        for e in estimators:
            ctrls[name, e] = load_controller(name, model, path, feedback_source(e))
        if name != "pid":
            policy_paths[name] = artifact_path(path, model, "policy", name=name)
    return ctrls, policy_paths


def _claim_cells(cells: Path, stamp: dict[str, Any]) -> None:
    """Record what the cells of ``cells`` are run with, or refuse a folder holding another grid's.

    A grid of more controllers may reuse the folder: the stamp's ``policies_sha1`` is the union of every
    grid's policies run into it, and only a policy file that changed, or any shared setting (model, episode,
    estimator, PID gains), refuses it. So adding a controller to a finished grid runs that controller's
    episodes alone, and the cells of a controller left out stay valid for a later grid that names it again.
    """
    import json

    stamp_path = cells / "grid.json"
    if not stamp_path.is_file():
        atomic_write_text(stamp_path, json.dumps(stamp, indent=1))
        return
    try:
        old = json.loads(stamp_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        old = None
    if not isinstance(old, dict) or not isinstance(old.get("policies_sha1", {}), dict):
        raise ValueError(f"{cells} holds episodes of another grid ({stamp_path} is unreadable); "
                         "choose another --out or delete that folder to start over")  # fmt: skip
    shared = sorted(k for k in {*old, *stamp} - {"policies_sha1"} if old.get(k) != stamp.get(k))
    was, now = old.get("policies_sha1", {}), stamp["policies_sha1"]
    changed = sorted(n for n in was.keys() & now.keys() if was[n] != now[n])
    if shared or changed:
        what = ", ".join([*shared, *(f"the {n} policy" for n in changed)])
        raise ValueError(
            f"{cells} holds episodes of another grid ({stamp_path} differs in {what}); "
            "choose another --out or delete that folder to start over"
        )
    merged = {**old, "policies_sha1": {**was, **now}}
    if merged != old:
        atomic_write_text(stamp_path, json.dumps(merged, indent=1))


def _plot_examples(
    out: Path, model: str, controllers: tuple[str, ...], examples: dict[str, Episode], fraction: float, onset: float
) -> list[Path]:
    """One figure per controller of its Offset episodes on the first seed (each estimator mode)."""
    plots = []
    for c in controllers:
        picked = {k: v for k, v in examples.items() if k.startswith(f"{c} /")}
        if picked:
            plots.append(
                plot_episodes(
                    picked,
                    out / f"offset30_{c}_{model}.png",
                    f"{model}: {c}, Offset on {100 * fraction:.0f} % of sensors from {onset:g} s",
                )
            )
    return plots


#: A grid cell: one episode's arrays, keyed by its configuration's ``repr``.
_CELLS = ArrayStore(names=("time", "target", "true", "estimate", "action", "fault_mask", "zeroed"))


def _save_cell(path: Path, ep: Episode) -> None:
    save(path, repr(ep.config), {name: getattr(ep, name) for name in _CELLS.names}, _CELLS)


def _load_cell(path: Path, cfg: TrackConfig) -> Episode | None:
    """A saved episode of ``cfg``, or None (missing, of another configuration, or unreadable: run it again)."""
    arrays = load(path, repr(cfg), _CELLS)
    return None if arrays is MISSING else Episode(cfg, **arrays)
