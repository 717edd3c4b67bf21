"""Motor babbling: each muscle's excitation ramps up or down to a random level and holds it.

The paper (2.3, after Almanzor et al. 2024) drives the leg by iterating "ramping up/down and holding of
input" so that it explores its whole range of motion. Each muscle runs its own independent sequence
of (ramp, hold) segments with random target levels and random durations, all drawn from one
``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BabblingParams:
    """Ranges of the random babbling segments.

    Attributes:
        level: (low, high) range of the excitation levels.
        ramp: (min, max) ramp duration [s].
        hold: (min, max) hold duration [s].
    """

    level: tuple[float, float] = (0.0, 1.0)
    ramp: tuple[float, float] = (0.5, 3.0)
    hold: tuple[float, float] = (0.5, 3.0)

    def __post_init__(self) -> None:
        lo, hi = self.level
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"babbling level range must satisfy 0 <= low <= high <= 1, got {self.level}")
        for name in ("ramp", "hold"):
            a, b = getattr(self, name)
            if not 0.0 < a <= b:
                raise ValueError(f"babbling {name} durations must satisfy 0 < min <= max, got {(a, b)}")


def babble(
    n_muscles: int,
    n_steps: int,
    rng: np.random.Generator,
    params: BabblingParams | None = None,
    dt: float = 0.1,
) -> np.ndarray:
    """Excitations (n_steps, n_muscles) for a babbling run sampled every ``dt`` seconds.

    Each muscle starts at a random level and alternates a linear ramp to a new random level with a
    hold at that level; the value of sample k is the excitation at time ``(k + 1) * dt`` (the end of
    the interval it is held over, matching :class:`testbed.recording.Recording`).
    """
    if n_muscles < 1 or n_steps < 0:
        raise ValueError(f"need n_muscles >= 1 and n_steps >= 0, got {n_muscles}, {n_steps}")
    params = params or BabblingParams()
    lo, hi = params.level
    t = (np.arange(n_steps) + 1) * dt
    horizon = n_steps * dt + dt
    out = np.empty((n_steps, n_muscles))
    for m in range(n_muscles):
        knots_t, knots_v = [0.0], [rng.uniform(lo, hi)]
        while knots_t[-1] < horizon:
            ramp = rng.uniform(*params.ramp)
            hold = rng.uniform(*params.hold)
            level = rng.uniform(lo, hi)
            knots_t += [knots_t[-1] + ramp, knots_t[-1] + ramp + hold]
            knots_v += [level, level]
        out[:, m] = np.interp(t, knots_t, knots_v)
    return out
