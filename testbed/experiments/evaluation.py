"""Open-loop evaluation of an estimator on faulty recordings: RMSE and fault-detection metrics.

The paper's protocol (3.1-3.3): 5 trials x 100 s of babbling on the same leg; each scenario applies a
fault schedule to a trial's healthy readings; the knee (and hip) RMSE ignores the first 50 steps;
results are mean +- std over trials, with and without fault detection.

Beyond the paper, every evaluation also scores the detector against the true fault mask: precision,
recall and F1 of zeroed versus truly faulty readings, the false-alarm rate on healthy readings, and the
detection delay (from a sensor's fault onset to its first zeroing).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from testbed.faults import FaultSchedule, apply_faults
from testbed.recording import Recording

SKIP_STEPS = 50  # the paper ignores the first 50 steps (the LSTM's warm-up)
PAPER_FAULTS = ("lost", "stretch", "offset", "deviation")


@dataclass(frozen=True)
class Scenario:
    """A named fault schedule (Separate ``offset`` at 30 %, Consecutive, a sweep point...)."""

    name: str
    schedule: FaultSchedule
    kind: str = "separate"  # separate, consecutive, sweep


def paper_scenarios(fraction: float = 0.3, faults: tuple[str, ...] = PAPER_FAULTS) -> list[Scenario]:
    """Normal plus each fault on ``fraction`` of the sensors (Separate), and the Consecutive run."""
    out = [Scenario("normal", FaultSchedule.normal())]
    out += [Scenario(f, FaultSchedule.separate(f, fraction)) for f in faults]
    out.append(Scenario("consecutive", FaultSchedule.consecutive(fraction=fraction), kind="consecutive"))
    return out


def sweep_scenarios(fault: str = "offset", fractions: tuple[float, ...] | None = None) -> list[Scenario]:
    """The paper's sweep: ``fault`` on 0 %, 10 %, ..., 90 % of the sensors."""
    fractions = tuple(i / 10 for i in range(10)) if fractions is None else fractions
    return [Scenario(f"{fault}_{round(100 * f)}", FaultSchedule.separate(fault, f), "sweep") for f in fractions]


@dataclass
class TrialResult:
    """One estimator run on one faulty trial."""

    scenario: str
    trial: int
    fault_detection: bool
    rmse_deg: np.ndarray  # (J,)
    detection: dict[str, float]
    segment_rmse_deg: dict[str, np.ndarray] = field(default_factory=dict)  # Consecutive: per 20 s state


def rmse_deg(estimate: np.ndarray, truth: np.ndarray, skip: int = SKIP_STEPS) -> np.ndarray:
    """Per-joint RMSE in degrees, ignoring the first ``skip`` steps."""
    err = np.asarray(estimate)[skip:] - np.asarray(truth)[skip:]
    return np.degrees(np.sqrt(np.mean(err**2, axis=0)))


def detection_metrics(zeroed: np.ndarray, faulty: np.ndarray, skip: int = SKIP_STEPS, dt: float = 0.1) -> dict:
    """Precision, recall, F1, false-alarm rate and mean detection delay of a zeroing mask.

    Args:
        zeroed: (T, S) what the detector removed.
        faulty: (T, S) the truth.
        skip: Leading steps ignored (the LSTM's warm-up).
        dt: Sample interval, for the delay in seconds.
    """
    z, f = np.asarray(zeroed, bool)[skip:], np.asarray(faulty, bool)[skip:]
    tp, fp, fn = int((z & f).sum()), int((z & ~f).sum()), int((~z & f).sum())
    healthy = int((~f).sum())
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * precision * recall / (precision + recall) if tp else (float("nan") if tp + fn == 0 else 0.0)
    # Delay: for every sensor whose fault starts after the skipped steps, time to its first zeroing.
    full_f, full_z = np.asarray(faulty, bool), np.asarray(zeroed, bool)
    delays = []
    onsets = np.argwhere(full_f[1:] & ~full_f[:-1]) + [1, 0]
    for t0, s in onsets:
        if t0 < skip:
            continue
        end = t0
        while end < len(full_f) and full_f[end, s]:
            end += 1
        hit = np.nonzero(full_z[t0:end, s])[0]
        if hit.size:
            delays.append(hit[0] * dt)
    return {
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "false_alarm_rate": fp / healthy if healthy else float("nan"),
        "detection_delay_s": float(np.mean(delays)) if delays else float("nan"),
        "undetected_onsets": int(len([1 for t0, _ in onsets if t0 >= skip]) - len(delays)),
    }


def evaluate(
    estimator: Any,
    trials: list[Recording],
    scenarios: list[Scenario],
    *,
    fault_seed: int = 0,
    both: bool = True,
) -> list[TrialResult]:
    """Run ``estimator`` on every (scenario, trial), with and (if ``both``) without fault detection.

    The faults of trial k in every scenario are drawn from ``(fault_seed, k)``, so "with" and "without"
    see the same faulty readings.
    """
    variants = [(True, estimator)]
    if both:
        variants.append((False, estimator.with_options(fault_detection=False)))
    out = []
    for scenario in scenarios:
        for k, trial in enumerate(trials):
            faulty = apply_faults(trial, scenario.schedule, seed=fault_seed * 1000 + k)
            for fd, est in variants:
                result = est.estimate(faulty.u, faulty.readings)
                angles = np.asarray(result.angles)
                seg = {}
                if scenario.kind == "consecutive":
                    for i, ev in enumerate(scenario.schedule.events):
                        lo = max(SKIP_STEPS, int(round(ev.start / trial.dt)))
                        hi = (
                            int(round(ev.start / trial.dt + 20.0 / trial.dt))
                            if i + 1 < len(scenario.schedule.events)
                            else trial.n_steps
                        )
                        name = "normal" if ev.fault is None else ev.fault.name
                        if lo < min(hi, trial.n_steps):  # a short trial ends before the later states
                            seg[name] = rmse_deg(angles[lo:hi], trial.angles[lo:hi], skip=0)
                out.append(
                    TrialResult(
                        scenario.name,
                        k,
                        fd,
                        rmse_deg(angles, trial.angles),
                        detection_metrics(result.zeroed, faulty.fault_mask, dt=trial.dt),
                        seg,
                    )
                )
    return out


def summarize(results: list[TrialResult], joint: int = -1) -> dict[tuple[str, bool], tuple[float, float]]:
    """(scenario, fault_detection) -> (mean, std) of the RMSE of ``joint`` over trials (degrees)."""
    table: dict[tuple[str, bool], list[float]] = {}
    for r in results:
        table.setdefault((r.scenario, r.fault_detection), []).append(float(r.rmse_deg[joint]))
    return {k: (float(np.mean(v)), float(np.std(v))) for k, v in table.items()}
