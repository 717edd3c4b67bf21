"""Long closed-loop run (soak test): the estimator in the loop for an hour of simulated time.

A PID tracks random waypoints for ``seconds`` of simulated time while a new fault (every built-in
type in turn, plus healthy minutes) hits a new random share of the sensors every ``period`` seconds;
the LSTM state is never reset. The run records, per window, the estimate error and the tracking error,
the largest LSTM hidden and cell values, and the process's resident memory, so that a long run shows
whether anything drifts: NaN, the LSTM state into saturation, the estimate error, memory.

The drift check that does not depend on the faults of the moment: the last ``fresh_steps`` of the
run's inputs and readings are estimated again from a fresh estimator state. An LSTM whose state had
drifted in an hour would disagree with its fresh self there; a fading-memory one agrees after a
warm-up of a few seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from testbed.faults import FAULTS, FaultSchedule

#: The soak's fault cycle: a healthy minute, then every built-in fault, then again.
SOAK_FAULTS: tuple[str, ...] = ("none", *FAULTS)


def rss_mb() -> float:
    """The process's resident set size now, in MB (Linux ``/proc``; NaN elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def soak_schedule(seconds: float, period: float = 60.0, seed: int = 0) -> FaultSchedule:
    """A new fault every ``period`` s on a random 10-50 % of the sensors, cycling through :data:`SOAK_FAULTS`."""
    rng = np.random.default_rng([seed, 60])
    events = []
    for i in range(int(np.ceil(seconds / period))):
        name = SOAK_FAULTS[i % len(SOAK_FAULTS)]
        if name == "none":
            events.append((i * period, None, None))
        else:
            events.append((i * period, name, float(np.round(rng.uniform(0.1, 0.5), 2))))
    return FaultSchedule(events)


@dataclass
class SoakResult:
    """What a soak run measured.

    Attributes:
        steps: Steps run (10 Hz).
        window_steps: Steps per reporting window.
        finite: True if every observation, estimate and reward was finite.
        estimate_rmse_deg: (n_windows,) RMSE of the estimate against the true angle, per window.
        tracking_rmse_deg: (n_windows,) RMSE of the true angle against the target, per window.
        zeroed_fraction: (n_windows,) mean fraction of readings the detector zeroed, per window.
        lstm_h_max: (n_windows,) largest |h| of the LSTM state in the window (tanh-bounded by 1).
        lstm_c_max: (n_windows,) largest |c| of the LSTM cell state in the window.
        rss_mb: (n_windows,) largest sampled resident memory in the window.
        rss_after_warmup_mb: Resident memory at the end of the warm-up.
        rss_peak_after_warmup_mb: Largest sampled resident memory after the warm-up.
        fresh_max_diff_deg: Largest difference between the long-running estimate and a fresh
            estimator's over the last ``fresh_steps`` (after its own warm-up).
        fresh_mu_max_diff: The same for the LSTM's predicted readings, in kOhm.
        fresh_rmse_deg: Estimate RMSE of the long-running and of the fresh estimator over that stretch.
        per_fault_estimate_rmse_deg: Estimate RMSE per fault type over the whole run.
        seconds: Wall time.
    """

    steps: int
    window_steps: int
    finite: bool
    estimate_rmse_deg: np.ndarray
    tracking_rmse_deg: np.ndarray
    zeroed_fraction: np.ndarray
    lstm_h_max: np.ndarray
    lstm_c_max: np.ndarray
    rss_mb: np.ndarray
    rss_after_warmup_mb: float
    rss_peak_after_warmup_mb: float
    fresh_max_diff_deg: float
    fresh_mu_max_diff: float
    fresh_rmse_deg: tuple[float, float]
    per_fault_estimate_rmse_deg: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def rss_growth_mb(self) -> float:
        """Peak sampled memory after the warm-up minus memory at its end."""
        return float(self.rss_peak_after_warmup_mb - self.rss_after_warmup_mb)


def soak(
    estimator: Any,
    *,
    model: str = "original",
    seconds: float = 3600.0,
    period: float = 60.0,
    seed: int = 0,
    window_seconds: float = 600.0,
    warmup_seconds: float = 300.0,
    fresh_steps: int = 3000,
    fresh_warmup: int = 300,
    rss_every: int = 100,
    progress: bool = False,
) -> SoakResult:
    """Run the closed loop for ``seconds`` of simulated time (see the module docstring).

    Args:
        estimator: A ``GracefulDegradationEstimator``; the env runs its own copy, whose streaming state
            is never reset after the episode starts.
        model: Leg model.
        seconds: Simulated time (3,600 s: 36,000 steps).
        period: A new fault every ``period`` s.
        seed: Episode seed (targets, faults, sensor noise).
        window_seconds: Length of a reporting window.
        warmup_seconds: Memory is measured against its value at this time.
        fresh_steps: Steps at the end re-estimated from a fresh state.
        fresh_warmup: Leading steps of that stretch not compared (the fresh state's own warm-up).
        rss_every: Sample the resident memory every this many steps.
        progress: Show a progress bar.
    """
    import time

    from policies.pid import PIDController
    from testbed.envs import KneeTrackingEnv
    from testbed.experiments.rollout import rollout

    schedule = soak_schedule(seconds, period, seed)
    env = KneeTrackingEnv(model, estimator, target="waypoints", faults=schedule, episode_seconds=seconds)
    n = env.episode_steps
    watch = _Watch(env, n, rss_every, warm_step=min(n, max(1, int(round(warmup_seconds * 10)))))
    start = time.perf_counter()
    try:
        r = rollout(env, PIDController(model), seed=seed, fields=_FIELDS, on_step=watch, progress=progress and "soak")
    finally:
        env.close()
    wall = time.perf_counter() - start
    true_all, est_all = r.true, r.estimate
    finite = bool(np.isfinite(r["obs"]).all() and np.isfinite(r["reward"]).all())
    finite = finite and bool(np.isfinite(est_all).all() and np.isfinite(true_all).all())
    w = int(round(window_seconds * 10))
    windows = [slice(i, min(i + w, n)) for i in range(0, n, w)]
    fresh = _fresh_check(estimator, r, watch.mu, fresh_steps, fresh_warmup)
    rss_win, rss_peak_after = watch.rss_windows(windows)
    return SoakResult(
        steps=n,
        window_steps=w,
        finite=finite,
        estimate_rmse_deg=np.array([_rmse(est_all[sl], true_all[sl]) for sl in windows]),
        tracking_rmse_deg=np.array([_rmse(true_all[sl], r.target[sl]) for sl in windows]),
        zeroed_fraction=np.array([float(np.mean(r["zeroed_fraction"][sl])) for sl in windows]),
        lstm_h_max=np.array([float(np.max(watch.h[sl])) for sl in windows]),
        lstm_c_max=np.array([float(np.max(watch.c[sl])) for sl in windows]),
        rss_mb=np.array(rss_win),
        rss_after_warmup_mb=float(watch.rss_warm),
        rss_peak_after_warmup_mb=rss_peak_after,
        per_fault_estimate_rmse_deg=_per_fault(schedule, period, est_all, true_all),
        seconds=wall,
        **fresh,
    )


_FIELDS = ("target", "true_angles", "estimated_angles", "readings", "zeroed_fraction")


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.nanmean((a - b) ** 2))))


def _fresh_check(estimator: Any, r: Any, mu: np.ndarray, fresh_steps: int, fresh_warmup: int) -> dict[str, Any]:
    """The last stretch again, step by step, from a fresh state of the same networks (the drift check)."""
    n = len(r)
    fresh_steps = min(fresh_steps, n // 2)
    fresh_warmup = min(fresh_warmup, fresh_steps // 2)
    lo = n - fresh_steps
    fresh_est = estimator.with_options()
    fresh_est.reset()
    fresh_angles, fresh_mu = np.empty((fresh_steps, r.true.shape[1])), np.empty((fresh_steps, mu.shape[1]))
    for i in range(fresh_steps):
        out = fresh_est.step(r.action[lo + i], r["readings"][lo + i])
        fresh_angles[i], fresh_mu[i] = out.angles, out.mu
    cmp = slice(fresh_warmup, None)
    long_angles, long_mu = r.estimate[lo:][cmp], mu[lo:][cmp]
    truth = r.true[lo:][cmp]
    return {
        "fresh_max_diff_deg": float(np.degrees(np.max(np.abs(long_angles - fresh_angles[cmp])))),
        "fresh_mu_max_diff": float(np.max(np.abs(long_mu - fresh_mu[cmp]))),
        "fresh_rmse_deg": (_rmse(long_angles, truth), _rmse(fresh_angles[cmp], truth)),
    }


def _per_fault(schedule: FaultSchedule, period: float, est: np.ndarray, true: np.ndarray) -> dict[str, float]:
    per_fault: dict[str, list[np.ndarray]] = {}
    step_time = (np.arange(len(est)) + 1) / 10.0
    for event in schedule.events:
        name = "none" if event.fault is None else event.fault.name
        sel = (step_time > event.start) & (step_time <= event.start + period)
        per_fault.setdefault(name, []).append(est[sel] - true[sel])
    return {k: float(np.degrees(np.sqrt(np.mean(np.concatenate(v) ** 2)))) for k, v in per_fault.items()}


class _Watch:
    """Per step of the rollout: the in-loop estimator's LSTM state and predicted readings, and memory.

    Its arrays are filled (not just allocated) before the warm-up ends, so their pages do not count as growth.
    """

    def __init__(self, env: Any, n: int, rss_every: int, warm_step: int) -> None:
        self.env, self.rss_every, self.warm_step = env, rss_every, warm_step
        est = env.estimator  # the env's own copy: the one in the loop
        self.h, self.c = np.full(n, np.nan), np.full(n, np.nan)
        self.mu = np.full((n, est.layout.n_sensors), np.nan)
        self.rss = np.full(n // rss_every + 1, np.nan)
        self.rss_warm = float("nan")

    def __call__(self, k: int, obs: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        est = self.env.estimator
        self.mu[k] = self.env.last_estimate.mu
        state = est.lstm_state
        self.h[k] = max(float(np.abs(h).max()) for h, _ in state)
        self.c[k] = max(float(np.abs(c).max()) for _, c in state)
        if k % self.rss_every == 0:
            self.rss[k // self.rss_every] = rss_mb()
        if k + 1 == self.warm_step:
            self.rss_warm = rss_mb()

    def rss_windows(self, windows: list[slice]) -> tuple[list[float], float]:
        """The largest sampled memory per window, and after the warm-up."""
        steps = np.arange(len(self.rss)) * self.rss_every
        out = []
        for sl in windows:
            inside = (steps >= sl.start) & (steps < sl.stop)
            out.append(float(np.nanmax(self.rss[inside])) if inside.any() else float("nan"))
        after = (steps >= self.warm_step) & np.isfinite(self.rss)
        return out, float(np.max(self.rss[after])) if after.any() else self.rss_warm
