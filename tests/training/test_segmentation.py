"""Segmentation training: the correspondence loss, the training set, a short run, metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.segmentation import PSPNet, Segmenter, cluster_palette, load_segmenter, preset
from logloc.synth import CLASSES, SynthConfig, generate
from logloc.training.correspondence import Correspondences, Pair, PosedImage
from logloc.training.segmentation import (
    SegTrainConfig,
    SegTrainingSet,
    build_training_set,
    confusion,
    consistency,
    correspondence_loss,
    mean_iou,
    train_seg,
    train_segmenter,
    with_cluster_labels,
)

SIZE = (64, 48)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("segsynth")
    return generate(out, SynthConfig(frames=10, width=128, height=96, query_conditions=("night",)))


@pytest.fixture(scope="module")
def ref_data(logs: list[Path]) -> SegTrainingSet:
    """Labels from the reference traversal only; the night traversal through pairs."""
    return build_training_set(logs, size=SIZE, label_logs=[logs[0]])


def _pair(n: int = 6) -> Pair:
    img = PosedImage(np.zeros((4, 4, 3), np.uint8), None, None, None, None, "a", 0)
    xy = np.stack([np.arange(n) % 4, np.arange(n) // 4], 1).astype(np.float32)
    return Pair(img, img, Correspondences(xy, xy, "depth"))


def test_correspondence_loss_targets_the_reference_prediction() -> None:
    pair = _pair()
    rng = np.random.default_rng(0)
    ref = torch.zeros(1, 3, 4, 4)
    ref[:, 2] = 5.0  # reference predicts class 2 everywhere
    agree = torch.zeros(1, 3, 4, 4)
    agree[:, 2] = 5.0
    disagree = torch.zeros(1, 3, 4, 4)
    disagree[:, 0] = 5.0
    low = correspondence_loss(ref, agree, [pair], (4, 4), 100, rng)
    high = correspondence_loss(ref, disagree, [pair], (4, 4), 100, rng)
    assert float(low) < 0.05 < 5.0 < float(high)


def test_correspondence_loss_moves_only_the_target() -> None:
    ref = torch.randn(1, 3, 4, 4, requires_grad=True)
    tgt = torch.randn(1, 3, 4, 4, requires_grad=True)
    correspondence_loss(ref, tgt, [_pair()], (4, 4), 100, np.random.default_rng(0)).backward()
    assert ref.grad is None or float(ref.grad.abs().sum()) == 0.0
    assert tgt.grad is not None and float(tgt.grad.abs().sum()) > 0


def test_training_set_labels_and_pairs(logs: list[Path], ref_data: SegTrainingSet) -> None:
    data = ref_data
    assert {im.traversal for im in data.labeled} == {str(logs[0])}
    assert data.reference_logs == [str(logs[0])]  # the synthetic reference traversal
    assert data.pairs and all(p.ref.traversal == str(logs[0]) for p in data.pairs)
    assert all(p.tgt.traversal == str(logs[1]) and p.corr.source == "depth" for p in data.pairs)
    assert all(im.image.shape == (48, 64, 3) for im in data.labeled)
    everything = build_training_set(logs, size=SIZE)
    assert len(everything.labeled) == 2 * len(data.labeled)


def test_reference_must_be_a_training_log(logs: list[Path], tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not among the training logs"):
        build_training_set(logs[:1], size=SIZE, reference=[tmp_path / "x.mcap"])


def test_short_run_lowers_both_losses(ref_data: SegTrainingSet) -> None:
    data = ref_data
    cfg = SegTrainConfig(input_size=SIZE, steps=20, batch_labeled=3, batch_pairs=1, corr_points=256)
    seg, summary = train_segmenter(data, cfg)
    first, last = summary.history[0], summary.history[-1]
    assert last[1] < first[1]  # L_ce
    assert last[2] > 0  # L_corr took part
    assert seg.classes == CLASSES and seg.input_size == SIZE
    assert summary.images_per_s > 0


def test_omega_zero_trains_on_cross_entropy_alone(ref_data: SegTrainingSet) -> None:
    data = ref_data
    cfg = SegTrainConfig(input_size=SIZE, steps=3, batch_labeled=2, omega=0.0)
    _, summary = train_segmenter(data, cfg)
    assert all(corr == 0.0 for _, _, corr in summary.history)


def test_train_seg_writes_a_loadable_checkpoint(logs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "seg.pt"
    cfg = SegTrainConfig(input_size=SIZE, steps=2, batch_labeled=2, batch_pairs=1)
    summary = train_seg(logs, out, cfg, label_logs=[logs[0]])
    assert summary.path == out and out.is_file()
    seg = load_segmenter(out)
    assert seg.info["label_logs"] == logs[0].name
    assert int(seg.info["pairs"]) == summary.pairs > 0


def test_cluster_classes_without_labels(logs: list[Path]) -> None:
    data = build_training_set(logs, size=SIZE, label_logs=[])
    assert data.labeled == []
    with pytest.raises(UsageError, match="no labelled images"):
        train_segmenter(data, SegTrainConfig(input_size=SIZE, steps=1))
    torch.manual_seed(0)
    init = Segmenter(PSPNet(preset("cpu", 3)), ["a", "b", "c"], cluster_palette(3), (40, 32))
    clustered = with_cluster_labels(data, init, 6)
    assert clustered.classes == tuple(f"cluster_{i}" for i in range(6))
    assert clustered.labeled and all(im.labels is not None and im.labels.shape == (48, 64)
                                     for im in clustered.labeled)
    assert all(im.traversal == str(logs[0]) for im in clustered.labeled)
    seg, _ = train_segmenter(clustered, SegTrainConfig(input_size=SIZE, steps=2, batch_labeled=2,
                                                       batch_pairs=1))
    assert seg.num_classes == 6 and len(set(seg.palette)) == 6


def test_images_must_match_the_input_size(logs: list[Path]) -> None:
    data = build_training_set(logs[:1], size=SIZE)
    with pytest.raises(UsageError, match="input size 80x60"):
        train_segmenter(data, SegTrainConfig(input_size=(80, 60), steps=1))


def test_miou_and_consistency() -> None:
    gt = np.array([[1, 1, 2, 2], [0, 3, 3, 3]], np.uint8)
    pred = np.array([[1, 2, 2, 2], [5, 3, 3, 1]], np.uint8)
    conf = confusion(pred, gt, 4)
    assert conf.sum() == 7  # the unlabeled pixel is left out
    miou, iou = mean_iou(conf)
    assert iou[1] == pytest.approx(1 / 3) and iou[2] == pytest.approx(2 / 3)
    assert iou[3] == pytest.approx(2 / 3) and np.isnan(iou[0])
    assert miou == pytest.approx((1 / 3 + 2 / 3 + 2 / 3) / 3)
    xy = np.array([[0, 0], [1, 0], [3, 1]], np.float32)
    assert consistency(gt, pred, xy, xy) == (1, 3)
