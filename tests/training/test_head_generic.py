"""The two-stage head on the generic mix: the view bank, a branch trained on it, a head on frozen fusions."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.checkpoint import named_segmenter
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.training.generic import GenericConfig
from logloc.training.head_generic import (
    bank_vectors,
    head_embed,
    image_branch_vectors,
    load_bank,
    make_bank,
    pair_recall,
    save_bank,
    train_bank_head,
    train_branch,
)
from logloc.training.sources import ViewSource
from tests.training.test_generic import _place


def _tiny(lambda1: float) -> HybridConfig:
    return HybridConfig(backbone="light", sem_backbone="light", trunk_width=4, num_clusters=16,
                        width=32, height=24, lambda1=lambda1, fusion="energy", head="local",
                        out_dim=32, resize="keep", coord_weight=1.5)


@pytest.fixture(scope="module")
def bank_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = GenericConfig(model=_tiny(1.0), pairs=4)
    sources = [ViewSource([[_place(i) for i in range(8)]], name="views", p_neighbour=0.5)]
    seg = named_segmenter("seg_camvid.pt")  # the shipped CamVid segmenter, on the real views
    bank = make_bank(sources, [1.0], 4, cfg, {"camvid": seg}, seed=3)
    path = tmp_path_factory.mktemp("bank") / "bank.npz"
    save_bank(path, bank)
    return path


def test_bank_round_trip_keeps_views_and_labels(bank_file: Path) -> None:
    bank = load_bank(bank_file)
    assert len(bank) == 4
    for b in bank:
        assert b.rgb.shape[0] == 2 * b.pairs == 8 and b.rgb.dtype == np.uint8
        assert b.labels["camvid"].shape == b.rgb.shape[:3]
        assert int(b.labels["camvid"].max()) < 11  # CamVid's 11 classes
        assert b.source == "views" and b.block().shape == (4, 4)


def test_branch_then_head_on_the_frozen_fusion(bank_file: Path) -> None:
    bank = load_bank(bank_file)
    cfg = GenericConfig(model=_tiny(1.0), pairs=4, seed=0)
    sem = HybridNet(_tiny(0.0))
    with pytest.raises(UsageError):
        train_branch(sem, bank, labels=None, budget_s=1.0, cfg=cfg)  # RGB needs lambda1 1
    before = sem.sem_trunk.state_dict()
    before = {k: v.clone() for k, v in before.items()}
    run = train_branch(sem, bank[:3], labels="camvid", budget_s=1.5, cfg=cfg)
    assert run.steps >= 1 and np.isfinite(run.losses).all()
    assert any(not torch.equal(before[k], v) for k, v in sem.sem_trunk.state_dict().items())
    rgb = HybridNet(_tiny(1.0))
    train_branch(rgb, bank[:3], labels=None, budget_s=1.0, cfg=cfg)
    first, second = bank_vectors(rgb, bank, None), bank_vectors(sem, bank, "camvid")
    assert first[0].shape == second[0].shape == (8, rgb.branch_dim)
    assert torch.allclose(second[0].norm(dim=1), torch.ones(8), atol=1e-4)
    hr = train_bank_head(first, second, bank, [0, 1, 2], [3], lambda1=0.8, fusion="energy",
                         kind="local", out_dim=32, budget_s=1.0, lr=3e-4, temperature=0.05,
                         seed=0, check_every=2)
    # the head kept is the best on the held-apart batch, the untrained one included
    assert hr.history[0]["step"] == 0
    best = max(h["held_recall"] for h in hr.history)
    desc = head_embed(hr.head, first[3], second[3], 0.8, "energy")
    assert desc.shape == (8, 32)
    assert pair_recall([desc], [bank[3]]) == pytest.approx(best)
    # images of other sizes: the semantic vectors from label maps at each image's own size
    images = [_place(0), _place(1, 30, 60)]
    labels = named_segmenter("seg_camvid.pt")(images)
    v = image_branch_vectors(sem, images, labels)
    assert v.shape == (2, sem.branch_dim) and bool(torch.isfinite(v).all())


def test_pair_recall_counts_the_partner_and_close_places(bank_file: Path) -> None:
    b = load_bank(bank_file)[0]
    rng = np.random.default_rng(0)
    a = rng.normal(size=(b.pairs, 16)).astype(np.float32)
    assert pair_recall([np.concatenate([a, a])], [b]) == 1.0
    shuffled = np.concatenate([a, a[::-1]])
    blocked = b.block().numpy()
    expect = np.mean([i == b.pairs - 1 - i or blocked[i, b.pairs - 1 - i] for i in range(b.pairs)])
    assert pair_recall([shuffled], [replace(b)]) == pytest.approx(expect)
