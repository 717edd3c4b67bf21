"""Fault detection: the anomaly test of eq. 1, the peer test, the zeroing rule and meta-voting.

All functions work on arrays of shape (T, S) (or (1, S) for one streaming step) in normalised reading
units; the ratio A does not depend on the units. Axes between the first (time) and the last (sensors)
are independent streams: (1, N, S) is one step of N legs, and the streaming state (the meta-voting
``run``, the CUSUM, the last flags and readings: :class:`DetectorState`) then has the shape of those
axes ((N,) or (N, S)). Every per-stream state is carried that way, so a single leg's step is a batch
of one.

Two tests judge a reading. The paper's (eq. 1) compares it with the stochastic LSTM's prediction from
the control inputs alone: a model of the *free* leg, so a held foot or a load looks like a fault of
every sensor. The peer test (:func:`peer_test`, issue 13) compares it with the other sensors of its
muscle, which measure the same length: standardised by their healthy training statistics
(:class:`estimators.calibration.PeerCalibration`) they agree whatever the world does to the leg, and a
fault makes a sensor disagree. The LSTM then only breaks ties between groups of agreeing sensors and
judges the muscles whose sensors no longer form a group. A CUSUM with hysteresis (:func:`integrate`)
turns the per-step verdicts into flags, as PX4's and ArduPilot's estimators gate innovations,
integrate the excess and switch with hysteresis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.calibration import PeerCalibration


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
    if _is_uniform(groups, z.shape[-1]):
        n = groups[0].stop - groups[0].start
        return reduce(z.reshape(*z.shape[:-1], len(groups), n)).repeat(n, axis=-1)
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
    n = block.shape[-1]
    k = mask.sum(axis=-1)
    # Rows of the sorted entries, indexed directly (``take_along_axis`` builds index grids per call).
    ordered = np.where(mask, block, np.inf)
    ordered.sort(axis=-1)  # in place: np.sort's copy and wrapper cost more than the sort on small arrays
    ordered = ordered.reshape(-1, n)
    rows, counts = np.arange(len(ordered)), k.reshape(-1)
    lo = ordered[rows, np.maximum(counts - 1, 0) // 2].reshape(k.shape)
    hi = ordered[rows, np.minimum(counts // 2, n - 1)].reshape(k.shape)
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


# -------------------------------------------------------------------------------------- peer test
@dataclass(frozen=True)
class PeerResult:
    """What :func:`peer_test` made of a block of steps (arrays (T, ..., S) unless noted).

    Attributes:
        ratio: Each reading's distance from its muscle's consensus in units of the gate (> 1: outside
            it); inf for implausible readings; NaN where the muscle has no trusted consensus.
        trusted: True where the sensor's muscle has a trusted consensus.
        imputed: The reading its muscle's consensus implies (normalised units), NaN where untrusted.
        backoff: (T, ...) True where the muscles' consensus is no posture of the healthy leg: the test
            cannot tell good readings from bad ones there.
        roughness: How far each reading's change since the step before departs from its muscle's
            median change, in units of the gate (the sensors of a muscle move together; a noisy sensor
            jumps about on its own); NaN where either reading is implausible or unknown.
        last_z: (..., S) standardised readings of the last step (NaN where implausible): the next call's
            ``prev_z``.
        scale: Each reading's gate half-width around its muscle's consensus in standardised units (a
            reading ``ratio * scale * std`` from ``imputed`` in normalised units).
        members: (..., S) the sensors of each muscle's winning group at the last step: the next call's
            ``prev_members`` (``hysteresis``).
    """

    ratio: np.ndarray
    trusted: np.ndarray
    imputed: np.ndarray
    backoff: np.ndarray
    roughness: np.ndarray
    last_z: np.ndarray
    scale: np.ndarray
    members: np.ndarray | None = None


def peer_test(
    y: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    calibration: PeerCalibration,
    groups: list[slice],
    *,
    width: float,
    prior: float,
    cap: float,
    min_count: int,
    n_sigma: float,
    range_margin: float = np.inf,
    posture_prior: float = 0.0,
    backoff_gate: float = np.inf,
    prev_z: np.ndarray | None = None,
    hysteresis: float = 0.0,
    prev_members: np.ndarray | None = None,
) -> PeerResult:
    """Judge each reading by the other sensors of its muscle, and each muscle by the others (issue 13).

    Readings are standardised (``z = (y - mean) / std``: :class:`PeerCalibration`). A reading outside
    its sensor's healthy training range widened by ``range_margin`` spans on each side is implausible.
    Among a muscle's plausible readings every reading is a candidate consensus, supported by the
    readings within ``width`` peer scales of it (:meth:`PeerCalibration.peer_sigma`, both sensors');
    its score is the support minus ``d / prior``, ``d`` being the candidate's own LSTM residual in LSTM
    sigmas, so the LSTM breaks ties and outvotes a group of sensors failing alike. When most muscles'
    sensors agree among themselves but not with the LSTM (and no sensor of theirs agrees with it), the
    world is moving the leg, not the sensors failing: the LSTM, a model of the free leg, then takes at
    most ``cap`` votes. With ``posture_prior`` > 0 the vote is held again with each candidate also
    charged one vote per ``posture_prior`` of distance from the posture the other muscles' consensus
    implies (:meth:`PeerCalibration.posture_predictions`): the analytic redundancy across muscles, which
    the world acting on the leg does not break. The consensus is the median of the winner's supporters;
    it is trusted with ``min_count`` supporters, or fewer whose median LSTM residual is within
    ``n_sigma``. Where the trusted consensus of all muscles lies farther than ``backoff_gate`` from
    every training posture, the result says ``backoff``.

    Args:
        y: (T, S) normalised readings (NaN where invalid), or (T, ..., S) for independent streams.
        mu: The LSTM's healthy means (normalised), shaped like ``y``.
        sigma: Its standard deviations (normalised), shaped like ``y``.
        calibration: The sensors' healthy statistics.
        groups: Sensor slices per muscle.
        width: Gate half-width in peer scales.
        prior: LSTM sigmas of a candidate's residual that cost one vote.
        cap: Most votes the LSTM can take from a candidate while the world moves the leg.
        min_count: Supporters that make a consensus trusted without the LSTM's agreement.
        n_sigma: The LSTM's acceptance band.
        range_margin: Plausible range around the healthy one, in spans (``inf``: no range check).
        posture_prior: Standardised units of distance from the posture the other muscles imply that
            cost one vote (0: no second vote).
        backoff_gate: Largest distance of the consensus from a training posture (``inf``: never back off).
        prev_z: (..., S) standardised readings of the step before the first (NaN: unknown).
        hysteresis: Votes a candidate is spared when it was a member of its muscle's winning group at the
            step before, in both votes: the winner is sticky, so a muscle whose sensors split into two
            groups does not switch between them from step to step (0: each step votes afresh).
        prev_members: (..., S) the winning groups' members at the step before the first (none if None).

    Returns:
        The per-reading ratios, trust, imputations, back-off and the state for the next call.
    """
    opts = dict(width=width, prior=prior, cap=cap, min_count=min_count, n_sigma=n_sigma, range_margin=range_margin,
                posture_prior=posture_prior, backoff_gate=backoff_gate)  # fmt: skip
    fast = _compiled_rows(y, mu, sigma, prev_z, groups)
    if fast is not None:
        return _peer_test_compiled(fast, calibration, groups, hysteresis=hysteresis, prev_members=prev_members, **opts)
    if hysteresis > 0 and len(y) > 1:  # each step's vote depends on the last: one step at a time
        steps, z_prev, m_prev = [], prev_z, prev_members
        for t in range(len(y)):
            r = peer_test(y[t : t + 1], mu[t : t + 1], sigma[t : t + 1], calibration, groups, prev_z=z_prev,
                          hysteresis=hysteresis, prev_members=m_prev, **opts)  # fmt: skip
            z_prev, m_prev = r.last_z, r.members
            steps.append(r)
        join = {f: np.concatenate([getattr(r, f) for r in steps]) for f in ("ratio", "trusted", "imputed", "backoff",
                                                                           "roughness", "scale")}  # fmt: skip
        return PeerResult(**join, last_z=z_prev, members=m_prev)
    cal = calibration
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        z = cal.standardize(y)
        plausible = np.isfinite(z)
        if np.isfinite(range_margin):
            span = range_margin * (cal.high - cal.low)
            plausible &= (y >= cal.low - span) & (y <= cal.high + span)
        z = np.where(plausible, z, np.nan).astype(np.float32)
        before = np.full(z.shape[1:], np.nan, np.float32) if prev_z is None else np.asarray(prev_z, np.float32)
        if len(z) == 1 and before.shape == z.shape[1:]:  # one streaming step: no rows to shift in
            dz = z - before
        else:
            dz = z - np.concatenate([np.broadcast_to(before, z.shape[1:])[None], z[:-1]])
        last_z = z[-1].copy()
        # Past the rate every row (a step of a stream) is judged alone: streams join the rows.
        full, s_count = z.shape, z.shape[-1]
        y, mu, sigma, z, dz, plausible = (np.asarray(a).reshape(-1, s_count) for a in (y, mu, sigma, z, dz, plausible))
        step = _per_muscle(dz, groups, lambda b: _masked_median(b, np.isfinite(b), 1))
        rate = np.abs(step)
        peer = cal.peer_sigma(np.where(plausible, y, cal.mean), rate)
        roughness = (np.abs(dz - step) / (width * peer)).astype(np.float32)
        lstm = np.abs(z - cal.standardize(mu)) / (sigma / cal.std)
        dist = np.where(plausible & np.isfinite(lstm), lstm, np.inf).astype(np.float32)
        zc = np.where(plausible, z, 0.0).astype(np.float32)
        blocks, votes, slices, spare = [], np.zeros(len(z)), [], None
        if hysteresis > 0:  # one step here (the loop above): the streams' last winners, each row a stream
            was = np.zeros(full[1:], bool) if prev_members is None else np.broadcast_to(prev_members, full[1:])
            was, spare = was.reshape(-1, s_count), []
        for sl, g, n in _muscle_blocks(groups, z.shape[1]):
            shape = (len(z), g, n)
            zb, db, ok = zc[:, sl].reshape(shape), dist[:, sl].reshape(shape), plausible[:, sl].reshape(shape)
            support, count, world = _peer_support(zb, ok, peer[:, sl].reshape(shape), db, width, n_sigma)
            votes += world.sum(axis=1)
            blocks.append((zb, ok, db, support, count))
            slices.append(sl)
            if spare is not None:
                spare.append(np.where(was[:, sl].reshape(shape), hysteresis, 0.0))
        world_event = votes >= max(1.0, np.ceil(len(groups) / 2))
        choose = dict(prior=prior, cap=np.where(world_event, cap, np.inf)[:, None, None], min_count=min_count)
        center, trusted, split, won = _vote(blocks, None, 1.0, n_sigma, choose, spare)
        rows = np.flatnonzero(split.any(axis=1))
        if posture_prior > 0 and rows.size:  # again where some muscle's sensors are split into groups
            predicted = cal.posture_predictions(center[rows], trusted[rows])
            sub = [tuple(a[rows] for a in block) for block in blocks]
            again = dict(choose, cap=choose["cap"][rows])
            center[rows], trusted[rows], _, won_again = _vote(
                sub, predicted, posture_prior, n_sigma, again, None if spare is None else [b[rows] for b in spare]
            )
            for m, m_again in zip(won, won_again, strict=True):
                m[rows] = m_again
        members = np.zeros((len(z), s_count), bool)
        for sl, m in zip(slices, won, strict=True):
            members[:, sl] = m.reshape(len(z), -1)
        backoff = np.zeros(len(z), bool)
        if np.isfinite(backoff_gate):
            backoff = cal.posture_distance(center, trusted) > backoff_gate
        counts = [sl.stop - sl.start for sl in groups]  # a layout's groups are contiguous, in order
        center_s, trusted_s = center.repeat(counts, axis=1), trusted.repeat(counts, axis=1)
        scale = width * peer
        ratio = np.where(plausible, np.abs(zc - center_s) / scale, np.inf)
        ratio = np.where(trusted_s, ratio, np.nan).astype(np.float32)
        imputed = np.where(trusted_s, cal.mean + cal.std * center_s, np.nan).astype(np.float32)
    return PeerResult(
        ratio=ratio.reshape(full),
        trusted=trusted_s.reshape(full),
        imputed=imputed.reshape(full),
        backoff=backoff.reshape(full[:-1]),
        roughness=roughness.reshape(full),
        last_z=last_z,
        scale=scale.reshape(full),
        members=members.reshape(full)[-1].copy(),
    )


def _compiled_rows(y, mu, sigma, prev_z, groups: list[slice]) -> tuple[np.ndarray, ...] | None:
    """(y, mu, sigma) as (R, S) float32 rows and ``before`` (streams, S) for the compiled path, or None.

    The compiled test (:mod:`estimators.detection_jit`) takes float32 arrays (what the estimator hands
    it); other dtypes or an install without numba run the numpy path.
    """
    if not len(y) or not all(getattr(a, "dtype", None) == np.float32 for a in (y, mu, sigma)):
        return None
    if np.shape(mu) != y.shape or np.shape(sigma) != y.shape:
        return None
    if prev_z is not None and np.shape(prev_z) != y.shape[1:]:
        return None
    if not _covers_in_order(groups, y.shape[-1]):
        return None  # the kernel writes each muscle's sensors: every sensor in one muscle, in order
    from estimators import detection_jit

    if not detection_jit.available():
        return None
    s = y.shape[-1]
    before = np.full(y.shape[1:], np.nan, np.float32) if prev_z is None else np.asarray(prev_z, np.float32)
    rows = [np.ascontiguousarray(a, np.float32).reshape(-1, s) for a in (y, mu, sigma, before)]
    return (*rows, y.shape)  # time-major: row r's step before is row r - len(before)


def _peer_test_compiled(fast, calibration: PeerCalibration, groups: list[slice], **params) -> PeerResult:
    """:func:`peer_test` through the compiled kernel (the same numbers)."""
    from estimators import detection_jit

    y, mu, sigma, before, full = fast
    starts = np.array([sl.start for sl in groups], np.int64)
    stops = np.array([sl.stop for sl in groups], np.int64)
    ratio, trusted, imputed, roughness, last_z, scale, backoff, members = detection_jit.peer_rows(
        y, mu, sigma, before, calibration, starts, stops, **params
    )
    return PeerResult(
        ratio=ratio.reshape(full),
        trusted=trusted.reshape(full),
        imputed=imputed.reshape(full),
        backoff=backoff.reshape(full[:-1]),
        roughness=roughness.reshape(full),
        last_z=last_z.reshape(full)[-1].copy(),
        scale=scale.reshape(full),
        members=members.reshape(full)[-1].copy(),
    )


def _covers_in_order(groups: list[slice], n_sensors: int) -> bool:
    """Whether the groups tile sensors 0..n_sensors-1 in order, each sensor in one group."""
    contiguous = all(a.stop == b.start for a, b in zip(groups, groups[1:], strict=False))
    return contiguous and groups[0].start == 0 and groups[-1].stop == n_sensors


def _is_uniform(groups: list[slice], n_sensors: int) -> bool:
    return len({sl.stop - sl.start for sl in groups}) == 1 and _covers_in_order(groups, n_sensors)


def _muscle_blocks(groups: list[slice], n_sensors: int) -> list[tuple[slice, int, int]]:
    """(columns, muscles, sensors per muscle) blocks: one for equal contiguous groups, else one per muscle."""
    if _is_uniform(groups, n_sensors):
        return [(slice(0, n_sensors), len(groups), groups[0].stop - groups[0].start)]
    return [(sl, 1, sl.stop - sl.start) for sl in groups]


def _members(support: np.ndarray, best: np.ndarray) -> np.ndarray:
    """(T, G, n) the supporters of candidate ``best`` (T, G) of each muscle."""
    pick = np.arange(support.shape[-1]) == best[..., None]
    return (support & pick[..., :, None]).any(axis=-2)


def _peer_support(
    z: np.ndarray, ok: np.ndarray, peer: np.ndarray, dist: np.ndarray, width: float, n_sigma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairwise agreement of (T, G, n) standardised readings, its counts, and each muscle's world vote.

    A muscle votes "the world moves the leg" (T, G) when a strict majority of its sensors agree within
    one gate, most of them not with the LSTM, and none of its sensors agrees with the LSTM: a few
    sensors the LSTM explains beside many that agree on something else is what faults of a majority
    look like.
    """
    gate = width * np.sqrt(peer[..., :, None] ** 2 + peer[..., None, :] ** 2)
    support = (np.abs(z[..., :, None] - z[..., None, :]) <= gate) & ok[..., None, :] & ok[..., :, None]
    count = support.sum(axis=-1)
    largest = _members(support, np.where(ok, count - 1e-6 * np.minimum(dist, 1e5), -np.inf).argmax(axis=-1))
    size = largest.sum(axis=-1)
    majority = 2 * size > z.shape[-1]
    disagree = 2 * (largest & (dist > n_sigma)).sum(axis=-1) > size
    explained = (dist <= n_sigma).any(axis=-1)
    return support, count, majority & disagree & ~explained


def _vote(
    blocks, predicted: np.ndarray | None, posture_prior: float, n_sigma: float, choose: dict,
    spare: list[np.ndarray] | None = None,
):  # fmt: skip
    """Every muscle's consensus, trust and split (T, G), optionally charging distance from ``predicted``
    and sparing each block's ``spare`` (T, g, n) votes; and each block's winners' members (T, g, n)."""
    centers, trusts, splits, members, col = [], [], [], [], 0
    for b, (zb, ok, dist, support, count) in enumerate(blocks):
        g = zb.shape[1]
        extra = None
        if predicted is not None:
            p = predicted[:, col : col + g, None]
            extra = np.where(np.isfinite(p), np.abs(zb - np.where(np.isfinite(p), p, 0.0)) / posture_prior, 0.0)
        kept = None if spare is None else spare[b]
        c, t, sp, m = _peer_choose(zb, ok, dist, support, count, n_sigma=n_sigma, extra=extra, spare=kept, **choose)
        centers.append(c)
        trusts.append(t)
        splits.append(sp)
        members.append(m)
        col += g
    if len(blocks) == 1:  # equal, contiguous groups (the usual layout): nothing to join
        return centers[0], trusts[0], splits[0], members
    return (*(np.concatenate(a, axis=1) for a in (centers, trusts, splits)), members)


def _peer_choose(
    z: np.ndarray,
    ok: np.ndarray,
    dist: np.ndarray,
    support: np.ndarray,
    count: np.ndarray,
    *,
    prior: float,
    cap: np.ndarray,
    min_count: int,
    n_sigma: float,
    extra: np.ndarray | None = None,
    spare: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The winning group of each (T, G) muscle: its median (the consensus), whether it is trusted,
    whether some plausible sensor is left outside it (the muscle's sensors are split), and its members
    (T, G, n).

    ``cap`` (T, 1, 1) is the most votes the LSTM may take from a candidate; ``extra`` (T, G, n) more
    votes charged to each candidate, ``spare`` (T, G, n) votes spared. A group is trusted with
    ``min_count`` members, or fewer of which at least half agree with the LSTM.
    """
    penalty = np.minimum(dist / prior, cap)
    if extra is not None:
        penalty = penalty + extra
    if spare is not None:
        penalty = penalty - spare
    members = _members(support, np.where(ok, count - penalty, -np.inf).argmax(axis=-1))
    size = members.sum(axis=-1)
    # The median: members at the gate's edge (a slowly drifting or gain-lost sensor) do not pull it.
    center = _masked_median(z, members, 1)
    agree = 2 * (members & (dist <= n_sigma)).sum(axis=-1) >= size
    split = (ok & ~members).any(axis=-1)
    return center.astype(np.float32), (size >= min_count) | ((size >= 1) & agree), split, members


# ------------------------------------------------------------------------------- temporal filter
def _state_copy(x, shape: tuple[int, ...], dtype) -> np.ndarray:
    """A writable copy of ``x`` broadcast to ``shape``, as ``dtype``.

    The same as ``np.array(np.broadcast_to(x, shape), dtype)``; a state already of that shape (every
    streaming step) skips ``broadcast_to``, which costs more than the copy on small arrays.
    """
    x = np.asarray(x)
    return x.astype(dtype) if x.shape == shape else np.array(np.broadcast_to(x, shape), dtype)


def integrate(
    ratio: np.ndarray,
    limit: float,
    alarm: float,
    cusum: np.ndarray | None = None,
    flagged: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-step test ratios to flags: integrate the excess over the gate, switch with hysteresis.

    Per sensor, ``c_t = clip(c_{t-1} + ratio_t - 1, 0, limit)`` (a CUSUM of the excess: it rises by how
    far a reading lies beyond its gate, falls by up to 1 per step inside it). A sensor is flagged once
    ``c`` exceeds ``alarm`` and trusted again only when ``c`` has fallen back to 0, so a gross fault is
    flagged at once, a reading just over the gate needs a few steps of evidence, and a sensor that was
    faulty for long must read well for up to ``limit`` steps before it counts again (a noisy or loose
    sensor whose readings are sometimes right stays flagged). ``limit`` 0 is the stateless test
    ``ratio > 1``.

    Args:
        ratio: (T, S) test ratios (> 1: outside the gate; inf: impossible reading; NaN counts as 0), or
            (T, ..., S) for independent streams.
        limit: Cap of the integrated excess, in steps of full excess.
        alarm: Integrated excess that raises a flag.
        cusum: (..., S) integrated excess before the first step (zeros if None).
        flagged: (..., S) flags before the first step (none if None).

    Returns:
        (T, ..., S) flags, and the (..., S) integrated excess and flags after the last step.
    """
    ratio = np.asarray(ratio, dtype=np.float32)
    n = ratio.shape[1:]
    c = np.zeros(n, np.float32) if cusum is None else _state_copy(cusum, n, np.float32)
    f = np.zeros(n, bool) if flagged is None else _state_copy(flagged, n, bool)
    if limit <= 0:
        out = np.nan_to_num(ratio, nan=0.0) > 1.0
        return out, c, out[-1].copy() if len(out) else f
    with np.errstate(invalid="ignore"):
        excess = np.where(ratio >= 0.0, np.minimum(ratio, limit + 2.0), 0.0).astype(np.float32) - np.float32(1.0)
    out = np.empty(ratio.shape, dtype=bool)
    zero, top, on = np.float32(0.0), np.float32(limit), np.float32(alarm)
    for t in range(len(ratio)):
        c = np.minimum(np.maximum(c + excess[t], zero), top)
        f = (c > on) | (f & (c > zero))
        out[t] = f
    return out, c, f


# --------------------------------------------------------------------------------------- pipeline
@dataclass(frozen=True)
class DetectorState:
    """What the detector carries from one step to the next (streaming); the default is a fresh start.

    Per stream (see the module docstring): for N streams ``run`` is (N,) and the arrays (N, S).

    Attributes:
        run: Meta-voting: consecutive over-threshold steps.
        cusum: (..., S) integrated excess of :func:`integrate`, or None.
        flagged: (..., S) flags of the last step, or None.
        prev_z: (..., S) standardised readings of the last step for the peer test's rate, or None.
        backoff_run: The peer test's back-off: consecutive back-off steps up to the last (per stream).
        held: (..., S) readings removed at the last step before the current back-off (or at the last
            step), which :func:`hold_through_backoff` keeps removed; None: none.
        anchor: (..., S) what removed readings became at that step minus the LSTM's mu (normalised), or
            None (no step yet).
        bias: (..., S) each removed sensor's estimated offset against its muscle's consensus
            (:func:`rezero`), or None.
        bias_count: (..., S) steps that estimate averages (0: none), or None.
        offsets: (..., S, 5) :func:`keep_offsets`' running level, offset and spread with their step counts, or None.
        members: (..., S) the peer test's winning groups at the last step (its ``hysteresis``), or None.
    """

    run: int | np.ndarray = 0
    cusum: np.ndarray | None = field(default=None, compare=False)
    flagged: np.ndarray | None = field(default=None, compare=False)
    prev_z: np.ndarray | None = field(default=None, compare=False)
    backoff_run: int | np.ndarray = 0
    held: np.ndarray | None = field(default=None, compare=False)
    anchor: np.ndarray | None = field(default=None, compare=False)
    bias: np.ndarray | None = field(default=None, compare=False)
    bias_count: np.ndarray | None = field(default=None, compare=False)
    offsets: np.ndarray | None = field(default=None, compare=False)
    members: np.ndarray | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Processed:
    """The outcome of fault processing for a block of steps (arrays (T, ..., S) unless noted).

    Attributes:
        rows: Readings for the proprioception net, normalised, with removed readings zeroed (or
            replaced); always finite.
        zeroed: True where a reading was removed (zeroed, or replaced).
        anomaly: The test ratio each reading was judged by (> 1: outside its gate): the peer test's
            where its muscle has a trusted consensus, else the anomaly coefficient A of eq. 1 (with
            the common mode removed if configured); inf for non-finite readings.
        flagged: The detector's verdict (after :func:`integrate`, or an invalid reading), whatever was
            done with it.
        cancelled: (T, ...) True where meta-voting (or the peer test's back-off) cancelled the zeroing.
        run: Meta-voting run length after the last step (streaming state; per stream, see the module
            docstring).
        state: Everything the next step needs (streaming state).
    """

    rows: np.ndarray
    zeroed: np.ndarray
    anomaly: np.ndarray
    flagged: np.ndarray
    cancelled: np.ndarray
    run: int | np.ndarray
    state: DetectorState = field(default_factory=DetectorState)


def hold_through_backoff(
    zeroed: np.ndarray,
    fill: np.ndarray,
    mu: np.ndarray,
    backoff: np.ndarray,
    hold: int,
    run: int | np.ndarray = 0,
    held: np.ndarray | None = None,
    anchor: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Keep the readings removed before a back-off removed through its first ``hold`` steps.

    Where the peer test backs off it removes only invalid readings. Fast motion makes short back-offs
    (the sensors' delays spread the readings away from every static posture for a few steps), and
    releasing the sensors a fault had been caught on for those steps feeds the fault straight into the
    estimate; a fault does not heal in a step. What the peers would impute during a back-off comes from
    a consensus that is no posture of the leg (that is why the test backed off), so a held reading is
    the value it was given at the last step before the back-off moved on by the LSTM's predicted change
    since then (``mu`` follows the motion the excitations make). A back-off longer than ``hold`` steps
    (most sensors failing alike, where the consensus itself is wrong) releases them as before.

    Args:
        zeroed: (T, ..., S) removed readings, after the back-off's cancelling.
        fill: What removed readings become, broadcastable to ``zeroed`` (normalised units).
        mu: (T, ..., S) the LSTM's predicted healthy readings (normalised).
        backoff: (T, ...) True where the peer test backed off.
        hold: Back-off steps through which the earlier removals hold (0: none).
        run: Consecutive back-off steps before the first (streaming state): an int or an array of the
            stream axes' shape.
        held: (..., S) the removals that hold (streaming state), or None.
        anchor: (..., S) fill minus ``mu`` at the last step before the back-off (streaming state; NaN
            or None: none yet).

    Returns:
        ``(zeroed, fill, run, held, anchor)``: the removals with the held ones added, the fill with the
        held steps' values, and the state after the last step.
    """
    zeroed = np.array(zeroed, dtype=bool)
    fill = _state_copy(fill, zeroed.shape, np.float32)
    shape = zeroed.shape[1:]
    run = _state_copy(run, shape[:-1], np.int64)
    held = np.zeros(shape, bool) if held is None else _state_copy(held, shape, bool)
    anchor = np.full(shape, np.nan, np.float32) if anchor is None else _state_copy(anchor, shape, np.float32)
    backoff = np.asarray(backoff, bool)
    # A step where no stream backs off changes no reading, and the state after it is that step's own
    # removals and offsets whatever came before: only the back-off steps (and the plain step before
    # each) need the loop, a few percent of a recording.
    steps = np.flatnonzero(backoff.reshape(len(zeroed), -1).any(axis=1))
    done = -1  # the last step whose state is in (run, held, anchor)
    for t in steps:
        if t - 1 > done:
            run, held, anchor = _plain_state(zeroed, fill, mu, t - 1, run)
        b = backoff[t]
        run = np.where(b, run + 1, 0)
        keep = (b & (run <= hold))[..., None]
        zeroed[t] = zeroed[t] | (keep & held)
        offset = fill[t] - mu[t]
        anchor = np.where(np.isnan(anchor), offset, anchor)  # nothing kept since the reset: this step's
        fill[t] = np.where(keep, mu[t] + anchor, fill[t])
        held = np.where(b[..., None], held, zeroed[t])
        anchor = np.where(b[..., None], anchor, offset)
        done = t
    if len(zeroed) - 1 > done:
        run, held, anchor = _plain_state(zeroed, fill, mu, len(zeroed) - 1, run)
    return zeroed, fill, run, held, anchor


def _plain_state(zeroed, fill, mu, t: int, run: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`hold_through_backoff`'s state after step ``t``, where no stream backed off."""
    return np.zeros_like(run), zeroed[t].copy(), fill[t] - mu[t]


def rezero(
    y: np.ndarray,
    imputed: np.ndarray,
    gate: np.ndarray,
    zeroed: np.ndarray,
    used: np.ndarray,
    backoff: np.ndarray,
    fill: np.ndarray,
    window: int,
    min_count: int = 5,
    bias: np.ndarray | None = None,
    count: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Give removed readings back, less each sensor's offset against its muscle's consensus.

    An Offset (or any fault that shifts a sensor's reading by a constant) keeps the motion's shape: the
    sensor still measures its muscle, only from another zero. Replacing it by what the consensus implies
    throws that away and, when most of a muscle's sensors fail, rebuilds the muscle from two or three
    healthy ones; where the peer test backs off, the fault goes into the estimate as it reads. Per
    removed sensor this keeps a running mean of ``r = y - imputed`` (the mean of the steps so far, an
    exponential average with weight ``1 / window`` after ``window`` of them), learnt on the steps it is
    removed while its muscle has a trusted consensus and the peer test does not back off. The offset must
    be steady: a step whose ``r`` lies more than half a gate from the mean starts it afresh (a Stretch,
    Deviation or noise burst moves ``r`` with the posture or at random), and it is forgotten once the
    sensor is used as it reads again (its fault is over). With ``min_count`` steps in the mean:

    - a removed reading becomes ``y - bias`` where that lies inside its gate around the consensus;
    - where the peer test backs off (no consensus to check against), a valid reading of such a sensor
      comes back less its offset instead of as it reads.

    Args:
        y: (T, ..., S) normalised readings (NaN where invalid).
        imputed: The reading the muscle's consensus implies, shaped like ``y`` (NaN where untrusted).
        gate: The gate half-width around ``imputed``, shaped like ``y``.
        zeroed: Removed (valid) readings, shaped like ``y``.
        used: Readings used as they read (not removed, no back-off), shaped like ``y``.
        backoff: (T, ...) True where the peer test backed off.
        fill: What removed readings become, broadcastable to ``y``.
        window: Steps the mean remembers (> 0).
        min_count: Steps in the mean before a reading is given back.
        bias: (..., S) the running offsets before the first step (zeros if None; streaming state).
        count: (..., S) the steps in each mean so far (zeros if None; streaming state).

    Returns:
        ``(fill, back, bias, count)``: what removed readings become, where a reading not removed comes
        back less its offset (in a back-off; its value in ``fill``), and the state after the last step.
    """
    if window < 1:
        raise ValueError(f"rezero needs a window of at least 1 step, got {window}")
    shape = y.shape[1:]
    fill = _state_copy(fill, y.shape, np.float32)
    bias = np.zeros(shape, np.float32) if bias is None else _state_copy(bias, shape, np.float32)
    count = np.zeros(shape, np.int64) if count is None else _state_copy(count, shape, np.int64)
    back = np.zeros(y.shape, bool)
    with np.errstate(invalid="ignore"):
        resid = (y - imputed).astype(np.float32)
        learn = zeroed & np.isfinite(resid) & ~backoff[..., None]
        half = np.float32(0.5) * gate
        for t in range(len(y)):
            r, lt = resid[t], learn[t]
            restart = lt & ((count == 0) | (np.abs(r - bias) > half[t]))
            count = np.where(lt, np.where(restart, 1, count + 1), np.where(used[t], 0, count))
            k = np.clip(count, 1, window).astype(np.float32)
            bias = np.where(restart, r, np.where(lt, bias + (r - bias) / k, np.where(count > 0, bias, np.float32(0))))
            less = y[t] - bias
            known = (count >= min_count) & np.isfinite(y[t])
            ok = zeroed[t] & known & (np.abs(less - imputed[t]) <= gate[t])
            back[t] = known & ~zeroed[t] & backoff[t][..., None]
            fill[t] = np.where(ok | back[t], less, fill[t])
    return fill, back, bias, count


OFFSET_STATE = 5  # keep_offsets' state per sensor: level, its steps, offset, spread, their steps
_SPREAD_FLOOR = np.float32(0.05)  # standardised units a steady sensor's spread may exceed its reference's by


def _keep_compiled() -> bool:
    """Whether :func:`keep_offsets` runs compiled (numba imports here)."""
    from estimators import detection_jit

    return detection_jit.available()


def keep_offsets(
    z: np.ndarray,
    z_mu: np.ndarray,
    groups: list[slice],
    *,
    window: int,
    width: float,
    tau: float,
    kappa: float,
    prior: float,
    min_ref: int = 1,
    jump: float = np.inf,
    ref_max: float = np.inf,
    warm: int = 0,
    state: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each sensor's steady offset from its muscle's reference group, to take off instead of removing it.

    An Offset keeps the motion's shape: the sensor still measures its muscle from another zero, and
    removing it throws that away (most of a muscle's sensors offset, removal leaves the net one or two).
    Per sensor this keeps ``level``, a running mean (the mean of the steps so far, an exponential one of
    ``window`` steps after that) of its standardised residual against the LSTM's prediction. A vote over
    the levels of a muscle's sensors picks its reference group: each level a candidate, supported by the
    levels within ``width`` of it, charged one vote per ``prior`` of its own size, so a small ``prior``
    makes the group the LSTM agrees with in the long run the reference even when it is one sensor of
    twenty (a free-leg model errs from step to step, but much less in the long run). Every other sensor
    keeps ``offset``, a running mean of its reading less the reference group's median reading, and
    ``spread`` (of that difference about it); a difference more than ``jump`` from the mean starts both
    afresh (a fault's onset, change or end: an offset learnt before it no longer holds). A sensor is
    corrected by ``offset`` once ``window / 2`` steps are in that mean, where ``|offset| > tau`` and its
    spread is at most ``kappa`` times the reference's (plus a small floor): a Lost or Stuck sensor does
    not keep the motion's shape. The world holding or loading the leg moves all of a muscle's sensors
    alike and corrects none. Where the winning candidate's own level is more than ``ref_max`` from 0, the
    LSTM agrees with none of the muscle's sensors (all of them offset, or the world acts on the leg). If
    another muscle of the stream has a reference within ``ref_max`` (the leg is free), the LSTM is this
    muscle's reference: each sensor is corrected by its own running offset against the LSTM's prediction,
    held to the spread of the muscle's median sensor; otherwise the muscle corrects none.

    Args:
        z: (T, ..., S) standardised readings (NaN where invalid).
        z_mu: The LSTM's prediction, standardised alike.
        groups: Sensor slices per muscle (contiguous, in order).
        window: Steps the means remember (> 0).
        width: Levels within this distance support a candidate (standardised units).
        tau: Smallest offset corrected (standardised units).
        kappa: Largest spread of a corrected sensor, in its reference's spreads.
        prior: Standardised units of a candidate's level that cost one vote (> 0).
        min_ref: Fewest sensors of a reference group.
        jump: A difference this far from its running offset starts it afresh (standardised units; inf:
            never).
        ref_max: The largest ``|level|`` of a reference group's winning candidate (inf: no limit).
        warm: Steps in a sensor's offset mean before it is corrected where more than half of its muscle's
            valid sensors are ready to be (most of the muscle offset); elsewhere ``window // 2`` (0: that
            everywhere).
        state: (..., S, 5) the state before the first step (None: a fresh start).

    Returns:
        ``(shift, corrected, state)``: (T, ..., S) what to take off each reading (standardised units, 0
        where not corrected), where a reading is corrected, and the state after the last step.
    """
    if window < 1:
        raise ValueError(f"keep_offsets needs a window of at least 1 step, got {window}")
    if not prior > 0:
        raise ValueError(f"keep_offsets needs a positive prior, got {prior}")
    if not 0 <= warm <= window:
        raise ValueError(f"keep_offsets needs 0 <= warm <= window ({window}) steps, got {warm}")
    z = np.asarray(z, np.float32)
    shape = z.shape[1:]
    full = (*shape, OFFSET_STATE)
    st = np.zeros(full, np.float32) if state is None else _state_copy(state, full, np.float32)
    if len(z) and _keep_compiled():  # the same numbers, compiled (estimators.detection_jit)
        from estimators import detection_jit

        with np.errstate(invalid="ignore"):
            e_all = (z - np.asarray(z_mu, np.float32)).reshape(len(z), -1, shape[-1])
        shift, corrected, out = detection_jit.keep_rows(
            np.ascontiguousarray(e_all), np.ascontiguousarray(z.reshape(e_all.shape)), st.reshape(-1, *full[-2:]),
            np.array([g.start for g in groups], np.int64), np.array([g.stop for g in groups], np.int64),
            _SPREAD_FLOOR, window=window, width=width, tau=tau, kappa=kappa, prior=prior, min_ref=min_ref, jump=jump,
            ref_max=ref_max, warm=warm,
        )  # fmt: skip
        return shift.reshape(z.shape), corrected.reshape(z.shape), out.reshape(full)
    level, count, offset, spread, steps = (st[..., i].copy() for i in range(OFFSET_STATE))
    shift = np.zeros(z.shape, np.float32)
    corrected = np.zeros(z.shape, bool)
    blocks = _muscle_blocks(groups, shape[-1])
    with np.errstate(invalid="ignore"):
        e_all = z - np.asarray(z_mu, np.float32)
        for t in range(len(z)):
            e = e_all[t]
            ok = np.isfinite(e)
            count = np.where(ok, np.minimum(count + 1, window), count)
            k = np.maximum(count, 1)
            level = np.where(ok, level + (np.where(ok, e, 0) - level) / k, level)
            votes = []
            for cols, g, n in blocks:  # each muscle's reference group, and whether the LSTM agrees with it
                bshape = (*shape[:-1], g, n)
                lv, okb = level[..., cols].reshape(bshape), ok[..., cols].reshape(bshape)
                both = okb[..., :, None] & okb[..., None, :]
                support = (np.abs(lv[..., :, None] - lv[..., None, :]) < width) & both
                score = np.where(okb, support.sum(axis=-1) - np.abs(lv) / np.float32(prior), -np.inf)
                win = score.argmax(axis=-1)
                ref = np.take_along_axis(support, win[..., None, None], axis=-2)[..., 0, :]
                near = np.abs(np.take_along_axis(lv, win[..., None], axis=-1)[..., 0]) <= ref_max
                votes.append((ref, (ref.sum(axis=-1) >= min_ref) & near))
            # The leg is free where some muscle's reference agrees with the LSTM: there the LSTM is the
            # reference of a muscle the LSTM agrees with none of whose sensors (all of them offset).
            free = np.any([has.any(axis=-1) for _, has in votes], axis=0) if np.isfinite(ref_max) else False
            for (cols, g, n), (ref, has) in zip(blocks, votes, strict=True):
                bshape = (*shape[:-1], g, n)
                okb, zb, eb, kb, ob, sb = (a[..., cols].reshape(bshape) for a in (ok, z[t], e, steps, offset, spread))
                lstm = ~has & np.asarray(free)[..., None] & okb.any(axis=-1)
                ref = ref & ~lstm[..., None]
                update = okb & (has | lstm)[..., None]
                center = _masked_median(np.where(ref, zb, 0), ref, 1)[..., None]
                r = np.where(lstm[..., None], eb, zb - center)
                restart = update & ((kb == 0) | (np.abs(r - ob) > jump))
                kb = np.where(update, np.where(restart, 1, np.minimum(kb + 1, window)), kb)
                kd = np.maximum(kb, 1)  # where it is 0 no update reads it; the floor keeps 1/0 out
                ob = np.where(restart, r, np.where(update, ob + (r - ob) / kd, ob))
                sb = np.where(restart, 0, np.where(update, sb + ((r - ob) ** 2 - sb) / kd, sb))
                sd = np.sqrt(sb)
                among = np.where(lstm[..., None], okb, ref)  # whose spread a corrected sensor's is held to
                steady = sd <= np.float32(kappa) * _masked_median(sd, among, 1)[..., None] + _SPREAD_FLOOR
                cand = update & ~ref & (np.abs(ob) > tau) & steady
                # Where most of the muscle is offset, removal leaves it a sensor or two: correct from ``warm`` on.
                early = cand & (kb >= (warm or window // 2))
                most = 2 * early.sum(axis=-1) > okb.sum(axis=-1)
                fix = cand & ((kb >= window // 2) | (early & most[..., None]))
                for a, b in ((offset, ob), (spread, sb), (steps, kb)):
                    a[..., cols] = b.reshape(*shape[:-1], -1)
                corrected[t][..., cols] = fix.reshape(*shape[:-1], -1)
                shift[t][..., cols] = np.where(fix, ob, 0).reshape(*shape[:-1], -1)
    return shift, corrected, np.stack([level, count, offset, spread, steps], axis=-1)


def _lstm_test(y, mu, sigma, n_sigma, groups, consensus_gate, common_mode_method, consensus_prior) -> np.ndarray:
    """The anomaly coefficient A of eq. 1, after removing each muscle's common mode if configured."""
    with np.errstate(over="ignore", invalid="ignore"):  # a reading near float32's limit is flagged, not warned
        if consensus_gate > 0 and groups:
            finite = np.isfinite(y)
            z = (np.where(finite, y, mu) - mu) / sigma
            if common_mode_method == "consensus":
                cm = consensus_mode(z, groups, n_sigma, consensus_prior, consensus_gate)
            else:
                cm = common_mode(z, groups, consensus_gate)
            return anomaly_coefficient(y, mu + cm * sigma, sigma, n_sigma)
        return anomaly_coefficient(y, mu, sigma, n_sigma)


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
    calibration: PeerCalibration | None = None,
    peer_width: float = 0.0,
    peer_prior: float = 4.0,
    peer_cap: float = 3.0,
    peer_min: int = 3,
    range_margin: float = np.inf,
    posture_prior: float = 0.0,
    backoff_gate: float = np.inf,
    backoff_hold: int = 0,
    cusum_limit: float = 0.0,
    cusum_alarm: float = 0.0,
    peer_rough: float = 0.0,
    rezero_window: int = 0,
    offset_window: int = 0,
    offset_width: float = 0.3,
    offset_tau: float = 0.3,
    offset_kappa: float = 3.0,
    offset_prior: float = 0.02,
    offset_min_ref: int = 1,
    offset_jump: float = np.inf,
    offset_ref_max: float = np.inf,
    offset_warm: int = 0,
    peer_hysteresis: float = 0.0,
    state: DetectorState | None = None,
) -> Processed:
    """Apply the tests and the zeroing rule to normalised readings.

    Args:
        y: (T, S) normalised readings (may hold NaN, inf or negative values), or (T, ..., S) for
            independent streams (time first; see the module docstring).
        mu: Predicted healthy means (normalised), shaped like ``y``.
        sigma: Predicted healthy standard deviations (normalised), shaped like ``y``.
        n_sigma: Width of the LSTM's acceptance band in sigmas (paper: 3).
        fault_detection: False removes only invalid readings (non-finite or negative).
        meta_voting: Cancel the anomaly-test zeroing by meta-voting; invalid readings stay removed.
        vote_fraction: Meta-voting threshold (fraction of all sensors).
        vote_window: Meta-voting consecutive steps.
        replace: ``zero`` sets removed readings to 0; ``mu`` replaces them with ``mu``; ``peers`` with
            the reading their muscle's trusted consensus implies (``mu`` where there is none).
        run: Meta-voting state carried over from the previous step (per stream: an int array of the
            stream axes' shape; ignored if ``state`` is given).
        groups: Sensor slices per muscle, for ``consensus_gate`` and the peer test.
        consensus_gate: If > 0, subtract each muscle's common-mode residual before the n-sigma test;
            residuals at or above this size take no part in it (may be ``inf``). 0 is the paper's test of
            each sensor alone.
        common_mode_method: ``median`` (:func:`common_mode`) or ``consensus`` (:func:`consensus_mode`).
        consensus_prior: The ``prior`` of :func:`consensus_mode`.
        calibration: The sensors' healthy statistics; the peer test needs it (None: no peer test).
        peer_width: Gate of :func:`peer_test` in peer scales; 0 turns the peer test off.
        peer_prior: :func:`peer_test`'s ``prior``.
        peer_cap: :func:`peer_test`'s ``cap``.
        peer_min: :func:`peer_test`'s ``min_count``.
        range_margin: :func:`peer_test`'s ``range_margin``.
        posture_prior: :func:`peer_test`'s ``posture_prior``.
        backoff_gate: :func:`peer_test`'s ``backoff_gate``: where it backs off, only invalid readings
            are removed (as without fault detection; ``cancelled`` says where).
        backoff_hold: :func:`hold_through_backoff`'s ``hold``: readings removed before a back-off stay
            removed for its first this many steps (0: released at once).
        cusum_limit: :func:`integrate`'s ``limit`` (0: each step judged alone).
        cusum_alarm: :func:`integrate`'s ``alarm``.
        peer_rough: If > 0, a reading of a trusted muscle is also judged by its step change against its
            muscle's (:attr:`PeerResult.roughness`), this many gates wide: its test ratio is the larger
            of the two. 0 judges the reading's level alone.
        rezero_window: If > 0, removed readings of a trusted muscle come back less their running offset
            against the consensus (:func:`rezero`, this many steps' memory) where that fits the gate.
        offset_window: If > 0 (and with a calibration and groups), readings are first corrected by their
            steady offsets from their muscles' reference groups (:func:`keep_offsets`, this many steps'
            memory); a corrected reading counts as removed (replaced by itself less its offset), and
            ``flagged`` holds the tests' verdict on the corrected reading.
        offset_width: :func:`keep_offsets`' ``width``.
        offset_tau: :func:`keep_offsets`' ``tau``.
        offset_kappa: :func:`keep_offsets`' ``kappa``.
        offset_prior: :func:`keep_offsets`' ``prior``.
        offset_min_ref: :func:`keep_offsets`' ``min_ref``.
        offset_jump: :func:`keep_offsets`' ``jump``.
        offset_ref_max: :func:`keep_offsets`' ``ref_max``.
        offset_warm: :func:`keep_offsets`' ``warm``.
        peer_hysteresis: :func:`peer_test`'s ``hysteresis`` (0: each step votes afresh).
        state: The detector's state after the previous step (None: a fresh start).

    Returns:
        The processed rows and masks, and the state after the last step.
    """
    y = np.asarray(y, dtype=np.float32)
    state = state or DetectorState(run=run)
    invalid = invalid_readings(y)
    offsets, kept = state.offsets, None
    if fault_detection and offset_window > 0 and calibration is not None and groups:
        with np.errstate(invalid="ignore"):
            z = calibration.standardize(np.where(invalid, np.nan, y))
        shift, kept, offsets = keep_offsets(
            z, calibration.standardize(mu), groups, window=offset_window, width=offset_width, tau=offset_tau,
            kappa=offset_kappa, prior=offset_prior, min_ref=offset_min_ref, jump=offset_jump,
            ref_max=offset_ref_max, warm=offset_warm, state=state.offsets,
        )  # fmt: skip
        y = (y - shift * calibration.std).astype(np.float32)
    imputed, scale, prev_z, backoff = None, None, state.prev_z, np.zeros(y.shape[:-1], bool)
    members = state.members
    args = (y, mu, sigma, n_sigma, groups, consensus_gate, common_mode_method, consensus_prior)
    if peer_width > 0 and calibration is not None and groups:
        peers = peer_test(
            np.where(invalid, np.nan, y), mu, sigma, calibration, groups,
            width=peer_width, prior=peer_prior, cap=peer_cap, min_count=peer_min, n_sigma=n_sigma,
            range_margin=range_margin, posture_prior=posture_prior, backoff_gate=backoff_gate,
            prev_z=state.prev_z, hysteresis=peer_hysteresis, prev_members=state.members,
        )  # fmt: skip
        anomaly = peers.ratio
        if peer_rough > 0:  # a noise burst: readings within the gate that jump about on their own
            with np.errstate(invalid="ignore"):
                anomaly = np.fmax(anomaly, np.where(peers.trusted, peers.roughness / np.float32(peer_rough), np.nan))
        if not peers.trusted.all():  # the LSTM's test judges the muscles without a trusted consensus
            anomaly = np.where(peers.trusted, anomaly, _lstm_test(*args))
        anomaly = np.where(invalid, np.inf, anomaly).astype(np.float32)
        imputed, scale, prev_z, backoff = peers.imputed, peers.scale, peers.last_z, peers.backoff
        members = peers.members
    else:
        anomaly = _lstm_test(*args)
    tested, cusum, last = integrate(anomaly, cusum_limit, cusum_alarm, state.cusum, state.flagged)
    flagged = tested | invalid
    cancelled = np.zeros(y.shape[:-1], dtype=bool)
    run = state.run
    if fault_detection:
        zeroed = flagged
        if meta_voting:
            cancelled, run = meta_vote(flagged.mean(axis=-1), vote_fraction, vote_window, run)
        # The peer test's back-off: its consensus is no posture of the healthy leg, so it cannot tell
        # good readings from bad ones and leaves them as they are.
        cancelled = cancelled | backoff
        zeroed = np.where(cancelled[..., None], invalid, flagged)
    else:
        zeroed = invalid
    if replace == "zero":
        fill = np.float32(0.0)
    elif replace == "peers" and imputed is not None:
        fill = np.where(np.isfinite(imputed), imputed, mu)
    elif replace == "auto" and imputed is not None:
        with np.errstate(invalid="ignore"):
            agree = np.abs(mu - imputed) <= n_sigma * sigma
        fill = np.where(np.isfinite(imputed) & ~agree, imputed, mu)
    else:
        fill = mu
    if fault_detection and backoff_hold > 0:
        zeroed, fill, backoff_run, held, anchor = hold_through_backoff(
            zeroed, fill, mu, backoff, backoff_hold, state.backoff_run, state.held, state.anchor
        )
    else:
        backoff_run, held, anchor = state.backoff_run, state.held, state.anchor
    bias, bias_count = state.bias, state.bias_count
    if fault_detection and rezero_window > 0 and imputed is not None:
        used = ~zeroed & ~cancelled[..., None]
        gate = (scale * calibration.std).astype(np.float32)  # in normalised units, as the readings
        fill, back, bias, bias_count = rezero(
            y, imputed, gate, zeroed & ~invalid, used, backoff, fill, rezero_window, bias=bias, count=bias_count
        )
        rows = np.where(zeroed | back, fill, y)
    else:
        rows = np.where(zeroed, fill, y)
    rows = rows.astype(np.float32, copy=False)
    if kept is not None:  # a reading taken less its offset was replaced, if by itself less its offset
        zeroed = zeroed | kept
    new_state = DetectorState(
        run=run,
        cusum=cusum,
        flagged=last,
        prev_z=prev_z,
        backoff_run=backoff_run,
        held=held,
        anchor=anchor,
        bias=bias,
        bias_count=bias_count,
        offsets=offsets,
        members=members,
    )
    return Processed(
        rows=rows, zeroed=zeroed, anomaly=anomaly, flagged=flagged, cancelled=cancelled, run=run, state=new_state
    )
