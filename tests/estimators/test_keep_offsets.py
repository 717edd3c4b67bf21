"""Keeping offset sensors less their offsets (issue 13): exact behaviour on constructed readings."""

import numpy as np
import pytest
from estimator_helpers import LAYOUT, constant_estimator

from estimators.calibration import PeerCalibration
from estimators.config import EstimatorConfig
from estimators.detection import OFFSET_STATE, keep_offsets, process_readings

S, G = LAYOUT.n_sensors, LAYOUT.n_muscles
GROUPS = list(LAYOUT.slices())
T = 60
KEEP = dict(window=20, width=0.3, tau=0.3, kappa=3.0, prior=0.02, min_ref=1)


def _motion(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(z, z_mu): each muscle's sensors follow its own motion (plus a little sensor noise); the LSTM is right."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None]
    muscle = np.sin(0.2 * t + np.arange(G)[None, :]).astype(np.float32)  # (T, G)
    z_mu = np.repeat(muscle, S // G, axis=1)
    z = (z_mu + rng.normal(0.0, 0.01, (T, S))).astype(np.float32)
    return z, z_mu


def test_a_muscle_mostly_offset_keeps_its_offset_sensors_less_the_offset_from_the_healthy_pair():
    z, z_mu = _motion()
    z[:, 0:8] += 1.0  # eight of muscle 0's ten sensors offset alike: the majority is wrong
    shift, corrected, state = keep_offsets(z, z_mu, GROUPS, **KEEP)
    half = KEEP["window"] // 2
    assert not corrected[: half - 1].any()  # not before window / 2 steps are in the mean
    assert corrected[half - 1 :, 0:8].all()
    assert not corrected[:, 8:].any()  # the pair the LSTM agrees with, and the healthy muscles
    # each offset is the running mean of the sensor's reading less the healthy pair's median
    diff = (z[:, 0:8] - np.median(z[:, 8:10], axis=1, keepdims=True)).astype(np.float64)
    mean = np.cumsum(diff, axis=0) / np.arange(1, T + 1)[:, None]
    for t in range(KEEP["window"], T):
        mean[t] = mean[t - 1] + (diff[t] - mean[t - 1]) / KEEP["window"]
    np.testing.assert_allclose(shift[half - 1 :, 0:8], mean[half - 1 :], atol=1e-5)
    assert np.abs(shift[-1, 0:8] - 1.0).max() < 0.02
    assert state.shape == (S, OFFSET_STATE)


def test_the_world_moving_a_whole_muscle_corrects_nothing():
    z, z_mu = _motion()
    z[:, 0:10] += 1.5  # a hold or a load: every sensor of the muscle off the free leg's prediction, alike
    z[:, 20:30] -= 0.8
    shift, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP)
    assert not corrected.any() and not shift.any()


def test_a_sensor_that_no_longer_follows_its_muscle_is_not_kept():
    z, z_mu = _motion()
    z[:, 3] = 2.5  # Lost or Stuck at a level: off its muscle, but not by a steady offset
    z[:, 5] += 1.0  # a true offset in the same muscle
    _, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP)
    assert not corrected[:, 3].any()
    assert corrected[KEEP["window"] // 2 - 1 :, 5].all()


def test_streaming_with_the_state_equals_the_whole_recording_and_streams_are_independent():
    z, z_mu = _motion(1)
    z[:, 0:7] += 1.0
    z[10:15, 4] = np.nan  # an invalid stretch: the sensor's means wait
    whole = keep_offsets(z, z_mu, GROUPS, **KEEP)
    state, steps = None, []
    for t in range(T):
        shift, corrected, state = keep_offsets(z[t : t + 1], z_mu[t : t + 1], GROUPS, **KEEP, state=state)
        steps.append((shift[0], corrected[0]))
    np.testing.assert_array_equal(np.stack([s for s, _ in steps]), whole[0])
    np.testing.assert_array_equal(np.stack([c for _, c in steps]), whole[1])
    np.testing.assert_array_equal(state, whole[2])
    other, other_mu = _motion(2)
    both = keep_offsets(np.stack([z, other], 1), np.stack([z_mu, other_mu], 1), GROUPS, **KEEP)
    np.testing.assert_array_equal(both[0][:, 0], whole[0])
    np.testing.assert_array_equal(both[0][:, 1], keep_offsets(other, other_mu, GROUPS, **KEEP)[0])


def test_bad_settings_are_refused_with_their_names():
    z, z_mu = _motion()
    with pytest.raises(ValueError, match="window of at least 1"):
        keep_offsets(z, z_mu, GROUPS, **(KEEP | dict(window=0)))
    with pytest.raises(ValueError, match="positive prior"):
        keep_offsets(z, z_mu, GROUPS, **(KEEP | dict(prior=0.0)))
    with pytest.raises(ValueError, match="offset_window"):
        EstimatorConfig(offset_window=2.5)
    with pytest.raises(ValueError, match="offset_prior"):
        EstimatorConfig(offset_prior=-1.0)
    with pytest.raises(ValueError, match="offset_min_ref"):
        EstimatorConfig(offset_min_ref=0)
    with pytest.raises(ValueError, match="offset_jump"):
        EstimatorConfig(offset_jump=float("inf"))


def _calibration() -> PeerCalibration:
    line = np.repeat(np.linspace(-3.0, 3.0, 61)[:, None], G, axis=1)
    return PeerCalibration(
        mean=np.full(S, 30.0), std=np.full(S, 2.0), low=np.full(S, 20.0), high=np.full(S, 40.0),
        scale=np.tile([1e-4, 0.0, 0.0], (S, 1)), postures=line, posture_radius=0.1,
    )  # fmt: skip


def test_the_detector_reads_corrected_sensors_less_their_offset_and_counts_them_replaced():
    z, z_mu = _motion()
    cal = _calibration()
    y = (cal.mean + cal.std * z).astype(np.float32)
    mu = (cal.mean + cal.std * z_mu).astype(np.float32)
    y[:, 0:8] += 2.0  # one standardised unit
    options = dict(mu=mu, sigma=np.full_like(y, 0.5), groups=GROUPS, calibration=cal, offset_window=20)
    out = process_readings(y, **options)
    half = 9
    np.testing.assert_allclose(out.rows[half:, 0:8], y[half:, 0:8] - 2.0, atol=0.05)
    assert out.zeroed[half:, 0:8].all() and not out.zeroed[:, 8:].any()
    assert out.state.offsets.shape == (S, OFFSET_STATE)
    off = process_readings(y, **(options | dict(fault_detection=False)))
    np.testing.assert_array_equal(off.rows, y)  # detection off: readings as they read
    # the estimator carries the state from step to step: streaming equals the whole recording
    est = constant_estimator(np.full(S, 30.0), np.full(S, 0.5), offset_window=20).with_calibration(cal)
    u = np.zeros((T, 4))
    whole = est.estimate(u, y)
    est.reset()
    steps = [est.step(u_t, y_t) for u_t, y_t in zip(u, y, strict=True)]
    assert np.array_equal(whole.zeroed, np.stack([s.zeroed for s in steps]))
    np.testing.assert_allclose(whole.angles, np.stack([s.angles for s in steps]), atol=1e-5)


def test_a_jump_starts_the_offset_afresh_so_an_ended_fault_is_no_longer_corrected():
    z, z_mu = _motion()
    z[:40, 0:8] += 1.0  # the offset ends at step 40
    _, _, held = keep_offsets(z, z_mu, GROUPS, **KEEP)
    _, fresh, state = keep_offsets(z, z_mu, GROUPS, **KEEP, jump=0.5)
    assert fresh[KEEP["window"] // 2 - 1 : 40, 0:8].all()  # corrected while the offset lasts
    assert not fresh[40:].any()  # and not after its end
    assert (state[0:8, 4] == T - 40).all()  # the offsets' mean started afresh at the end: its steps since
    assert np.abs(state[0:8, 2]).max() < 0.05  # and it holds no offset any more
    assert np.abs(held[0:8, 2]).min() > 0.3  # without restarts the old offset is still in the mean


def test_a_muscle_offset_whole_is_read_less_its_offsets_against_the_lstm_where_another_muscle_anchors_it():
    z, z_mu = _motion()
    steps = np.float32(1.0) + np.float32(0.1) * np.arange(10, dtype=np.float32)
    z[:, 0:10] += steps  # every sensor of muscle 0 offset, each by its own 1.0-1.9: no sensor agrees with the LSTM
    _, plain, _ = keep_offsets(z, z_mu, GROUPS, **KEEP)
    # Without the limit the group the LSTM agrees with most (the smallest offsets) is the reference: it is
    # not corrected, and the others are corrected to its zero, so the whole muscle still reads 1.0-1.2 high.
    assert plain[-1, 5:10].all() and not plain[-1, 0:3].any()
    shift, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, ref_max=0.3)
    half = KEEP["window"] // 2
    assert corrected[half - 1 :, 0:10].all() and not corrected[:, 10:].any()
    # each sensor's offset is the running mean of its own residual against the LSTM
    e = (z[:, 0:10] - z_mu[:, 0:10]).astype(np.float64)
    mean = np.cumsum(e, axis=0) / np.arange(1, T + 1)[:, None]
    for t in range(KEEP["window"], T):
        mean[t] = mean[t - 1] + (e[t] - mean[t - 1]) / KEEP["window"]
    np.testing.assert_allclose(shift[half - 1 :, 0:10], mean[half - 1 :], atol=1e-5)
    np.testing.assert_allclose(shift[-1, 0:10], steps, atol=0.02)


def test_with_the_limit_the_world_moving_every_muscle_still_corrects_nothing():
    z, z_mu = _motion()
    z += np.array([1.5, -0.8, 0.9, 1.2], np.float32).repeat(S // G)  # a hold: no muscle agrees with the LSTM
    shift, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, ref_max=0.3)
    assert not corrected.any() and not shift.any()
    # One muscle the LSTM still explains anchors the others: the limit reads a leg it explains as free.
    z[:, 10:20] -= np.float32(-0.8)
    _, anchored, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, ref_max=0.3)
    assert anchored[-1, 0:10].all() and not anchored[:, 10:20].any()


def test_the_limit_is_checked():
    with pytest.raises(ValueError, match="offset_ref_max"):
        EstimatorConfig(offset_ref_max=-0.1)
    with pytest.raises(ValueError, match="offset_ref_max"):
        EstimatorConfig(offset_ref_max=float("inf"))
    assert EstimatorConfig(offset_ref_max=0.3).offset_ref_max == 0.3


def test_warm_sets_how_many_steps_of_the_mean_come_before_a_correction():
    z, z_mu = _motion()
    z[:, 0:8] += 1.0
    _, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, warm=4)
    assert not corrected[:3].any() and corrected[3:, 0:8].all() and not corrected[:, 8:].any()
    _, default, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, warm=0)  # 0: half the window, as without it
    np.testing.assert_array_equal(default, keep_offsets(z, z_mu, GROUPS, **KEEP)[1])
    with pytest.raises(ValueError, match="warm <= window"):
        keep_offsets(z, z_mu, GROUPS, **KEEP, warm=KEEP["window"] + 1)
    with pytest.raises(ValueError, match="offset_warm"):
        EstimatorConfig(offset_window=10, offset_warm=20)


def test_warm_applies_where_most_of_the_muscle_is_offset_only():
    z, z_mu = _motion()
    z[:, 0:3] += 1.0  # three of ten: removal leaves seven, so the offsets wait for half the window
    _, corrected, _ = keep_offsets(z, z_mu, GROUPS, **KEEP, warm=4)
    half = KEEP["window"] // 2
    assert not corrected[: half - 1].any() and corrected[half - 1 :, 0:3].all()
