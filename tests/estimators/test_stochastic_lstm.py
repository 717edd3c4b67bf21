import math

import numpy as np
import pytest
import torch
from estimator_helpers import LAYOUT, synthetic_leg

from estimators import StochasticLSTM, get_config, stochastic_nll, train_lstm
from estimators.lstm import FrozenLSTM


def test_loss_matches_a_hand_computation_of_eq3():
    # One sequence, 3 steps, 2 sensors, warmup 1: only steps 1 and 2 count.
    mu = torch.tensor([[[0.0, 0.0], [1.0, 2.0], [0.5, -1.0]]])
    logvar = torch.tensor([[[0.0, 0.0], [0.0, math.log(4.0)], [math.log(0.25), 0.0]]])
    y = torch.tensor([[[9.0, 9.0], [2.0, 4.0], [1.0, 1.0]]])
    terms = [
        0.0 + (2.0 - 1.0) ** 2 / 1.0,  # t=1, k=0
        math.log(4.0) + (4.0 - 2.0) ** 2 / 4.0,  # t=1, k=1
        math.log(0.25) + (1.0 - 0.5) ** 2 / 0.25,  # t=2, k=0
        0.0 + (1.0 + 1.0) ** 2 / 1.0,  # t=2, k=1
    ]
    assert stochastic_nll(mu, logvar, y, warmup=1).item() == pytest.approx(sum(terms) / 4, rel=1e-6)


def test_only_steps_after_the_warmup_count():
    g = torch.Generator().manual_seed(0)
    mu, logvar, y = (torch.randn(4, 150, 6, generator=g) for _ in range(3))
    base = stochastic_nll(mu, logvar, y, warmup=50)
    early = y.clone()
    early[:, :50] += 100.0
    assert stochastic_nll(mu, logvar, early, warmup=50).item() == base.item()
    late = y.clone()
    late[:, 50] += 1.0
    assert stochastic_nll(mu, logvar, late, warmup=50).item() != base.item()


def test_invalid_targets_are_left_out():
    mu, logvar = torch.zeros(1, 2, 2), torch.zeros(1, 2, 2)
    y = torch.tensor([[[1.0, float("nan")], [2.0, 3.0]]])
    valid = torch.isfinite(y)
    expected = (1.0 + 4.0 + 9.0) / 3
    assert stochastic_nll(mu, logvar, y, valid=valid).item() == pytest.approx(expected)


def test_output_is_in_normalised_units_and_logvar_is_clamped():
    net = StochasticLSTM(4, 3, hidden_size=5, logvar_min=-2.0, logvar_max=1.0)
    net.set_output_stats(torch.tensor([0.8, 0.9, 1.0]), torch.tensor([0.1, 0.2, 0.3]))
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.copy_(torch.tensor([1.0, 0.0, -1.0, 5.0, -9.0, 0.5]))
    mu, logvar, (h, c) = net(torch.randn(2, 7, 4))
    assert mu.shape == logvar.shape == (2, 7, 3) and h.shape == c.shape == (1, 2, 5)
    assert torch.allclose(mu[0, 0], torch.tensor([0.9, 0.9, 0.7]))
    std = torch.tensor([0.1, 0.2, 0.3])
    assert torch.allclose(logvar[0, 0], torch.tensor([1.0, -2.0, 0.5]) + 2 * torch.log(std))


def test_same_seed_same_weights_and_other_seed_other_weights():
    cfg = get_config("tiny").replace_fields(lstm_epochs=1, lstm_hidden=8)
    data = synthetic_leg(400, seed=5)

    def weights(seed):
        res = train_lstm(data.u, data.y, LAYOUT, cfg, seed=seed, progress=False)
        return torch.cat([p.flatten() for p in res.model.state_dict().values()])

    assert torch.equal(weights(3), weights(3))
    assert not torch.equal(weights(3), weights(4))


def test_training_rejects_bad_inputs():
    data = synthetic_leg(300, seed=5)
    cfg = get_config("tiny")
    with pytest.raises(ValueError, match=r"shape \(T, 40\)"):
        train_lstm(data.u, data.y[:, :30], LAYOUT, cfg, progress=False)
    u = data.u.copy()
    u[3, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        train_lstm(u, data.y, LAYOUT, cfg, progress=False)
    with pytest.raises(ValueError, match="seq_len"):
        train_lstm(data.u[:50], data.y[:50], LAYOUT, cfg, progress=False)


@pytest.mark.parametrize("layers", [1, 2])
def test_one_step_cell_equals_the_sequence_lstm(layers):
    torch.manual_seed(0)
    net = StochasticLSTM(4, 6, hidden_size=12, num_layers=layers).eval()
    net.set_output_stats(torch.rand(6) + 0.5, torch.rand(6) * 0.1 + 0.01)
    u = torch.randn(1, 40, 4)
    with torch.no_grad():
        mu, logvar, _ = net(u)
        cell, state, steps = FrozenLSTM(net), None, []
        state = cell.zero_state()
        for t in range(40):
            m, lv, state = cell.step(u[:, t], state)
            steps.append((m, lv))
    torch.testing.assert_close(torch.cat([s[0] for s in steps]), mu[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(torch.cat([s[1] for s in steps]), logvar[0], rtol=1e-5, atol=1e-5)
