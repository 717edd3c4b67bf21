"""Closed-loop accuracy of an estimator: how right it is on the motion a controller makes (issue 11).

Open-loop scores (babbling trials) say little about the loop: a controller moves the leg at the
frequencies where the sensors' second-order delay distorts the readings most, and a PID through the
estimate moves it along whatever the estimate's errors make it do. This module measures:

- **estimate RMSE on loop trajectories**: the PID of :mod:`policies.pid` tracks each target kind of the
  env, (a) on the estimate (the loop's own trajectories; the estimate's gains, or the oracle's stiff
  gains), (b) on the true angle with the estimator fed the same excitations and readings (the
  estimator "in the shadow"), healthy and with each paper fault on a share of the sensors from
  ``onset``; scored after ``onset``, as the tracking grid is;
- the **tracking RMSE** of those loops, the detector's **false alarms** on healthy readings (and its F1
  under faults);
- the **frequency response** of estimate / true angle: open loop, the antagonists driven by a
  sinusoid about a flexed posture (as ``benchmarks/diagnose_loop.py`` measures it).

Only the env's public API is used (``KneeTrackingEnv``, its ``info``), so any object with the
estimator protocol (``layout``, ``reset()``, ``step(u, y)`` and, for the shadow runs, ``estimate(u, y)``
and ``with_options``) can be scored, the ridge baseline of :mod:`estimators.baselines` included.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from testbed.envs import TARGET_KINDS, KneeTrackingEnv
from testbed.experiments.evaluation import PAPER_FAULTS, detection_metrics
from testbed.faults import FaultSchedule
from testbed.plant import SAMPLE_DT

LOOP_FAULTS = ("none", *PAPER_FAULTS)
FREQUENCIES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0, 1.5)


@dataclass(frozen=True)
class LoopSetup:
    """What every loop episode shares.

    Attributes:
        model: Leg model.
        seconds: Episode length.
        onset: When the fault switches on [s]; every score is taken after it (healthy runs too).
        fraction: Share of the sensors that fail.
        leg_seed: The physical leg (the estimator's training leg).
    """

    model: str = "original"
    seconds: float = 30.0
    onset: float = 10.0
    fraction: float = 0.3
    leg_seed: int = 0

    def schedule(self, fault: str) -> FaultSchedule | None:
        return None if fault == "none" else FaultSchedule([(self.onset, fault, self.fraction)])


@dataclass
class LoopTrace:
    """One episode's arrays (T steps): what the controller did and what the estimator made of it."""

    time: np.ndarray
    target: np.ndarray  # (T, J) rad
    true: np.ndarray  # (T, J) rad
    u: np.ndarray  # (T, M) excitations applied
    readings: np.ndarray  # (T, S)
    fault_mask: np.ndarray  # (T, S)
    estimate: np.ndarray | None = None  # (T, J) rad (the loop's own, when the PID ran on it)
    zeroed: np.ndarray | None = None  # (T, S)


def run_pid_episode(
    setup: LoopSetup,
    estimator: Any | None,
    gains: Any,
    *,
    target: str,
    fault: str,
    seed: int,
) -> LoopTrace:
    """One episode of the PID with ``gains``: on ``estimator``'s output, or on the true angle if None."""
    from policies.pid import PIDController

    env = KneeTrackingEnv(
        setup.model,
        estimator,
        target=target,
        faults=setup.schedule(fault),
        episode_seconds=setup.seconds,
        leg_seed=setup.leg_seed,
    )
    pid = PIDController(setup.model, gains)
    rows: dict[str, list] = {k: [] for k in ("time", "target", "true", "u", "y", "mask", "est", "zeroed")}
    try:
        obs, _ = env.reset(seed=int(seed))
        for _ in range(env.episode_steps):
            u = np.clip(pid.act(obs), 0.0, 1.0)
            obs, _, _, _, info = env.step(u)
            for key, value in (
                ("time", info["time"]),
                ("target", info["target"]),
                ("true", info["true_angles"]),
                ("u", u),
                ("y", info["readings"]),
                ("mask", info["fault_mask"]),
                ("est", info["estimated_angles"]),
                ("zeroed", info["zeroed"]),
            ):
                rows[key].append(np.array(value))
    finally:
        env.close()
    a = {k: np.stack(v) if v else np.zeros(0) for k, v in rows.items()}
    own = estimator is not None
    return LoopTrace(
        a["time"],
        a["target"],
        a["true"],
        a["u"],
        a["y"],
        a["mask"].astype(bool),
        a["est"] if own else None,
        a["zeroed"].astype(bool) if own else None,
    )


@dataclass(frozen=True)
class LoopScore:
    """Scores of one estimator on one episode, after the onset (degrees; fractions in [0, 1])."""

    estimate_rmse: float
    tracking_rmse: float
    false_alarms: float
    f1: float
    mu_rmse: float = float("nan")
    """RMSE of the LSTM's healthy-reading estimate mu against the healthy, finite readings [kOhm] (NaN
    for an estimator without an LSTM)."""


def mu_error(mu: np.ndarray | None, readings: np.ndarray, fault_mask: np.ndarray, keep: np.ndarray) -> float:
    """RMSE of ``mu`` against the readings of the healthy sensors with finite readings, rows ``keep``."""
    if mu is None:
        return float("nan")
    mu, y = np.asarray(mu, dtype=float)[keep], np.asarray(readings, dtype=float)[keep]
    ok = ~np.asarray(fault_mask, dtype=bool)[keep] & np.isfinite(y) & (y >= 0)
    return float(np.sqrt(np.mean((mu[ok] - y[ok]) ** 2))) if ok.any() else float("nan")


def score_trace(
    trace: LoopTrace, estimate: np.ndarray, zeroed: np.ndarray, onset: float, mu: np.ndarray | None = None
) -> LoopScore:
    """Knee (last joint) estimate and tracking RMSE, false alarms and F1 after ``onset`` (and the
    error of the LSTM's ``mu`` on the healthy readings, if given)."""
    keep = trace.time > onset + 1e-9
    err = np.degrees(estimate[keep, -1] - trace.true[keep, -1])
    track = np.degrees(trace.true[keep, -1] - trace.target[keep, -1])
    skip = int(np.argmax(keep)) if keep.any() else len(keep)
    det = detection_metrics(zeroed, trace.fault_mask, skip=skip)
    return LoopScore(
        float(np.sqrt(np.mean(err**2))),
        float(np.sqrt(np.mean(track**2))),
        float(det["false_alarm_rate"]),
        float(det["f1"]),
        mu_error(mu, trace.readings, trace.fault_mask, keep),
    )


def shadow_score(estimator: Any, trace: LoopTrace, onset: float) -> LoopScore:
    """Score ``estimator`` on an episode it did not steer (batch over the excitations and readings)."""
    out = estimator.estimate(trace.u, trace.readings)
    return score_trace(
        trace, np.asarray(out.angles), np.asarray(out.zeroed, dtype=bool), onset, getattr(out, "mu", None)
    )


def own_score(trace: LoopTrace, onset: float, estimator: Any | None = None) -> LoopScore:
    """Score the estimate that steered the episode; with ``estimator`` also its LSTM's mu on the
    episode's readings (a batch pass from rest: the streaming state saw the env's warm-up too, which
    the score after ``onset`` no longer depends on)."""
    mu = getattr(estimator.estimate(trace.u, trace.readings), "mu", None) if estimator is not None else None
    return score_trace(trace, trace.estimate, trace.zeroed, onset, mu)


@dataclass
class LoopResults:
    """Scores keyed by (estimator name, loop, detection, target, fault) -> one score per seed."""

    scores: dict[tuple[str, str, bool, str, str], list[LoopScore]] = field(default_factory=dict)

    def add(self, key: tuple[str, str, bool, str, str], score: LoopScore) -> None:
        self.scores.setdefault(key, []).append(score)

    def mean(self, key: tuple[str, str, bool, str, str], metric: str) -> tuple[float, float]:
        """(mean, std) of one metric over the seeds (NaN where none ran or the metric is undefined)."""
        vals = np.array([getattr(s, metric) for s in self.scores.get(key, [])], dtype=float)
        vals = vals[np.isfinite(vals)]
        return (float(vals.mean()), float(vals.std())) if vals.size else (float("nan"), float("nan"))


def run_loop_benchmark(
    setup: LoopSetup,
    estimators: dict[str, Any],
    gains: dict[str, Any],
    seeds: Iterable[int],
    *,
    targets: tuple[str, ...] = TARGET_KINDS,
    faults: tuple[str, ...] = LOOP_FAULTS,
    nofd_targets: tuple[str, ...] = ("waypoints",),
    stiff: bool = True,
    no_detector: tuple[str, ...] = (),
    progress: bool = True,
) -> LoopResults:
    """Every loop of the benchmark for every estimator (see the module docstring).

    Args:
        setup: Episode settings.
        estimators: Name -> estimator (fault detection on where it has it).
        gains: ``estimate`` and ``oracle`` PID gains (:class:`policies.pid.PIDGains`).
        seeds: Episode seeds.
        targets: Target kinds.
        faults: ``none`` and fault names.
        nofd_targets: Targets on which the loop through the estimate also runs without detection.
        stiff: Also run the loop through the estimate with the oracle's gains (healthy).
        no_detector: Names of estimators without a detector (their "without detection" runs would repeat
            the others; they are left out).
        progress: Show a progress bar.

    Returns:
        Loops are ``estimate`` (PID on the estimate, its gains), ``stiff`` (PID on the estimate, oracle
        gains) and ``shadow`` (PID on the true angle, oracle gains, the estimator fed the same data).
    """
    from tqdm.auto import tqdm

    seeds = tuple(int(s) for s in seeds)
    jobs = [("shadow", None, True, t, f) for t in targets for f in faults]
    for name in estimators:
        jobs += [("estimate", name, True, t, f) for t in targets for f in faults]
        jobs += [("estimate", name, False, t, f) for t in nofd_targets for f in faults if name not in no_detector]
        jobs += [("stiff", name, True, t, "none") for t in targets] if stiff else []
    res = LoopResults()
    bar = tqdm(total=len(jobs) * len(seeds), desc="loop accuracy", unit="episode", disable=not progress)
    for loop, name, fd, target, fault in jobs:
        for seed in seeds:
            if loop == "shadow":
                trace = run_pid_episode(setup, None, gains["oracle"], target=target, fault=fault, seed=seed)
                for other, est in estimators.items():
                    for flag in (True,) if other in no_detector else (True, False):
                        res.add(
                            (other, loop, flag, target, fault), shadow_score(_detection(est, flag), trace, setup.onset)
                        )
            else:
                est = _detection(estimators[name], fd)
                g = gains["estimate" if loop == "estimate" else "oracle"]
                trace = run_pid_episode(setup, est, g, target=target, fault=fault, seed=seed)
                res.add((name, loop, fd, target, fault), own_score(trace, setup.onset, est if fd else None))
            bar.update()
    bar.close()
    return res


def _detection(estimator: Any, on: bool) -> Any:
    return estimator if on else estimator.with_options(fault_detection=False)


def frequency_response(
    setup: LoopSetup, estimator: Any, frequency: float, *, seconds: float = 40.0, seed: int = 200
) -> tuple[float, float, float]:
    """Gain and phase [deg] of estimate / true angle at ``frequency`` Hz, and the true amplitude [deg].

    Open loop: the antagonists get ``clip(0.25 + W (0.25 sin(2 pi f t) + 0.05), 0, 1)`` (W the muscle
    map's signs about the last joint) for ``seconds``; the first 10 s are left out; gain and phase are
    the ratio of the two signals' Fourier coefficients at ``frequency``.
    """
    from policies.pid import muscle_map

    w = muscle_map(setup.model)[:, -1]
    env = KneeTrackingEnv(setup.model, estimator, target="waypoints", episode_seconds=seconds, leg_seed=setup.leg_seed)
    n = int(round(seconds / SAMPLE_DT))
    true, est = np.empty(n), np.empty(n)
    try:
        env.reset(seed=int(seed))
        for k in range(n):
            c = 0.25 * np.sin(2 * np.pi * frequency * k * SAMPLE_DT) + 0.05
            _, _, _, _, info = env.step(np.clip(0.25 + w * c, 0.0, 1.0))
            true[k], est[k] = info["true_angles"][-1], info["estimated_angles"][-1]
    finally:
        env.close()
    skip = int(round(10.0 / SAMPLE_DT))
    return gain_phase(np.degrees(true[skip:]), np.degrees(est[skip:]), frequency)


def gain_phase(true: np.ndarray, estimate: np.ndarray, frequency: float) -> tuple[float, float, float]:
    """Gain and phase [deg] of ``estimate`` / ``true`` at ``frequency`` Hz (10 Hz samples, means removed),
    and the amplitude of ``true`` there; a negative phase is a lag."""
    z = np.exp(-2j * np.pi * frequency * np.arange(len(true)) * SAMPLE_DT)
    T, E = (true - true.mean()) @ z, (estimate - estimate.mean()) @ z
    return float(abs(E / T)), float(np.degrees(np.angle(E / T))), float(2 * abs(T) / len(true))


def frequency_table(
    setup: LoopSetup, estimator: Any, frequencies: Iterable[float] = FREQUENCIES, *, seed: int = 200
) -> list[tuple[float, float, float, float]]:
    """(frequency, true amplitude, gain, phase) rows of :func:`frequency_response`."""
    out = []
    for f in frequencies:
        gain, phase, amp = frequency_response(setup, estimator, float(f), seed=seed)
        out.append((float(f), amp, gain, phase))
    return out


def frequency_goal(rows: list[tuple[float, float, float, float]], up_to: float = 0.7) -> tuple[float, float, float]:
    """(lowest gain, highest gain, largest lag [deg]) over the rows up to ``up_to`` Hz."""
    sel = [r for r in rows if r[0] <= up_to + 1e-9]
    gains = [r[2] for r in sel]
    return min(gains), max(gains), max(-r[3] for r in sel)
