"""k-means fine-grained classes: recovers separated clusters, labels images at the model size."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from logloc.errors import UsageError
from logloc.models.segmentation import (
    PSPNet,
    Segmenter,
    assign,
    cluster_palette,
    fit_cluster_labels,
    kmeans,
    preset,
)


def test_kmeans_recovers_separated_blobs() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], np.float32)
    truth = rng.integers(0, 4, 800)
    x = centres[truth] + rng.normal(0, 0.5, (800, 3)).astype(np.float32)
    cent = kmeans(x, 4, seed=1)
    ids = assign(x, cent)
    # Each found cluster holds exactly one true blob.
    for k in range(4):
        assert len(set(truth[ids == k])) == 1
    assert len(set(ids)) == 4


def test_kmeans_needs_enough_points() -> None:
    with pytest.raises(UsageError, match="k-means"):
        kmeans(np.zeros((3, 2), np.float32), 5)


def test_cluster_labels_cover_images_at_model_size() -> None:
    torch.manual_seed(0)
    seg = Segmenter(PSPNet(preset("cpu", 3)), ["a", "b", "c"], cluster_palette(3), (64, 48))
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (96, 128, 3), dtype=np.uint8) for _ in range(3)]
    labels, cent = fit_cluster_labels(seg, images, 5, samples=500)
    assert cent.shape == (5, seg.model.feature_channels)
    assert [lab.shape for lab in labels] == [(48, 64)] * 3
    assert int(max(lab.max() for lab in labels)) < 5
    assert len(np.unique(np.concatenate([lab.ravel() for lab in labels]))) > 1


def test_cluster_segmenter_predicts_nearest_centroid(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from logloc.models.segmentation import load_segmenter
    from logloc.models.segmentation.clusters import cluster_segmenter

    torch.manual_seed(0)
    base = Segmenter(PSPNet(preset("cpu", 3)), ["a", "b", "c"], cluster_palette(3), (64, 48))
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:48, 0:64]
    images = [np.stack([(x * (i + 1)) % 256, y * 5, (x + y * i) % 256], 2).astype(np.uint8)
              for i in range(4)]
    images += [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(2)]
    seg = cluster_segmenter(base, images, 6, input_size=(48, 32))
    assert seg.num_classes == 6 and seg.input_size == (48, 32) and base.num_classes == 3
    labels = seg(images)
    assert [lab.shape for lab in labels] == [(48, 64)] * 6
    used = np.unique(np.concatenate([lab.ravel() for lab in labels]))
    assert used.size > 1 and used.max() < 6
    # the classifier is the unit centroids: argmax = the nearest centroid in cosine
    feats = torch.nn.functional.normalize(seg.predict_features(images[:1]), dim=1)[0]
    w = seg.model.classifier.weight[:, :, 0, 0]
    low = (w @ feats.reshape(feats.shape[0], -1)).argmax(0).reshape(feats.shape[1:])
    up = torch.nn.functional.interpolate(seg.predict_logits(images[:1]), size=feats.shape[1:],
                                         mode="bilinear", align_corners=False)
    assert (up[0].argmax(0) == low).float().mean() > 0.8
    seg.save(tmp_path / "c.pt")
    again = load_segmenter(tmp_path / "c.pt")
    assert np.array_equal(again(images[:2])[0], seg(images[:2])[0])
