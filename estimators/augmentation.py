"""Sensor-mask augmentation for the proprioception net (paper §2.3).

The paper trains the TDFNN on 150 copies of its data with different sensors zeroed. Here the caller
hands the trainer a bank of boolean masks (n_masks, S), True = zeroed, and every training window gets
one at random, applied on the fly: the same augmentation without 150 copies of the data in memory.
:func:`paper_mask_bank` builds the paper's bank for any layout (the simulator may build its own).
"""

from __future__ import annotations

import itertools

import numpy as np

from estimators.layout import SensorLayout


def paper_mask_bank(
    layout: object, rng: np.random.Generator, fractions: tuple[float, ...] = tuple(i / 10 for i in range(10))
) -> np.ndarray:
    """The paper's mask bank: per muscle one mask per fraction, combined over muscle subsets.

    For each muscle, copy i zeroes a random ``fractions[i]`` of that muscle's sensors. For each
    non-empty subset of muscles and each copy index i, the subset's muscles take their copy i and the
    other muscles stay unmasked: ``len(fractions) * (2**M - 1)`` masks (150 for 4 muscles).

    Args:
        layout: The sensor layout.
        rng: Source of the random sensor choices.
        fractions: Fractions of a muscle's sensors to zero, one per copy.

    Returns:
        (n_masks, S) bool, True where a sensor is zeroed.
    """
    layout = SensorLayout.coerce(layout)
    slices = layout.slices()
    copies = np.zeros((layout.n_muscles, len(fractions), layout.n_sensors), dtype=bool)
    for m, (sl, count) in enumerate(zip(slices, layout.counts, strict=True)):
        for i, f in enumerate(fractions):
            k = int(round(f * count))
            chosen = rng.choice(count, size=k, replace=False)
            copies[m, i, sl.start + chosen] = True
    masks = []
    for r in range(1, layout.n_muscles + 1):
        for subset in itertools.combinations(range(layout.n_muscles), r):
            for i in range(len(fractions)):
                masks.append(np.any(copies[list(subset), i], axis=0))
    return np.stack(masks)


def check_mask_bank(masks: object, n_sensors: int) -> np.ndarray:
    """Validate a mask bank: (n_masks, S) booleans; returns it as a bool array."""
    arr = np.asarray(masks)
    if arr.ndim != 2 or arr.shape[1] != n_sensors or arr.shape[0] < 1:
        raise ValueError(
            f"mask bank must have shape (n_masks, {n_sensors}) with n_masks >= 1, got {arr.shape}"
        )
    if arr.dtype != bool:
        if not np.isin(arr, (0, 1)).all():
            raise ValueError("mask bank must hold booleans (True = zeroed)")
        arr = arr.astype(bool)
    return arr
