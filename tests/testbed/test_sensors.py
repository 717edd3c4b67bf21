"""Sensor chain against analytic numbers: strain, 2nd-order delay, resistance, noise, filter, seeding."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from testbed.models import load_model
from testbed.recording import Recording
from testbed.sensors import (
    SensorArray,
    SensorError,
    SensorParams,
    add_sensors,
    check_counts,
    delay_response,
    draw_coefficients,
    filter_readings,
    sensor_length,
    strain,
)

MUSCLES = ("RF", "LB", "VI", "SB")
L_MIN = np.array([0.40, 0.38, 0.22, 0.23])
COUNTS = (10,) * 4
QUIET = SensorParams(noise=0.0)
K = 10


def sinusoid_lengths(n_steps: int, k: int = K, amplitude: float = 0.06) -> np.ndarray:
    """(T, K, M) lengths sweeping l_min .. l_min + 2·amplitude at a different rate per muscle."""
    t = (np.arange(n_steps * k) + 1) / (10.0 * k)
    freq = np.array([0.31, 0.47, 0.23, 0.61])
    lengths = L_MIN + amplitude * (1 - np.cos(2 * np.pi * freq * t[:, None] + np.arange(4)))
    return lengths.reshape(n_steps, k, 4)


def make_recording(lengths_fine: np.ndarray, model: str = "original", muscles=MUSCLES, l_min=L_MIN) -> Recording:
    n = lengths_fine.shape[0]
    m = len(muscles)
    return Recording(
        model=model,
        dt=0.1,
        muscles=tuple(muscles),
        joints=("knee",),
        time=(np.arange(n) + 1) * 0.1,
        u=np.zeros((n, m)),
        angles=np.zeros((n, 1)),
        velocities=np.zeros((n, 1)),
        lengths=lengths_fine[:, -1],
        length_rates=np.zeros((n, m)),
        lengths_fine=lengths_fine,
        meta={"l_min": [float(x) for x in l_min]},
    )


def ramp_step_response(t: np.ndarray, zeta: float, omega_n: float, h: float) -> np.ndarray:
    """Analytic response of eq. 5 to an input rising linearly 0 → 1 over [0, h] and held (FOH of a step)."""
    sigma = zeta * omega_n
    wd = omega_n * np.sqrt(1 - zeta**2)
    d = sigma**2 + wd**2

    def integral_of_step(x: np.ndarray) -> np.ndarray:
        x = np.maximum(x, 0.0)
        ic = (sigma - np.exp(-sigma * x) * (sigma * np.cos(wd * x) - wd * np.sin(wd * x))) / d
        is_ = (wd - np.exp(-sigma * x) * (sigma * np.sin(wd * x) + wd * np.cos(wd * x))) / d
        return x - ic - sigma / wd * is_

    return (integral_of_step(t) - integral_of_step(t - h)) / h


def step_response(t: np.ndarray, zeta: float, omega_n: float) -> np.ndarray:
    sigma, wd = zeta * omega_n, omega_n * np.sqrt(1 - zeta**2)
    return 1 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t))


# ------------------------------------------------------------------------------------------ layout
def test_sensors_sit_on_their_muscles_in_contiguous_blocks():
    array = SensorArray(("A", "B", "C"), (3, 5, 2), [0.2, 0.2, 0.2], seed=0)
    assert array.n_sensors == 10 and array.n_muscles == 3 and array.counts == (3, 5, 2)
    np.testing.assert_array_equal(array._mos, [0, 0, 0, 1, 1, 1, 1, 1, 2, 2])
    assert load_model("rflb").sensor_counts == (20, 20)
    assert sum(load_model("six_muscle").sensor_counts) == 60


@pytest.mark.parametrize(
    ("muscles", "counts", "message"),
    [
        (("A", "B"), (3,), "2 muscles"),
        (("A", "A"), (3, 3), "unique"),
        (("A", "B"), (3, 0), "'B'"),
        (("A",), (2.5,), "int"),
        ((), (), "at least one"),
    ],
)
def test_sensor_counts_reject_bad_input(muscles, counts, message):
    with pytest.raises(SensorError, match=message):
        check_counts(muscles, counts)


def test_params_validate():
    with pytest.raises(SensorError, match="spread"):
        SensorParams(spread=1.5)
    with pytest.raises(SensorError, match="Nyquist"):
        SensorParams(cutoff=6.0)
    with pytest.raises(SensorError, match="noise"):
        SensorParams(noise=-0.1)


# ------------------------------------------------------------------------------------------ strain
def test_strain_is_never_negative_over_any_length_above_l_min():
    rng = np.random.default_rng(0)
    lengths = L_MIN + rng.uniform(0.0, 0.40, size=(100_000, 4))  # far past the ~0.12 m range of motion
    lengths[0] = L_MIN  # the shortest length itself
    eps = strain(sensor_length(lengths, L_MIN))
    p = SensorParams()
    assert eps.min() >= 100 * p.prestrain / p.rest_length - 1e-12  # 5 %, never slack
    np.testing.assert_allclose(eps[0], 5.0, rtol=1e-12)
    # ... and at the end of the chain the resistance never goes below the baseline (noise off).
    array = SensorArray(MUSCLES, COUNTS, L_MIN, seed=1, params=QUIET)
    out = array.simulate(sinusoid_lengths(300, amplitude=0.06))
    assert (out.raw >= array.coefficients.r_baseline - 1e-12).all()


def test_lengths_below_l_min_nan_and_wrong_shapes_are_clear_errors():
    array = SensorArray(MUSCLES, COUNTS, L_MIN, seed=1)
    lengths = sinusoid_lengths(20)
    within = lengths.copy()
    within[5, 3, 2] = L_MIN[2] - 0.5 * SensorParams().length_tolerance  # soft joint limit: allowed
    array.simulate(within)
    below = lengths.copy()
    below[5, 3, 2] = L_MIN[2] - 0.01
    with pytest.raises(SensorError, match="muscle VI .* below its shortest length"):
        array.simulate(below)
    nan = lengths.copy()
    nan[7, 0, 1] = np.nan
    with pytest.raises(SensorError, match="NaN"):
        array.simulate(nan)
    with pytest.raises(SensorError, match=r"expected \(T, K, 4\)"):
        array.simulate(lengths[:, -1])
    with pytest.raises(SensorError, match=r"expected \(4,\)"):
        SensorArray(MUSCLES, COUNTS, L_MIN[:3], seed=1)
    with pytest.raises(SensorError, match=r"expected \(4,\)"):
        array.reset(L_MIN[:2])
    with pytest.raises(SensorError, match="before step"):
        SensorArray(MUSCLES, COUNTS, L_MIN, seed=1).step(lengths[0])
    array.reset(L_MIN)
    with pytest.raises(SensorError, match=r"expected \(K, 4\)"):
        array.step(lengths[0, 0])
    with pytest.raises(SensorError, match="NaN"):
        array.step(nan[7])
    with pytest.raises(SensorError, match="seed"):
        SensorArray(MUSCLES, COUNTS, L_MIN, seed=-3)


# ------------------------------------------------------------------------------------------- delay
def test_fine_step_response_is_the_analytic_second_order_response():
    p = SensorParams()
    h, n = 0.01, 1200
    zeta = np.array([p.zeta, 0.25, 0.37])
    omega = np.array([p.omega_n, 2.9, 4.3])
    y = delay_response(np.ones((n, 3)), np.zeros(3), zeta, omega, h)
    t = (np.arange(n) + 1) * h
    for s in range(3):
        np.testing.assert_allclose(y[:, s], ramp_step_response(t, zeta[s], omega[s], h), rtol=0, atol=1e-10)

    # Classic step-response numbers for the nominal sensor (the FOH ramp shifts the step by h/2).
    z, w = p.zeta, p.omega_n
    wd = w * np.sqrt(1 - z**2)
    y0 = y[:, 0]
    overshoot = np.exp(-np.pi * z / np.sqrt(1 - z**2))
    assert overshoot == pytest.approx(0.3607, abs=1e-4)
    assert y0.max() - 1 == pytest.approx(overshoot, abs=1e-4)
    assert abs(t[np.argmax(y0)] - (np.pi / wd + h / 2)) <= h / 2 + 1e-9
    dense = np.arange(0, 12, 1e-4)
    settling = dense[np.flatnonzero(np.abs(step_response(dense, z, w) - 1) > 0.02)[-1]]
    settling_fine = t[np.flatnonzero(np.abs(y0 - 1) > 0.02)[-1]]
    assert abs(settling_fine - (settling + h / 2)) <= h
    envelope = np.exp(-z * w * (t - h)) / np.sqrt(1 - z**2)
    assert (np.abs(y0 - 1) <= envelope + 1e-12).all()


def test_chain_step_response_through_resistance_at_10_hz():
    array = SensorArray(("SB",), (1,), [0.25], seed=4, params=QUIET)
    c = array.coefficients
    n = 80
    lengths = np.full((n, K, 1), 0.25 + 0.05)  # step of +0.05 m at t = 0 from l_min
    out = array.simulate(lengths, lengths0=[0.25])
    eps0, eps1 = 5.0, 5.0 + 100 * 0.05 / 0.20
    t = (np.arange(n) + 1) * 0.1
    eps_d = eps0 + (eps1 - eps0) * ramp_step_response(t, c.zeta[0], c.omega_n[0], 0.01)
    expected = c.b_quad[0] * eps_d**2 + c.r_baseline[0]
    np.testing.assert_allclose(out.raw[:, 0], expected, rtol=1e-9)


def test_sinusoid_gain_and_phase_match_the_analytic_frequency_response():
    array = SensorArray(("RF",), (12,), [0.40], seed=9, params=QUIET)
    c = array.coefficients
    f, n = 0.5, 400
    t_fine = (np.arange(n * K) + 1) / 100.0
    lengths = (0.40 + 0.05 + 0.02 * np.sin(2 * np.pi * f * t_fine)).reshape(n, K, 1)  # ε = 30 ± 10 %
    out = array.simulate(lengths, lengths0=[0.45])
    eps_d = np.sqrt((out.raw - c.r_baseline) / c.b_quad)
    t = (np.arange(n) + 1) * 0.1
    keep = t > 20.0  # transient e^{-ζω t} gone
    basis = np.column_stack([np.ones(keep.sum()), np.sin(2 * np.pi * f * t[keep]), np.cos(2 * np.pi * f * t[keep])])
    coef, *_ = np.linalg.lstsq(basis, eps_d[keep], rcond=None)
    gain = np.hypot(coef[1], coef[2]) / 10.0
    phase = np.arctan2(coef[2], coef[1])
    w = 2 * np.pi * f
    h_jw = c.omega_n**2 / (c.omega_n**2 - w**2 + 2j * c.zeta * c.omega_n * w)
    np.testing.assert_allclose(coef[0], 30.0, rtol=1e-6)
    np.testing.assert_allclose(gain, np.abs(h_jw), rtol=5e-4)
    np.testing.assert_allclose(phase, np.angle(h_jw), atol=1e-3)


# ------------------------------------------------------------------------------------ noise, seeds
def test_noise_is_gaussian_with_std_0_4_percent_of_the_resistance():
    n = 2000
    lengths = np.broadcast_to(L_MIN + 0.05, (n, K, 4)).copy()
    clean = SensorArray(MUSCLES, COUNTS, L_MIN, seed=2, params=QUIET).simulate(lengths).raw
    noisy = SensorArray(MUSCLES, COUNTS, L_MIN, seed=2).simulate(lengths).raw
    rel = noisy / clean - 1
    count = rel.size
    assert abs(rel.std() / 0.004 - 1) < 4 / np.sqrt(2 * count)
    assert abs(rel.mean()) < 4 * 0.004 / np.sqrt(count)
    per_sensor = rel.std(axis=0)
    assert (np.abs(per_sensor / 0.004 - 1) < 4 / np.sqrt(2 * n)).all()
    kurtosis = np.mean((rel / rel.std()) ** 4)
    assert kurtosis == pytest.approx(3.0, abs=0.1)


def test_each_sensor_has_its_own_parameters_within_20_percent():
    p = SensorParams()
    c = draw_coefficients(40, seed=11)
    for name in ("b_quad", "zeta", "omega_n", "r_baseline"):
        factor = getattr(c, name) / getattr(p, name)
        assert ((factor >= 0.8) & (factor <= 1.2)).all(), name
        assert np.unique(factor).size == 40, name
        assert factor.min() < 0.86 and factor.max() > 1.14, name  # the draw spans the ±20 % range
    matrix = np.corrcoef(np.stack([c.b_quad, c.zeta, c.omega_n, c.r_baseline]))
    assert np.abs(matrix - np.eye(4)).max() < 0.5  # drawn independently
    # Sensor k keeps its values however many sensors the leg has; another seed is another leg.
    np.testing.assert_array_equal(draw_coefficients(10, seed=11).zeta, c.zeta[:10])
    assert not np.allclose(draw_coefficients(40, seed=12).zeta, c.zeta)


def test_same_seed_same_arrays_and_length_does_not_change_the_sensors():
    lengths = sinusoid_lengths(500)
    a = SensorArray(MUSCLES, COUNTS, L_MIN, seed=5).simulate(lengths)
    b = SensorArray(MUSCLES, COUNTS, L_MIN, seed=5).simulate(lengths)
    np.testing.assert_array_equal(a.raw, b.raw)
    np.testing.assert_array_equal(a.readings, b.readings)
    short = SensorArray(MUSCLES, COUNTS, L_MIN, seed=5).simulate(lengths[:200])
    np.testing.assert_array_equal(short.raw, a.raw[:200])  # a longer recording only adds samples
    other_leg = SensorArray(MUSCLES, COUNTS, L_MIN, seed=6).simulate(lengths)
    assert not np.allclose(other_leg.raw, a.raw)
    trial = SensorArray(MUSCLES, COUNTS, L_MIN, seed=5, params=QUIET)
    np.testing.assert_array_equal(
        trial.simulate(lengths, noise_seed=1).raw, trial.simulate(lengths, noise_seed=2).raw
    )  # without noise the trials' seeds change nothing: same sensors
    fresh = SensorArray(MUSCLES, COUNTS, L_MIN, seed=5).simulate(lengths, noise_seed=1)
    assert not np.array_equal(fresh.raw, a.raw)


def test_streaming_equals_batch():
    lengths = sinusoid_lengths(300)
    array = SensorArray(MUSCLES, COUNTS, L_MIN, seed=8)
    batch = array.simulate(lengths, noise_seed=3)
    array.reset(lengths[0, 0], noise_seed=3)
    steps = [array.step(block) for block in lengths]
    raw = np.array([r for r, _ in steps])
    filtered = np.array([f for _, f in steps])
    np.testing.assert_allclose(raw, batch.raw, rtol=0, atol=1e-9)
    np.testing.assert_allclose(filtered, batch.readings, rtol=0, atol=1e-9)
    assert not array.fault_mask.any()
    # a batch run does not disturb the streaming state, and a reset starts over
    array.simulate(lengths[:50])
    array.reset(lengths[0, 0], noise_seed=3)
    np.testing.assert_array_equal(array.step(lengths[0])[0], raw[0])


# ------------------------------------------------------------------------------------------ filter
def test_filter_is_causal_without_startup_transient_and_cuts_at_3_hz():
    const = np.full((50, 3), 42.0)
    np.testing.assert_allclose(filter_readings(const), const, rtol=1e-12)
    np.testing.assert_array_equal(filter_readings(np.zeros((30, 2))), 0.0)

    rng = np.random.default_rng(0)
    raw = 30 + rng.standard_normal((200, 4))
    changed = raw.copy()
    changed[100:] += 50.0
    np.testing.assert_array_equal(filter_readings(raw)[:100], filter_readings(changed)[:100])

    t = np.arange(2000) / 10.0
    for freq, gain in ((3.0, 1 / np.sqrt(2)), (0.05, 1.0)):
        y = filter_readings(np.sin(2 * np.pi * freq * t))[500:]
        amplitude = np.sqrt(2 * np.mean(y**2))
        assert amplitude == pytest.approx(gain, rel=2e-3), freq
    b, a = scipy.signal.butter(2, 3.0, fs=10.0)
    assert (len(b), len(a)) == (3, 3)

    with pytest.raises(SensorError, match="NaN"):
        filter_readings(np.array([1.0, np.nan]))
    with pytest.raises(SensorError, match=r"expected \(T,\) or \(T, S\)"):
        filter_readings(np.zeros((2, 2, 2)))


# --------------------------------------------------------------------------------------- recording
def test_add_sensors_fills_the_recording(tmp_path):
    rec = make_recording(sinusoid_lengths(120))
    out = add_sensors(rec, seed=3)
    assert out.sensor_counts == (10,) * 4 and out.n_sensors == 40
    assert out.raw.shape == out.readings.shape == out.fault_mask.shape == (120, 40)
    assert not out.fault_mask.any()
    np.testing.assert_array_equal(out.readings, filter_readings(out.raw))
    direct = SensorArray(MUSCLES, COUNTS, L_MIN, seed=3).simulate(rec.lengths_fine)
    np.testing.assert_array_equal(out.raw, direct.raw)
    assert out.meta["sensors"]["seed"] == 3 and out.meta["sensors"]["l_min"] == list(L_MIN)
    loaded = Recording.load(out.save(tmp_path / "rec.npz"))
    np.testing.assert_array_equal(loaded.raw, out.raw)
    assert loaded.meta["sensors"] == out.meta["sensors"]

    rflb = make_recording(sinusoid_lengths(10)[..., :2], model="rflb", muscles=("RF", "LB"), l_min=L_MIN[:2])
    assert add_sensors(rflb, seed=1).sensor_counts == (20, 20)
    bare = rec.replace(meta={})
    with pytest.raises(SensorError, match="l_min"):
        add_sensors(bare, seed=1)
    assert add_sensors(bare, seed=3, l_min=L_MIN, counts=2).sensor_counts == (2,) * 4
    with pytest.raises(SensorError, match="dt"):
        add_sensors(rec, seed=3, params=dataclasses.replace(SensorParams(), sample_rate=20.0))


def test_healthy_twin_goes_on_without_the_faults_on_the_same_noise():
    from testbed.faults import FaultSchedule
    from testbed.sensors import SensorConfig

    spec = load_model("original")
    arr = SensorConfig(seed=3, counts=spec.sensor_counts, l_min=spec.l_min).array(spec.muscle_names)
    lengths = spec.l_min + 0.01 + 0.005 * np.sin(np.linspace(0, 6, 40 * 10))[:, None]
    blocks = lengths.reshape(40, 10, -1)
    with pytest.raises(SensorError, match="reset"):
        arr.healthy_twin()
    arr.reset(lengths[0], FaultSchedule([(1.0, "offset", 0.5)]), fault_seed=1, noise_seed=9)
    clean = SensorConfig(seed=3, counts=spec.sensor_counts, l_min=spec.l_min).array(spec.muscle_names)
    clean.reset(lengths[0], noise_seed=9)
    for b in blocks[:5]:
        arr.step(b), clean.step(b)
    twin = arr.healthy_twin()
    for b in blocks[5:]:
        faulty, a, c = arr.step(b)[1], twin.step(b)[1], clean.step(b)[1]
        np.testing.assert_array_equal(a, c)
    assert arr.fault_mask.any() and not np.array_equal(faulty, a)
    with pytest.raises(SensorError, match="fault acts"):
        arr.healthy_twin()
