"""The stochastic LSTM: a healthy forward model from control inputs to sensor readings (paper §2.1.2).

From the control input u_t alone the network predicts, for every sensor, the mean mu_t and the log
variance ln sigma_t^2 of a healthy reading. It is trained with the Gaussian negative log-likelihood of
eq. 3, counted only after a warm-up of each training sequence (the LSTM starts from a zero state, and
the leg's and sensors' delays need about 3 s to wash the unknown initial state out, §2.4).
"""

from __future__ import annotations

import torch
from torch import nn


class StochasticLSTM(nn.Module):
    """LSTM layer(s) and a linear head to (mu, ln sigma^2) of every sensor, in normalised reading units.

    Internally the head predicts in each sensor's standardised units (``out_mean``, ``out_std``: the
    mean and spread of its healthy normalised training readings, set by the trainer). That keeps the
    head's targets O(1) whatever a sensor's baseline; the outputs are mapped back to normalised units,
    so ``mu = out_mean + out_std * head_mu`` and ``ln sigma^2 = 2 ln out_std + head_logvar``. The
    standardised log variance is clamped to ``[logvar_min, logvar_max]`` so that ``exp(-ln sigma^2)`` in
    the loss can neither overflow nor vanish; the defaults (-14, 6) allow sigma from 0.1 % to 20 times a
    sensor's healthy spread, far wider than any trained value.

    Args:
        n_inputs: Number of control inputs M.
        n_sensors: Number of sensors S.
        hidden_size: LSTM units per layer.
        num_layers: Stacked LSTM layers.
        logvar_min: Lower clamp of the standardised ln sigma^2.
        logvar_max: Upper clamp of the standardised ln sigma^2.
    """

    def __init__(
        self,
        n_inputs: int,
        n_sensors: int,
        hidden_size: int = 128,
        num_layers: int = 1,
        logvar_min: float = -14.0,
        logvar_max: float = 6.0,
    ) -> None:
        super().__init__()
        self.n_inputs, self.n_sensors = int(n_inputs), int(n_sensors)
        self.hidden_size, self.num_layers = int(hidden_size), int(num_layers)
        self.logvar_min, self.logvar_max = float(logvar_min), float(logvar_max)
        self.lstm = nn.LSTM(self.n_inputs, self.hidden_size, self.num_layers, batch_first=True)
        self.head = nn.Linear(self.hidden_size, 2 * self.n_sensors)
        self.register_buffer("out_mean", torch.zeros(self.n_sensors))
        self.register_buffer("out_std", torch.ones(self.n_sensors))
        # The normalisation the net was trained with (zeros: unknown), so an estimator can refuse a
        # different one instead of silently mis-scaling every prediction.
        self.register_buffer("trained_y_scale", torch.zeros(self.n_sensors))
        self.register_buffer("trained_u_mean", torch.zeros(self.n_inputs))
        self.register_buffer("trained_u_std", torch.zeros(self.n_inputs))

    def init_kwargs(self) -> dict:
        """Constructor arguments that rebuild this architecture."""
        return {
            "n_inputs": self.n_inputs,
            "n_sensors": self.n_sensors,
            "hidden_size": self.hidden_size,
            "num_layers": self.num_layers,
            "logvar_min": self.logvar_min,
            "logvar_max": self.logvar_max,
        }

    @torch.no_grad()
    def set_output_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the per-sensor standardisation of the head (normalised units)."""
        self.out_mean.copy_(torch.as_tensor(mean, dtype=self.out_mean.dtype))
        self.out_std.copy_(torch.as_tensor(std, dtype=self.out_std.dtype).clamp_min(1e-6))

    def decode(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Head output (..., 2S) to (mu, ln sigma^2) in normalised units."""
        head_mu, head_logvar = raw.split(self.n_sensors, dim=-1)
        mu = self.out_mean + self.out_std * head_mu
        logvar = head_logvar.clamp(self.logvar_min, self.logvar_max) + 2.0 * torch.log(self.out_std)
        return mu, logvar

    def forward(
        self, u: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Predict the healthy readings' distribution.

        Args:
            u: (B, T, M) standardised control inputs.
            state: LSTM (h, c), each (layers, B, hidden); None starts from zeros.

        Returns:
            mu (B, T, S), ln sigma^2 (B, T, S), both in normalised reading units, and the final state.
        """
        out, state = self.lstm(u, state)
        mu, logvar = self.decode(self.head(out))
        return mu, logvar, state


def stochastic_nll(
    mu: torch.Tensor,
    logvar: torch.Tensor,
    y: torch.Tensor,
    warmup: int = 0,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """The loss of eq. 3, L = mean_k( ln sigma^2 + (y - mu)^2 / sigma^2 ), averaged over t >= warmup.

    Args:
        mu: (B, T, S) predicted means.
        logvar: (B, T, S) predicted ln sigma^2.
        y: (B, T, S) target readings (same units as ``mu``).
        warmup: Steps at the start of every sequence that do not count (the paper's t >= 50 rule).
        valid: Optional (B, T, S) bool; False entries (missing or broken readings in real logs) do not
            count. Targets there may be NaN.

    Returns:
        The scalar mean over the counted entries (sensors, steps and sequences).
    """
    if mu.shape != y.shape or logvar.shape != y.shape:
        raise ValueError(f"mu {tuple(mu.shape)}, logvar {tuple(logvar.shape)} and y {tuple(y.shape)} differ")
    if not 0 <= warmup < y.shape[-2]:
        raise ValueError(f"warmup {warmup} must lie in [0, sequence length {y.shape[-2]})")
    mu, logvar, y = mu[..., warmup:, :], logvar[..., warmup:, :], y[..., warmup:, :]
    if valid is None:
        return (logvar + (y - mu) ** 2 * torch.exp(-logvar)).mean()
    valid = valid[..., warmup:, :]
    y = torch.where(valid, y, mu.detach())
    terms = logvar + (y - mu) ** 2 * torch.exp(-logvar)
    weight = valid.to(terms.dtype)
    return (terms * weight).sum() / weight.sum().clamp_min(1.0)


class FrozenLSTM:
    """A weight snapshot of an eval-mode :class:`StochasticLSTM` for one-step-at-a-time inference.

    ``nn.LSTM`` called on a single step costs about 0.15 ms of dispatch on a CPU; the same cell
    (PyTorch's gate order i, f, g, o) written as one matrix product and five pointwise ops costs a
    quarter of that. The snapshot is taken at construction: rebuild it after changing the weights.
    """

    def __init__(self, net: StochasticLSTM) -> None:
        with torch.no_grad():
            self.layers = []
            for k in range(net.num_layers):
                w_ih = getattr(net.lstm, f"weight_ih_l{k}")
                w_hh = getattr(net.lstm, f"weight_hh_l{k}")
                bias = getattr(net.lstm, f"bias_ih_l{k}") + getattr(net.lstm, f"bias_hh_l{k}")
                self.layers.append((torch.cat([w_ih, w_hh], dim=1).T.contiguous(), bias.clone()))
            self.head_w = net.head.weight.detach().clone()
            self.head_b = net.head.bias.detach().clone()
            self.out_mean = net.out_mean.clone()
            self.out_std = net.out_std.clone()
            self.log_var_offset = 2.0 * torch.log(net.out_std)
        self.n_sensors, self.hidden_size = net.n_sensors, net.hidden_size
        self.logvar_min, self.logvar_max = net.logvar_min, net.logvar_max

    def zero_state(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(h, c) of every layer at rest, each (1, hidden)."""
        return [(torch.zeros(1, self.hidden_size), torch.zeros(1, self.hidden_size)) for _ in self.layers]

    def step(
        self, x: torch.Tensor, state: list[tuple[torch.Tensor, torch.Tensor]]
    ) -> tuple[torch.Tensor, torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
        """One step: (1, M) standardised input -> mu (1, S), ln sigma^2 (1, S), new state."""
        new_state = []
        for (w, b), (h, c) in zip(self.layers, state, strict=True):
            i, f, g, o = torch.addmm(b, torch.cat([x, h], dim=1), w).chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            x = torch.sigmoid(o) * torch.tanh(c)
            new_state.append((x, c))
        raw = torch.nn.functional.linear(x, self.head_w, self.head_b)
        mu = self.out_mean + self.out_std * raw[:, : self.n_sensors]
        logvar = raw[:, self.n_sensors :].clamp(self.logvar_min, self.logvar_max) + self.log_var_offset
        return mu, logvar, new_state
