"""Fusion of the RGB and semantic NetVLAD vectors with weights lambda1 + lambda2 = 1."""

from __future__ import annotations

import torch
from torch import Tensor

FUSION_SUM = "sum"
FUSION_CONCAT = "concat"
FUSIONS = (FUSION_SUM, FUSION_CONCAT)

# The default is the weighted sum. The paper says the weighted branches give "16K hybrid
# descriptors": only the sum keeps 16K (concatenation doubles it). And lambda only means
# something under the sum: after a concatenation, the head's first layer has separate
# weights per half, so it can learn to undo any fixed scaling of either half.
DEFAULT_FUSION = FUSION_SUM


def check_fusion(mode: str, lambda1: float) -> None:
    """Raise ValueError for an unknown mode or lambda1 outside [0, 1]."""
    if mode not in FUSIONS:
        raise ValueError(f"unknown fusion '{mode}'; choose one of: {', '.join(FUSIONS)}")
    if not 0.0 <= lambda1 <= 1.0:
        raise ValueError(f"lambda1 must be in [0, 1] (lambda2 = 1 - lambda1), got {lambda1}")


def fused_channels(mode: str) -> int:
    """Channels of the 2-D grid the head sees: 1 for the sum, 2 for the concatenation."""
    return 2 if mode == FUSION_CONCAT else 1


def fuse(rgb: Tensor, semantic: Tensor, lambda1: float, mode: str = DEFAULT_FUSION) -> Tensor:
    """(B, D) + (B, D) -> (B, D) weighted sum, or (B, 2D) weighted concatenation.

    ``lambda1`` weighs the RGB vector, ``1 - lambda1`` the semantic one.
    """
    check_fusion(mode, lambda1)
    lambda2 = 1.0 - lambda1
    if mode == FUSION_SUM:
        return lambda1 * rgb + lambda2 * semantic
    return torch.cat([lambda1 * rgb, lambda2 * semantic], dim=1)
