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


def test_head_descriptors_of_image_vectors_are_the_models_descriptors() -> None:
    from logloc.models.preprocess import label_tensor, rgb_tensor
    from logloc.training.head_stage import head_descriptors, image_vectors

    torch.set_num_threads(1)
    rgb, sem = _models()
    model = compose(rgb, sem, 0.8, seed=3).eval()
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (30, 40, 3), dtype=np.uint8) for _ in range(5)]
    labels = [rng.integers(0, TINY.num_classes, (30, 40), dtype=np.uint8) for _ in range(5)]
    cpu = torch.device("cpu")
    v_rgb, v_sem = image_vectors(model, images, cpu, labels)
    assert v_rgb.shape == v_sem.shape == (5, model.branch_dim) and float(v_sem.abs().sum()) > 0
    with torch.no_grad():
        expected = model(rgb_tensor(images, TINY.width, TINY.height),
                         label_tensor(labels, TINY.width, TINY.height)).numpy()
    np.testing.assert_allclose(head_descriptors(model, v_rgb, v_sem), expected, rtol=1e-5, atol=1e-6)
    # without labels the semantic slot is zeros, and another model's vectors may fill it
    assert float(image_vectors(model, images, cpu)[1].abs().sum()) == 0.0
    control = head_descriptors(model, v_rgb, image_vectors(rgb, images, cpu)[0])
    assert control.shape == expected.shape and not np.allclose(control, expected)


def test_cli_train_compose_trains_a_head_on_two_models_branches(synth_logs: list[Path], tmp_path: Path) -> None:
    from logloc.cli import main
    from logloc.training.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint

    rgb, sem = _models()
    sem = HybridNet(replace(sem.config, segmenter=""))  # the logs' own label channel feeds it
    save_checkpoint(tmp_path / "rgb.pt", make_checkpoint(rgb))
    save_checkpoint(tmp_path / "sem.pt", make_checkpoint(sem))
    out = tmp_path / "mix.pt"
    common = [*map(str, synth_logs), "--semantic-source", "labels", "--threads", "1",
              "--epochs", "2", "--tuples-per-epoch", "4", "--batch", "2", "--negatives", "2",
              "--val-fraction", "0.25"]
    both = ["--compose", str(tmp_path / "rgb.pt"), str(tmp_path / "sem.pt")]
    assert main(["-q", "train", *common, "-o", str(out), *both, "--lambda1", "0.8"]) == 0
    ckpt = load_checkpoint(out)
    assert ckpt.config.lambda1 == 0.8 and ckpt.train["stage"] == "head"
    assert [h["epoch"] for h in ckpt.history] == [0, 1, 2]
    a, b = rgb.state_dict(), sem.state_dict()
    for key, value in ckpt.state_dict.items():
        if key.startswith(("rgb_trunk.", "rgb_pool.")):
            assert torch.equal(value, a[key]), key
        elif key.startswith(("sem_trunk.", "sem_pool.", "sem_embed.")):
            assert torch.equal(value, b[key]), key
    # one clear error each, and nothing written
    bad = tmp_path / "bad.pt"
    for extra in ([], ["--lambda1", "1"], ["--lambda1", "0.5", "--size", "64x48"],
                  ["--lambda1", "0.5", "--resume"]):
        assert main(["-q", "train", *common, "-o", str(bad), *both, *extra]) == 2, extra
    swapped = ["--compose", str(tmp_path / "sem.pt"), str(tmp_path / "rgb.pt"), "--lambda1", "0.5"]
    assert main(["-q", "train", *common, "-o", str(bad), *swapped]) == 2
    missing = ["--compose", str(tmp_path / "rgb.pt"), str(tmp_path / "none.pt"), "--lambda1", "0.5"]
    assert main(["-q", "train", *common, "-o", str(bad), *missing]) == 2
    assert not bad.exists()
