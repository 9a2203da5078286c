"""Fine-grained classes for logs without labels: k-means clusters of per-pixel features (FGSN)."""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.models.segmentation.pspnet import PSPNet
from logloc.models.segmentation.segmenter import Segmenter, cluster_palette


def kmeans(
    features: NDArray[np.float32], k: int, *, iters: int = 25, seed: int = 0
) -> NDArray[np.float32]:
    """Lloyd's k-means with k-means++ seeding on (N, C) features -> (k, C) centroids.

    Raises:
        UsageError: if there are fewer features than clusters.
    """
    x = torch.as_tensor(np.asarray(features, np.float32))
    n = x.shape[0]
    if k < 2 or n < k:
        raise UsageError(f"k-means needs 2 <= k <= number of features, got k={k}, {n} features")
    gen = torch.Generator().manual_seed(seed)
    centres = [x[int(torch.randint(n, (1,), generator=gen))]]
    d2 = ((x - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        probs = d2 / d2.sum() if float(d2.sum()) > 0 else torch.full((n,), 1.0 / n)
        c = x[int(torch.multinomial(probs, 1, generator=gen))]
        centres.append(c)
        d2 = torch.minimum(d2, ((x - c) ** 2).sum(1))
    cent = torch.stack(centres)
    for _ in range(iters):
        ids = torch.cdist(x, cent).argmin(1)
        sums = torch.zeros_like(cent).index_add_(0, ids, x)
        counts = torch.bincount(ids, minlength=k).to(x.dtype)
        empty = counts == 0
        new = sums / counts.clamp(min=1)[:, None]
        new[empty] = cent[empty]  # an empty cluster keeps its centre rather than vanish
        if torch.allclose(new, cent):
            cent = new
            break
        cent = new
    return cent.numpy().astype(np.float32)


def assign(features: NDArray[np.float32], centroids: NDArray[np.float32]) -> NDArray[np.int64]:
    """Nearest centroid of each (N, C) feature."""
    x = torch.as_tensor(np.asarray(features, np.float32))
    c = torch.as_tensor(np.asarray(centroids, np.float32))
    return torch.cdist(x, c).argmin(1).numpy()


def _normalised(feats: torch.Tensor) -> torch.Tensor:
    return F.normalize(feats, dim=1)


def fit_cluster_labels(
    segmenter: Segmenter,
    images: Sequence[NDArray[np.uint8]],
    k: int,
    *,
    samples: int = 20_000,
    seed: int = 0,
) -> tuple[list[NDArray[np.uint8]], NDArray[np.float32]]:
    """Cluster the segmenter's head features of ``images`` into k classes.

    Returns one (H, W) uint8 cluster-id image per input, at the segmenter's input size, and
    the (k, C) centroids of the L2-normalised features. These serve as training labels for
    logs without a label channel.
    """
    if not 2 <= k <= 255:
        raise UsageError(f"number of clusters must be 2-255, got {k}")
    if not images:
        raise UsageError("k-means clusters need at least one image")
    feats = [_normalised(segmenter.predict_features([img])) for img in images]
    flat = torch.cat([f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]) for f in feats])
    gen = torch.Generator().manual_seed(seed)
    pick = torch.randperm(flat.shape[0], generator=gen)[:samples]
    centroids = kmeans(flat[pick].numpy(), k, seed=seed)
    w, h = segmenter.input_size
    labels: list[NDArray[np.uint8]] = []
    for f in feats:
        fh, fw = f.shape[-2:]
        ids = assign(f[0].permute(1, 2, 0).reshape(-1, f.shape[1]).numpy(), centroids)
        grid = torch.as_tensor(ids.reshape(1, 1, fh, fw), dtype=torch.float32)
        up = F.interpolate(grid, size=(h, w), mode="nearest")[0, 0].to(torch.uint8).numpy()
        labels.append(up)
    return labels, centroids


def cluster_segmenter(
    base: Segmenter,
    images: Sequence[NDArray[np.uint8]],
    k: int,
    *,
    input_size: tuple[int, int] | None = None,
    samples: int = 20_000,
    seed: int = 0,
) -> Segmenter:
    """A segmenter whose k classes are k-means clusters of ``base``'s head features (FGSN).

    The features of ``images`` (at ``input_size``, default ``base``'s) are L2-normalised
    and clustered; the copy of ``base``'s PSPNet that is returned has its classifier
    replaced by the unit-length centroids, so its argmax is the nearest centroid in
    cosine distance: per-pixel cluster ids for logs that have no labels. ``base`` is
    unchanged. Fine-tuning it (``train_segmenter`` with CE on its own cluster maps plus
    the cross-condition correspondence loss) gives FGSN's self-supervised classes.

    Raises:
        UsageError: k outside 2..255 or no images.
    """
    if not 2 <= k <= 255:
        raise UsageError(f"number of clusters must be 2-255, got {k}")
    if not images:
        raise UsageError("k-means clusters need at least one image")
    size = input_size or base.input_size
    palette = [(int(r), int(g), int(b)) for r, g, b in base.palette]
    probe = Segmenter(base.model, base.classes, palette, size, info=base.info,
                      checkpoint_id=base.checkpoint_id)
    feats = [_normalised(probe.predict_features(images[i:i + 64])) for i in range(0, len(images), 64)]
    flat = torch.cat([f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]) for f in feats])
    gen = torch.Generator().manual_seed(seed)
    pick = torch.randperm(flat.shape[0], generator=gen)[:samples]
    centroids = torch.from_numpy(kmeans(flat[pick].numpy(), k, seed=seed))
    cfg = type(base.model.config).from_dict({**base.model.config.to_dict(), "num_classes": k})
    model = PSPNet(cfg)
    state = {key: v for key, v in copy.deepcopy(base.model.state_dict()).items()
             if not key.startswith("classifier.")}
    model.load_state_dict(state, strict=False)
    with torch.no_grad():
        model.classifier.weight.copy_(F.normalize(centroids, dim=1)[:, :, None, None])
        assert model.classifier.bias is not None
        model.classifier.bias.zero_()
    model.eval()
    info = {**base.info, "clusters_of": base.checkpoint_id, "clusters": str(k),
            "cluster_images": str(len(images))}
    return Segmenter(model, [f"cluster_{i:02d}" for i in range(k)], cluster_palette(k), size,
                     info=info, checkpoint_id="untrained")
