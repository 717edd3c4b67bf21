"""Fault detection: the anomaly test of eq. 1, the zeroing rule and meta-voting (pure numpy functions).

All functions work on arrays of shape (T, S) (or (1, S) for one streaming step) in normalised reading
units; the ratio A does not depend on the units. Axes between the first (time) and the last (sensors)
are independent streams: (1, N, S) is one step of N legs, and the streaming state (the meta-voting
``run``) then has the shape of those axes, (N,). Every per-stream state is carried that way, so a
single leg's step is a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def anomaly_coefficient(y: np.ndarray, mu: np.ndarray, sigma: np.ndarray, n_sigma: float = 3.0) -> np.ndarray:
    """Eq. 1: A = |y - mu| / (n_sigma * sigma); a reading is abnormal when A > 1.

    Non-finite readings get A = +inf (they are always abnormal), so A itself is never NaN.
    """
    y = np.asarray(y, dtype=np.float32)
    finite = np.isfinite(y)
    with np.errstate(invalid="ignore", over="ignore"):
        a = np.abs(np.where(finite, y, 0.0) - mu) / (np.float32(n_sigma) * sigma)
    return np.where(finite, a, np.inf).astype(np.float32, copy=False)


def common_mode(z: np.ndarray, groups: list[slice], gate: float, min_count: int = 3) -> np.ndarray:
    """Each muscle's shared prediction error, to subtract from its sensors' standardized residuals.

    The LSTM predicts every sensor of a muscle from the same inputs, so when it misjudges the motion
    (a joint stop hit a little earlier than predicted, say) all of that muscle's sensors deviate
    together: a model error, not a sensor fault. Faults hit individual sensors. The common mode of a
    muscle is the median of its residuals ``z = (y - mu) / sigma`` over the sensors whose ``|z|`` is
    below ``gate`` (gross outliers such as lost or offset sensors are left out, so up to most of a
    muscle's sensors may fail without dragging it); with fewer than ``min_count`` such sensors it is 0.

    Args:
        z: (T, ..., S) standardized residuals (finite).
        groups: One slice of sensor indices per muscle.
        gate: Residuals at or above this size take no part in the median.
        min_count: Fewest plausible sensors for a common mode.

    Returns:
        (T, ..., S) the common mode of each sensor's muscle.
    """
    return _per_muscle(z, groups, lambda block: _gated_median(block, gate, min_count))


def _per_muscle(z: np.ndarray, groups: list[slice], reduce) -> np.ndarray:
    """Apply ``reduce`` ((..., G, n) residuals -> (..., G) values) per muscle and spread each over its sensors.

    Equal, contiguous groups (the usual layout) go through one vectorized pass over all muscles; any
    other layout one muscle at a time.
    """
    sizes = {sl.stop - sl.start for sl in groups}
    contiguous = all(a.stop == b.start for a, b in zip(groups, groups[1:], strict=False))
    if len(sizes) == 1 and contiguous and groups[0].start == 0 and groups[-1].stop == z.shape[-1]:
        n = sizes.pop()
        return np.repeat(reduce(z.reshape(*z.shape[:-1], len(groups), n)), n, axis=-1)
    out = np.zeros_like(z)
    for sl in groups:
        out[..., sl] = reduce(z[..., None, sl])
    return out


def _gated_median(block: np.ndarray, gate: float, min_count: int) -> np.ndarray:
    """Median over the last axis of the entries below ``gate`` in size (0 where fewer than ``min_count``).

    Args:
        block: (T, G, n) residuals of G groups of n sensors.

    Returns:
        (T, G) medians.
    """
    return _masked_median(block, np.abs(block) < gate, min_count)


def _masked_median(block: np.ndarray, mask: np.ndarray, min_count: int) -> np.ndarray:
    """Median over the last axis of the entries where ``mask`` holds (0 where fewer than ``min_count``).

    Sorting with the excluded entries pushed to the end and indexing the middle is an order of
    magnitude faster than ``np.nanmedian`` on the small arrays of streaming.
    """
    k = mask.sum(axis=-1)
    ordered = np.sort(np.where(mask, block, np.inf), axis=-1)
    lo = np.take_along_axis(ordered, np.maximum(k - 1, 0)[..., None] // 2, axis=-1)[..., 0]
    hi = np.take_along_axis(ordered, np.minimum(k // 2, block.shape[-1] - 1)[..., None], axis=-1)[..., 0]
    with np.errstate(invalid="ignore"):
        med = (lo + hi) / 2
    return np.where(k >= min_count, med, 0.0).astype(block.dtype)


def consensus_mode(
    z: np.ndarray, groups: list[slice], width: float, prior: float, gate: float = np.inf, min_count: int = 3
) -> np.ndarray:
    """Each muscle's shared prediction error, found as the largest group of sensors that agree.

    Where :func:`common_mode` takes a median (which sensors failing alike drag along: half of a
    muscle's sensors lost or offset by less than the gate pull it halfway to them), this takes a vote:
    every sensor's residual is a candidate common mode, scored by how many of the muscle's residuals lie
    within ``width`` of it, minus ``|candidate| / prior`` (the LSTM is usually nearly right, so a common
    mode of ``prior`` sigmas costs one sensor's vote). The common mode is the median of the winning
    candidate's supporters. Ties go to the candidate nearest the LSTM's prediction, so five healthy
    sensors beat five lost ones; a clear majority of sensors failing alike still wins (no test that sees
    only one muscle's readings can tell that case from a model error).

    Args:
        z: (T, ..., S) standardized residuals (non-finite entries never vote).
        groups: One slice of sensor indices per muscle.
        width: Residuals within this distance of a candidate support it (the test's ``n_sigma``).
        prior: Sigmas of common mode that cost one vote (> 0; ``inf`` only breaks ties).
        gate: Residuals at or above this size neither vote nor are candidates.
        min_count: Fewest supporters for a common mode; with fewer it is 0.

    Returns:
        (T, ..., S) the common mode of each sensor's muscle.
    """
    return _per_muscle(z, groups, lambda block: _consensus_block(block, width, prior, gate, min_count))


def _consensus_block(block: np.ndarray, width: float, prior: float, gate: float, min_count: int) -> np.ndarray:
    """:func:`consensus_mode` of (..., G, n) residuals -> (..., G)."""
    with np.errstate(invalid="ignore"):
        ok = np.abs(block) < gate  # False for NaN
        support = (np.abs(block[..., :, None] - block[..., None, :]) <= width) & ok[..., None, :] & ok[..., :, None]
    # Ties in the count go to the smallest |candidate| even with an infinite prior.
    penalty = np.abs(block) / prior if np.isfinite(prior) else np.abs(block) * 1e-9
    score = np.where(ok, support.sum(axis=-1) - penalty, -np.inf)
    best = np.argmax(score, axis=-1)
    inliers = np.take_along_axis(support, best[..., None, None], axis=-2)[..., 0, :]
    return _masked_median(block, inliers, min_count)


def invalid_readings(y: np.ndarray) -> np.ndarray:
    """Readings no healthy resistive sensor can produce: NaN, +-inf, or negative."""
    y = np.asarray(y)
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(y) | (y < 0)


def meta_vote(
    flagged_fraction: np.ndarray, vote_fraction: float, vote_window: int, run: int | np.ndarray = 0
) -> tuple[np.ndarray, int | np.ndarray]:
    """Meta-voting (paper §4.2): cancel the zeroing once many sensors have been flagged for a while.

    At step t the zeroing is cancelled if more than ``vote_fraction`` of the sensors were flagged at
    each of the ``vote_window`` steps up to and including t (a disturbance of the leg itself, not of
    the sensors, makes every reading deviate together). The steps before the window fills keep their
    zeroing: an online estimator cannot undo the past.

    Args:
        flagged_fraction: (T,) fraction of sensors flagged at each step, or (T, ...) for independent
            streams (time first).
        vote_fraction: Threshold fraction (strictly exceeded).
        vote_window: Consecutive steps needed.
        run: Consecutive over-threshold steps before the first one (streaming state): an int, or an
            int array of the stream axes' shape.

    Returns:
        (T, ...) bool, True where the zeroing is cancelled, and the run length after the last step
        (an int for an int ``run`` and one stream, else an array of the stream axes' shape).
    """
    over = np.asarray(flagged_fraction) > vote_fraction
    cancel = np.zeros(over.shape, dtype=bool)
    if over.ndim == 1 and np.ndim(run) == 0:  # one stream: plain ints (long recordings loop fast)
        run = int(run)
        for t, o in enumerate(over):
            run = run + 1 if o else 0
            cancel[t] = run >= vote_window
        return cancel, run
    runs = np.broadcast_to(np.asarray(run, dtype=np.int64), over.shape[1:]).copy()
    for t, o in enumerate(over):
        runs = np.where(o, runs + 1, 0)
        cancel[t] = runs >= vote_window
    return cancel, runs


@dataclass(frozen=True)
class Processed:
    """The outcome of fault processing for a block of steps (arrays (T, ..., S) unless noted).

    Attributes:
        rows: Readings for the proprioception net, normalised, with removed readings zeroed (or
            replaced by mu); always finite.
        zeroed: True where a reading was removed (zeroed, or replaced by mu).
        anomaly: The anomaly coefficient A (inf for non-finite readings).
        flagged: The detector's verdict, A > 1 or an invalid reading, whatever was done with it.
        cancelled: (T, ...) True where meta-voting cancelled the zeroing.
        run: Meta-voting run length after the last step (streaming state; per stream, see the module
            docstring).
    """

    rows: np.ndarray
    zeroed: np.ndarray
    anomaly: np.ndarray
    flagged: np.ndarray
    cancelled: np.ndarray
    run: int | np.ndarray


def process_readings(
    y: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    *,
    n_sigma: float = 3.0,
    fault_detection: bool = True,
    meta_voting: bool = False,
    vote_fraction: float = 0.5,
    vote_window: int = 5,
    replace: str = "zero",
    run: int | np.ndarray = 0,
    groups: list[slice] | None = None,
    consensus_gate: float = 0.0,
    common_mode_method: str = "median",
    consensus_prior: float = 4.0,
) -> Processed:
    """Apply the anomaly test and the zeroing rule to normalised readings.

    Args:
        y: (T, S) normalised readings (may hold NaN, inf or negative values), or (T, ..., S) for
            independent streams (time first; see the module docstring).
        mu: Predicted healthy means (normalised), shaped like ``y``.
        sigma: Predicted healthy standard deviations (normalised), shaped like ``y``.
        n_sigma: Width of the acceptance band in sigmas (paper: 3).
        fault_detection: False removes only invalid readings (non-finite or negative).
        meta_voting: Cancel the anomaly-test zeroing by meta-voting; invalid readings stay removed.
        vote_fraction: Meta-voting threshold (fraction of all sensors).
        vote_window: Meta-voting consecutive steps.
        replace: ``zero`` sets removed readings to 0; ``mu`` replaces them with ``mu``.
        run: Meta-voting state carried over from the previous step (per stream: an int array of the
            stream axes' shape).
        groups: Sensor slices per muscle, for ``consensus_gate``.
        consensus_gate: If > 0, subtract each muscle's common-mode residual before the n-sigma test;
            residuals at or above this size take no part in it (may be ``inf``). 0 is the paper's test of
            each sensor alone.
        common_mode_method: ``median`` (:func:`common_mode`) or ``consensus`` (:func:`consensus_mode`).
        consensus_prior: The ``prior`` of :func:`consensus_mode`.

    Returns:
        The processed rows and masks.
    """
    y = np.asarray(y, dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):  # a reading near float32's limit is flagged, not warned
        if consensus_gate > 0 and groups:
            finite = np.isfinite(y)
            z = (np.where(finite, y, mu) - mu) / sigma
            if common_mode_method == "consensus":
                cm = consensus_mode(z, groups, n_sigma, consensus_prior, consensus_gate)
            else:
                cm = common_mode(z, groups, consensus_gate)
            anomaly = anomaly_coefficient(y, mu + cm * sigma, sigma, n_sigma)
        else:
            anomaly = anomaly_coefficient(y, mu, sigma, n_sigma)
    invalid = invalid_readings(y)
    flagged = (anomaly > 1.0) | invalid
    cancelled = np.zeros(y.shape[:-1], dtype=bool)
    if fault_detection:
        zeroed = flagged
        if meta_voting:
            cancelled, run = meta_vote(flagged.mean(axis=-1), vote_fraction, vote_window, run)
            zeroed = np.where(cancelled[..., None], invalid, flagged)
    else:
        zeroed = invalid
    fill = np.float32(0.0) if replace == "zero" else mu
    rows = np.where(zeroed, fill, y).astype(np.float32, copy=False)
    return Processed(rows=rows, zeroed=zeroed, anomaly=anomaly, flagged=flagged, cancelled=cancelled, run=run)
