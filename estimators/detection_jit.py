"""The peer test and keeping offset sensors, compiled by numba (optional: ``pip install 'softleg[fast]'``).

:func:`estimators.detection.peer_test` is written for whole recordings: a few dozen numpy calls over
(T, G, n, n) arrays. On one streaming step those arrays hold a few hundred numbers and the calls'
overhead is the cost: about 40 % of a step of the shipped estimator (issue 13's step latency). Here
the same test runs as one compiled loop over the rows (steps of streams), for a step or a recording.
Every operation is the numpy path's, in its order and in its dtypes (float32 where numpy computes in
float32, float64 where it promotes; python-float parameters rounded to float32 where numpy's weak
scalars are), so the results are the same numbers (``tests/estimators/test_detection_jit.py`` holds
it on random faulty readings, streamed and whole). :func:`keep_rows` does the same for
:func:`estimators.detection.keep_offsets` (the ``offset_window`` option), a loop over steps that cost a
third of a streaming step in numpy. The compiled functions are cached on disk; without
numba, or where it does not import, the numpy path runs. ``estimators`` stays a library of numpy +
torch: numba only makes it faster.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

_JIT: dict[str, Any] = {}  # the compiled function, made on first use
_TRIED = False  # True once available() has tried to import numba in this process


def _median(values: np.ndarray, k: int) -> np.float32:
    """The numpy path's ``_masked_median`` of ``k`` values (sorted in place; 0 where k is 0)."""
    if k == 0:
        return np.float32(0.0)
    v = np.sort(values[:k])
    lo, hi = v[(k - 1) // 2], v[k // 2]
    return np.float32((lo + hi) / np.float32(2.0))


def _largest_group(starts: np.ndarray, stops: np.ndarray) -> int:
    """The most sensors of one muscle (the size of the per-muscle work arrays)."""
    n_max = 0
    for g in range(starts.shape[0]):
        n_max = max(n_max, stops[g] - starts[g])
    return n_max


def _peer_rows(
    y, mu, sigma, before, n_streams, mean, std, low, high, scale, postures, starts, stops,
    width, prior, cap, min_count, n_sigma, range_margin, posture_prior, backoff_gate, hysteresis, was,
    ratio, trusted_out, imputed, roughness, last_z, gate_out, backoff, members_out,
):  # fmt: skip
    """The peer test of each row of (R, S) readings, written into the output arrays (see ``peer_test``).

    Rows are time-major steps of ``n_streams`` streams: row r's step before is row r - n_streams, or
    ``before`` (n_streams, S) for the first step.
    """
    n_rows, s_count = y.shape
    n_groups = starts.shape[0]
    n_post = postures.shape[0]
    f_width, f_prior, f_sigma = np.float32(width), np.float32(prior), np.float32(n_sigma)
    f_posture, f_backoff, f_margin = np.float32(posture_prior), np.float32(backoff_gate), np.float32(range_margin)
    n_max = _largest_group(starts, stops)
    z = np.empty(s_count, np.float32)
    dz = np.empty(s_count, np.float32)
    ok = np.empty(s_count, np.bool_)
    peer = np.empty(s_count, np.float32)
    dist = np.empty(s_count, np.float32)
    zc = np.empty(s_count, np.float32)
    step = np.empty(n_groups, np.float32)
    center = np.empty(n_groups, np.float32)
    trust = np.empty(n_groups, np.bool_)
    split = np.empty(n_groups, np.bool_)
    pred = np.empty(n_groups, np.float32)
    world = np.empty(n_groups, np.bool_)
    buf = np.empty(n_max, np.float32)
    support = np.empty((n_groups, n_max, n_max), np.bool_)
    count = np.empty((n_groups, n_max), np.int64)
    members = np.empty(n_max, np.bool_)
    total = np.empty(n_post, np.float32)
    terms = np.empty((n_groups, n_post), np.float32)
    for r in range(n_rows):
        for s in range(s_count):
            zs = (y[r, s] - mean[s]) / std[s]
            good = math.isfinite(zs)
            if math.isfinite(range_margin):
                span = f_margin * (high[s] - low[s])
                good = good and y[r, s] >= low[s] - span and y[r, s] <= high[s] + span
            ok[s] = good
            z[s] = zs if good else np.float32(np.nan)
            dz[s] = z[s] - (before[r, s] if r < n_streams else last_z[r - n_streams, s])
            last_z[r, s] = z[s]
        for g in range(n_groups):  # each muscle's median step change
            k = 0
            for s in range(starts[g], stops[g]):
                if math.isfinite(dz[s]):
                    buf[k] = dz[s]
                    k += 1
            step[g] = _median(buf, k)
        for g in range(n_groups):
            rate = abs(step[g])
            for s in range(starts[g], stops[g]):
                lvl = (y[r, s] if ok[s] else mean[s]) / std[s]
                peer[s] = np.float32(math.sqrt(scale[s, 0] + scale[s, 1] * lvl * lvl + scale[s, 2] * rate * rate))
                roughness[r, s] = abs(dz[s] - step[g]) / (f_width * peer[s])
                zm = (mu[r, s] - mean[s]) / std[s]
                lstm = abs(z[s] - zm) / (sigma[r, s] / std[s])
                dist[s] = lstm if ok[s] and math.isfinite(lstm) else np.float32(np.inf)
                zc[s] = z[s] if ok[s] else np.float32(0.0)
        votes = 0
        for g in range(n_groups):  # pairwise agreement and the muscle's "the world moves the leg" vote
            a, n = starts[g], stops[g] - starts[g]
            for i in range(n):
                c = 0
                for j in range(n):
                    gate = f_width * np.float32(math.sqrt(peer[a + i] * peer[a + i] + peer[a + j] * peer[a + j]))
                    agree = ok[a + i] and ok[a + j] and abs(zc[a + i] - zc[a + j]) <= gate
                    support[g, i, j] = agree
                    c += agree
                count[g, i] = c
            best, best_score = 0, -np.inf
            for i in range(n):
                if ok[a + i]:
                    score = np.float64(count[g, i]) - np.float64(np.float32(1e-6) * min(dist[a + i], np.float32(1e5)))
                    if score > best_score:
                        best, best_score = i, score
            size, far, explained = 0, 0, False
            for j in range(n):
                if support[g, best, j]:
                    size += 1
                    far += dist[a + j] > f_sigma
                explained = explained or dist[a + j] <= f_sigma
            world[g] = 2 * size > n and 2 * far > size and not explained
            votes += world[g]
        cap_row = cap if votes >= max(1.0, float(math.ceil(n_groups / 2))) else np.inf
        any_split = False
        for vote in range(2):  # the vote, then again charging distance from the posture the others imply
            if vote == 1:
                if not (posture_prior > 0 and any_split):
                    break
                for p in range(n_post):
                    total[p] = np.float32(0.0)
                for g in range(n_groups):
                    c_g = center[g] if trust[g] else np.float32(0.0)
                    for p in range(n_post):
                        d = c_g - postures[p, g]
                        terms[g, p] = d * d if trust[g] else np.float32(0.0)
                        total[p] = total[p] + terms[g, p]
                known = 0
                for g in range(n_groups):
                    known += trust[g]
                for g in range(n_groups):
                    best_p, best_d = 0, total[0] - terms[g, 0]
                    for p in range(1, n_post):
                        d = total[p] - terms[g, p]
                        if d < best_d:
                            best_p, best_d = p, d
                    pred[g] = postures[best_p, g] if known - trust[g] > 0 else np.float32(np.nan)
            for g in range(n_groups):
                a, n = starts[g], stops[g] - starts[g]
                best, best_score = 0, -np.inf
                for i in range(n):
                    if ok[a + i]:
                        penalty = min(np.float64(dist[a + i] / f_prior), cap_row)
                        if vote == 1 and math.isfinite(pred[g]):
                            penalty = penalty + np.float64(abs(zc[a + i] - pred[g]) / f_posture)
                        if hysteresis > 0:  # the last step's winners are spared votes
                            last = was[r, a + i] if r < n_streams else members_out[r - n_streams, a + i]
                            penalty = penalty - (hysteresis if last else 0.0)
                        score = np.float64(count[g, i]) - penalty
                        if score > best_score:
                            best, best_score = i, score
                size, near, k = 0, 0, 0
                for j in range(n):
                    members[j] = support[g, best, j]
                    members_out[r, a + j] = members[j]
                    if members[j]:
                        size += 1
                        near += dist[a + j] <= f_sigma
                        buf[k] = zc[a + j]
                        k += 1
                center[g] = _median(buf, k)
                trust[g] = size >= min_count or (size >= 1 and 2 * near >= size)
                split[g] = False
                for j in range(n):
                    split[g] = split[g] or (ok[a + j] and not members[j])
                any_split = any_split or split[g]
        backoff[r] = False
        if math.isfinite(backoff_gate):
            nearest = np.float32(np.inf)
            for p in range(n_post):
                t = np.float32(0.0)
                for g in range(n_groups):
                    d = (center[g] if trust[g] else np.float32(0.0)) - postures[p, g]
                    t = t + (d * d if trust[g] else np.float32(0.0))
                nearest = min(nearest, t)
            backoff[r] = np.float32(math.sqrt(nearest)) > f_backoff
        for g in range(n_groups):
            for s in range(starts[g], stops[g]):
                half = f_width * peer[s]
                gate_out[r, s] = half
                trusted_out[r, s] = trust[g]
                if trust[g]:
                    ratio[r, s] = abs(zc[s] - center[g]) / half if ok[s] else np.float32(np.inf)
                    imputed[r, s] = mean[s] + std[s] * center[g]
                else:
                    ratio[r, s] = np.float32(np.nan)
                    imputed[r, s] = np.float32(np.nan)
    return 0


def _keep_rows(
    e, z, level, count, offset, spread, steps, starts, stops,
    window, width, tau, kappa, prior, min_ref, jump, ref_max, warm, floor, shift, corrected,
):  # fmt: skip
    """``keep_offsets`` of (T, N, S) residuals ``e`` and readings ``z`` of N streams, in its order and dtypes.

    The state arrays (N, S) are updated in place; ``shift`` and ``corrected`` (T, N, S) are written.
    """
    n_steps, n_streams, s_count = e.shape
    n_groups = starts.shape[0]
    f_window, f_width, f_tau = np.float32(window), np.float32(width), np.float32(tau)
    f_kappa, f_prior, f_jump = np.float32(kappa), np.float32(prior), np.float32(jump)
    f_ref_max = np.float32(ref_max)
    half = np.float32(window // 2)
    early_steps = np.float32(warm if warm > 0 else window // 2)
    n_max = _largest_group(starts, stops)
    ok = np.empty(s_count, np.bool_)
    ref = np.empty(n_max, np.bool_)
    buf = np.empty(n_max, np.float32)
    r = np.empty(n_max, np.float32)
    sd = np.empty(n_max, np.float32)
    cand = np.empty(n_max, np.bool_)
    winner = np.empty(n_groups, np.int64)
    has = np.empty(n_groups, np.bool_)
    alive = np.empty(n_groups, np.bool_)
    use_lstm = math.isfinite(ref_max)
    for t in range(n_steps):
        for m in range(n_streams):
            for s in range(s_count):
                ok[s] = math.isfinite(e[t, m, s])
                shift[t, m, s] = np.float32(0.0)
                corrected[t, m, s] = False
                if ok[s]:
                    count[m, s] = min(count[m, s] + np.float32(1.0), f_window)
                    k = max(count[m, s], np.float32(1.0))
                    level[m, s] = level[m, s] + (e[t, m, s] - level[m, s]) / k
            free = False
            for g in range(n_groups):  # each muscle's reference group, and whether the LSTM agrees with it
                a, n = starts[g], stops[g] - starts[g]
                best, best_score = 0, -np.inf
                for i in range(n):  # the vote: support minus one vote per prior of the level's size
                    if ok[a + i]:
                        support = 0
                        for j in range(n):
                            if ok[a + j] and abs(level[m, a + i] - level[m, a + j]) < f_width:
                                support += 1
                        score = np.float64(support) - np.float64(abs(level[m, a + i]) / f_prior)
                        if score > best_score:
                            best, best_score = i, score
                size, any_ok = 0, False
                for j in range(n):
                    any_ok = any_ok or ok[a + j]
                    if ok[a + best] and ok[a + j] and abs(level[m, a + best] - level[m, a + j]) < f_width:
                        size += 1
                winner[g] = best
                has[g] = size >= min_ref and abs(level[m, a + best]) <= f_ref_max
                alive[g] = any_ok
                free = free or has[g]
            free = free and use_lstm
            for g in range(n_groups):
                a, n = starts[g], stops[g] - starts[g]
                best = winner[g]
                lstm = free and not has[g] and alive[g]
                size = 0
                for j in range(n):
                    ref[j] = (
                        not lstm and ok[a + best] and ok[a + j] and abs(level[m, a + best] - level[m, a + j]) < f_width
                    )  # fmt: skip
                    if ref[j]:
                        buf[size] = z[t, m, a + j]
                        size += 1
                center = _median(buf, size)
                for j in range(n):
                    s = a + j
                    update = ok[s] and (has[g] or lstm)
                    r[j] = e[t, m, s] if lstm else z[t, m, s] - center
                    if update:
                        restart = steps[m, s] == 0 or abs(r[j] - offset[m, s]) > f_jump
                        if restart:
                            steps[m, s] = np.float32(1.0)
                            offset[m, s] = r[j]
                            spread[m, s] = np.float32(0.0)
                        else:
                            steps[m, s] = min(steps[m, s] + np.float32(1.0), f_window)
                            kd = max(steps[m, s], np.float32(1.0))
                            offset[m, s] = offset[m, s] + (r[j] - offset[m, s]) / kd
                            d = r[j] - offset[m, s]
                            spread[m, s] = spread[m, s] + (d * d - spread[m, s]) / kd
                    sd[j] = np.float32(math.sqrt(spread[m, s]))
                k = 0
                for j in range(n):
                    if ok[a + j] if lstm else ref[j]:  # whose spread a corrected sensor's is held to
                        buf[k] = sd[j]
                        k += 1
                bound = f_kappa * _median(buf, k) + floor
                n_early, n_ok = 0, 0
                for j in range(n):
                    s = a + j
                    cand[j] = (
                        ok[s] and (has[g] or lstm) and not ref[j] and abs(offset[m, s]) > f_tau and sd[j] <= bound
                    )  # fmt: skip
                    if ok[s]:
                        n_ok += 1
                    if cand[j] and steps[m, s] >= early_steps:
                        n_early += 1
                most = 2 * n_early > n_ok  # most of the muscle offset: correct from ``warm`` on
                for j in range(n):
                    s = a + j
                    fix = cand[j] and (steps[m, s] >= half or (most and steps[m, s] >= early_steps))
                    corrected[t, m, s] = fix
                    if fix:
                        shift[t, m, s] = offset[m, s]
    return 0


def available() -> bool:
    """Whether numba imports here (it is optional: ``pip install 'softleg[fast]'``); tried once per process."""
    global _TRIED
    if not _TRIED:
        _TRIED = True
        try:
            _compiled()
        except ImportError:
            pass  # no numba: the numpy path runs instead
    return "peer_rows" in _JIT


def _compiled() -> dict[str, Callable]:
    """numba's dispatcher of :func:`_peer_rows` (imports numba; ImportError when it cannot)."""
    if "peer_rows" not in _JIT:
        import numba

        jit = numba.njit(cache=True, nogil=True, error_model="numpy")
        globals()["_median"] = jit(_median)  # module globals the row functions call: rebound, the calls are compiled
        globals()["_largest_group"] = jit(_largest_group)
        _JIT["peer_rows"] = jit(_peer_rows)
        _JIT["keep_rows"] = jit(_keep_rows)
    return _JIT


def peer_rows(
    y: np.ndarray,
    mu: np.ndarray,
    sigma: np.ndarray,
    before: np.ndarray,
    calibration: Any,
    starts: np.ndarray,
    stops: np.ndarray,
    **params: Any,
) -> tuple[np.ndarray, ...]:
    """The compiled peer test of (R, S) rows, time-major steps of ``len(before)`` streams.

    Returns:
        ratio, trusted, imputed, roughness, the standardised readings (the last ``len(before)`` rows are
        the next call's ``prev_z``), scale, each (R, S), backoff (R,), and the winners' members (R, S)
        (the last ``len(before)`` rows: the next call's ``prev_members``).
    """
    cal = calibration
    rows, s = y.shape
    out = [np.empty((rows, s), np.float32) for _ in range(6)]
    out[1] = np.empty((rows, s), np.bool_)
    backoff = np.empty(rows, np.bool_)
    members = np.zeros((rows, s), np.bool_)
    was = params.get("prev_members")
    if was is None:
        was = np.zeros(before.shape, np.bool_)
    was = np.ascontiguousarray(np.broadcast_to(was, before.shape), np.bool_)
    _JIT["peer_rows"](
        y, mu, sigma, before, len(before), cal.mean, cal.std, cal.low, cal.high, cal.scale, cal.postures, starts, stops,
        float(params["width"]), float(params["prior"]), float(params["cap"]), int(params["min_count"]),
        float(params["n_sigma"]), float(params["range_margin"]), float(params["posture_prior"]),
        float(params["backoff_gate"]), float(params.get("hysteresis", 0.0)), was, *out, backoff,
        members,
    )  # fmt: skip
    return (*out, backoff, members)


def keep_rows(
    e: np.ndarray, z: np.ndarray, state: np.ndarray, starts: np.ndarray, stops: np.ndarray, floor: np.float32, **params
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled ``keep_offsets`` of (T, N, S) float32 residuals and readings from ``state`` (N, S, 5).

    Returns:
        shift (T, N, S) float32, corrected (T, N, S) bool, and the state after the last step.
    """
    level, count, offset, spread, steps = (np.ascontiguousarray(state[..., i], np.float32) for i in range(5))
    shift = np.empty(e.shape, np.float32)
    corrected = np.empty(e.shape, np.bool_)
    _JIT["keep_rows"](
        e, z, level, count, offset, spread, steps, starts, stops,
        int(params["window"]), float(params["width"]), float(params["tau"]), float(params["kappa"]),
        float(params["prior"]), int(params["min_ref"]), float(params["jump"]),
        float(params["ref_max"]), int(params["warm"]), np.float32(floor), shift, corrected,
    )  # fmt: skip
    return shift, corrected, np.stack([level, count, offset, spread, steps], axis=-1)
