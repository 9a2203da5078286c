"""Segmenter: class ids at the input size, checkpoints round-trip, the shipped default works."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.segmentation import (
    PSPNet,
    Segmenter,
    cluster_palette,
    default_checkpoint_path,
    default_segmenter,
    load_segmenter,
    preset,
)
from logloc.synth import CLASSES, PALETTE, build_world, camera_info, render_frame
from logloc.synth.traversal import camera_pose_at


def _segmenter(num_classes: int = 4, size: tuple[int, int] = (64, 48)) -> Segmenter:
    torch.manual_seed(0)
    net = PSPNet(preset("cpu", num_classes)).eval()
    return Segmenter(net, [f"c{i}" for i in range(num_classes)], cluster_palette(num_classes), size)


def test_class_ids_at_each_input_size() -> None:
    seg = _segmenter()
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for h, w in [(48, 64), (37, 101), (240, 320)]]
    out = seg(images)
    assert [o.shape for o in out] == [(48, 64), (37, 101), (240, 320)]
    assert all(o.dtype == np.uint8 and int(o.max()) < 4 for o in out)


def test_batches_give_the_same_result_as_single_images() -> None:
    seg = _segmenter()
    seg.batch_size = 2
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(5)]
    together = seg(images)
    alone = [seg([im])[0] for im in images]
    assert all(np.array_equal(a, b) for a, b in zip(together, alone, strict=True))


def test_rejects_non_rgb_input() -> None:
    with pytest.raises(UsageError, match=r"\(H, W, 3\) uint8"):
        _segmenter()([np.zeros((48, 64), np.uint8)])


def test_checkpoint_round_trip(tmp_path: Path) -> None:
    seg = _segmenter(5, (80, 60))
    seg.info = {"note": "test"}
    path = seg.save(tmp_path / "seg.pt")
    back = load_segmenter(path)
    assert back.classes == seg.classes and back.palette == seg.palette
    assert back.input_size == (80, 60) and back.info["note"] == "test"
    assert back.checkpoint_id == seg.checkpoint_id != "untrained"
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) for _ in range(3)]
    # Weights are stored as float16: logits agree closely, class ids almost everywhere.
    assert torch.allclose(seg.predict_logits(images), back.predict_logits(images), atol=0.05)
    same = np.mean([np.mean(a == b) for a, b in zip(seg(images), back(images), strict=True)])
    assert same > 0.98


def test_bad_checkpoints(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="does not exist"):
        load_segmenter(tmp_path / "none.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(UsageError, match="cannot read"):
        load_segmenter(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(UsageError, match="not a logloc segmentation checkpoint"):
        load_segmenter(other)


def test_colorize_uses_the_palette() -> None:
    seg = _segmenter(3)
    lab = np.array([[0, 1], [2, 9]], np.uint8)
    rgb = seg.colorize(lab)
    assert tuple(rgb[0, 1]) == seg.palette[1] and tuple(rgb[1, 1]) == (0, 0, 0)
    assert len(set(cluster_palette(12))) == 12


def test_shipped_checkpoint_is_small_cached_and_segments_the_synthetic_world() -> None:
    path = default_checkpoint_path()
    assert path.is_file() and path.stat().st_size < 5_000_000
    seg = default_segmenter()
    assert default_segmenter() is seg
    assert seg.classes == CLASSES and seg.palette == PALETTE
    # A place of a world seed the checkpoint was not trained on, reference condition.
    world = build_world(3)
    cam = camera_info(320, 240)
    accs = []
    for s in (60.0, 180.0):
        rgb, labels, _ = render_frame(world, camera_pose_at(world, s), cam, "overcast")
        pred = seg([rgb])[0]
        assert pred.shape == labels.shape
        accs.append(np.mean(pred[labels > 0] == labels[labels > 0]))
    assert np.mean(accs) > 0.8


def test_shipped_registry_has_the_camvid_segmenter_for_real_logs() -> None:
    from logloc.models.segmentation import (
        SHIPPED_SEGMENTERS,
        resolve_segmenter,
        shipped_checkpoint_path,
        shipped_segmenter,
    )
    from logloc.models.segmentation.camvid import CAMVID_CLASSES, CAMVID_PALETTE

    assert set(SHIPPED_SEGMENTERS) == {"camvid", "synth"}
    path = shipped_checkpoint_path("camvid")
    assert path.is_file() and path.stat().st_size < 20_000_000
    cam = shipped_segmenter("camvid")
    assert cam.classes == CAMVID_CLASSES and cam.palette == CAMVID_PALETTE
    assert cam.classes[6] == "sign/symbol" and cam.palette[3] == (128, 64, 128)  # road, CamVid's colour
    assert resolve_segmenter(None) is cam and resolve_segmenter("camvid") is cam
    assert resolve_segmenter(None, synthetic=True) is default_segmenter() is shipped_segmenter("synth")
    assert resolve_segmenter(str(default_checkpoint_path())).classes == CLASSES
    with pytest.raises(UsageError, match="unknown shipped segmenter"):
        shipped_checkpoint_path("cityscapes")
    with pytest.raises(UsageError, match="does not exist"):
        resolve_segmenter("cityscapes")
