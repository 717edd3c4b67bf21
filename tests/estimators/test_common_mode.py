"""Common-mode rejection in the anomaly test (beyond the paper)."""

import numpy as np

from estimators.detection import common_mode, process_readings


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
