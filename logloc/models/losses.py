"""Triplet losses on (anchor p, positive q, negatives n_i) descriptor tuples."""

from __future__ import annotations

from torch import Tensor

RATIO_MARGIN = 0.1
LOSS_RATIO = "ratio"
LOSS_MARGIN = "margin"
LOSSES = (LOSS_RATIO, LOSS_MARGIN)


def _distances(anchor: Tensor, positive: Tensor, negatives: Tensor, p: float) -> tuple[Tensor, Tensor]:
    """(B,) anchor-positive and (B, N) anchor-negative distances under the p-norm."""
    d_pos = (anchor - positive).norm(p=p, dim=-1)
    d_neg = (anchor[:, None, :] - negatives).norm(p=p, dim=-1)
    return d_pos, d_neg


def ratio_triplet_loss(
    anchor: Tensor, positive: Tensor, negatives: Tensor, margin: float = RATIO_MARGIN,
    p: float = 2.0, neg_mask: Tensor | None = None,
) -> Tensor:
    """The hybrid paper's triplet loss in the form that pulls positives in:

    L = sum_i max(0, 1 - ||p - n_i|| / (m + ||p - q||)), averaged over the batch.

    (As printed, with q and n_i swapped in the ratio, the loss falls when the positive
    moves away.) Zero once every negative is at least m + ||p - q|| away.

    Args:
        anchor: (B, D) descriptors p.
        positive: (B, D) descriptors q.
        negatives: (B, N, D) descriptors n_i.
        margin: m.
        p: the norm (2 for L2, 1 for L1).
        neg_mask: (B, N) bool, False for padding negatives that must not count.
    """
    d_pos, d_neg = _distances(anchor, positive, negatives, p)
    terms = (1.0 - d_neg / (margin + d_pos[:, None])).clamp(min=0.0)
    if neg_mask is not None:
        terms = terms * neg_mask.to(terms.dtype)
    return terms.sum(dim=1).mean()


def margin_triplet_loss(
    anchor: Tensor, positive: Tensor, negatives: Tensor, margin: float = RATIO_MARGIN,
    p: float = 2.0, neg_mask: Tensor | None = None,
) -> Tensor:
    """The standard margin triplet: sum_i max(0, m + ||p - q|| - ||p - n_i||), batch mean."""
    d_pos, d_neg = _distances(anchor, positive, negatives, p)
    terms = (margin + d_pos[:, None] - d_neg).clamp(min=0.0)
    if neg_mask is not None:
        terms = terms * neg_mask.to(terms.dtype)
    return terms.sum(dim=1).mean()


def triplet_loss(name: str, anchor: Tensor, positive: Tensor, negatives: Tensor,
                 margin: float = RATIO_MARGIN, p: float = 2.0,
                 neg_mask: Tensor | None = None) -> Tensor:
    """The loss called ``name`` ("ratio" or "margin").

    Raises:
        ValueError: unknown name.
    """
    if name == LOSS_RATIO:
        return ratio_triplet_loss(anchor, positive, negatives, margin, p, neg_mask)
    if name == LOSS_MARGIN:
        return margin_triplet_loss(anchor, positive, negatives, margin, p, neg_mask)
    raise ValueError(f"unknown loss '{name}'; choose one of: {', '.join(LOSSES)}")
