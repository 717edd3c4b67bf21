"""Common-mode rejection in the anomaly test (beyond the paper)."""

import numpy as np

from estimators.detection import common_mode, consensus_mode, process_readings


# --------------------------------------------------------------------------- common-mode rejection
def test_common_mode_removes_a_shared_prediction_error_but_not_faults():
    groups = [slice(0, 10), slice(10, 20)]
    mu, sigma = np.full((1, 20), 1.0, np.float32), np.full((1, 20), 0.01, np.float32)
    z = np.zeros((1, 20), np.float32)
    z[0, :10] = 4.0  # muscle 0: the LSTM is off by 4 sigma on every sensor (a model error)
    z[0, 3] = 50.0  # ... and sensor 3 also has a real offset
    z[0, 10:17] = -100.0  # muscle 1: seven sensors lost, three healthy
    np.testing.assert_allclose(common_mode(z, groups, gate=6.0)[0], [4.0] * 10 + [0.0] * 10)
    y = mu + z * sigma
    paper = process_readings(y, mu, sigma)
    gated = process_readings(y, mu, sigma, groups=groups, consensus_gate=6.0)
    assert paper.zeroed[0].tolist() == [True] * 17 + [False] * 3  # the paper's test flags muscle 0 whole
    assert gated.zeroed[0].tolist() == [i == 3 or 10 <= i < 17 for i in range(20)]


def test_common_mode_needs_three_plausible_sensors():
    z = np.array([[8.0, 9.0, 1.0, 2.0, 50.0]], np.float32)  # only two below the gate of 6
    assert common_mode(z, [slice(0, 5)], gate=6.0).tolist() == [[0.0] * 5]
    z = np.array([[1.0, 2.0, 3.0, 50.0, -70.0]], np.float32)
    assert common_mode(z, [slice(0, 5)], gate=6.0).tolist() == [[2.0] * 5]


# ------------------------------------------------------------------------------- consensus vote
def test_consensus_is_not_dragged_by_half_a_muscle_failing_alike():
    # Measured on six_muscle's IL: lost sensors sit only ~8.5 sigma low, inside the median's gate of 10,
    # and pull the median to -3.9, so all ten get flagged. The vote ties 5-5 and takes the cluster
    # nearest the LSTM's prediction.
    z = np.array([[-8.3, 0.5, -8.4, -9.0, -9.6, 0.8, 0.7, 0.9, 0.9, -8.6]], np.float32)
    g = [slice(0, 10)]
    assert common_mode(z, g, gate=10.0)[0, 0] == np.float32((-8.3 + 0.5) / 2)
    assert consensus_mode(z, g, width=3.0, prior=4.0)[0, 0] == np.float32(0.8)
    mu, sigma = np.ones((1, 10), np.float32), np.full((1, 10), 0.01, np.float32)
    out = process_readings(mu + z * sigma, mu, sigma, groups=g, consensus_gate=1000.0, common_mode_method="consensus")
    assert out.zeroed[0].tolist() == [v < -5 for v in z[0]]


def test_consensus_follows_a_large_model_error_and_ignores_non_finite_votes():
    z = np.full((1, 10), 120.0, np.float32)
    z[0, 2], z[0, 7] = np.nan, 500.0  # a NaN reading and one real outlier
    cm = consensus_mode(z, [slice(0, 10)], width=3.0, prior=4.0)
    assert cm[0].tolist() == [120.0] * 10
    # The median's gate would leave this model error in and flag every sensor.
    assert common_mode(np.nan_to_num(z), [slice(0, 10)], gate=10.0)[0, 0] == 0.0


def test_consensus_prior_trades_votes_against_distance():
    # Six sensors agree at +5 sigma, four at 0: with a prior of 4 sigma per vote the six win (6 - 5/4 > 4),
    # with a prior of 1 the four do (6 - 5 < 4); fewer than three supporters give no common mode.
    z = np.array([[5.0, 5.2, 4.9, 5.1, 5.0, 5.3, 0.0, 0.1, -0.1, 0.2]], np.float32)
    g = [slice(0, 10)]
    assert consensus_mode(z, g, width=3.0, prior=4.0)[0, 0] == np.float32(5.05)
    assert consensus_mode(z, g, width=3.0, prior=1.0)[0, 0] == np.float32(0.05)
    sparse = np.array([[0.0, 10.0, 20.0, 30.0, 40.0]], np.float32)
    assert consensus_mode(sparse, [slice(0, 5)], width=3.0, prior=4.0).tolist() == [[0.0] * 5]


def test_consensus_handles_unequal_groups_like_equal_ones():
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, (50, 12)).astype(np.float32)
    z[:, :3] += 40.0
    equal = consensus_mode(z, [slice(0, 6), slice(6, 12)], width=3.0, prior=4.0)
    split = np.concatenate(
        [consensus_mode(z[:, :6], [slice(0, 6)], 3.0, 4.0), consensus_mode(z[:, 6:], [slice(0, 6)], 3.0, 4.0)], axis=1
    )
    np.testing.assert_array_equal(equal, split)
    uneven = consensus_mode(z, [slice(0, 5), slice(5, 12)], width=3.0, prior=4.0)
    np.testing.assert_array_equal(uneven[:, :5], consensus_mode(z[:, :5], [slice(0, 5)], 3.0, 4.0))
