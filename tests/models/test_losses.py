"""The triplet losses: values, and that one step moves the positive in and negatives out."""

from __future__ import annotations

import pytest
import torch

from logloc.models.losses import margin_triplet_loss, ratio_triplet_loss, triplet_loss


def _fixed_tuple() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(3)
    anchor = torch.randn(1, 8, generator=gen)
    positive = anchor + 0.8 * torch.randn(1, 8, generator=gen)
    negatives = anchor[:, None, :] + 0.5 * torch.randn(1, 4, 8, generator=gen)
    return anchor, positive, negatives


def _step(loss_fn, lr: float = 0.05, tup=None):  # type: ignore[no-untyped-def]
    a0, p0, n0 = tup if tup is not None else _fixed_tuple()
    a, p, n = (torch.nn.Parameter(t.clone()) for t in (a0, p0, n0))
    opt = torch.optim.SGD([a, p, n], lr=lr)
    before_pos = (a - p).norm().item()
    before_neg = (a[:, None] - n).norm(dim=-1)
    assert loss_fn(a, p, n).item() > 0.0
    opt.zero_grad()
    loss_fn(a, p, n).backward()
    opt.step()
    after_pos = (a - p).norm().item()
    after_neg = (a[:, None] - n).norm(dim=-1)
    return before_pos, after_pos, before_neg.detach(), after_neg.detach()


@pytest.mark.parametrize("loss_fn", [ratio_triplet_loss, margin_triplet_loss])
def test_one_step_pulls_positive_in_and_pushes_negatives_out(loss_fn) -> None:  # type: ignore[no-untyped-def]
    before_pos, after_pos, before_neg, after_neg = _step(loss_fn)
    assert after_pos < before_pos
    assert torch.all(after_neg > before_neg)


def test_printed_form_would_push_the_positive_away() -> None:
    """The paper's printed ratio (||p-q|| over m + ||p-n||) rewards a far positive: the
    reason the implemented form swaps the two."""

    def printed(a: torch.Tensor, p: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        d_pos = (a - p).norm(dim=-1)
        d_neg = (a[:, None] - n).norm(dim=-1)
        return (1.0 - d_pos[:, None] / (0.1 + d_neg)).clamp(min=0).sum()

    anchor = torch.zeros(1, 4)
    positive = torch.tensor([[0.5, 0.0, 0.0, 0.0]])
    negatives = torch.tensor([[[0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 1.5, 0.0]]])
    before_pos, after_pos, _, _ = _step(printed, tup=(anchor, positive, negatives))
    assert after_pos > before_pos


def test_ratio_loss_value_by_hand() -> None:
    anchor = torch.tensor([[0.0, 0.0]])
    positive = torch.tensor([[1.0, 0.0]])  # ||p-q|| = 1
    negatives = torch.tensor([[[0.0, 0.5], [3.0, 0.0]]])  # 0.5 (violates), 3 (satisfied)
    expected = 1.0 - 0.5 / 1.1
    assert ratio_triplet_loss(anchor, positive, negatives).item() == pytest.approx(expected)
    assert margin_triplet_loss(anchor, positive, negatives).item() == pytest.approx(0.1 + 1 - 0.5)
    mask = torch.tensor([[False, True]])
    assert ratio_triplet_loss(anchor, positive, negatives, neg_mask=mask).item() == 0.0


def test_l1_distance_and_unknown_loss() -> None:
    anchor = torch.tensor([[0.0, 0.0]])
    positive = torch.tensor([[1.0, 1.0]])  # L1 2, L2 1.414
    negatives = torch.tensor([[[1.0, 0.5]]])  # L1 1.5
    assert triplet_loss("ratio", anchor, positive, negatives, p=1.0).item() == pytest.approx(
        1.0 - 1.5 / 2.1)
    with pytest.raises(ValueError, match="unknown loss"):
        triplet_loss("contrastive", anchor, positive, negatives)
