"""The network: a modified GOAL MNet -- a residual MLP from the features to the next frames' changes.

GOAL's MNet is a fully connected network with residual blocks that maps the current state and the
goal to a short chunk of future motion.  Ours keeps that shape (an input layer, residual blocks,
an output layer) with two changes: the input is :mod:`favor.inet.features`' vector (no object
BPS, the keyframe hand's BPS instead; vertex velocities added), and the normalisation (per-feature
mean and standard deviation of the training windows) lives inside the module as buffers, so the
exported ONNX graph takes raw features and returns raw changes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from favor.inet.features import INPUT_DIM, OUTPUT_DIM


@dataclass(frozen=True)
class NetConfig:
    """Sizes of the network."""

    hidden: int = 512
    """Width of every hidden layer."""
    blocks: int = 2
    """Residual blocks (two linear layers each)."""
    dropout: float = 0.1

    def dict(self) -> dict[str, float]:
        return asdict(self)


class _Block(nn.Module):
    def __init__(self, width: int, dropout: float) -> None:
        super().__init__()
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)
        self.drop = nn.Dropout(dropout)
        self.act = nn.LeakyReLU(0.2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.fc2(self.drop(self.act(self.fc1(x)))))


class MNet(nn.Module):
    """``(B, INPUT_DIM)`` raw features -> ``(B, OUTPUT_DIM)`` raw changes (see the module docstring)."""

    x_mean: torch.Tensor
    x_std: torch.Tensor
    y_mean: torch.Tensor
    y_std: torch.Tensor

    def __init__(self, config: NetConfig | None = None) -> None:
        super().__init__()
        self.config = config or NetConfig()
        c = self.config
        self.register_buffer("x_mean", torch.zeros(INPUT_DIM))
        self.register_buffer("x_std", torch.ones(INPUT_DIM))
        self.register_buffer("y_mean", torch.zeros(OUTPUT_DIM))
        self.register_buffer("y_std", torch.ones(OUTPUT_DIM))
        self.inp = nn.Linear(INPUT_DIM, c.hidden)
        self.blocks = nn.Sequential(*(_Block(c.hidden, c.dropout) for _ in range(c.blocks)))
        self.out = nn.Linear(c.hidden, OUTPUT_DIM)
        self.act = nn.LeakyReLU(0.2)

    def set_normalisation(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Per-feature mean and std of training windows (std floored so constant features stay finite)."""
        with torch.no_grad():
            self.x_mean.copy_(x.mean(0))
            self.x_std.copy_(x.std(0).clamp(min=1e-3))
            self.y_mean.copy_(y.mean(0))
            self.y_std.copy_(y.std(0).clamp(min=1e-4))

    def normalised(self, x: torch.Tensor) -> torch.Tensor:
        """The output in normalised units (what the loss reads)."""
        h = self.act(self.inp((x - self.x_mean) / self.x_std))
        return self.out(self.blocks(h))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalised(x) * self.y_std + self.y_mean

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
