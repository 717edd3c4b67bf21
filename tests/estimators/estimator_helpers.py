"""Helpers for the estimator tests: a synthetic leg and an estimator with a known LSTM output.

The synthetic plant stands in for the simulator (the estimators package must not import it): four
muscles x ten sensors; the knee angle follows a lagged mix of the agonist-antagonist input differences,
each muscle's length is linear in the angle, and each sensor reads a baseline plus a quadratic of its
(lagged) strain plus 0.4 % noise, with per-sensor parameters spread +-20 % like the real ones. The
quadratic gain is three times the real one, so the strain term spans tens of kOhm and a +50 % baseline
Offset (+15 kOhm) hides inside a sensor's normal range: only a model of the dynamics can see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from estimators import GracefulDegradationEstimator, SensorLayout, get_config

LAYOUT = SensorLayout(("RF", "LB", "VI", "SB"), (10, 10, 10, 10))
MOMENT = np.array([0.04, -0.04, 0.03, -0.03])  # length change per radian of knee angle [m]


@dataclass(frozen=True)
class Synthetic:
    u: np.ndarray  # (T, 4)
    y: np.ndarray  # (T, 40) kOhm
    angles: np.ndarray  # (T, 1) rad
    baseline: np.ndarray  # (40,) kOhm


def babble(n_steps: int, n_inputs: int, rng: np.random.Generator) -> np.ndarray:
    """Ramps and holds at random levels and durations, per input."""
    u = np.empty((n_steps, n_inputs))
    for m in range(n_inputs):
        t, level = 0, rng.uniform()
        while t < n_steps:
            dur = int(rng.integers(5, 30))
            target = rng.uniform()
            seg = np.linspace(level, target, dur) if rng.uniform() < 0.6 else np.full(dur, level)
            u[t : t + dur, m] = seg[: n_steps - t]
            level = seg[-1]
            t += dur
    return u


def synthetic_leg(n_steps: int, seed: int, leg_seed: int = 7) -> Synthetic:
    """A recording of the synthetic leg; ``leg_seed`` fixes the sensors, ``seed`` the babbling and noise."""
    leg = np.random.default_rng(leg_seed)
    s = LAYOUT.n_sensors
    baseline = 30.0 * leg.uniform(0.8, 1.2, s)
    b_quad = 3.0 * 1.189e-2 * leg.uniform(0.8, 1.2, s)  # 3x the real gain: a wide normal range
    lag = 0.35 * leg.uniform(0.8, 1.2, s)
    rng = np.random.default_rng(seed)
    u = babble(n_steps, 4, rng)
    drive = (u[:, 0] - u[:, 1]) + 0.6 * (u[:, 2] - u[:, 3])
    target = np.clip(1.2 + 0.8 * drive, 0.0, 2.44)
    theta = np.empty(n_steps)
    strain_d = np.zeros(s)
    y = np.empty((n_steps, s))
    muscle = np.array(LAYOUT.sensor_muscle())
    prev = target[0]
    for t in range(n_steps):
        prev = prev + 0.25 * (target[t] - prev)
        theta[t] = prev
        lengths = MOMENT * theta[t]
        strain = 100.0 * (lengths - np.minimum(0.0, MOMENT * 2.44)) / 0.2  # percent, >= 0
        strain_d = strain_d + lag * (strain[muscle] - strain_d)
        r = baseline + b_quad * strain_d**2
        y[t] = r * (1.0 + 0.004 * rng.standard_normal(s))
    return Synthetic(u=u, y=y, angles=theta[:, None], baseline=baseline)


def offset_fault(data: Synthetic, sensors: np.ndarray) -> np.ndarray:
    """The readings with a +50 % baseline Offset on ``sensors``."""
    y = data.y.copy()
    y[:, sensors] += 0.5 * data.baseline[sensors]
    return y


def constant_estimator(mu: np.ndarray, sigma: np.ndarray, **options) -> GracefulDegradationEstimator:
    """An estimator whose LSTM predicts exactly ``mu`` and ``sigma`` (kOhm) for every sensor at every step.

    All LSTM weights are zero, so its output is the head bias (0) mapped through the output
    standardisation, which is set to (mu, sigma); the reading scale is 1 kOhm, so normalised units are
    kOhm. The TDFNN is an untrained ``tiny`` one.
    """
    from estimators import TDFNN, Normalizer, StochasticLSTM

    s = LAYOUT.n_sensors
    lstm = StochasticLSTM(4, s, hidden_size=8)
    with torch.no_grad():
        for p in lstm.parameters():
            p.zero_()
    lstm.set_output_stats(torch.as_tensor(mu, dtype=torch.float32), torch.as_tensor(sigma, dtype=torch.float32))
    cfg = get_config("tiny").replace_fields(**options)
    torch.manual_seed(0)
    tdfnn = TDFNN(LAYOUT, 1, window=cfg.window, hidden=cfg.hidden)
    norm = Normalizer(y_scale=np.ones(s), u_mean=np.zeros(4), u_std=np.ones(4))
    return GracefulDegradationEstimator(lstm, tdfnn, norm, LAYOUT, cfg)
