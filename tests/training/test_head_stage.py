"""The two-stage hybrid: branches of two models composed, only the head trained on their fusion."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.training.config import TrainConfig
from logloc.training.head_stage import branch_vectors, compose, train_head
from logloc.training.mining import FramePool

from .test_train import tiny_route

TINY = HybridConfig(width=32, height=24, trunk_width=4, fusion="energy", lambda1=1.0)


def _models() -> tuple[HybridNet, HybridNet]:
    torch.manual_seed(1)
    rgb = HybridNet(TINY)
    torch.manual_seed(2)
    sem = HybridNet(replace(TINY, lambda1=0.0, segmenter="clusters.pt"))
    return rgb, sem


def test_compose_takes_each_branch_from_its_model() -> None:
    rgb, sem = _models()
    mix = compose(rgb, sem, 0.8)
    assert mix.config.lambda1 == 0.8 and mix.config.segmenter == "clusters.pt"
    state, a, b = mix.state_dict(), rgb.state_dict(), sem.state_dict()
    for key in state:
        if key.startswith(("rgb_trunk.", "rgb_pool.")):
            assert torch.equal(state[key], a[key]), key
        elif key.startswith(("sem_trunk.", "sem_pool.", "sem_embed.")):
            assert torch.equal(state[key], b[key]), key
    assert not torch.equal(state["head.fc1.weight"], a["head.fc1.weight"])
    with pytest.raises(UsageError, match="same layout"):
        compose(rgb, HybridNet(replace(TINY, trunk_width=8)), 0.5)


def test_train_head_changes_only_the_head_and_keeps_the_best_epoch(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    rgb, sem = _models()
    pool = FramePool([tiny_route()], 0.25)
    cfg = TrainConfig(model=TINY, epochs=3, tuples_per_epoch=8, batch_tuples=4, num_negatives=2,
                      neg_pool=10, lr=1e-2, val_fraction=0.25)
    vectors = branch_vectors(compose(rgb, sem, 0.5), pool, torch.device("cpu"))
    assert vectors[0].shape == (len(pool), compose(rgb, sem, 0.5).branch_dim)
    assert float(vectors[1].abs().sum()) > 0  # both branches computed at 0.5
    model = compose(rgb, sem, 0.8)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    result = train_head(model, pool, cfg, vectors=vectors)
    after = model.state_dict()
    for key, value in before.items():
        if key.startswith("head."):
            continue
        assert torch.equal(after[key], value), key
    assert all(p.requires_grad for p in model.parameters())
    history = result.history
    assert [h["epoch"] for h in history] == [0, 1, 2, 3] and history[1]["tuples"] == 8
    recalls = [h["val_recall_at_1"] for h in history]
    assert result.best_epoch == int(np.argmax(recalls))  # the first of equals, epoch 0 included
    if result.best_epoch:
        assert any(not torch.equal(after[k], before[k]) for k in before if k.startswith("head."))
    assert result.checkpoint.config.lambda1 == 0.8
    with pytest.raises(UsageError, match="held-out"):
        train_head(model, FramePool([tiny_route()], 0.0), cfg, vectors=vectors)
