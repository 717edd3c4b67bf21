"""The peer test, its calibration and the CUSUM (issue 13): exact behaviour on constructed readings."""

import numpy as np
import pytest
from estimator_helpers import LAYOUT, constant_estimator, offset_fault, synthetic_leg

from estimators import load_artifact, save_artifact
from estimators.calibration import PeerCalibration
from estimators.config import EstimatorConfig
from estimators.detection import (
    DetectorState,
    hold_through_backoff,
    integrate,
    peer_test,
    process_readings,
    rezero,
)

S, G = LAYOUT.n_sensors, LAYOUT.n_muscles
GROUPS = list(LAYOUT.slices())
MU, SIGMA = 30.0, 0.5  # kOhm (the constant estimator's scale is 1 kOhm: normalised units are kOhm)
PEERS = dict(peer_width=4.0, peer_prior=2.0, peer_cap=3.0, peer_min=3, replace="peers")


def _calibration(scale: float = 1e-4) -> PeerCalibration:
    """Healthy mean 30, spread 1 and range 25-40 for every sensor; peer scale sqrt(scale); postures on the
    line where every muscle's consensus is equal (a leg whose muscles all read alike)."""
    line = np.repeat(np.linspace(-3.0, 3.0, 61)[:, None], G, axis=1)
    return PeerCalibration(
        mean=np.full(S, 30.0),
        std=np.ones(S),
        low=np.full(S, 25.0),
        high=np.full(S, 40.0),
        scale=np.tile([scale, 0.0, 0.0], (S, 1)),
        postures=line,
        posture_radius=0.1,
    )


def _estimator(**options):
    return constant_estimator(np.full(S, MU), np.full(S, SIGMA), **options).with_calibration(_calibration())


# ------------------------------------------------------------------------------------ calibration
def test_standardised_readings_of_a_muscle_agree_on_new_data():
    train, test = synthetic_leg(2000, seed=1), synthetic_leg(600, seed=4)
    cal = PeerCalibration.fit(train.y / 30.0, GROUPS)
    z = cal.standardize(test.y / 30.0)
    for g in GROUPS:
        spread = z[:, g].max(axis=0) - z[:, g].min(axis=0)  # each sensor sweeps its range...
        res = z[:, g] - np.median(z[:, g], axis=1, keepdims=True)  # ...in step with its muscle's others
        assert spread.min() > 2.0
        assert np.abs(res).max() < 0.15 * spread.min()


def test_every_training_consensus_lies_within_the_radius_of_a_posture():
    train = synthetic_leg(2000, seed=1)
    cal = PeerCalibration.fit(train.y / 30.0, GROUPS, posture_radius=0.05)
    z = cal.standardize(train.y / 30.0)
    consensus = np.stack([np.median(z[:, g], axis=1) for g in GROUPS], axis=1)
    known = np.ones_like(consensus, bool)
    assert cal.posture_distance(consensus, known).max() <= 0.05 + 1e-6  # the greedy cover's guarantee
    assert 5 < len(cal.postures) < len(consensus)
    assert cal.posture_distance(consensus + np.array([2.0, 0, 0, 0]), known).min() > 0.5
    # what the other three muscles say the first should read: its own consensus, to the radius
    predicted = cal.posture_predictions(consensus, known)
    assert np.abs(np.median(predicted - consensus, axis=0)).max() < 0.1


def test_calibration_round_trips_and_refuses_bad_arrays():
    cal = PeerCalibration.fit(synthetic_leg(800, seed=1).y / 30.0, GROUPS)
    back = PeerCalibration.from_state(cal.to_state())
    for name in ("mean", "std", "low", "high", "scale", "postures"):
        np.testing.assert_array_equal(getattr(back, name), getattr(cal, name))
    assert back.posture_radius == cal.posture_radius
    with pytest.raises(ValueError, match="positive spreads"):
        PeerCalibration(cal.mean, -cal.std, cal.low, cal.high, cal.scale, cal.postures, 0.1)
    with pytest.raises(ValueError, match="cover"):
        PeerCalibration.fit(np.ones((50, S)), GROUPS[:2])
    with pytest.raises(ValueError, match="fewer than 10 healthy"):
        PeerCalibration.fit(np.zeros((50, S)), GROUPS)


# -------------------------------------------------------------------------------------- peer test
def _world_shift(t: int = 6, shift: float = 2.0) -> np.ndarray:
    """Every sensor of every muscle reads ``shift`` above the LSTM's prediction: a held or pushed leg."""
    return np.full((t, S), MU + shift, np.float32)


def test_a_shift_of_every_muscle_alike_is_the_world_not_a_fault():
    y = _world_shift()
    peer = _estimator(**PEERS).estimate(np.zeros((6, 4)), y)
    paper = _estimator().estimate(np.zeros((6, 4)), y)
    assert paper.zeroed.all()  # 4 sigma off the free-leg prediction: the paper's test removes every reading
    assert not peer.zeroed.any() and not peer.vote_cancelled.any()


def test_an_offset_minority_is_flagged_and_imputed_from_its_peers():
    y = _world_shift()
    y[:, [0, 4, 7]] += 5.0  # three sensors of muscle 0 offset
    y[:, 25] = np.nan
    out = _estimator(**PEERS).estimate(np.zeros((6, 4)), y)
    expected = np.zeros(S, bool)
    expected[[0, 4, 7, 25]] = True
    assert (out.zeroed == expected).all()
    cal = _calibration()
    result = process_readings(y, np.full_like(y, MU), np.full_like(y, SIGMA), groups=GROUPS, calibration=cal, **PEERS)
    np.testing.assert_allclose(result.rows[:, [0, 4, 7, 25]], MU + 2.0, atol=1e-5)  # the peers' reading, not mu


def test_with_the_lstm_agreeing_a_minority_outvotes_a_majority_failing_alike():
    """Six sensors of a muscle offset alike against four the LSTM explains: the LSTM breaks the tie."""
    y = np.full((4, S), MU, np.float32)
    y[:, 0:6] += 3.0
    out = _estimator(**PEERS).estimate(np.zeros((4, 4)), y)
    assert out.zeroed[:, 0:6].all() and not out.zeroed[:, 6:].any()


def test_the_detector_backs_off_where_the_consensus_is_no_posture():
    y = np.full((4, S), MU, np.float32)
    y[:, 0:10] += 2.0  # a whole muscle off the posture line, the others on it
    y[:, 33] = -1.0
    kept = _estimator(**PEERS).estimate(np.zeros((4, 4)), y)
    backed = _estimator(**PEERS, backoff_gate=0.5).estimate(np.zeros((4, 4)), y)
    assert not kept.vote_cancelled.any()
    assert backed.vote_cancelled.all()
    assert backed.zeroed[:, 33].all() and backed.zeroed.sum() == 4  # only the invalid reading is removed


def _hold_reference(zeroed, fill, mu, backoff, hold, run, held, anchor):
    """:func:`hold_through_backoff` as its docstring says it, every step in turn (the batch skips some)."""
    zeroed, fill = zeroed.copy(), fill.copy()
    for t in range(len(zeroed)):
        b = backoff[t]
        run = np.where(b, run + 1, 0)
        keep = (b & (run <= hold))[..., None]
        zeroed[t] |= keep & held
        offset = fill[t] - mu[t]
        anchor = np.where(np.isnan(anchor), offset, anchor)
        fill[t] = np.where(keep, mu[t] + anchor, fill[t])
        held = np.where(b[..., None], held, zeroed[t])
        anchor = np.where(b[..., None], anchor, offset)
    return zeroed, fill, run, held, anchor


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_recording_held_through_backoffs_equals_every_step_in_turn(seed):
    rng = np.random.default_rng(seed)
    t, n, s = 300, 3, 5
    zeroed = rng.random((t, n, s)) < 0.2
    backoff = np.zeros((t, n), bool)
    for start in rng.integers(0, t - 8, 12):  # short back-offs of some streams, some at the edges
        backoff[start : start + rng.integers(1, 8), rng.integers(0, n)] = True
    backoff[:2, 0] = backoff[-3:, 1] = True
    backoff[150:154, 2] = backoff[155:158, 2] = True  # one plain step between two back-offs...
    backoff[154] = False  # ...of no stream
    fill = rng.normal(size=(t, n, s)).astype(np.float32)
    mu = rng.normal(size=(t, n, s)).astype(np.float32)
    mu[5:9, 1, 2] = np.nan  # a NaN prediction: the anchor restarts after it
    state = (np.full(n, 2), zeroed[0], np.full((n, s), np.nan, np.float32))
    whole = hold_through_backoff(zeroed, fill, mu, backoff, 3, *state)
    want = _hold_reference(zeroed, fill, mu, backoff, 3, *state)
    for got, expected in zip(whole, want, strict=True):
        np.testing.assert_array_equal(got, expected)
    assert (whole[0] & ~zeroed).any()  # some removals were held
    # streamed step by step, the same again
    steps = []
    for k in range(t):
        out = hold_through_backoff(zeroed[k : k + 1], fill[k : k + 1], mu[k : k + 1], backoff[k : k + 1], 3, *state)
        steps.append(out[:2])
        state = out[2:]
    np.testing.assert_array_equal(whole[0], np.concatenate([a for a, _ in steps]))
    np.testing.assert_array_equal(whole[1], np.concatenate([b for _, b in steps]))


def test_removals_hold_through_the_first_steps_of_a_backoff_only():
    zeroed = np.zeros((9, 3), bool)
    zeroed[:3, 0] = True  # sensor 0 caught before the back-off
    zeroed[3:, 2] = True  # sensor 2 invalid (removed even while backing off)
    zeroed[8, 1] = True  # sensor 1 caught after it
    backoff = np.array([0, 0, 0, 1, 1, 1, 0, 1, 0], bool)
    fill = np.arange(27, dtype=np.float32).reshape(9, 3)  # what the peers would impute, step by step
    mu = np.zeros((9, 3), np.float32)
    out, held_fill, run, held, anchor = hold_through_backoff(zeroed, fill, mu, backoff, hold=2)
    # steps 3-4 hold sensor 0, step 5 is the third back-off step: released; the next back-off (step 7)
    # holds what was removed at step 6 (sensor 2 only)
    assert out[:, 0].tolist() == [True] * 5 + [False] * 4
    assert out[:, 2].tolist() == [False] * 3 + [True] * 6 and out[:, 1].tolist() == [False] * 8 + [True]
    assert run == 0 and held.tolist() == [False, True, True]
    # with mu still, the held steps keep the fill of the step before the back-off; other steps their own
    np.testing.assert_array_equal(held_fill[3], fill[2])
    np.testing.assert_array_equal(held_fill[4], fill[2])
    np.testing.assert_array_equal(held_fill[7], fill[6])
    np.testing.assert_array_equal(held_fill[[0, 1, 2, 5, 6, 8]], fill[[0, 1, 2, 5, 6, 8]])
    np.testing.assert_array_equal(anchor, fill[8])
    # a moving mu carries the held value along: fill before the back-off plus mu's change since
    moving = np.repeat(10.0 * np.arange(9, dtype=np.float32)[:, None], 3, axis=1)
    carried = hold_through_backoff(zeroed, fill + moving, moving, backoff, hold=2)[1]
    np.testing.assert_array_equal(carried[4], fill[2] + moving[4])
    assert np.array_equal(hold_through_backoff(zeroed, fill, mu, backoff, hold=0)[0], zeroed)
    # carried across calls: the same as one pass
    a = hold_through_backoff(zeroed[:4], fill[:4], mu[:4], backoff[:4], 2)
    b = hold_through_backoff(zeroed[4:], fill[4:], mu[4:], backoff[4:], 2, a[2], a[3], a[4])
    assert np.array_equal(np.concatenate([a[0], b[0]]), out)
    np.testing.assert_array_equal(np.concatenate([a[1], b[1]]), held_fill)


def test_a_caught_fault_stays_removed_through_a_short_backoff():
    y = np.full((8, S), MU, np.float32)
    y[:, 0:3] += 3.0  # three offset sensors of the first muscle, caught by their peers
    y[3:5, 10:20] += 2.0  # the second muscle off the posture line for two steps: the detector backs off
    released = _estimator(**PEERS, backoff_gate=0.5).estimate(np.zeros((8, 4)), y)
    held = _estimator(**PEERS, backoff_gate=0.5, backoff_hold=2).estimate(np.zeros((8, 4)), y)
    assert released.vote_cancelled[3:5].all() and not released.vote_cancelled[[0, 1, 2, 5, 6, 7]].any()
    assert not released.zeroed[3:5].any() and held.zeroed[3:5, 0:3].all()
    assert held.zeroed[3:5].sum() == 6 and np.array_equal(
        held.zeroed[[0, 1, 2, 5, 6, 7]], released.zeroed[[0, 1, 2, 5, 6, 7]]
    )
    with pytest.raises(ValueError, match="backoff_hold"):
        _estimator(**PEERS, backoff_hold=1.5)


def test_rezero_gives_a_steady_offset_back_less_its_running_mean_and_forgets_it_after():
    t_n = 12
    imputed = np.repeat(np.linspace(0.0, 1.1, t_n, dtype=np.float32)[:, None], 4, axis=1)
    wobble = np.float32(0.01) * np.array([1, -1] * (t_n // 2), np.float32)
    y = imputed.copy()
    y[:, 0] += 2.0 + wobble  # a steady offset, removed throughout
    y[:, 1] += 2.0  # the same until step 6, then healed and used again
    y[6:, 1] -= 2.0
    y[:, 2] += np.where(np.arange(t_n) % 2 == 0, 2.0, 3.0)  # jumps by two gates every step: never steady
    zeroed = np.ones((t_n, 4), bool)
    zeroed[6:, 1] = False
    zeroed[:, 3] = False  # healthy and used throughout
    backoff = np.zeros(t_n, bool)
    backoff[9] = True  # the peer test backs off: nothing removed, nothing learnt, nothing forgotten
    zeroed[9] = False
    used = ~zeroed & ~backoff[:, None]
    gate = np.full((t_n, 4), 1.0, np.float32)
    fill, back, bias, count = rezero(y, imputed, gate, zeroed, used, backoff, imputed, window=4, min_count=3)
    # sensor 0: the mean of the offsets seen, then an exponential average of weight 1/4 (computed here)
    expected, b = [], 0.0
    for t in range(t_n):
        if t != 9:
            k = min(len([s for s in range(t + 1) if s != 9]), 4)
            b = b + (float(y[t, 0] - imputed[t, 0]) - b) / k
        expected.append(b)
    np.testing.assert_allclose(fill[2:9, 0], y[2:9, 0] - np.array(expected[2:9]), atol=1e-6)
    np.testing.assert_array_equal(fill[:2, 0], imputed[:2, 0])  # fewer than 3 steps in the mean: imputed
    assert back[9].tolist() == [True, False, False, False]  # in the back-off only sensor 0 comes back, less its offset
    np.testing.assert_allclose(fill[9, 0], y[9, 0] - expected[9], atol=1e-6)
    np.testing.assert_allclose(fill[10:, 0], y[10:, 0] - np.array(expected[10:]), atol=1e-6)
    np.testing.assert_array_equal(fill[:6, 1][:2], imputed[:2, 1])
    np.testing.assert_allclose(fill[2:6, 1], imputed[2:6, 1], atol=1e-6)  # its offset is exactly 2
    assert count[1] == 0 and bias[1] == 0.0  # used again: forgotten
    np.testing.assert_array_equal(fill[:, 2], imputed[:, 2])  # a jumping residual is never given back
    assert count[2] == 1 and count[0] == 11 and not back[:, 1:].any()
    np.testing.assert_allclose(bias[0], expected[-1], atol=1e-6)
    # a given-back reading must fit its gate around the consensus: a tighter gate keeps the imputation
    np.testing.assert_array_equal(
        rezero(y, imputed, gate * 0.004, zeroed, used, backoff, imputed, 4, 3)[0][:9, 0], imputed[:9, 0]
    )
    # carried across calls: the same as one pass
    a = rezero(y[:5], imputed[:5], gate[:5], zeroed[:5], used[:5], backoff[:5], imputed[:5], 4, 3)
    b2 = rezero(y[5:], imputed[5:], gate[5:], zeroed[5:], used[5:], backoff[5:], imputed[5:], 4, 3, a[2], a[3])
    np.testing.assert_array_equal(np.concatenate([a[0], b2[0]]), fill)
    np.testing.assert_array_equal(np.concatenate([a[1], b2[1]]), back)
    with pytest.raises(ValueError, match="window of at least 1"):
        rezero(y, imputed, gate, zeroed, used, backoff, imputed, window=0)


def test_rezero_window_keeps_offset_sensors_of_a_muscle_mostly_failing_less_their_offsets():
    """Six of ten sensors of muscle 0 offset alike; the LSTM sides with the four. Imputed from four
    peers, the six lose their own readings; re-zeroed they keep them, less their offsets."""
    t_n = 30
    own = np.float32(0.004) * np.sin(np.arange(t_n)[:, None] * 0.3 + np.arange(S)[None, :]).astype(np.float32)
    y = (np.full((t_n, S), MU, np.float32) + own).astype(np.float32)
    y[:, 0:6] += 3.0
    u = np.zeros((t_n, 4))
    imputed = _estimator(**PEERS).estimate(u, y)
    kept = _estimator(**PEERS, rezero_window=10).estimate(u, y)
    assert np.array_equal(kept.zeroed, imputed.zeroed) and imputed.zeroed[:, 0:6].all()
    lstm = dict(mu=np.full_like(y, MU), sigma=np.full_like(y, SIGMA), groups=GROUPS, calibration=_calibration())
    rows = process_readings(y, **lstm, **PEERS, rezero_window=10).rows
    plain = process_readings(y, **lstm, **PEERS).rows
    # from the fifth step on, a re-zeroed sensor reads as it does less the running mean of its reading
    # against the imputation (which the readings without re-zeroing are)
    r = (y[:, 0:6] - plain[:, 0:6]).astype(np.float64)
    mean = np.cumsum(r, axis=0) / np.arange(1, t_n + 1)[:, None]
    for t in range(10, t_n):
        mean[t] = mean[t - 1] + (r[t] - mean[t - 1]) / 10
    np.testing.assert_allclose(rows[4:, 0:6], y[4:, 0:6] - mean[4:], atol=2e-5)
    assert np.abs(plain[4:, 0:6] - (y[4:, 0:6] - 3.0)).max() > 4e-3  # the imputation loses their own shape
    np.testing.assert_array_equal(rows[:4], plain[:4])  # not before min_count steps
    np.testing.assert_array_equal(rows[:, 6:], plain[:, 6:])  # the readings it keeps are untouched
    with pytest.raises(ValueError, match="rezero_window"):
        _estimator(**PEERS, rezero_window=2.5)


def test_without_a_calibration_the_peer_options_change_nothing():
    y = _world_shift()
    y[:, 3] += 4.0
    plain = constant_estimator(np.full(S, MU), np.full(S, SIGMA))
    uncalibrated = constant_estimator(np.full(S, MU), np.full(S, SIGMA), **PEERS, cusum_limit=0.0)
    a, b = plain.estimate(np.zeros((6, 4)), y), uncalibrated.estimate(np.zeros((6, 4)), y)
    assert np.array_equal(a.zeroed, b.zeroed) and np.array_equal(a.anomaly, b.anomaly)


def test_peer_test_on_blocks_of_unequal_muscles_matches_the_vectorised_pass():
    cal = PeerCalibration.fit(synthetic_leg(800, seed=1).y / 30.0, GROUPS)
    y = offset_fault(synthetic_leg(120, seed=5), np.array([1, 2, 15, 33])) / 30.0
    mu, sigma = np.full_like(y, 1.0), np.full_like(y, 0.05)
    kwargs = dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0, posture_prior=0.3, backoff_gate=0.2)
    whole = peer_test(y, mu, sigma, cal, GROUPS, **kwargs)
    # the same muscles as 4 groups of unequal slices taken one by one (the non-uniform path)
    split = [slice(0, 10), slice(10, 20), slice(20, 30), slice(30, 40)]
    import estimators.detection as det

    one_by_one = det._muscle_blocks
    try:
        det._muscle_blocks = lambda groups, n: [(sl, 1, sl.stop - sl.start) for sl in groups]
        parts = peer_test(y, mu, sigma, cal, split, **kwargs)
    finally:
        det._muscle_blocks = one_by_one
    np.testing.assert_array_equal(whole.trusted, parts.trusted)
    np.testing.assert_allclose(whole.ratio, parts.ratio, rtol=1e-6)
    np.testing.assert_array_equal(whole.backoff, parts.backoff)


# ------------------------------------------------------------------------------------------- CUSUM
def test_integrate_gates_integrates_and_switches_with_hysteresis():
    ratio = np.array([0.0, 1.8, 0.0, 1.8, 1.8, 0.5, 0.5, 0.5, 0.0, 0.0])[:, None]
    flags, c, f = integrate(ratio, limit=10.0, alarm=1.0)
    # excess: -1, +0.8, -1, +0.8, +0.8 (c 1.6 > 1: flag), -0.5, -0.5, -0.5 (c 0.1), -1 (c 0: clear)
    assert flags[:, 0].tolist() == [False, False, False, False, True, True, True, True, False, False]
    assert c[0] == 0.0 and not f[0]


def test_integrate_holds_a_gross_fault_for_limit_steps_and_continues_across_calls():
    ratio = np.array([np.inf] + [0.0] * 12)[:, None]
    flags, _, _ = integrate(ratio, limit=10.0, alarm=1.0)
    assert flags[:, 0].tolist() == [True] * 10 + [False] * 3  # c: 10, 9, ..., 1, 0
    first, c, f = integrate(ratio[:4], limit=10.0, alarm=1.0)
    rest, _, _ = integrate(ratio[4:], limit=10.0, alarm=1.0, cusum=c, flagged=f)
    assert np.array_equal(np.concatenate([first, rest]), flags)
    assert integrate(ratio, limit=0.0, alarm=1.0)[0][:, 0].tolist() == [True] + [False] * 12  # stateless


def test_process_readings_carries_its_state_across_calls():
    cal = _calibration()
    y = _world_shift(t=8)
    y[:2, 5] += 6.0  # a burst on one sensor, then healthy again
    mu, sigma = np.full_like(y, MU), np.full_like(y, SIGMA)
    kw = dict(groups=GROUPS, calibration=cal, cusum_limit=4.0, cusum_alarm=1.0, **PEERS)
    whole = process_readings(y, mu, sigma, **kw)
    state, rows = DetectorState(), []
    for t in range(len(y)):
        p = process_readings(y[t : t + 1], mu[t : t + 1], sigma[t : t + 1], state=state, **kw)
        state = p.state
        rows.append(p.zeroed[0])
    assert np.array_equal(np.array(rows), whole.zeroed)
    assert whole.zeroed[:, 5].tolist() == [True] * 5 + [False] * 3  # c: 4, 4, 3, 2, 1, then 0 clears it
    assert not np.delete(whole.zeroed, 5, axis=1).any()


# ------------------------------------------------------------------------------ estimator and file
@pytest.fixture(scope="module")
def peer_estimator(trained):
    return trained.estimator.calibrated(synthetic_leg(2400, seed=1).y).with_options(
        **PEERS, posture_prior=6.0, backoff_gate=4.0, backoff_hold=5, cusum_limit=20.0, cusum_alarm=1.0
    )


@pytest.mark.parametrize("options", [{}, {"rezero_window": 20}, {"offset_window": 30}, {"peer_hysteresis": 2.0}])
def test_streaming_equals_batch_with_the_peer_test_and_its_state(peer_estimator, trained, options):
    peer_estimator = peer_estimator.with_options(**options)
    test = trained.test
    y = offset_fault(test, np.arange(0, 40, 4))
    y[100:140, 10:20] *= 1.3  # a whole muscle off together
    y[200, 3], y[201, 7], y[202, 9] = np.nan, np.inf, -5.0
    batch = peer_estimator.estimate(test.u, y)
    peer_estimator.reset()
    steps = [peer_estimator.step(u_t, y_t) for u_t, y_t in zip(test.u, y, strict=True)]
    for field in ("zeroed", "flagged", "vote_cancelled"):
        assert np.array_equal(getattr(batch, field), np.stack([np.asarray(getattr(s, field)) for s in steps])), field
    np.testing.assert_allclose(batch.angles, np.stack([s.angles for s in steps]), rtol=1e-5, atol=1e-5)
    rows, offset = np.r_[60:100, 150:500], np.arange(0, 40, 4)
    assert batch.zeroed[rows][:, offset].mean() > 0.9  # the offset sensors are found
    assert np.delete(batch.zeroed[rows], offset, axis=1).mean() < 0.01  # and the others kept
    assert batch.vote_cancelled[100:140].all()  # a whole muscle off together is no posture: back off
    # reset forgets the CUSUM: a sensor flagged at the end is judged afresh
    peer_estimator.reset()
    again = [peer_estimator.step(u_t, y_t).zeroed for u_t, y_t in zip(test.u[:50], y[:50], strict=True)]
    assert np.array_equal(np.stack(again), batch.zeroed[:50])


def test_artifact_keeps_the_calibration_and_an_old_one_loads_without(peer_estimator, trained, tmp_path):
    path = save_artifact(tmp_path / "peer.pt", peer_estimator)
    back = load_artifact(path, expected_layout=LAYOUT)
    np.testing.assert_array_equal(back.calibration.postures, peer_estimator.calibration.postures)
    y = offset_fault(trained.test, np.arange(0, 40, 5))
    a, b = peer_estimator.estimate(trained.test.u, y), back.estimate(trained.test.u, y)
    assert np.array_equal(a.zeroed, b.zeroed)
    old = load_artifact(save_artifact(tmp_path / "old.pt", trained.estimator), expected_layout=LAYOUT)
    assert old.calibration is None  # written without one: the LSTM test, as before issue 13


def test_auto_imputes_mu_only_where_it_agrees_with_the_peers():
    cal = _calibration()
    y = _world_shift(t=2, shift=0.2)  # the peers read 30.2: within the LSTM's band of mu (30 +- 1.5)
    y[:, 0] += 5.0
    y[1, 10:] += 3.0  # in step 1 the other muscles read 33.2: outside the band
    y[1, 11] += 5.0
    mu, sigma = np.full_like(y, MU), np.full_like(y, SIGMA)
    kw = dict(PEERS, replace="auto")
    out = process_readings(y, mu, sigma, groups=GROUPS, calibration=cal, **kw)
    assert out.zeroed[0, 0] and out.zeroed[1, 11]
    assert out.rows[0, 0] == MU  # mu agrees with the peers' 30.2: mu
    np.testing.assert_allclose(out.rows[1, 11], MU + 3.2, atol=1e-5)  # it does not: the peers' reading


# -------------------------------------------------------------------- step-change test (noise burst)
def _jumping(t: int = 8) -> np.ndarray:
    """Every muscle's sensors ramp together by 0.1 per step; sensor 5 also jumps +-0.02 about them (half
    its level gate of 4 x 0.01) and sensor 15 reads a steady 0.02 above them (a bias, not a jumping)."""
    y = np.repeat((MU + 0.1 * np.arange(t, dtype=np.float32))[:, None], S, axis=1)
    y[:, 5] += 0.02 * (-1.0) ** np.arange(t)
    y[:, 15] += 0.02
    return y.astype(np.float32)


def test_roughness_is_a_readings_step_change_against_its_muscles_in_gates():
    y = _jumping()
    mu, sigma = np.full_like(y, MU), np.full_like(y, SIGMA)
    out = peer_test(y, mu, sigma, _calibration(), GROUPS, width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0)
    assert np.isnan(out.roughness[0]).all()  # no step before the first: unknown
    np.testing.assert_allclose(out.roughness[1:, 5], 1.0, rtol=1e-3)  # jumps of 0.04 against a gate of 0.04
    np.testing.assert_allclose(np.delete(out.roughness[1:], 5, axis=1), 0.0, atol=2e-3)
    np.testing.assert_allclose(out.ratio[:, [5, 15]], 0.5, rtol=1e-3)  # both inside the level gate
    y[3, 25] = np.nan  # an implausible reading has no step change, nor has the one after it
    out = peer_test(y, mu, sigma, _calibration(), GROUPS, width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0)
    assert np.isnan(out.roughness[3:5, 25]).all() and np.isfinite(out.roughness[5:, 25]).all()


def test_peer_rough_flags_a_jumping_sensor_but_not_a_biased_one_and_streams_alike():
    y = _jumping()
    y[6, 33] = -1.0  # an invalid reading is still removed
    mu, sigma = np.full_like(y, MU), np.full_like(y, SIGMA)
    kw = dict(groups=GROUPS, calibration=_calibration(), cusum_limit=4.0, cusum_alarm=1.0, **PEERS)
    off = process_readings(y, mu, sigma, **kw)
    assert np.array_equal(off.zeroed, process_readings(y, mu, sigma, peer_rough=0.0, **kw).zeroed)
    # the level alone: only the invalid reading (and the step after it, which the CUSUM holds)
    assert off.zeroed.sum() == 2 and off.zeroed[6:, 33].all()
    on = process_readings(y, mu, sigma, peer_rough=0.4, **kw)
    # roughness 1 / 0.4 = 2.5 per step from step 1 on: the CUSUM's excess 1.5 > alarm 1 at once
    assert on.zeroed[:, 5].tolist() == [False] + [True] * 7
    assert not np.delete(on.zeroed, [5, 33], axis=1).any() and np.array_equal(on.zeroed[:, 33], off.zeroed[:, 33])
    assert np.all(np.isfinite(on.rows))
    state, rows = DetectorState(), []
    for t in range(len(y)):
        p = process_readings(y[t : t + 1], mu[t : t + 1], sigma[t : t + 1], state=state, peer_rough=0.4, **kw)
        state, rows = p.state, rows + [p.zeroed[0]]
    assert np.array_equal(np.array(rows), on.zeroed)


def test_streaming_equals_batch_with_the_step_change_test(peer_estimator, trained):
    test = trained.test
    rng = np.random.default_rng(3)
    y = test.y.copy()
    noisy = np.array([2, 13, 27])
    y[100:, noisy] *= 1.0 + 0.02 * rng.standard_normal((len(y) - 100, noisy.size))
    y[200, 3], y[201, 7], y[202, 9] = np.nan, np.inf, -5.0
    est = peer_estimator.with_options(peer_rough=0.75)
    batch = est.estimate(test.u, y)
    est.reset()
    steps = [est.step(u_t, y_t) for u_t, y_t in zip(test.u, y, strict=True)]
    for field in ("zeroed", "flagged", "anomaly"):
        np.testing.assert_array_equal(getattr(batch, field), np.stack([np.asarray(getattr(s, field)) for s in steps]))
    assert np.isfinite(batch.angles).all() and batch.zeroed[200, 3] and batch.zeroed[202, 9]
    level = peer_estimator.estimate(test.u, y)
    # a 2 % burst: the level test finds 70 % of its readings, the step change 89 % (measured)
    assert batch.zeroed[150:, noisy].mean() > level.zeroed[150:, noisy].mean() + 0.15
    assert np.delete(batch.zeroed[150:], noisy, axis=1).mean() < 0.01  # the other sensors kept


def test_hysteresis_keeps_a_split_muscles_winner_and_spares_nothing_at_onset():
    """Two groups of a muscle, near a tie: a fresh vote follows the LSTM's noise and switches; a sticky one does not."""
    groups = [slice(0, 10)]
    rng = np.random.default_rng(3)
    n = 200
    base = np.sin(0.05 * np.arange(n))[:, None]
    z = np.repeat(base, 10, axis=1) + rng.normal(0, 0.002, (n, 10))
    z[:, :5] += 1.0  # five of ten offset alike: two groups of five
    mu = np.repeat(base + 0.5, 10, axis=1)  # the LSTM halfway between them...
    mu += rng.normal(0, 0.05, (n, 1))  # ...leaning to one group, then the other
    y = z.astype(np.float32)
    cal = PeerCalibration(
        mean=np.zeros(10, np.float32), std=np.ones(10, np.float32), low=np.full(10, -5, np.float32),
        high=np.full(10, 5, np.float32), scale=np.tile(np.float32([1e-4, 0.0, 0.0]), (10, 1)),
        postures=np.zeros((1, 1), np.float32), posture_radius=0.3, posture_scale=1.0,
    )  # fmt: skip
    sigma = np.full_like(y, 0.1)
    kw = dict(width=4.0, prior=2.0, cap=3.0, min_count=3, n_sigma=3.0)
    fresh, sticky, won = [], [], None
    for t in range(n):
        fresh.append(peer_test(y[t : t + 1], mu[t : t + 1].astype(np.float32), sigma[t : t + 1], cal, groups, **kw))
        r = peer_test(y[t : t + 1], mu[t : t + 1].astype(np.float32), sigma[t : t + 1], cal, groups,
                      hysteresis=2.0, prev_members=won, **kw)  # fmt: skip
        won = r.members
        sticky.append(r)

    def switches(results):
        first = np.array([r.members[0] for r in results])  # is sensor 0 (the offset group) in the winner?
        return int((first[1:] != first[:-1]).sum())

    assert switches(fresh) > 10  # the fresh vote flickers between the groups
    assert switches(sticky) == 0  # the sticky one keeps its first winner
    assert sticky[0].members.tolist() == fresh[0].members.tolist()  # the first step is voted afresh
    whole = peer_test(y, mu.astype(np.float32), sigma, cal, groups, hysteresis=2.0, **kw)
    np.testing.assert_array_equal(whole.members, sticky[-1].members)
    np.testing.assert_array_equal(whole.ratio, np.concatenate([r.ratio for r in sticky]))


def test_peer_hysteresis_is_checked():
    with pytest.raises(ValueError, match="peer_hysteresis must be a number >= 0"):
        EstimatorConfig(peer_hysteresis=-1.0)
