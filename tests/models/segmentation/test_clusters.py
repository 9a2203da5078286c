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
