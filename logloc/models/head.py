"""The head: 3 conv + 2 FC layers mapping the fused NetVLAD vector (as a 2-D grid) to 1024-D."""

from __future__ import annotations

import math

import torch.nn.functional as F
from torch import Tensor, nn

HEAD_POOL = "pool"
HEAD_LOCAL = "local"
HEADS = (HEAD_POOL, HEAD_LOCAL)


class HybridHead(nn.Module):
    """(B, channels * side * side) -> (B, out_dim), L2-normalised.

    The fused vector is reshaped to ``channels`` square grids (16,384 = 128 x 128) and three
    stride-2 3x3 convolutions shrink it; two fully connected layers give ``out_dim``.

    ``kind`` ``pool`` (the first heads shipped): the convs have 16, 32 and 64 channels and an
    adaptive average pool brings their 16 x 16 output to 4 x 4 before the FC layers. That
    pool averages each channel over 16 unrelated stretches of the vector, and the head keeps
    little of what the branches learned: on Nordland held-out frames a 12-minute RGB-only
    model scored 0.81 recall@1 with its 16K NetVLAD vector and 0.51 with the head's output,
    where a random linear projection of that vector to 1024-D keeps 0.79 (both trained with
    the branch loss). With the ``local`` head the same 12 minutes gave 0.77.

    ``kind`` ``local``: the third conv has ``out_dim / 16^2`` channels (4) and no ReLU, so
    its 16 x 16 output is already ``out_dim`` numbers, each a learned projection of a block
    of the vector (a local projection, like the per-cluster PCA that keeps NetVLAD's
    recall); the FC layers add a learned correction to it (``z + fc2(relu(fc1(z)))``, fc2
    starting at zero), so training starts from a head that keeps the branches' information.

    Args:
        in_dim: length of one branch's vector (a perfect square).
        channels: 1 for the weighted sum, 2 for the weighted concatenation.
        out_dim: the descriptor length (1024).
        hidden: width of the first FC layer.
        kind: ``pool`` or ``local``.
    """

    def __init__(self, in_dim: int, channels: int = 1, out_dim: int = 1024, hidden: int = 1024, *,
                 kind: str) -> None:
        super().__init__()
        side = math.isqrt(in_dim)
        if side * side != in_dim:
            raise ValueError(f"head input {in_dim} is not a perfect square")
        if kind not in HEADS:
            raise ValueError(f"unknown head '{kind}'; choose one of: {', '.join(HEADS)}")
        self.side = side
        self.channels = channels
        self.out_dim = out_dim
        self.residual = False
        if kind == HEAD_POOL:
            self.convs = nn.Sequential(
                nn.Conv2d(channels, 16, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.AdaptiveAvgPool2d(4),
            )
            flat = 64 * 16
        else:
            cells = (-(-side // 8)) ** 2  # the third conv's output positions
            last = max(1, out_dim // cells)
            self.convs = nn.Sequential(
                nn.Conv2d(channels, 16, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(32, last, 3, stride=2, padding=1),
            )
            flat = last * cells
            self.residual = flat == out_dim
        self.fc1 = nn.Linear(flat, hidden)
        self.fc2 = nn.Linear(hidden, out_dim)
        if self.residual:
            nn.init.zeros_(self.fc2.weight)
            nn.init.zeros_(self.fc2.bias)

    def forward(self, fused: Tensor) -> Tensor:
        b = fused.shape[0]
        # NetVLAD entries are ~1/sqrt(D); rescale so the convs see unit-order inputs.
        grid = fused.view(b, self.channels, self.side, self.side) * float(self.side)
        z = self.convs(grid).flatten(1)
        x = self.fc2(F.relu(self.fc1(z)))
        if self.residual:
            x = x + z
        return F.normalize(x, dim=1)
