"""The sensor-delay model and its inverse: exact identities, analytic responses, streaming == batch."""

import numpy as np
import pytest
import torch

from estimators import GracefulDegradationEstimator, get_config, train_tdfnn
from estimators.delay import DelayInverse, IIRFilter, bilinear, delay_model, peaking_cut, shift_excess

ZETA, WN, DT = 0.3087, 3.587, 0.1


def _response(f: IIRFilter, hz: float) -> complex:
    z = np.exp(-1j * 2 * np.pi * hz * DT * np.arange(len(f.b)))
    return complex((f.b @ z) / (f.a @ z))


def test_bilinear_is_exact_at_the_prewarp_frequency_and_at_dc():
    b, a = bilinear([WN**2], [1.0, 2 * ZETA * WN, WN**2], DT, prewarp=WN)
    h = _response(IIRFilter(b, a), WN / (2 * np.pi))
    # The continuous delay at omega_n: 1 / (2 j zeta): gain 1.62, phase -90 deg.
    assert abs(h) == pytest.approx(1 / (2 * ZETA), rel=1e-9)
    assert np.degrees(np.angle(h)) == pytest.approx(-90.0, abs=1e-6)
    assert IIRFilter(b, a).dc_gain == pytest.approx(1.0, abs=1e-12)


def test_inverse_of_delay_is_the_lowpass_exactly_and_streams_like_batch():
    d = DelayInverse(ZETA, WN, tau=0.1, lead=0.2)
    q = np.cumsum(np.random.default_rng(0).normal(size=(400, 2)), axis=0)
    np.testing.assert_allclose(d.inverse().filter(d.delay().filter(q)), d.lowpass().filter(q), atol=1e-9)
    inv = d.inverse()
    streamed = np.stack([inv.step(x) for x in q])
    np.testing.assert_array_equal(streamed, inv.filter(q))
    inv.reset()
    np.testing.assert_allclose(inv.step(q[0]), q[0], rtol=1e-12)  # from rest at the first sample


@pytest.mark.parametrize("lead", [0.0, 0.15, 0.3])
def test_lowpass_ramp_lag_is_three_tau_minus_lead(lead):
    tau = 0.1
    low = DelayInverse(ZETA, WN, tau=tau, lead=lead).lowpass()
    t = np.arange(600) * DT
    out = low.filter(t[:, None])[:, 0]
    # Steady ramp error of (1 + lead s)/(1 + tau s)^3 is (lead - 3 tau) per unit slope; the prewarped
    # Tustin map scales s near 0 by (w dt / 2) / tan(w dt / 2).
    k = (WN * DT / 2) / np.tan(WN * DT / 2)
    assert out[-1] - t[-1] == pytest.approx(k * (lead - 3 * tau), abs=1e-3)


def test_inverse_undoes_the_sensor_resonance():
    d = DelayInverse(ZETA, WN, tau=0.05, lead=0.1)
    h = _response(d.delay(), 0.57) * _response(d.inverse(), 0.57)
    assert h == pytest.approx(_response(d.lowpass(), 0.57), abs=1e-9)
    assert abs(h) == pytest.approx(1.0, abs=0.03) and abs(np.degrees(np.angle(h))) < 12
    assert abs(_response(d.delay(), 0.57)) > 1.5  # what it undoes


@pytest.mark.parametrize(("centre", "depth", "q"), [(0.8, -2.5, 2.0), (0.5, -6.0, 0.7)])
def test_peaking_cut_has_its_depth_at_the_centre_and_unit_gain_away(centre, depth, q):
    cut = IIRFilter(*peaking_cut(centre, depth, q, DT))
    h = _response(cut, centre)
    assert abs(h) == pytest.approx(10 ** (depth / 20), rel=1e-9)  # prewarped: exact at the centre
    assert abs(np.angle(h)) < 1e-9  # and no phase there
    assert cut.dc_gain == pytest.approx(1.0, abs=1e-12)
    assert abs(_response(cut, 0.5 / DT - 1e-9)) == pytest.approx(1.0, abs=1e-6)  # nor at Nyquist
    # Half the depth in dB at the band edges f0 (sqrt(1 + 1/(4 Q^2)) +- 1/(2 Q)) of the analogue prototype.
    # (Tustin warps them a little: checked loosely.)
    edge = centre * (np.sqrt(1 + 1 / (4 * q * q)) + 1 / (2 * q))
    assert 20 * np.log10(abs(_response(cut, edge))) == pytest.approx(depth / 2, abs=0.35)


def test_the_cut_follows_the_inverse_and_keeps_its_identity():
    plain = DelayInverse(ZETA, WN, tau=0.08, lead=0.2)
    cut = DelayInverse(ZETA, WN, tau=0.08, lead=0.2, cut_hz=0.8, cut_db=-2.5, cut_q=2.0)
    q = np.cumsum(np.random.default_rng(3).normal(size=(300, 2)), axis=0)
    eq = IIRFilter(*peaking_cut(0.8, -2.5, 2.0, DT))
    np.testing.assert_allclose(cut.inverse().filter(q), eq.filter(plain.inverse().filter(q)), atol=1e-8)
    np.testing.assert_allclose(cut.inverse().filter(cut.delay().filter(q)), cut.lowpass().filter(q), atol=1e-8)
    inv = cut.inverse()
    np.testing.assert_array_equal(np.stack([inv.step(x) for x in q]), inv.filter(q))
    # depth 0 is no cut at all
    none = DelayInverse(ZETA, WN, tau=0.08, lead=0.2, cut_hz=0.8, cut_db=0.0)
    np.testing.assert_array_equal(none.inverse().b, plain.inverse().b)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="lead must lie in"):
        DelayInverse(ZETA, WN, tau=0.1, lead=1.5)
    with pytest.raises(ValueError, match="omega_n must be positive"):
        DelayInverse(ZETA, 0.0, tau=0.1, lead=0.0)
    with pytest.raises(ValueError, match="inverse_lead must lie in"):
        get_config("tiny").replace_fields(inverse_tau=0.1, inverse_lead=1.5)
    with pytest.raises(ValueError, match="delay_omega_n must be a positive number"):
        get_config("tiny").replace_fields(delay_omega_n=-1.0)
    with pytest.raises(ValueError, match="cut_db must be a number <= 0"):
        DelayInverse(ZETA, WN, tau=0.1, lead=0.2, cut_hz=0.8, cut_db=3.0)
    with pytest.raises(ValueError, match="inverse_cut_hz must lie in"):
        get_config("tiny").replace_fields(inverse_cut_hz=6.0)
    with pytest.raises(ValueError, match="inverse_cut_db must be a number <= 0"):
        get_config("tiny").replace_fields(inverse_cut_db=2.0)
    with pytest.raises(ValueError, match="inverse_cut_q must be a positive number"):
        get_config("tiny").replace_fields(inverse_cut_q=0.0)


def test_estimator_with_delay_inverse_filters_the_nets_output(trained):
    base = trained.estimator
    test = trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.1)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    plain = base.estimate(test.u, test.y).angles
    out = est.estimate(test.u, test.y).angles
    np.testing.assert_allclose(out, delay_model(cfg).inverse().filter(plain), rtol=1e-5, atol=1e-5)
    est.reset()
    streamed = np.stack([est.step(a, b).angles for a, b in zip(test.u, test.y, strict=True)])
    np.testing.assert_allclose(streamed, out, rtol=1e-5, atol=1e-5)
    # The low-pass is an output option: it may change on the trained estimator, the delay model may not.
    assert est.with_options(inverse_tau=0.2).config.inverse_tau == 0.2
    cut = est.with_options(inverse_cut_hz=0.8, inverse_cut_db=-2.5, inverse_cut_q=2.0)
    eq = IIRFilter(*peaking_cut(0.8, -2.5, 2.0, cfg.sample_dt))
    np.testing.assert_allclose(cut.estimate(test.u, test.y).angles, eq.filter(out), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="only detection options"):
        est.with_options(delay_zeta=0.4)


@pytest.mark.parametrize("cut", [{}, {"inverse_cut_hz": 0.9, "inverse_cut_db": -3.0, "inverse_cut_q": 1.5}])
def test_each_stream_of_a_batch_has_its_own_delay_inverse_state(trained, cut):
    base = trained.estimator
    test = trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2, **cut)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    out = est.estimate(test.u, test.y).angles
    n, half = len(test.u), len(test.u) // 2
    batch = est.batch(2)
    got = np.zeros((2, n, out.shape[1]))
    # Stream 1 starts half-way through (stepped alone at first), then both step together; a reset of
    # stream 0 restarts its filter from rest too.
    for t in range(n):
        if t < half:
            got[0, t] = batch.step(test.u[t][None], test.y[t][None], index=[0]).angles[0]
        else:
            rows = batch.step(np.stack([test.u[t], test.u[t - half]]), np.stack([test.y[t], test.y[t - half]]))
            got[0, t], got[1, t - half] = rows.angles
    np.testing.assert_allclose(got[0], out, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(got[1, : n - half], out[: n - half], rtol=1e-4, atol=1e-4)
    batch.reset(0)
    again = np.stack([batch.step(test.u[t][None], test.y[t][None], index=[0]).angles[0] for t in range(5)])
    np.testing.assert_allclose(again, out[:5], rtol=1e-4, atol=1e-4)


def test_train_tdfnn_learns_the_delayed_angle(trained):
    from estimator_helpers import LAYOUT, synthetic_leg

    data = synthetic_leg(600, seed=5)
    cfg = get_config("tiny").replace_fields(tdfnn_epochs=1, delay_inverse=True, delay_omega_n=2.0, delay_zeta=0.2)
    torch.manual_seed(0)
    res = train_tdfnn(data.y, data.angles, LAYOUT, cfg, normalizer=trained.lstm_result.normalizer, progress=False)
    cut = int(round(600 * (1 - cfg.val_fraction)))
    delayed = delay_model(cfg).delay().filter(data.angles[:cut])
    np.testing.assert_allclose(res.model.out_mean.numpy(), delayed.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(res.model.out_std.numpy(), delayed.std(axis=0), rtol=1e-4)
    assert not np.allclose(delayed.std(axis=0), data.angles[:cut].std(axis=0), rtol=1e-3)


def test_readings_lowpass_is_part_of_the_delay_model_and_not_inverted():
    from estimators.delay import butterworth2

    b, a = butterworth2(3.0, DT)
    f = IIRFilter(b, a)
    assert f.dc_gain == pytest.approx(1.0, abs=1e-12)
    assert abs(_response(f, 3.0)) == pytest.approx(1 / np.sqrt(2), rel=1e-9)  # prewarped: exact at the cutoff
    d = DelayInverse(ZETA, WN, tau=0.1, lead=0.2, cutoff_hz=3.0)
    q = np.cumsum(np.random.default_rng(1).normal(size=(300, 1)), axis=0)
    # The inverse undoes the delay only: a perfect net's estimate is L then the low-pass.
    np.testing.assert_allclose(d.inverse().filter(d.delay().filter(q)), d.lowpass().filter(q), atol=1e-9)
    plain = DelayInverse(ZETA, WN, tau=0.1, lead=0.2)
    np.testing.assert_allclose(d.delay().filter(q), IIRFilter(b, a).filter(plain.delay().filter(q)), atol=1e-9)
    with pytest.raises(ValueError, match="cutoff_hz must lie in"):
        DelayInverse(ZETA, WN, tau=0.1, lead=0.2, cutoff_hz=5.0)


def test_inverse_cap_bounds_the_correction_and_streams_like_batch(trained):
    base, test = trained.estimator, trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    # A jump in the readings (every sensor at once) makes the TDFNN's output jump; the inverse swings it.
    y = test.y.copy()
    y[len(y) // 2 :] *= 1.5
    raw = (
        GracefulDegradationEstimator(
            base.lstm, base.tdfnn, base.normalizer, base.layout, cfg.replace_fields(delay_inverse=False)
        )
        .estimate(test.u, y)
        .angles
    )
    free = est.estimate(test.u, y).angles
    gap = np.abs(free - raw).max()
    cap = float(gap) / 3
    capped = est.with_options(inverse_cap=cap)
    out = capped.estimate(test.u, y).angles
    assert np.abs(out - raw).max() <= np.float32(cap) * (1 + 1e-6)
    assert np.abs(out - raw).max() == pytest.approx(cap, rel=1e-5)  # the cap binds where the inverse swung
    inside = np.abs(free - raw) <= cap * 0.999  # where the inverse stays within the cap, nothing changes
    np.testing.assert_array_equal(out[inside], free[inside])
    capped.reset()
    stream = np.stack([capped.step(test.u[t], y[t]).angles for t in range(len(y))])
    np.testing.assert_allclose(stream, out, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(est.with_options(inverse_cap=0.0).estimate(test.u, y).angles, free)
    with pytest.raises(ValueError, match="inverse_cap must be a finite number >= 0"):
        est.with_options(inverse_cap=-0.1)


def test_jump_limit_passes_a_step_beyond_it_with_unit_gain():
    inv = DelayInverse(ZETA, WN, tau=0.08, lead=0.2).inverse()
    s, j, t0 = 0.5, 0.05, 40
    x = np.zeros((120, 1))
    x[t0:] = s
    unit = np.zeros((120, 1))
    unit[t0:] = 1.0
    # The filter sees a step of j on a history shifted by the excess s - j: that much arrives with the DC
    # gain (1) at once, the rest as the filter's own response to a step of j.
    expected = j * inv.filter(unit) + (s - j) * unit
    np.testing.assert_allclose(inv.filter(x, jump=j), expected, atol=1e-12)
    free = inv.filter(x)
    assert np.abs(free - x).max() > 5 * s  # unlimited, the inverse swings a step by more than 5x its size
    # Limited, the swing is that of a step of j: smaller by j / s.
    assert np.abs(inv.filter(x, jump=j) - x).max() == pytest.approx(j / s * np.abs(free - x).max(), rel=1e-9)
    inv.reset()
    np.testing.assert_array_equal(np.stack([inv.step(v, jump=j) for v in x]), inv.filter(x, jump=j))


def test_jump_limit_leaves_a_smooth_signal_alone():
    inv = DelayInverse(ZETA, WN, tau=0.08, lead=0.2).inverse()
    t = np.arange(300)[:, None] * DT
    # From rest with zero slope (the filter starts at rest): second difference at most (pi dt)^2 = 0.099.
    q = (1 - np.cos(2 * np.pi * 0.5 * t)) * np.array([[0.3, 1.0]])
    assert np.abs(np.diff(q, 2, axis=0)).max() < 0.1
    np.testing.assert_array_equal(inv.filter(q, jump=0.1), inv.filter(q))
    with pytest.raises(ValueError, match="order >= 2"):
        from estimators.delay import shift_excess

        shift_excess(np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1)), 0.1, 1.0)


def test_inverse_jump_option_acts_where_the_removal_set_switches_and_streams_like_batch(trained):
    base, test = trained.estimator, trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    raw_est = GracefulDegradationEstimator(
        base.lstm, base.tdfnn, base.normalizer, base.layout, cfg.replace_fields(delay_inverse=False)
    )
    y = test.y.copy()
    h = len(y) // 2
    y[h:, base.layout.slices()[0]] = np.nan  # a muscle's sensors all lost at once: always removed from h on
    free = est.estimate(test.u, y)
    limited = est.with_options(inverse_jump=0.01)
    out = limited.estimate(test.u, y)
    raw = raw_est.estimate(test.u, y).angles
    z = np.asarray(out.zeroed)
    switched = np.flatnonzero((z[1:] != z[:-1]).any(axis=-1)) + 1
    assert h in switched
    first = switched[0]
    np.testing.assert_array_equal(out.angles[:first], free.angles[:first])  # nothing changes before a switch
    swing = slice(h, h + 10)
    assert np.abs(out.angles - raw)[swing].max() < np.abs(free.angles - raw)[swing].max()
    limited.reset()
    stream = np.stack([limited.step(test.u[t], y[t]).angles for t in range(len(y))])
    np.testing.assert_allclose(stream, out.angles, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(est.with_options(inverse_jump=0.0).estimate(test.u, y).angles, free.angles)
    with pytest.raises(ValueError, match="inverse_jump must be a finite number >= 0"):
        est.with_options(inverse_jump=-0.1)
    with pytest.raises(ValueError, match="where must have shape"):
        est._inverse.filter(raw, jump=0.01, where=np.ones(3, bool))


def _numpy_direct_form(f: IIRFilter, x: np.ndarray, jump: float, marked: np.ndarray) -> np.ndarray:
    """The recursion as numpy array calls (the arithmetic of EstimatorBatch's vectorised step)."""
    px, py = np.repeat(x[0][None], f.order, 0), np.repeat(f.dc_gain * x[0][None], f.order, 0)
    out = np.empty_like(x)
    for t in range(len(x)):
        if jump > 0 and marked[t]:
            shift_excess(x[t], px, py, jump, f.dc_gain)
        out[t] = f.b[0] * x[t] + np.matmul(f.b[1:], px) - np.matmul(f.a[1:], py)
        px[1:], px[0] = px[:-1].copy(), x[t]
        py[1:], py[0] = py[:-1].copy(), out[t]
    return out


@pytest.mark.parametrize("jump", [0.0, 0.05])
def test_plain_float_recursion_is_numpys_bit_for_bit(jump):
    f = DelayInverse(ZETA, WN, tau=0.08, lead=0.2, cutoff_hz=3.0).inverse()
    rng = np.random.default_rng(11)
    x = np.cumsum(rng.normal(size=(700, 2)), axis=0)
    marked = rng.random(700) < 0.05
    want = _numpy_direct_form(f, x, jump, marked)
    np.testing.assert_array_equal(f.filter(x, jump=jump, where=marked), want)
    if jump > 0:  # and it is not trivially so: the marks moved the output
        assert not np.allclose(want, _numpy_direct_form(f, x, 0.0, marked), atol=1e-3)


def test_per_sample_jump_limits_are_the_marked_form_and_bad_ones_are_named():
    inv = DelayInverse(ZETA, WN, tau=0.08, lead=0.2).inverse()
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.normal(size=(200, 2)), axis=0)
    marked = rng.random(200) < 0.2
    np.testing.assert_array_equal(
        inv.filter(x, jump=np.where(marked, 0.05, 0.0)), inv.filter(x, jump=0.05, where=marked)
    )
    with pytest.raises(ValueError, match=r"jump must be a number >= 0 or \(200,\)"):
        inv.filter(x, jump=np.full(7, 0.05))
    with pytest.raises(ValueError, match="jump must be a number >= 0"):
        inv.filter(x, jump=-1.0)


def test_backoff_jump_acts_where_the_detector_backs_off_and_streams_like_batch(trained):
    base, test = trained.estimator, trained.test
    cfg = base.config.replace_fields(delay_inverse=True, inverse_tau=0.08, inverse_lead=0.2, meta_voting=True)
    est = GracefulDegradationEstimator(base.lstm, base.tdfnn, base.normalizer, base.layout, cfg)
    raw_est = GracefulDegradationEstimator(
        base.lstm, base.tdfnn, base.normalizer, base.layout, cfg.replace_fields(delay_inverse=False)
    )
    y = test.y.copy()
    h = len(y) // 2
    y[h : h + 40, :30] *= 1.6  # most sensors off at once: meta-voting cancels the removals (a back-off)
    free = est.estimate(test.u, y)
    cancelled = np.asarray(free.vote_cancelled, bool)
    assert cancelled[h : h + 40].any()
    first, onset = int(np.argmax(cancelled)), h + int(np.argmax(cancelled[h : h + 40]))
    limited = est.with_options(backoff_jump=0.01)
    out = limited.estimate(test.u, y)
    np.testing.assert_array_equal(out.angles[:first], free.angles[:first])  # nothing changes before a back-off
    raw = raw_est.estimate(test.u, y).angles
    swing = slice(onset, onset + 45)
    assert np.abs(out.angles - raw)[swing].max() < np.abs(free.angles - raw)[swing].max()
    limited.reset()
    stream = np.stack([limited.step(test.u[t], y[t]).angles for t in range(len(y))])
    np.testing.assert_allclose(stream, out.angles, rtol=1e-5, atol=1e-5)
    # Where a step both switches and backs off, the smaller limit applies.
    both = est.with_options(inverse_jump=0.05, backoff_jump=0.01)
    got = both._jump_limits(np.array([True, False, True, False]), np.array([True, True, False, False]))
    assert got.tolist() == [0.01, 0.01, 0.05, 0.0]
    with pytest.raises(ValueError, match="backoff_jump must be a finite number >= 0"):
        est.with_options(backoff_jump=-0.1)
