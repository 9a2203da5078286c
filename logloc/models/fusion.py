"""Fusion of the RGB and semantic NetVLAD vectors with weights lambda1 + lambda2 = 1."""

from __future__ import annotations

import math

import torch
from torch import Tensor

FUSION_SUM = "sum"
FUSION_ENERGY = "energy"
FUSION_CONCAT = "concat"
FUSIONS = (FUSION_SUM, FUSION_ENERGY, FUSION_CONCAT)
# The fusions that add the two vectors (16K); a branch of weight 0 need not be computed.
SUM_FUSIONS = (FUSION_SUM, FUSION_ENERGY)

# The dataclass default is the weighted sum, as the first checkpoints were trained. The
# paper says the weighted branches give "16K hybrid descriptors": only a sum keeps 16K
# (concatenation doubles it). And lambda only means something under a sum: after a
# concatenation, the head's first layer has separate weights per half, so it can learn to
# undo any fixed scaling of either half.
#
# "energy" (the presets'): the sum with weights sqrt(lambda1) and sqrt(lambda2). The branch
# vectors are unit-norm NetVLAD vectors in unrelated coordinates (nearly orthogonal), so
# lambda1 and lambda2 are then the branches' shares of the fused vector's squared norm and
# of its squared distances, and the fused vector is unit-norm exactly when lambda1 +
# lambda2 = 1. Under "sum" the shares are lambda1^2 : lambda2^2, and the lambda table's
# grid says little about the mixes: lambda1 = 0.8 gives the semantic branch 6% of the
# distance, 0.9 1.2%, 0.5 half. On Nordland validation places (the training part's last
# 143; experiments/branch_diag.py), the branch vectors of three 12-minute lambda1 = 0.8 "sum"
# models scored 0.916 recall@1 (each seed) fused with semantic share 0.2, 0.85-0.91 with
# their own 6%, 0.80-0.85 with half; the sum and the concatenation at equal shares were
# level. Trained with these weights, the mixes did not overtake RGB-only (docs/hybrid.md).
# "sum" lost that ablation to "energy" (the presets' and PAPER_MODEL's): it is no default to
# choose, only the fusion of configs recorded before the field existed (the first models).
LEGACY_FUSION = FUSION_SUM


def check_fusion(mode: str, lambda1: float) -> None:
    """Raise ValueError for an unknown mode or lambda1 outside [0, 1]."""
    if mode not in FUSIONS:
        raise ValueError(f"unknown fusion '{mode}'; choose one of: {', '.join(FUSIONS)}")
    if not 0.0 <= lambda1 <= 1.0:
        raise ValueError(f"lambda1 must be in [0, 1] (lambda2 = 1 - lambda1), got {lambda1}")


def fused_channels(mode: str) -> int:
    """Channels of the 2-D grid the head sees: 1 for the sum, 2 for the concatenation."""
    return 2 if mode == FUSION_CONCAT else 1


def fuse(rgb: Tensor, semantic: Tensor, lambda1: float, mode: str) -> Tensor:
    """(B, D) + (B, D) -> (B, D) weighted sum, or (B, 2D) weighted concatenation.

    ``lambda1`` weighs the RGB vector, ``1 - lambda1`` the semantic one (``energy``: their
    square roots, so that lambda1 and lambda2 are the branches' shares of the squared norm).
    """
    check_fusion(mode, lambda1)
    lambda2 = 1.0 - lambda1
    if mode == FUSION_ENERGY:
        return math.sqrt(lambda1) * rgb + math.sqrt(lambda2) * semantic
    if mode == FUSION_SUM:
        return lambda1 * rgb + lambda2 * semantic
    return torch.cat([lambda1 * rgb, lambda2 * semantic], dim=1)
