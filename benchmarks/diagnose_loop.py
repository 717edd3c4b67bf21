"""Why tracking through the estimator was ~15 deg when tracking with the true angle is 1.4 (issue 6).

Two measurements, both with the shipped estimator (fault detection on, healthy sensors):

1. *Estimation error on closed-loop trajectories*: the PID runs on the true angle (oracle gains)
   while the estimator runs in the loop's shadow, fed the same u and readings; its error is the
   open-loop error on closed-loop data. Then the PID runs on the estimate (oracle gains, and the
   estimate's own gains): tracking error, estimation error, and where the estimation error's power
   lies in frequency.
2. *Frequency response of the estimate against the true angle*: open loop, the antagonists driven
   by a sinusoid of each frequency about a flexed posture; gain and phase of estimate / true at
   that frequency.

Seeds 100-102 (neither the tuning seeds of ``tune_pid.py`` nor the grid's 0-4).

    python benchmarks/diagnose_loop.py [--no-write]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from _results import machine, today, update_section
from policies.pid import PIDController, muscle_map
from testbed.envs import KneeTrackingEnv
from testbed.experiments.artifacts import load_estimator
from testbed.experiments.rollout import OpenLoop, rollout

SEEDS = (100, 101, 102)
FREQS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0, 1.5)


def closed_loop(estimator, seed: int, source: str, shadow: bool) -> dict:
    # shadow: the controller is shown the true angle while the estimator runs on every step.
    env = KneeTrackingEnv("original", estimator, target="waypoints", feedback="truth" if shadow else "estimate")
    try:
        r = rollout(env, PIDController("original", source=source), seed=seed)
    finally:
        env.close()
    target, true, est = (np.degrees(a[:, 0]) for a in (r.target, r.true, r.estimate))
    keep = slice(50, None)  # after the first 5 s
    err = (est - true)[keep]
    f = np.fft.rfftfreq(len(err), 0.1)
    p = np.abs(np.fft.rfft((err - err.mean()) * np.hanning(len(err)))) ** 2
    return {
        "tracking": float(np.sqrt(np.mean((true - target)[keep] ** 2))),
        "estimation": float(np.sqrt(np.mean(err**2))),
        "low": float(p[f < 0.3].sum() / p.sum()),
        "band": float(p[(f >= 0.3) & (f < 0.9)].sum() / p.sum()),
        "peak": float(f[np.argmax(p)]),
    }


def frequency_response(estimator, f: float, seconds: float = 40.0) -> tuple[float, float, float]:
    """Gain and phase [deg] of estimate / true at ``f`` Hz, and the true angle's amplitude [deg]."""
    w = muscle_map("original")[:, 0]
    env = KneeTrackingEnv("original", estimator, target="waypoints", episode_seconds=seconds)
    c = 0.25 * np.sin(2 * np.pi * f * np.arange(int(seconds * 10)) * 0.1) + 0.05
    try:
        r = rollout(env, OpenLoop(np.clip(0.25 + w * c[:, None], 0.0, 1.0)), seed=200)
    finally:
        env.close()
    true, est = np.degrees(r.true[:, 0])[100:], np.degrees(r.estimate[:, 0])[100:]
    z = np.exp(-2j * np.pi * f * np.arange(len(true)) * 0.1)
    T, E = (true - true.mean()) @ z, (est - est.mean()) @ z
    return float(abs(E / T)), float(np.degrees(np.angle(E / T))), float(2 * abs(T) / len(true))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    estimator = load_estimator("shipped", "original")
    runs = {
        "PID on the true angle (oracle gains), estimator in the shadow": ("oracle", True),
        "PID on the estimate, oracle gains (kp 6)": ("oracle", False),
        "PID on the estimate, the estimate's gains and feedforward": ("estimate", False),
    }
    lines = [
        "| loop | tracking RMSE | estimate RMSE | error power < 0.3 Hz | 0.3-0.9 Hz | peak [Hz] |",
        "|---|---|---|---|---|---|",
    ]
    for name, (source, shadow) in runs.items():
        r = [closed_loop(estimator, s, source, shadow) for s in SEEDS]
        m = {k: float(np.mean([x[k] for x in r])) for k in r[0]}
        lines.append(
            f"| {name} | {m['tracking']:.2f} | {m['estimation']:.2f} | {100 * m['low']:.0f} % | "
            f"{100 * m['band']:.0f} % | {np.median([x['peak'] for x in r]):.2f} |"
        )
    lines += ["", "| frequency [Hz] | true amplitude [deg] | gain estimate / true | phase [deg] |", "|---|---|---|---|"]
    for f in FREQS:
        g, ph, amp = frequency_response(estimator, f)
        lines.append(f"| {f:g} | {amp:.1f} | {g:.2f} | {ph:+.0f} |")
    body = "\n".join(
        [
            "## Why the loop through the estimator was bad (issue 6 diagnosis)",
            "",
            f"- Date: {today()}; machine: {machine()} (shared with other jobs)",
            "- Command: `python benchmarks/diagnose_loop.py`; healthy sensors, shipped estimator with fault "
            f"detection, waypoint episodes of 30 s on seeds {', '.join(map(str, SEEDS))} (errors after 5 s, "
            "mean over the seeds), then open-loop sinusoidal antagonist drive about a flexed posture.",
            "",
            *lines,
            "",
            "Reading: the first row is the open-loop error on closed-loop trajectories; the second is the loop "
            "through the estimate with the oracle's stiff gains, whose estimation error sits where the estimate "
            "over-reads the true angle (the frequency table: gain above 1 with growing phase lag is the sensors' "
            "second-order delay, which the session-2 TDFNN did not invert, 2.9x at 0.7 Hz with 110 deg of lag; "
            "the closed-loop recipe's delay inverse, issue 11, brings it to the table's). A large second row "
            "against a small first one "
            "means the tracking error is loop instability, not estimation error; the third row is the loop with "
            "the gains and feedforward of `policies/pid_gains.toml` for the estimate. Tracking RMSE is measured "
            "against each step's own target (runs before 2026-12-15 used the next step's, one step ahead, which "
            "read about 1 deg high on the first row).",
        ]
    )
    print(body)
    if not args.no_write:
        update_section("loop-diagnosis", body)


if __name__ == "__main__":
    main()
