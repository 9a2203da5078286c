"""The training loop on tiny in-memory traversals and on synthetic logs: checkpoints, resume."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.models.hybrid import HybridConfig
from logloc.training.checkpoint import load_checkpoint, resume_path
from logloc.training.config import TrainConfig, preset
from logloc.training.data import Traversal, read_traversal
from logloc.training.loop import train

TINY = HybridConfig(width=32, height=24, trunk_width=4)


def _place_image(place: int, rng: np.random.Generator) -> np.ndarray:
    base = np.random.default_rng(place).integers(0, 255, (24, 32, 3))
    return np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)


def tiny_route(n: int = 24) -> list[Traversal]:
    out = []
    for t in range(2):
        rng = np.random.default_rng(100 + t)
        centres = np.stack([10.0 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
        out.append(Traversal(f"t{t}", np.stack([_place_image(i, rng) for i in range(n)]),
                             np.zeros((n, 24, 32), np.uint8), centres,
                             np.tile([1.0, 0.0, 0.0], (n, 1)), np.zeros(n, dtype=bool)))
    return out


def _config(epochs: int) -> TrainConfig:
    return TrainConfig(model=TINY, epochs=epochs, tuples_per_epoch=4, batch_tuples=2,
                       num_negatives=2, neg_pool=20, val_fraction=0.25)


def test_train_writes_checkpoints_and_resumes(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    out = tmp_path / "m.pt"
    steps: list[int] = []
    result = train([], out, _config(1), traversals=[tiny_route()],
                   progress=lambda done, total: steps.append(done))
    assert steps == [1, 2]
    ckpt = load_checkpoint(out)
    assert ckpt.hash == result.checkpoint.hash and ckpt.epoch == 1
    assert len(ckpt.history) == 1 and ckpt.history[0]["val_queries"] == 6
    assert 0.0 <= ckpt.history[0]["val_recall_at_1"] <= 1.0
    assert resume_path(out).exists()
    resumed = train([], out, _config(2), traversals=[tiny_route()], resume=True)
    assert [h["epoch"] for h in resumed.history] == [1, 2]
    assert resumed.history[0] == result.history[0]
    # the model file holds the best epoch (the first of equals), the resume state the last
    recalls = [h["val_recall_at_1"] for h in resumed.history]
    assert load_checkpoint(out).epoch == 1 + int(np.argmax(recalls))
    assert load_checkpoint(resume_path(out)).epoch == 2
    with pytest.raises(Exception, match="another training config"):
        train([], out, TrainConfig(model=TINY, epochs=3, lr=1.0, tuples_per_epoch=4),
              traversals=[tiny_route()], resume=True)


def test_presets() -> None:
    paper = preset("paper")
    assert (paper.model.backbone, paper.model.width, paper.model.height) == ("vgg16", 640, 480)
    assert (paper.lr, paper.batch_tuples, paper.num_negatives, paper.epochs) == (2e-4, 8, 15, 30)
    assert paper.model.num_clusters * 512 == 16384
    cpu = preset("cpu", epochs=1, model={"lambda1": 0.2})
    assert cpu.model.backbone == "fine" and cpu.model.lambda1 == 0.2 and cpu.epochs == 1
    assert (cpu.model.width, cpu.model.height, cpu.model.input_norm) == (96, 64, "image")
    assert cpu.model.coord_weight > 0 and cpu.neg_radius_m >= 100
    assert cpu.model.semantic_backbone == "light" and paper.model.semantic_backbone == "vgg16"
    assert cpu.augment and cpu.amp == "auto" and cpu.patience > 0
    assert cpu.model.head == paper.model.head == "local" and cpu.branch_loss == 1.0
    assert cpu.model.fusion == paper.model.fusion == "energy"
    assert cpu.model.sem_scale == 0.5 and paper.model.sem_scale == 1.0
    assert preset("cpu-legacy").model.backbone == "light"
    assert TrainConfig.from_dict(cpu.to_dict()) == cpu
    with pytest.raises(Exception, match="unknown training preset"):
        preset("gpu")


def test_read_traversal_takes_labels_and_poses(synth_logs: list[Path]) -> None:
    trav = read_traversal(synth_logs[0], 32, 24, semantic_source="labels")
    assert trav.images.shape[1:] == (24, 32, 3)
    assert trav.labels.shape[1:] == (24, 32) and trav.has_labels.all()
    assert trav.labels.max() > 0
    assert np.allclose(np.linalg.norm(trav.forwards, axis=1), 1.0)
    none = read_traversal(synth_logs[0], 32, 24, semantic_source="none")
    assert not none.has_labels.any() and none.labels.max() == 0


@pytest.mark.slow
def test_cli_train_on_synthetic_logs(synth_logs: list[Path], tmp_path: Path) -> None:
    from logloc.cli import main

    out = tmp_path / "model.pt"
    rc = main(["-q", "train", *map(str, synth_logs), "-o", str(out), "--epochs", "1",
               "--tuples-per-epoch", "4", "--batch", "2", "--negatives", "2", "--size", "32x24",
               "--semantic-source", "labels", "--threads", "1", "--sem-backbone", "fine"])
    assert rc == 0
    ckpt = load_checkpoint(out)
    assert ckpt.epoch == 1 and ckpt.config.semantic_backbone == "fine"
    assert type(ckpt.build().sem_trunk).__name__ == "FineTrunk"
    assert main(["-q", "train", str(synth_logs[0]), "-o", str(tmp_path / "x.pt")]) == 2


def test_best_epoch_is_kept_and_patience_stops(tmp_path: Path) -> None:
    """lr = 0: every epoch scores the same, so epoch 1 stays the best and patience 2 stops
    after epoch 3 of 6; the model file keeps epoch 1, the resume state epoch 3."""
    torch.set_num_threads(1)
    out = tmp_path / "m.pt"
    cfg = TrainConfig(model=TINY, epochs=6, tuples_per_epoch=4, batch_tuples=2, num_negatives=2,
                      neg_pool=20, val_fraction=0.25, lr=0.0, patience=2)
    result = train([], out, cfg, traversals=[tiny_route()])
    assert [h["epoch"] for h in result.history] == [1, 2, 3]
    assert load_checkpoint(out).epoch == 1 and result.checkpoint.epoch == 1
    assert load_checkpoint(resume_path(out)).epoch == 3


def test_lr_drops_on_plateau_and_hard_negatives_start_on_schedule(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A rate too small to change the model: every epoch scores the same, so the rate
    halves after epochs 3 and 5 (2 and 4 in a row without a better one); the resume state's
    optimizer carries the dropped rate, and negatives get the larger pool from epoch 3."""
    torch.set_num_threads(1)
    out = tmp_path / "m.pt"
    cfg = TrainConfig(model=TINY, epochs=5, tuples_per_epoch=4, batch_tuples=2, num_negatives=2,
                      neg_pool=4, val_fraction=0.25, lr=1e-20, lr_drop_after=2,
                      hard_neg_pool=30, hard_neg_after=2)
    with caplog.at_level("INFO", logger="logloc.training.loop"):
        result = train([], out, cfg, traversals=[tiny_route()])
    assert len(result.history) == 5
    from logloc.training.checkpoint import read_payload

    lr = read_payload(resume_path(out))["optimizer"]["param_groups"][0]["lr"]
    assert lr == pytest.approx(1e-20 * 0.25)
    hard = [r.getMessage() for r in caplog.records if "hardest among" in r.getMessage()]
    assert hard == ["epoch 3 on: negatives the hardest among 30 candidates"]
    with pytest.raises(Exception, match="lr_drop_factor"):
        TrainConfig(lr_drop_factor=0.0)


def test_time_budget_stops_cleanly_with_a_checkpoint(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    out = tmp_path / "m.pt"
    cfg = TrainConfig(model=TINY, epochs=1000, tuples_per_epoch=8, batch_tuples=2,
                      num_negatives=2, neg_pool=20, val_fraction=0.25, augment=True, amp="bf16")
    result = train([], out, cfg, traversals=[tiny_route()], time_budget_s=3.0)
    assert 1 <= len(result.history) < 1000
    ckpt = load_checkpoint(out)
    assert ckpt.epoch >= 1 and ckpt.hash == result.checkpoint.hash
    best = max(h["val_recall_at_1"] for h in result.history)
    assert ckpt.history[-1]["val_recall_at_1"] == best


def test_cli_rejects_a_bad_time_budget(tmp_path: Path) -> None:
    from logloc.cli import main

    assert main(["-q", "train", "x.mcap", "-o", str(tmp_path / "m.pt"), "--time-budget", "0"]) == 2
    assert not (tmp_path / "m.pt").exists()


def _trained_state(tmp_path: Path, name: str, lambda1: float, branch_loss: float) -> dict[str, torch.Tensor]:
    torch.set_num_threads(1)
    model = HybridConfig(width=32, height=24, trunk_width=4, lambda1=lambda1)
    # a margin no tuple meets, and labels that differ between places (the tiny route's are
    # all 0, which makes every semantic vector the same and its loss's gradient zero)
    cfg = TrainConfig(model=model, epochs=1, tuples_per_epoch=4, batch_tuples=2, num_negatives=2,
                      neg_pool=20, val_fraction=0.25, branch_loss=branch_loss, loss="margin",
                      margin=3.0)
    route = [replace(t, labels=(t.images[..., 0] // 22).astype(np.uint8)) for t in tiny_route()]
    return train([], tmp_path / name, cfg, traversals=[route]).checkpoint.state_dict


def test_branch_loss_trains_each_weighted_branch(tmp_path: Path) -> None:
    """The per-branch losses change what both branches of a mix learn; under lambda1 = 1
    the unweighted semantic branch gets no gradient from them either."""
    def trunk(state: dict[str, torch.Tensor], prefix: str) -> list[torch.Tensor]:
        return [v for k, v in sorted(state.items()) if k.startswith(prefix)]

    plain, blended = (_trained_state(tmp_path, f"m{w}.pt", 0.5, w) for w in (0.0, 1.0))
    for prefix in ("rgb_trunk.", "sem_trunk.", "rgb_pool.", "sem_pool."):
        assert any(not torch.equal(a, b) for a, b in zip(trunk(plain, prefix), trunk(blended, prefix),
                                                          strict=True)), prefix
    rgb0, rgb1 = (_trained_state(tmp_path, f"r{w}.pt", 1.0, w) for w in (0.0, 1.0))
    assert any(not torch.equal(a, b) for a, b in zip(trunk(rgb0, "rgb_trunk."), trunk(rgb1, "rgb_trunk."),
                                                      strict=True))
    assert all(torch.equal(a, b) for a, b in zip(trunk(rgb0, "sem_trunk."), trunk(rgb1, "sem_trunk."),
                                                 strict=True))
    with pytest.raises(Exception, match="branch_loss"):
        TrainConfig(branch_loss=-1.0)


def test_the_semantic_branch_takes_its_segmenters_class_count(tmp_path: Path) -> None:
    """A cluster segmenter of K classes (not the preset's 12) sizes the class lookup; class
    ids beyond the model's classes are one clear error, not an index error mid-training."""
    from logloc.errors import UsageError
    from logloc.models.segmentation import PSPNet, Segmenter, cluster_palette
    from logloc.models.segmentation import preset as seg_preset

    torch.set_num_threads(1)
    torch.manual_seed(0)
    seg = Segmenter(PSPNet(seg_preset("cpu", 20)), [f"c{i}" for i in range(20)], cluster_palette(20),
                    (32, 24))
    seg.save(tmp_path / "clusters.pt")
    route = tiny_route()
    for trav in route:
        trav.labels[:] = np.stack(seg(list(trav.images)))
    for trav in route:  # make sure ids past the preset's 12 occur
        trav.labels[:, :4, :4] = 19
    model = replace(TINY, segmenter=str(tmp_path / "clusters.pt"), lambda1=0.5)
    out = tmp_path / "m.pt"
    train([], out, replace(_config(1), model=model), traversals=[route])
    assert load_checkpoint(out).config.num_classes == 20
    plain = replace(TINY, lambda1=0.5)  # no segmenter named: the preset's 12 classes
    with pytest.raises(UsageError, match="class id 19"):
        train([], tmp_path / "n.pt", replace(_config(1), model=plain), traversals=[route])
