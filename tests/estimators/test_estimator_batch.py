"""EstimatorBatch: n streams stepped together give each stream the numbers of its own estimator.

Tolerance: a stream in a batch of n > 1 goes through matrix products over n rows, and MKL picks its
kernel (and with it the summation order) by the row count, so floats agree to float32 rounding only
(rtol = atol = 1e-5, the bound the streaming-vs-batch test of the estimator already uses), except the
anomaly coefficient A = |y - mu| / (3 sigma), which divides the rounding of mu (~1e-7 of a reading) by
3 sigma (~1e-2 of a reading here) and gets atol 1e-4; every mask is compared exactly. A batch of one is
the single estimator's own path: bit for bit. The detector's state (meta-voting runs, the peer test's
last readings, the CUSUM and its flags: issue 13) is per stream like the LSTM's.
"""

import numpy as np
import pytest
from estimator_helpers import LAYOUT, offset_fault, synthetic_leg

from estimators import EstimatorBatch
from estimators.detection import DetectorState, process_readings

FLOATS = ("angles", "mu", "sigma", "anomaly", "flagged_fraction", "zeroed_fraction")
MASKS = ("zeroed", "flagged", "vote_cancelled")
N, T = 4, 160
# The shipped detector's options (estimators.config.DEFAULT; issue 13), with a shorter CUSUM.
PEER = dict(peer_width=4.0, peer_prior=2.0, peer_cap=3.0, peer_min=3, replace="peers", posture_prior=6.0,
            backoff_gate=4.0, cusum_limit=20.0, cusum_alarm=1.0)  # fmt: skip


@pytest.fixture(scope="module")
def peer_estimator(trained):
    return trained.estimator.calibrated(synthetic_leg(2400, seed=1).y).with_options(**PEER)


def _streams():
    """(T, N, M) inputs and (T, N, S) readings of N legs, each with its own faults and invalid readings."""
    us, ys = [], []
    for i in range(N):
        data = synthetic_leg(T, seed=10 + i)
        y = offset_fault(data, np.arange(i, 40, 5))
        if i == 1:
            y[60:90, :30] *= 1.6  # most sensors off together in this leg only: meta-voting cancels here
        y[40 + i, 3], y[41 + i, 7], y[42 + i, 9] = np.nan, np.inf, -5.0
        us.append(data.u)
        ys.append(y)
    return np.stack(us, 1), np.stack(ys, 1)


def _single(est, u, y):
    """Each leg through its own copy of the estimator: dict of (T, N, ...) arrays."""
    out = {f: [] for f in FLOATS + MASKS}
    for i in range(u.shape[1]):
        own = est.with_options()
        steps = [own.step(u[t, i], y[t, i]) for t in range(len(u))]
        for f in out:
            out[f].append(np.stack([np.asarray(getattr(s, f)) for s in steps]))
    return {f: np.stack(v, 1) for f, v in out.items()}


def _assert_same(got: dict, want: dict, where=np.s_[...]):
    for f in MASKS:
        assert np.array_equal(got[f][where], want[f][where]), f
    for f in FLOATS:
        atol = 1e-4 if f == "anomaly" else 1e-5
        np.testing.assert_allclose(got[f][where], want[f][where], rtol=1e-5, atol=atol, err_msg=f)


def _collect(steps):
    return {f: np.stack([np.asarray(getattr(s, f)) for s in steps]) for f in FLOATS + MASKS}


@pytest.mark.parametrize(
    "options",
    [{}, {"meta_voting": True}, {"replace": "mu"}, {"fault_detection": False},
     {"consensus_gate": 1000.0, "common_mode": "consensus", "replace": "mu"}],
    ids=["default", "meta_voting", "replace_mu", "no_detection", "consensus"],
)  # fmt: skip
def test_a_batch_step_equals_separate_streams(trained, options):
    est = trained.estimator.with_options(**options)
    u, y = _streams()
    batch = est.batch(N)
    got = _collect([batch.step(u[t], y[t]) for t in range(T)])
    want = _single(est, u, y)
    _assert_same(got, want)
    assert np.isfinite(got["angles"]).all()
    assert got["zeroed"][40:45].any()  # the invalid readings were removed in every leg
    if options.get("meta_voting"):
        vc = got["vote_cancelled"]  # each leg has its own vote: leg 1 cancels in its burst, leg 0 not
        assert vc[65:90, 1].any() and not vc[65:90, 0].any()


@pytest.mark.parametrize(
    "options",
    [{}, {"rezero_window": 15}, {"offset_window": 10}, {"offset_window": 10, "offset_ref_max": 0.3},
     {"peer_hysteresis": 2.0}],
)  # fmt: skip
def test_a_batch_with_the_peer_test_and_cusum_equals_separate_streams(peer_estimator, options):
    peer_estimator = peer_estimator.with_options(**options)
    u, y = _streams()
    batch = peer_estimator.batch(N)
    steps = []
    for t in range(T):
        if t == 100:
            batch.reset(2)  # forgets leg 2's CUSUM and last readings only
        steps.append(batch.step(u[t], y[t]))
    got = _collect(steps)
    want = _single(peer_estimator, u, y)
    _assert_same(got, want, np.s_[:, [0, 1, 3]])
    restarted = _single(peer_estimator, u[100:, 2:3], y[100:, 2:3])
    _assert_same({f: v[100:, 2:3] for f, v in got.items()}, restarted)
    for i in range(N):  # each leg's own offset sensors are found, and its other sensors kept
        offset = np.arange(i, 40, 5)
        assert got["zeroed"][20:60, i][:, offset].mean() > 0.9, i
        if "offset_window" not in options:  # a 10-step memory on the small test nets also shifts some
            # healthy sensors by their long-run disagreement (counted replaced): the batch is the point here
            assert np.delete(got["zeroed"][20:60, i], offset, axis=1).mean() < 0.05, i


@pytest.mark.parametrize("peer", [False, True], ids=["meta_voting", "peer_test"])
def test_a_batch_of_one_is_the_single_step_bit_for_bit(trained, peer_estimator, peer):
    est = peer_estimator if peer else trained.estimator.with_options(meta_voting=True)
    u, y = _streams()
    batch = est.batch(1)
    est.reset()
    for t in range(T):
        one, single = batch.step(u[t, :1], y[t, :1]), est.step(u[t, 0], y[t, 0])
        for f in FLOATS + MASKS:
            assert np.array_equal(np.asarray(getattr(one, f))[0], np.asarray(getattr(single, f)), equal_nan=True), f


def test_resetting_one_stream_restarts_it_and_leaves_the_others(trained):
    est = trained.estimator
    u, y = _streams()
    batch = est.batch(N)
    steps = []
    for t in range(T):
        if t == 70:
            batch.reset(2)
        steps.append(batch.step(u[t], y[t]))
    got = _collect(steps)
    want = _single(est, u, y)
    _assert_same(got, want, np.s_[:, [0, 1, 3]])
    restarted = _single(est, u[70:, 2:3], y[70:, 2:3])
    _assert_same({f: v[70:, 2:3] for f, v in got.items()}, restarted)
    assert not np.allclose(got["angles"][70:80, 2], want["angles"][70:80, 2], atol=1e-3)


def test_a_subset_step_advances_only_those_streams(trained):
    est = trained.estimator.with_options(meta_voting=True)
    u, y = _streams()
    batch = est.batch(N)
    for t in range(20):
        batch.step(u[t], y[t])
    # legs 3 and 1 (in that order) take 50 steps of their own; legs 0 and 2 wait
    for t in range(20, 70):
        part = batch.step(u[t, [3, 1]], y[t, [3, 1]], index=[3, 1])
        assert part.angles.shape == (2, 1)
    rest = _collect([batch.step(u[t], y[t]) for t in range(70, T)])
    waited = np.r_[0:20, 70:T]
    want_wait = _single(est, u[waited], y[waited])
    want_all = _single(est, u, y)
    _assert_same(rest, {f: v[20:] for f, v in want_wait.items()}, np.s_[:, [0, 2]])
    _assert_same(rest, {f: v[70:] for f, v in want_all.items()}, np.s_[:, [1, 3]])
    mask = np.array([True, False, False, True])
    assert batch.step(u[0, mask], y[0, mask], index=mask).angles.shape == (2, 1)


def test_detection_over_stream_axes_equals_each_stream_alone():
    """process_readings on (T, N, S) with per-stream runs is the same as N separate (T, S) calls."""
    rng = np.random.default_rng(0)
    t, n, s = 12, 3, LAYOUT.n_sensors
    mu = rng.uniform(0.5, 1.0, (t, n, s)).astype(np.float32)
    sigma = np.full((t, n, s), 0.02, np.float32)
    y = mu + sigma * rng.normal(0, 1, (t, n, s)).astype(np.float32)
    y[3:9, 1, :30] += 0.3  # stream 1: most sensors off, long enough for meta-voting
    y[5, 2, :4] = [np.nan, np.inf, -1.0, 0.0]
    groups = list(LAYOUT.slices())
    runs = np.array([0, 2, 4])
    for kwargs in ({}, {"consensus_gate": 1000.0, "common_mode_method": "consensus"}, {"consensus_gate": 6.0}):
        opts = dict(meta_voting=True, vote_window=3, groups=groups, **kwargs)
        together = process_readings(y, mu, sigma, run=runs, **opts)
        for i in range(n):
            alone = process_readings(y[:, i], mu[:, i], sigma[:, i], run=int(runs[i]), **opts)
            for f in ("rows", "zeroed", "anomaly", "flagged", "cancelled"):
                assert np.array_equal(getattr(together, f)[:, i], getattr(alone, f)), (kwargs, f)
            assert together.run[i] == alone.run
    assert together.cancelled[:, 1].any() and not together.cancelled[:, 0].any()


@pytest.mark.parametrize("rezero_window", [0, 3])
def test_peer_detection_over_stream_axes_equals_each_stream_alone(peer_estimator, rezero_window):
    """The peer test and the CUSUM on (T, N, S) with per-stream state are N separate (T, S) calls."""
    rng = np.random.default_rng(1)
    t, n, s = 12, 3, LAYOUT.n_sensors
    norm = peer_estimator.normalizer
    y = np.stack([norm.normalize_y(synthetic_leg(t, seed=20 + i).y) for i in range(n)], 1)
    mu = (y + rng.normal(0, 0.005, y.shape)).astype(np.float32)
    sigma = np.full(y.shape, 0.01, np.float32)
    y[2:, 0, :8] *= 1.5  # stream 0: offset sensors
    y[4:7, 1, 13] = np.nan
    groups = list(LAYOUT.slices())
    cal = peer_estimator.calibration
    opts = dict(groups=groups, calibration=cal, peer_width=4.0, peer_prior=2.0, peer_cap=3.0, peer_min=3,
                replace="peers", posture_prior=6.0 * cal.posture_scale, cusum_limit=20.0, cusum_alarm=1.0,
                rezero_window=rezero_window)  # fmt: skip
    first = process_readings(y[:4], mu[:4], sigma[:4], run=np.array([0, 2, 4]), **opts)  # a state to carry
    assert first.state.cusum.shape == (n, s) and first.state.cusum[0, :8].min() > 0
    together = process_readings(y[4:], mu[4:], sigma[4:], state=first.state, **opts)
    for i in range(n):
        kept = {f: getattr(first.state, f)[i] for f in ("bias", "bias_count") if rezero_window}
        own = DetectorState(run=int(first.state.run[i]), cusum=first.state.cusum[i],
                            flagged=first.state.flagged[i], prev_z=first.state.prev_z[i], **kept)  # fmt: skip
        alone = process_readings(y[4:, i], mu[4:, i], sigma[4:, i], state=own, **opts)
        for f in ("rows", "zeroed", "anomaly", "flagged", "cancelled"):
            assert np.array_equal(getattr(together, f)[:, i], getattr(alone, f), equal_nan=True), (i, f)
        for f in ("cusum", "flagged", "prev_z") + (("bias", "bias_count") if rezero_window else ()):
            assert np.array_equal(getattr(together.state, f)[i], getattr(alone.state, f), equal_nan=True), (i, f)
    assert together.zeroed[:, 0, :8].all() and not together.zeroed[:, 2].any()


def test_bad_batch_input_is_refused_with_the_expected_shape(trained):
    est = trained.estimator
    batch = est.batch(3)
    assert isinstance(batch, EstimatorBatch) and batch.n == 3 and batch.layout == est.layout
    with pytest.raises(ValueError, match=r"u must have shape \(3, 4\)"):
        batch.step(np.zeros(4), np.ones((3, 40)))
    with pytest.raises(ValueError, match=r"y must have shape \(2, 40\)"):
        batch.step(np.zeros((2, 4)), np.ones((3, 40)), index=[0, 2])
    with pytest.raises(ValueError, match=r"stream\(s\) \[1\]"):
        batch.step(np.array([[0.1] * 4, [np.nan] * 4, [0.2] * 4]), np.ones((3, 40)))
    with pytest.raises(ValueError, match=r"lie in \[0, 3\)"):
        batch.reset(3)
    with pytest.raises(ValueError, match="repeat"):
        batch.step(np.zeros((2, 4)), np.ones((2, 40)), index=[1, 1])
    with pytest.raises(ValueError, match=r"mask must have shape \(3,\)"):
        batch.reset(np.array([True, False]))
    with pytest.raises(ValueError, match="n >= 1"):
        est.batch(0)
