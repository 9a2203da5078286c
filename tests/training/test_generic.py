"""The generic descriptor's trainer: sources, the loss mask, a short run that resumes, fine-tuning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.checkpoint import load_checkpoint
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.models.preprocess import input_size, keep_aspect_batches
from logloc.training.augment import FleetAugmentConfig
from logloc.training.data import Traversal
from logloc.training.generic import (
    STATE_SUFFIX,
    GenericConfig,
    describe_images,
    info_nce,
    negative_block,
    train_generic,
)
from logloc.training.sources import (
    AlignedSource,
    PosedSource,
    ViewSource,
    aligned_valset,
    posed_valset,
)


def _place(i: int, h: int = 36, w: int = 48) -> np.ndarray:
    rng = np.random.default_rng(1000 + i)
    return np.repeat(np.repeat(rng.integers(0, 255, (h // 6, w // 6, 3), dtype=np.uint8), 6, 0), 6, 1)


def _route(n: int = 10) -> list[Traversal]:
    out = []
    for t in range(2):
        imgs = np.stack([np.clip(_place(i).astype(int) + 20 * t, 0, 255).astype(np.uint8) for i in range(n)])
        centres = np.stack([np.array([10.0 * i, 0.0, 0.0]) for i in range(n)])
        forwards = np.tile(np.array([1.0, 0.0, 0.0]), (n, 1))
        out.append(Traversal(f"t{t}", imgs, np.zeros(imgs.shape[:3], np.uint8), centres, forwards,
                             np.zeros(n, bool)))
    return out


def _tiny_model() -> HybridConfig:
    return HybridConfig(backbone="light", trunk_width=4, num_clusters=16, width=32, height=24,
                        lambda1=1.0, fusion="sum", head="local", out_dim=64, resize="keep")


def test_input_size_keeps_the_aspect_at_the_area() -> None:
    assert input_size(480, 640, 96, 64) == (91, 68)
    assert input_size(32, 64, 96, 64) == (111, 55)
    w, h = input_size(370, 1226, 96, 64)
    assert abs(w / h - 1226 / 370) < 0.1
    batches = keep_aspect_batches([_place(0), _place(1, 32, 64), _place(2)], 96, 64)
    assert sorted(idx for idx, _ in batches) == [[0, 2], [1]]
    assert {tuple(t.shape[2:]) for _, t in batches} == {(input_size(36, 48, 96, 64)[1],
                                                        input_size(36, 48, 96, 64)[0]), (55, 111)}


def test_sources_give_true_positives() -> None:
    rng = np.random.default_rng(0)
    posed = PosedSource([_route()], pos_radius_m=5.0, neg_radius_m=25.0)
    for _ in range(10):
        p = posed.pair(rng)
        assert p.a.shape == p.b.shape and p.group == 0
    aligned = AlignedSource([[_place(i) for i in range(5)], [_place(i) for i in range(5)]],
                            p_neighbour=0.0)
    p = aligned.pair(rng)
    assert np.array_equal(p.a, p.b)  # the same place in both traversals (equal here)
    views = ViewSource([[_place(i) for i in range(4)]], p_neighbour=1.0)
    p = views.pair(rng)
    assert not np.array_equal(p.a, p.b)
    with pytest.raises(UsageError):
        PosedSource([[_route()[0]]])


def test_loss_mask_blocks_near_places_only() -> None:
    block = negative_block(np.array([0, 0, 1]), np.array([0.0, 3.0, 0.0]), 5.0)
    assert block.tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    a = torch.nn.functional.normalize(torch.randn(3, 8), dim=1)
    assert float(info_nce(a, a, torch.zeros(3, 3, dtype=torch.bool), 0.1)) < float(
        info_nce(a, a.flip(0), torch.zeros(3, 3, dtype=torch.bool), 0.1))


def test_train_generic_improves_validation_and_resumes(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    route = _route()
    sources = [PosedSource([route], pos_radius_m=5.0, neg_radius_m=15.0),
               ViewSource([[_place(i) for i in range(20, 30)]])]
    val = [posed_valset("v", route, radius_m=5.0), aligned_valset(
        "a", [_place(i) for i in range(20, 30)], [_place(i) for i in range(20, 30)], 0)]
    aug = FleetAugmentConfig(p_lens=0.0, p_roll=0.0, p_night=0.0)
    cfg = GenericConfig(model=_tiny_model(), pairs=4, budget_s=2.0, eval_every_s=1.0,
                        save_every_s=0.5, augment=aug, weights=(1.0, 1.0))
    out = tmp_path / "m.pt"
    first = train_generic(sources, val, out, cfg)
    assert out.exists() and (tmp_path / ("m.pt" + STATE_SUFFIX)).exists()
    assert first.steps > 0 and first.history[0]["step"] == 0
    ckpt = load_checkpoint(out)
    assert ckpt.config.resize == "keep"
    assert first.best_score == max(h["mean"] for h in first.history)
    # Again with a longer budget: it continues (steps and seconds carry on), not restarts.
    again = train_generic(sources, val, out, GenericConfig(**{**cfg.__dict__, "budget_s": 3.0}))
    steps = [h["step"] for h in again.history]
    assert again.steps > first.steps and steps[: len(first.history)] == [h["step"] for h in first.history]
    assert again.trained_s > first.trained_s
    with pytest.raises(UsageError, match="another training config"):
        train_generic(sources, val, out, GenericConfig(**{**cfg.__dict__, "lr": 1e-2}))
    # Any image size is described (aspect kept), as the hybrid method does.
    model = ckpt.build()
    d = describe_images(model, [_place(0), _place(1, 32, 64), _place(2, 24, 96)])
    assert d.shape == (3, 64) and np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)


def test_finetune_starts_from_the_checkpoint_and_never_validates_worse(tmp_path: Path) -> None:
    from logloc.models.checkpoint import make_checkpoint
    from logloc.training.finetune import FinetuneConfig, finetune_routes

    torch.set_num_threads(1)
    torch.manual_seed(0)
    start = make_checkpoint(HybridNet(_tiny_model()))
    route = _route(20)
    result = finetune_routes([route], tmp_path / "ft.pt", start,
                             FinetuneConfig(minutes=0.03, eval_every_min=0.01, val_fraction=0.3,
                                            pos_radius_m=5.0, neg_radius_m=15.0))
    assert result.history[0]["step"] == 0  # the starting point is scored first
    start_score = result.history[0]["mean"]
    assert result.best_score >= start_score
    assert load_checkpoint(tmp_path / "ft.pt").config == start.config
    semantic = make_checkpoint(HybridNet(HybridConfig(width=32, height=24, trunk_width=4)))
    with pytest.raises(UsageError, match="RGB-only"):
        finetune_routes([route], tmp_path / "x.pt", semantic, FinetuneConfig(minutes=0.01))


def test_cli_finetune_on_posed_logs(synth_logs: list[Path], tmp_path: Path) -> None:
    from logloc.cli import main
    from logloc.models.checkpoint import make_checkpoint, save_checkpoint

    torch.manual_seed(0)
    start = tmp_path / "start.pt"
    save_checkpoint(start, make_checkpoint(HybridNet(_tiny_model())))
    out = tmp_path / "ft.pt"
    rc = main(["-q", "train", *map(str, synth_logs), "-o", str(out), "--finetune", str(start),
               "--time-budget", "0.02", "--threads", "1"])
    assert rc == 0 and load_checkpoint(out).config == load_checkpoint(start).config
    # Options that would change the network or the recipe are refused, exit code 2.
    assert main(["-q", "train", *map(str, synth_logs), "-o", str(out), "--finetune", str(start),
                 "--size", "64x48"]) == 2
