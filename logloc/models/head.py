"""The head: 3 conv + 2 FC layers mapping the fused NetVLAD vector (as a 2-D grid) to 1024-D."""

from __future__ import annotations

import math

import torch.nn.functional as F
from torch import Tensor, nn


class HybridHead(nn.Module):
    """(B, channels * side * side) -> (B, out_dim), L2-normalised.

    The fused vector is reshaped to ``channels`` square grids (16,384 = 128 x 128), three
    stride-2 3x3 convolutions (16, 32, 64 channels) shrink it, an adaptive average pool
    brings it to 4 x 4, and two fully connected layers give ``out_dim``.

    Args:
        in_dim: length of one branch's vector (a perfect square).
        channels: 1 for the weighted sum, 2 for the weighted concatenation.
        out_dim: the descriptor length (1024).
        hidden: width of the first FC layer.
    """

    def __init__(self, in_dim: int, channels: int = 1, out_dim: int = 1024, hidden: int = 1024) -> None:
        super().__init__()
        side = math.isqrt(in_dim)
        if side * side != in_dim:
            raise ValueError(f"head input {in_dim} is not a perfect square")
        self.side = side
        self.channels = channels
        self.out_dim = out_dim
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 16, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(4),
        )
        self.fc1 = nn.Linear(64 * 16, hidden)
        self.fc2 = nn.Linear(hidden, out_dim)

    def forward(self, fused: Tensor) -> Tensor:
        b = fused.shape[0]
        # NetVLAD entries are ~1/sqrt(D); rescale so the convs see unit-order inputs.
        grid = fused.view(b, self.channels, self.side, self.side) * float(self.side)
        x = self.convs(grid).flatten(1)
        x = self.fc2(F.relu(self.fc1(x)))
        return F.normalize(x, dim=1)
