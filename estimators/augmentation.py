"""Sensor-mask augmentation for the proprioception net (paper §2.3).

The paper trains the TDFNN on 150 copies of its data with different sensors zeroed. Here the caller
hands the trainer a bank of boolean masks (n_masks, S), True = zeroed, and every training window gets
one at random, applied on the fly: the same augmentation without 150 copies of the data in memory.
:func:`paper_mask_bank` builds the paper's bank for any layout (the simulator may build its own).
"""

from __future__ import annotations

import numpy as np

from estimators.layout import SensorLayout


def mask_bank_size(n_muscles: int, sets: int = 1, levels: int = 10) -> int:
    """Masks in the paper's bank: ``sets * levels * (2^M - 1)`` (150 for 4 muscles, 630 for 6, 120 for RFLB)."""
    if n_muscles < 1 or sets < 1 or levels < 1:
        raise ValueError(f"need n_muscles, sets and levels >= 1, got {n_muscles}, {sets}, {levels}")
    return sets * levels * (2**n_muscles - 1)


def paper_mask_bank(layout: object, rng: np.random.Generator | int, sets: int = 1, levels: int = 10) -> np.ndarray:
    """Boolean "zeroed" masks for the proprioception net's training copies (paper 2.3, 3.3).

    The reading of the paper's rule used here: for each muscle, ``levels`` masked copies are drawn once,
    copy ``i`` zeroing ``round(i/levels * n_j)`` of that muscle's sensors chosen at random (0 %, 10 %, ...,
    90 %). For each non-empty pattern of masked muscles (``2^M - 1``, bit ``j`` = muscle ``j``) and each
    level ``i``, the combined copy uses copy ``i`` of every masked muscle and the unprocessed sensors of
    the others. So the level is shared by the masked muscles of one copy (giving ``10 * (2^M - 1)``, not
    ``10^|pattern|``), and level-0 copies are unmasked, as in the paper. ``sets`` repeats the whole
    procedure with new random draws (the paper's RFLB model: 4 sets, 120 copies).

    Only the (n_masks, S) mask is built: the trainer applies a random row to each training window.

    Args:
        layout: Sensor layout (anything :meth:`SensorLayout.coerce` accepts).
        rng: A Generator, or a non-negative int seed.
        sets: Independent repetitions.
        levels: Masking levels per muscle (10: 0 %, 10 %, ..., 90 %).

    Returns:
        (sets * levels * (2^M - 1), S) bool, True = zeroed; ordered by set, then pattern, then level.
    """
    layout = SensorLayout.coerce(layout)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    m, s = layout.n_muscles, layout.n_sensors
    out = np.zeros((mask_bank_size(m, sets, levels), s), dtype=bool)
    slices = layout.slices()
    row = 0
    for _ in range(sets):
        per_muscle = np.zeros((m, levels, s), dtype=bool)
        for j, sl in enumerate(slices):
            n_j = sl.stop - sl.start
            for i in range(levels):
                chosen = rng.permutation(n_j)[: int(np.floor(i / levels * n_j + 0.5))]
                per_muscle[j, i, sl.start + chosen] = True
        for pattern in range(1, 2**m):
            masked = [j for j in range(m) if pattern >> j & 1]
            out[row : row + levels] = per_muscle[masked].any(axis=0)
            row += levels
    return out


def check_mask_bank(masks: object, n_sensors: int) -> np.ndarray:
    """Validate a mask bank: (n_masks, S) booleans; returns it as a bool array."""
    arr = np.asarray(masks)
    if arr.ndim != 2 or arr.shape[1] != n_sensors or arr.shape[0] < 1:
        raise ValueError(f"mask bank must have shape (n_masks, {n_sensors}) with n_masks >= 1, got {arr.shape}")
    if arr.dtype != bool:
        if not np.isin(arr, (0, 1)).all():
            raise ValueError("mask bank must hold booleans (True = zeroed)")
        arr = arr.astype(bool)
    return arr
