"""The compiled peer test gives the numpy path's numbers exactly, streamed or on a recording (issue 13's latency)."""

import numpy as np
import pytest
from estimator_helpers import LAYOUT, constant_estimator, synthetic_leg

from estimators import detection, detection_jit
from estimators.calibration import PeerCalibration
from estimators.detection import peer_test

pytest.importorskip("numba")

S = LAYOUT.n_sensors
GROUPS = list(LAYOUT.slices())
UNEVEN = [slice(0, 3), slice(3, 17), slice(17, 18), slice(18, 40)]  # one of one sensor, none of equal size


def _numpy(monkeypatch):
    monkeypatch.setattr(detection, "_compiled_rows", lambda *a, **k: None)


def _streams(seed: int, n_steps: int = 120, n_legs: int = 3):
    """(T, N, S) normalised readings of N synthetic legs with faults of every kind, and an LSTM's mu, sigma."""
    rng = np.random.default_rng(seed)
    legs = [synthetic_leg(n_steps, seed=seed * 10 + k).y / 30.0 for k in range(n_legs)]
    y = np.stack(legs, axis=1).astype(np.float32)
    mu = (y + rng.normal(0, 0.01, y.shape)).astype(np.float32)  # an LSTM nearly right...
    mu[40:60] += 0.3  # ...wrong for a while (the world holding the leg looks like this)
    sigma = rng.uniform(0.005, 0.03, y.shape).astype(np.float32)
    y[20:, 0, 2:8] += 0.2  # most of a muscle offset alike (a wrong majority)
    y[30:50, 1, 12] = np.nan
    y[35:45, 1, 13] = np.inf
    y[50:, 2, 25:35] *= rng.uniform(0.5, 1.5, 10).astype(np.float32)  # a whole muscle gain-faulty
    y[70:90, :, 30:40] = np.nan  # a muscle without a reading: no consensus
    y[90:, 0] += rng.normal(0, 0.05, (n_steps - 90, S)).astype(np.float32)  # noise bursts
    return y, mu, sigma


def _cal(groups):
    return PeerCalibration.fit(synthetic_leg(1500, seed=1).y / 30.0, groups, posture_radius=0.3)


OPTIONS = [
    dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0),
    dict(width=6.0, prior=0.75, cap=3.0, min_count=3, n_sigma=3.0, posture_prior=0.3, backoff_gate=0.2),
    dict(width=2.0, prior=4.0, cap=1.0, min_count=2, n_sigma=2.0, range_margin=0.05, posture_prior=1.0),
    dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0, posture_prior=1.0, hysteresis=2.0),
]


FIELDS = ("ratio", "trusted", "imputed", "backoff", "roughness", "last_z", "scale")


def _same(a, b):
    for name in FIELDS:
        x, w = getattr(a, name), getattr(b, name)
        assert x.dtype == w.dtype and x.shape == w.shape, name
        np.testing.assert_array_equal(x, w, err_msg=name)  # NaN where NaN; every number the same


@pytest.mark.parametrize("groups", [GROUPS, UNEVEN], ids=["equal", "uneven"])
@pytest.mark.parametrize("options", OPTIONS, ids=["plain", "shipped-like", "range", "hysteresis"])
def test_compiled_streaming_steps_equal_the_numpy_path(monkeypatch, groups, options):
    assert detection_jit.available()
    cal = _cal(groups)
    y, mu, sigma = _streams(seed=len(groups) + int(options["width"]))
    results = []
    for compiled in (True, False):
        if not compiled:
            _numpy(monkeypatch)
        prev, won, steps = None, None, []
        for t in range(len(y)):
            r = peer_test(
                y[t : t + 1], mu[t : t + 1], sigma[t : t + 1], cal, groups, prev_z=prev, prev_members=won, **options
            )
            prev, won = r.last_z, r.members
            steps.append(r)
        results.append(steps)
    for a, b in zip(*results, strict=True):
        _same(a, b)
        np.testing.assert_array_equal(a.members, b.members)
    # the whole recording at once, compiled, and numpy's batch path (from a known step before)
    monkeypatch.undo()
    first = results[1][0]
    kw = dict(prev_z=first.last_z, prev_members=first.members, **options)
    whole = peer_test(y[1:], mu[1:], sigma[1:], cal, groups, **kw)
    _numpy(monkeypatch)
    numpy_whole = peer_test(y[1:], mu[1:], sigma[1:], cal, groups, **kw)
    _same(whole, numpy_whole)
    np.testing.assert_array_equal(whole.members, results[1][-1].members)
    stacked = [np.concatenate([r.ratio for r in results[1][1:]]), whole.ratio]
    np.testing.assert_array_equal(*stacked)  # and the recording is its steps
    backoffs = np.array([r.backoff for r in results[0]])
    trusted = np.array([r.trusted for r in results[0]])
    if "backoff_gate" in options:
        assert 0 < backoffs.mean() < 1  # the back-off's branch was taken, and not everywhere
    assert 0 < trusted.mean() < 1  # trusted and untrusted muscles were both met


def test_an_estimator_streams_the_same_numbers_compiled_and_not(monkeypatch):
    cal = _cal(GROUPS)
    est = constant_estimator(np.full(S, 30.0), np.full(S, 0.5), peer_width=4.0, replace="peers")
    est = est.with_calibration(cal)
    y, _, _ = _streams(seed=5)
    y = y[:, 1] * 30.0  # a lost and an infinite sensor
    y[60:, 20:26] += 3.0  # offsets
    u = np.zeros((len(y), 4), np.float32)
    runs, batches = [], []
    for compiled in (True, False):
        if not compiled:
            _numpy(monkeypatch)
        est.reset()
        runs.append([est.step(u[t], y[t]) for t in range(len(y))])
        batches.append(est.estimate(u, y))
    for name in ("angles", "zeroed", "anomaly", "mu"):
        np.testing.assert_array_equal(getattr(batches[0], name), getattr(batches[1], name), err_msg=name)
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a.angles, b.angles)
        np.testing.assert_array_equal(a.zeroed, b.zeroed)
        np.testing.assert_array_equal(a.anomaly, b.anomaly)
    assert 0 < np.mean([r.zeroed.mean() for r in runs[0]]) < 1


def test_other_dtypes_and_layouts_take_the_numpy_path(monkeypatch):
    cal = _cal(GROUPS)
    y, mu, sigma = _streams(seed=2)
    called = []
    real = detection_jit.peer_rows
    monkeypatch.setattr(detection_jit, "peer_rows", lambda *a, **k: called.append(1) or real(*a, **k))
    kw = dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0)
    peer_test(y[:1].astype(np.float64), mu[:1], sigma[:1], cal, GROUPS, **kw)  # float64 readings
    peer_test(y[:5], mu[:5], sigma[:5], cal, GROUPS, prev_z=np.zeros(S, np.float32), **kw)  # broadcast state
    shuffled = [slice(10, 20), slice(0, 10), slice(20, 30), slice(30, 40)]  # muscles out of sensor order
    peer_test(y[:1], mu[:1], sigma[:1], _cal(shuffled), shuffled, **kw)
    assert called == []
    peer_test(y[:1], mu[:1], sigma[:1], cal, GROUPS, **kw)
    peer_test(y[:5, 0], mu[:5, 0], sigma[:5, 0], cal, GROUPS, **kw)  # (T, S): one stream's recording
    assert called == [1, 1]


def test_without_numba_the_numpy_path_runs(monkeypatch):
    monkeypatch.setattr(detection_jit, "available", lambda: False)
    cal = _cal(GROUPS)
    y, mu, sigma = _streams(seed=3)
    kw = dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0)
    r = peer_test(y[:1], mu[:1], sigma[:1], cal, GROUPS, **kw)
    monkeypatch.setattr(detection, "_compiled_rows", lambda *a, **k: None)
    w = peer_test(y[:1], mu[:1], sigma[:1], cal, GROUPS, **kw)
    np.testing.assert_array_equal(r.ratio, w.ratio)


KEEP_OPTIONS = [
    dict(window=30, width=0.3, tau=0.3, kappa=3.0, prior=0.02, min_ref=1, jump=np.inf),
    dict(window=7, width=0.5, tau=0.1, kappa=1.5, prior=1.0, min_ref=2, jump=0.4),
    dict(window=30, width=0.3, tau=0.3, kappa=3.0, prior=0.02, min_ref=1, jump=0.5, ref_max=0.3, warm=6),
]


@pytest.mark.parametrize("groups", [GROUPS, UNEVEN], ids=["equal", "uneven"])
@pytest.mark.parametrize("options", KEEP_OPTIONS, ids=["shipped-like", "short", "lstm-anchored"])
def test_compiled_keep_offsets_equals_the_numpy_path_streamed_and_whole(monkeypatch, groups, options):
    assert detection_jit.available()
    y, mu, _ = _streams(seed=len(groups) + options["window"], n_steps=150)
    y[60:, 2, 0:7] += 0.4  # another muscle mostly offset, later, on another stream
    y[100:, 1, 20:24] -= 0.3
    y[40:, 0, 10:20] += np.linspace(0.6, 1.0, 10, dtype=np.float32)  # a whole muscle offset: the LSTM anchors it
    cal = _cal(groups)
    z, z_mu = cal.standardize(y), cal.standardize(mu)
    out = {}
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(detection, "_keep_compiled", lambda: False)
        whole = detection.keep_offsets(z, z_mu, groups, **options)
        state, steps = None, []
        for t in range(len(z)):
            row, mu_row = z[t : t + 1], z_mu[t : t + 1]
            shift, corrected, state = detection.keep_offsets(row, mu_row, groups, state=state, **options)
            steps.append((shift[0], corrected[0]))
        out[compiled] = (whole, steps, state)
    (w1, s1, st1), (w0, s0, st0) = out[True], out[False]
    assert w0[1].sum() > 100  # the numpy path corrects readings here: the comparison is not of zeros
    for a, b in zip(w1, w0, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    for (a_shift, a_fix), (b_shift, b_fix) in zip(s1, s0, strict=True):
        np.testing.assert_array_equal(a_shift, b_shift)
        np.testing.assert_array_equal(a_fix, b_fix)
    np.testing.assert_array_equal(st1, st0)
    np.testing.assert_array_equal(w1[2], st1)  # the whole recording ends where its steps end
