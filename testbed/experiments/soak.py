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
        estimator: A ``GracefulDegradationEstimator`` (its streaming state is used and never reset
            after the episode starts).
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

    from tqdm.auto import tqdm

    from policies.pid import PIDController
    from testbed.envs import KneeTrackingEnv

    schedule = soak_schedule(seconds, period, seed)
    env = KneeTrackingEnv(model, estimator, target="waypoints", faults=schedule, episode_seconds=seconds)
    # The env runs its own copy of the estimator; watch that one.
    env.loop.estimator = watch = _Watch(env.estimator, int(round(seconds * 10)) + 1000)
    estimator = env.estimator
    pid = PIDController(model)
    n = env.episode_steps
    J = env.leg.n_joints
    # Filled (not just allocated) before the warm-up ends, so their pages do not count as growth.
    true_all, est_all, target_all = np.full((n, J), np.nan), np.full((n, J), np.nan), np.full((n, J), np.nan)
    zeroed_all, h_all, c_all = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    rss_samples = np.full(n // rss_every + 1, np.nan)
    warm_step = min(n, max(1, int(round(warmup_seconds * 10))))
    finite, rss_warm = True, float("nan")
    start = time.perf_counter()
    try:
        obs, _ = env.reset(seed=seed)
        pid.reset()
        first = watch.calls  # the env's own warm-up steps came before the episode
        for k in tqdm(range(n), desc="soak", unit="step", disable=not progress, mininterval=5.0):
            action, _ = pid.predict(obs)
            obs, reward, _, _, info = env.step(action)
            true_all[k], est_all[k], target_all[k] = info["true_angles"], info["estimated_angles"], info["target"]
            zeroed_all[k] = info["zeroed_fraction"]
            state = estimator.lstm_state
            h_all[k] = max(float(np.abs(h).max()) for h, _ in state)
            c_all[k] = max(float(np.abs(c).max()) for _, c in state)
            finite = finite and bool(np.isfinite(obs).all() and np.isfinite(reward))
            if k % rss_every == 0:
                rss_samples[k // rss_every] = rss_mb()
            if k + 1 == warm_step:
                rss_warm = rss_mb()
    finally:
        env.close()
    wall = time.perf_counter() - start
    finite = finite and bool(np.isfinite(est_all).all() and np.isfinite(true_all).all())

    w = int(round(window_seconds * 10))
    windows = [slice(i, min(i + w, n)) for i in range(0, n, w)]

    def rmse(a, b):
        return float(np.degrees(np.sqrt(np.nanmean((a - b) ** 2))))

    rss_steps = np.arange(len(rss_samples)) * rss_every
    rss_win = []
    for sl in windows:
        inside = (rss_steps >= sl.start) & (rss_steps < sl.stop)
        rss_win.append(float(np.nanmax(rss_samples[inside])) if inside.any() else float("nan"))
    after = (rss_steps >= warm_step) & np.isfinite(rss_samples)
    rss_peak_after = float(np.max(rss_samples[after])) if after.any() else rss_warm

    # Drift check: the last stretch again, step by step, from a fresh state of the same networks.
    fresh_steps = min(fresh_steps, n // 2)
    fresh_warmup = min(fresh_warmup, fresh_steps // 2)
    lo = first + n - fresh_steps
    fresh_est = estimator.with_options()
    fresh_est.reset()
    fresh_angles, fresh_mu = np.empty((fresh_steps, J)), np.empty((fresh_steps, watch.mu.shape[1]))
    for i in range(fresh_steps):
        out = fresh_est.step(watch.u[lo + i], watch.y[lo + i])
        fresh_angles[i], fresh_mu[i] = out.angles, out.mu
    cmp = slice(fresh_warmup, None)
    long_angles, long_mu = watch.angles[lo : lo + fresh_steps][cmp], watch.mu[lo : lo + fresh_steps][cmp]
    fresh_diff = float(np.degrees(np.max(np.abs(long_angles - fresh_angles[cmp]))))
    mu_diff = float(np.max(np.abs(long_mu - fresh_mu[cmp])))
    truth = true_all[n - fresh_steps :][cmp]

    per_fault: dict[str, list[np.ndarray]] = {}
    step_time = (np.arange(n) + 1) / 10.0
    for event in schedule.events:
        name = "none" if event.fault is None else event.fault.name
        sel = (step_time > event.start) & (step_time <= event.start + period)
        per_fault.setdefault(name, []).append(est_all[sel] - true_all[sel])
    return SoakResult(
        steps=n,
        window_steps=w,
        finite=finite,
        estimate_rmse_deg=np.array([rmse(est_all[sl], true_all[sl]) for sl in windows]),
        tracking_rmse_deg=np.array([rmse(true_all[sl], target_all[sl]) for sl in windows]),
        zeroed_fraction=np.array([float(np.mean(zeroed_all[sl])) for sl in windows]),
        lstm_h_max=np.array([float(np.max(h_all[sl])) for sl in windows]),
        lstm_c_max=np.array([float(np.max(c_all[sl])) for sl in windows]),
        rss_mb=np.array(rss_win),
        rss_after_warmup_mb=float(rss_warm),
        rss_peak_after_warmup_mb=rss_peak_after,
        fresh_max_diff_deg=fresh_diff,
        fresh_mu_max_diff=mu_diff,
        fresh_rmse_deg=(rmse(long_angles, truth), rmse(fresh_angles[cmp], truth)),
        per_fault_estimate_rmse_deg={
            k: float(np.degrees(np.sqrt(np.mean(np.concatenate(v) ** 2)))) for k, v in per_fault.items()
        },
        seconds=wall,
    )


class _Watch:
    """Passes the env's estimator calls through and keeps what the estimator saw and said."""

    def __init__(self, estimator: Any, capacity: int) -> None:
        self.estimator = estimator
        self.layout = estimator.layout
        m, s, j = estimator.n_inputs, estimator.layout.n_sensors, len(estimator.joint_names)
        self.u, self.y = np.full((capacity, m), np.nan), np.full((capacity, s), np.nan)
        self.mu, self.angles = np.full((capacity, s), np.nan), np.full((capacity, j), np.nan)
        self.calls = 0

    def reset(self) -> None:
        self.estimator.reset()

    def step(self, u_t: np.ndarray, y_t: np.ndarray) -> Any:
        out = self.estimator.step(u_t, y_t)
        k = self.calls
        if k < len(self.u):
            self.u[k], self.y[k], self.mu[k], self.angles[k] = u_t, y_t, out.mu, out.angles
        self.calls += 1
        return out
