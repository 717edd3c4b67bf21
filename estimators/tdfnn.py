"""The time-delay feed-forward network for proprioception (paper §2.1.3, §2.4).

Input: the last ``window`` processed steps of all sensors (normalised readings, flagged ones zeroed).
Each step of each muscle goes through its own 1-D convolution across that muscle's sensors (kernel 3,
stride 1, 3 output channels), batch normalisation and max pooling (size 3, stride 3); every step's and
every muscle's pooled features are concatenated and fed to fully connected ReLU layers (3 x 500) and a
linear output of all joint angles.

The per-step features depend on that step's row alone, which is what lets the streaming estimator
compute them once per step and keep them in a ring buffer (:meth:`TDFNN.step_features`,
:meth:`TDFNN.head`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from estimators.layout import SensorLayout


class MuscleConv(nn.Module):
    """Convolution, batch norm and max pooling for all muscles that have the same number of sensors.

    The muscles share nothing: a grouped convolution (one group per muscle) gives each its own kernels
    and each (muscle, channel) its own batch-norm statistics, in one call instead of one per muscle.

    Args:
        sensor_index: (G, c) sensor columns of the G muscles of this group.
        channels: Output channels per muscle.
        kernel_size: Convolution kernel size across sensors.
        pool_size: Max-pooling size and stride.
    """

    def __init__(self, sensor_index: np.ndarray, channels: int, kernel_size: int, pool_size: int) -> None:
        super().__init__()
        index = torch.as_tensor(np.asarray(sensor_index), dtype=torch.long)
        n_muscles, n_sensors = index.shape
        self.register_buffer("index", index, persistent=False)
        self.conv = nn.Conv1d(n_muscles, n_muscles * channels, kernel_size, stride=1, groups=n_muscles)
        self.bn = nn.BatchNorm1d(n_muscles * channels)
        self.pool = nn.MaxPool1d(pool_size, stride=pool_size)
        self.conv_length = n_sensors - kernel_size + 1
        self.pooled_length = (self.conv_length - pool_size) // pool_size + 1
        self.n_features = n_muscles * channels * self.pooled_length

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        """(N, S) processed rows to (N, n_features)."""
        x = rows[:, self.index]  # (N, G, c)
        return self.pool(self.bn(self.conv(x))).flatten(1)


class TDFNN(nn.Module):
    """Per-muscle convolution and pooling over each step of a window, then fully connected layers.

    Args:
        layout: The sensor layout (anything :meth:`SensorLayout.coerce` accepts).
        n_outputs: Number of joint angles J.
        window: Steps per input window.
        hidden: Widths of the fully connected ReLU layers.
        conv_channels: Convolution output channels per muscle.
        kernel_size: Convolution kernel size across a muscle's sensors.
        pool_size: Max-pooling size and stride.
        sensor_dropout: In training mode, each sensor of each window is zeroed with this probability
            before the convolution (a whole sensor for the whole window, like a masked sensor). The
            survivors are not rescaled: 0 means "no reading", and healthy readings must keep their scale.
        linear_skip: Add a linear map of the window's pooled features to the output, beside the
            fully connected layers (a ridge-like path that can learn the linear filter inverting the
            sensors' delay; the MLP then models what is left).

    Raises:
        ValueError: If a muscle has too few sensors for one pooled output (kernel + pool - 1).
    """

    def __init__(
        self,
        layout: object,
        n_outputs: int,
        *,
        window: int = 20,
        hidden: Sequence[int] = (500, 500, 500),
        conv_channels: int = 3,
        kernel_size: int = 3,
        pool_size: int = 3,
        sensor_dropout: float = 0.0,
        linear_skip: bool = False,
    ) -> None:
        super().__init__()
        self.layout = SensorLayout.coerce(layout)
        self.n_outputs, self.window = int(n_outputs), int(window)
        self.hidden = tuple(int(h) for h in hidden)
        self.conv_channels, self.kernel_size, self.pool_size = (
            int(conv_channels),
            int(kernel_size),
            int(pool_size),
        )
        self.sensor_dropout = float(sensor_dropout)
        need = self.kernel_size + self.pool_size - 1
        for muscle, count in zip(self.layout.muscles, self.layout.counts, strict=True):
            if count < need:
                raise ValueError(
                    f"muscle {muscle} has {count} sensors; kernel {self.kernel_size} and pool "
                    f"{self.pool_size} need at least {need}"
                )
        slices = self.layout.slices()
        by_count: dict[int, list[int]] = {}
        for i, c in enumerate(self.layout.counts):
            by_count.setdefault(c, []).append(i)
        self.groups = nn.ModuleList(
            MuscleConv(
                np.stack([np.arange(slices[i].start, slices[i].stop) for i in muscles]),
                self.conv_channels,
                self.kernel_size,
                self.pool_size,
            )
            for muscles in by_count.values()
        )
        self.features_per_step = sum(g.n_features for g in self.groups)
        layers: list[nn.Module] = []
        width = self.window * self.features_per_step
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, self.n_outputs))
        self.mlp = nn.Sequential(*layers)
        self.linear_skip = bool(linear_skip)
        self.skip = nn.Linear(self.window * self.features_per_step, self.n_outputs) if self.linear_skip else None
        self.register_buffer("out_mean", torch.zeros(self.n_outputs))
        self.register_buffer("out_std", torch.ones(self.n_outputs))
        # The reading scales the net was trained with (zeros: unknown); see GracefulDegradationEstimator.
        self.register_buffer("trained_y_scale", torch.zeros(self.layout.n_sensors))

    def init_kwargs(self) -> dict:
        """Constructor arguments that rebuild this architecture (layout as a dict)."""
        return {
            "layout": self.layout.to_dict(),
            "n_outputs": self.n_outputs,
            "window": self.window,
            "hidden": list(self.hidden),
            "conv_channels": self.conv_channels,
            "kernel_size": self.kernel_size,
            "pool_size": self.pool_size,
            "sensor_dropout": self.sensor_dropout,
            **({"linear_skip": True} if self.linear_skip else {}),  # absent: loadable by older readers
        }

    @torch.no_grad()
    def set_output_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the standardisation of the outputs (angle units)."""
        self.out_mean.copy_(torch.as_tensor(mean, dtype=self.out_mean.dtype))
        self.out_std.copy_(torch.as_tensor(std, dtype=self.out_std.dtype).clamp_min(1e-6))

    def drop_sensors(self, x: torch.Tensor) -> torch.Tensor:
        """Sensor dropout on a (B, W, S) batch: whole sensors zeroed for whole windows (training only)."""
        if not self.training or self.sensor_dropout <= 0.0:
            return x
        keep = torch.rand(x.shape[0], 1, x.shape[2], device=x.device) >= self.sensor_dropout
        return x * keep.to(x.dtype)

    def step_features(self, rows: torch.Tensor) -> torch.Tensor:
        """(N, S) processed rows to (N, features_per_step) pooled convolution features."""
        return torch.cat([g(rows) for g in self.groups], dim=1) if len(self.groups) > 1 else self.groups[0](rows)

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, window * features_per_step) time-ordered features to (B, J) angles."""
        out = self.mlp(features)
        if self.skip is not None:
            out = out + self.skip(features)
        return self.out_mean + self.out_std * out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, window, S) processed windows (oldest step first) to (B, J) joint angles."""
        if x.ndim != 3 or x.shape[1] != self.window or x.shape[2] != self.layout.n_sensors:
            raise ValueError(
                f"TDFNN input must have shape (batch, {self.window}, {self.layout.n_sensors}), got {tuple(x.shape)}"
            )
        x = self.drop_sensors(x)
        b = x.shape[0]
        feats = self.step_features(x.reshape(b * self.window, x.shape[2]))
        return self.head(feats.reshape(b, self.window * self.features_per_step))


def window_index(n_steps: int, window: int) -> np.ndarray:
    """(T, window) row indices of each step's window, oldest first.

    Decision: before a full window exists (t < window - 1) the window is padded by repeating the first
    processed row, as if the leg had rested in its first observed state; the streaming estimator does
    the same, so batch and streaming agree from the first step.
    """
    idx = np.arange(n_steps)[:, None] - (window - 1) + np.arange(window)[None, :]
    return np.clip(idx, 0, None)


class FrozenTDFNN:
    """A weight snapshot of an eval-mode :class:`TDFNN` with the convolutions and batch norms folded.

    In eval mode a muscle's convolution followed by batch norm is one affine map of the row, so all
    muscles' convolutions become one (S, features) matrix product per step, followed by the max
    pooling as a reshape and a max. The fully connected layers are plain ``linear`` calls. This
    removes the per-module dispatch that dominates a single step on a CPU; the streaming and the batch
    estimator both use it, so they compute the same numbers. The snapshot is taken at construction.
    """

    def __init__(self, net: TDFNN) -> None:
        s = net.layout.n_sensors
        mats, biases, self.pools = [], [], []
        with torch.no_grad():
            for g in net.groups:
                n_muscles, _ = g.index.shape
                ch, k = net.conv_channels, net.kernel_size
                bn = g.bn
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                w = g.conv.weight[:, 0, :] * scale[:, None]  # (G*C, k)
                b = (g.conv.bias - bn.running_mean) * scale + bn.bias  # (G*C,)
                used = g.pooled_length * net.pool_size  # conv positions the pooling reads
                dense = torch.zeros(s, n_muscles * ch, used)
                for m in range(n_muscles):
                    for c in range(ch):
                        o = m * ch + c
                        for pos in range(used):
                            for j in range(k):
                                dense[g.index[m, pos + j], o, pos] += w[o, j]
                mats.append(dense.reshape(s, -1))
                biases.append(b[:, None].expand(-1, used).reshape(-1))
                self.pools.append((n_muscles * ch, g.pooled_length, net.pool_size))
            self.weight = torch.cat(mats, dim=1).contiguous()
            self.bias = torch.cat(biases).contiguous()
            linears = [m for m in net.mlp if isinstance(m, nn.Linear)]
            self.linears = [(m.weight.detach().clone(), m.bias.detach().clone()) for m in linears]
            self.out_mean, self.out_std = net.out_mean.clone(), net.out_std.clone()
            self.skip = None if net.skip is None else (net.skip.weight.detach().clone(), net.skip.bias.detach().clone())
        self.splits = [c * p * q for c, p, q in self.pools]
        self.window, self.features_per_step = net.window, net.features_per_step

    def step_features(self, rows: torch.Tensor) -> torch.Tensor:
        """(N, S) processed rows to (N, features_per_step), as :meth:`TDFNN.step_features`."""
        pre = torch.addmm(self.bias, rows, self.weight)
        n = rows.shape[0]
        if len(self.pools) == 1:
            c, p, q = self.pools[0]
            return pre.view(n, c, p, q).amax(dim=3).view(n, c * p)
        parts = pre.split(self.splits, dim=1)
        return torch.cat(
            [
                x.reshape(n, c, p, q).amax(dim=3).reshape(n, c * p)
                for x, (c, p, q) in zip(parts, self.pools, strict=True)
            ],
            dim=1,
        )

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, window * features_per_step) time-ordered features to (B, J), as :meth:`TDFNN.head`."""
        x = features
        last = len(self.linears) - 1
        for i, (w, b) in enumerate(self.linears):
            x = torch.nn.functional.linear(x, w, b)
            if i < last:
                x = torch.relu_(x)
        if self.skip is not None:
            x = x + torch.nn.functional.linear(features, *self.skip)
        return self.out_mean + self.out_std * x
