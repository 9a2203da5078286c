"""Training PSPNet segmentation: L = L_ce + omega * L_corr over labelled images and pairs.

L_ce is cross-entropy on images with labels (class 0, ``unlabeled``, is ignored). L_corr is
the correspondence cross-entropy of Larsson et al. (FGSN, ICCV 2019): for a pair of images
of one place under two conditions, the class the network predicts at a reference pixel
p_r is the target of its prediction at the matched pixel p_t. It is used rather than a
hinge on features because it acts on the very quantity the semantic branch consumes (the
arg-max class), shares L_ce's scale so omega = 1 needs no tuning, and needs no margin.
Because its targets are the network's own predictions, its weight ramps up from 0 over the
first ``corr_warmup`` share of the steps (without that, early noise cost reference mIoU).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.io.log import open_log
from logloc.models.segmentation import (
    PSPNet,
    Segmenter,
    cluster_palette,
    default_segmenter,
    fit_cluster_labels,
    images_to_tensor,
    load_segmenter,
    preset,
)
from logloc.synth import CLASSES, PALETTE
from logloc.training.correspondence import Pair, PosedImage, make_pairs, read_posed_images
from logloc.training.seg_config import SegTrainConfig

log = logging.getLogger(__name__)

IGNORE_CLASS = 0  # "unlabeled" in the synthetic (Cityscapes-like) class set


@dataclass(eq=False)
class SegTrainingSet:
    """Labelled images (L_ce) and cross-condition pairs (L_corr), resized to the input size."""

    labeled: list[PosedImage]
    pairs: list[Pair]
    classes: tuple[str, ...]
    palette: tuple[tuple[int, int, int], ...]
    logs: list[str] = field(default_factory=list)
    reference_logs: list[str] = field(default_factory=list)
    label_logs: list[str] = field(default_factory=list)


@dataclass
class TrainSummary:
    """What a run did: steps, final losses, wall time and training throughput."""

    path: Path | None
    steps: int
    labeled_images: int
    pairs: int
    loss_ce: float
    loss_corr: float
    seconds: float
    images_per_s: float
    history: list[tuple[int, float, float]] = field(default_factory=list)


def _is_reference_log(path: str) -> bool:
    with open_log([path]) as lg:
        meta = lg.metadata().get("logloc.synth", {})
    return meta.get("traversal") == "reference"


def build_training_set(
    logs: Sequence[str | os.PathLike[str]],
    *,
    size: tuple[int, int] = (160, 120),
    reference: Sequence[str | os.PathLike[str]] | None = None,
    label_logs: Sequence[str | os.PathLike[str]] | None = None,
    every_n: int = 1,
    correspondences: str = "auto",
    camera: str | None = None,
) -> SegTrainingSet:
    """Read traversals and pair every posed image with the nearest reference-traversal image.

    ``reference``: the traversals correspondences point into (default: logs a synthetic
    generator marked as the reference traversal, else the first log). ``label_logs``: the
    logs whose label channel feeds L_ce (default: every log that has one). Each log is one
    traversal.
    """
    paths = [str(Path(p)) for p in logs]
    if not paths:
        raise UsageError("segmentation training needs at least one log")
    refs = [str(Path(p)) for p in reference] if reference else [p for p in paths if _is_reference_log(p)]
    refs = refs or paths[:1]
    missing = [r for r in refs if r not in paths]
    if missing:
        raise UsageError(f"reference log {missing[0]} is not among the training logs")
    want_labels = set(paths) if label_logs is None else {str(Path(p)) for p in label_logs}
    images = {p: read_posed_images(p, size, every_n=every_n, camera=camera) for p in paths}
    labeled = [im for p in paths if p in want_labels for im in images[p] if im.labels is not None]
    for im in labeled:
        top = int(im.labels.max()) if im.labels is not None else 0
        if top >= len(CLASSES):
            raise UsageError(f"{im.traversal}: label id {top} outside the {len(CLASSES)}-class set")
    ref_images = [im for r in refs for im in images[r]]
    targets = [im for p in paths if p not in refs for im in images[p]]
    pairs = make_pairs(ref_images, targets, method=correspondences)
    log.info("training set: %d labelled images, %d pairs from %d logs", len(labeled), len(pairs), len(paths))
    return SegTrainingSet(labeled, pairs, tuple(CLASSES), tuple(PALETTE), paths, refs,
                          sorted(p for p in paths if p in want_labels))


def with_cluster_labels(data: SegTrainingSet, init: Segmenter, k: int, *, seed: int = 0) -> SegTrainingSet:
    """Replace the class set by k-means clusters of ``init``'s features (FGSN's fine classes).

    The reference images get the cluster ids as labels, so logs without any label channel
    can be trained on; L_corr then makes the clusters agree across conditions.
    """
    refs = set(data.reference_logs)
    seen: set[int] = set()
    uniq: list[PosedImage] = []
    for im in [p.ref for p in data.pairs] + [im for im in data.labeled if im.traversal in refs]:
        if id(im) not in seen:
            seen.add(id(im))
            uniq.append(im)
    if not uniq:
        raise UsageError("k-means classes need reference images")
    labels, _ = fit_cluster_labels(init, [im.image for im in uniq], k, seed=seed)
    labels = [lab if lab.shape == im.image.shape[:2] else
              np.asarray(cv2.resize(lab, im.image.shape[1::-1], interpolation=cv2.INTER_NEAREST), np.uint8)
              for im, lab in zip(uniq, labels, strict=True)]
    relabeled = {id(im): PosedImage(im.image, lab, im.depth_m, im.world_from_camera, im.k,
                                    im.traversal, im.stamp_ns, im.far_is_sky)
                 for im, lab in zip(uniq, labels, strict=True)}
    pairs = [Pair(relabeled.get(id(p.ref), p.ref), p.tgt, p.corr) for p in data.pairs]
    return SegTrainingSet(list(relabeled.values()), pairs,
                          tuple(f"cluster_{i}" for i in range(k)), cluster_palette(k),
                          data.logs, data.reference_logs, data.reference_logs)


def _augment(img: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Photometric jitter: exposure, contrast, colour cast, gamma."""
    x = img.astype(np.float32) / 255.0
    x = x ** rng.uniform(0.7, 1.5)
    x = x * rng.uniform(0.5, 1.4) * rng.uniform(0.85, 1.15, size=3).astype(np.float32)
    mean = x.mean()
    x = (x - mean) * rng.uniform(0.7, 1.3) + mean
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _points(corr_xy: NDArray[np.float32], size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    w, h = size
    xy = np.rint(corr_xy).astype(np.int64)
    return (torch.from_numpy(np.clip(xy[:, 0], 0, w - 1)), torch.from_numpy(np.clip(xy[:, 1], 0, h - 1)))


def correspondence_loss(
    logits_ref: torch.Tensor, logits_tgt: torch.Tensor, pairs: Sequence[Pair],
    size: tuple[int, int], points: int, rng: np.random.Generator,
) -> torch.Tensor:
    """Mean cross-entropy at p_t against the (detached) class predicted at p_r."""
    losses = []
    for i, pair in enumerate(pairs):
        n = len(pair.corr)
        pick = rng.choice(n, size=min(points, n), replace=False)
        xr, yr = _points(pair.corr.xy_ref[pick], size)
        xt, yt = _points(pair.corr.xy_tgt[pick], size)
        target = logits_ref[i, :, yr, xr].argmax(0).detach()
        losses.append(F.cross_entropy(logits_tgt[i, :, yt, xt].T, target))
    return torch.stack(losses).mean()


def train_segmenter(
    data: SegTrainingSet,
    config: SegTrainConfig = SegTrainConfig(),
    *,
    init: Segmenter | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Segmenter, TrainSummary]:
    """Train a PSPNet of ``config.preset`` on ``data``; returns the segmenter and a summary.

    ``init`` copies every weight whose shape matches (all but the classifier when the class
    set differs) before training.
    """
    config.validate()
    if not data.labeled:
        raise UsageError("segmentation training found no labelled images (use clusters for logs without labels)")
    w, h = config.input_size
    wrong = [im for im in data.labeled + [p.tgt for p in data.pairs] if im.image.shape[:2] != (h, w)]
    if wrong:
        raise UsageError(f"training images must be at the input size {w}x{h}, got "
                         f"{wrong[0].image.shape[1]}x{wrong[0].image.shape[0]} ({wrong[0].traversal})")
    prev_threads = torch.get_num_threads()
    if config.threads > 0:
        torch.set_num_threads(min(config.threads, os.cpu_count() or 1))
    try:
        return _train(data, config, init, progress)
    finally:
        torch.set_num_threads(prev_threads)


def _train(
    data: SegTrainingSet, config: SegTrainConfig, init: Segmenter | None,
    progress: Callable[[int, int], None] | None,
) -> tuple[Segmenter, TrainSummary]:
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = PSPNet(preset(config.preset, len(data.classes)))
    if init is not None:
        own = model.state_dict()
        same = {k: v for k, v in init.model.state_dict().items() if k in own and own[k].shape == v.shape}
        model.load_state_dict(same, strict=False)
        log.info("initialised %d of %d tensors from %s", len(same), len(own), init.checkpoint_id)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: (1.0 - s / config.steps) ** 0.9)
    size = config.input_size
    use_corr = config.omega > 0 and config.batch_pairs > 0 and bool(data.pairs)
    if config.omega > 0 and not data.pairs:
        log.warning("no correspondence pairs: training with cross-entropy alone")
    history: list[tuple[int, float, float]] = []
    ce_avg = corr_avg = 0.0
    images = 0
    model.train()
    start = time.perf_counter()
    for step in range(config.steps):
        idx = rng.integers(len(data.labeled), size=config.batch_labeled)
        imgs: list[NDArray[np.uint8]] = []
        labs: list[NDArray[np.uint8]] = []
        for i in idx:
            im = data.labeled[int(i)]
            assert im.labels is not None
            img, lab = im.image, im.labels
            if config.augment:
                img = _augment(img, rng)
                if rng.random() < 0.5:
                    img, lab = img[:, ::-1], lab[:, ::-1]
            imgs.append(np.ascontiguousarray(img))
            labs.append(np.ascontiguousarray(lab))
        batch_pairs: list[Pair] = []
        if use_corr:
            pick = rng.choice(len(data.pairs), size=min(config.batch_pairs, len(data.pairs)), replace=False)
            batch_pairs = [data.pairs[int(i)] for i in pick]
            imgs += [p.ref.image for p in batch_pairs] + [p.tgt.image for p in batch_pairs]
        logits = model(images_to_tensor(imgs, size))
        nb = config.batch_labeled
        target = torch.from_numpy(np.stack(labs).astype(np.int64))
        # Cluster ids have no "unlabeled" class: cluster 0 is a class like any other.
        ignore = IGNORE_CLASS if config.clusters == 0 else -100
        loss_ce = F.cross_entropy(logits[:nb], target, ignore_index=ignore)
        loss = loss_ce
        loss_corr = torch.zeros(())
        if batch_pairs:
            npr = len(batch_pairs)
            loss_corr = correspondence_loss(logits[nb : nb + npr], logits[nb + npr :], batch_pairs,
                                            size, config.corr_points, rng)
            ramp = min(1.0, step / (config.corr_warmup * config.steps)) if config.corr_warmup > 0 else 1.0
            loss = loss_ce + config.omega * ramp * loss_corr
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        images += len(imgs)
        ce, corr = float(loss_ce.detach()), float(loss_corr.detach())
        ce_avg = 0.9 * ce_avg + 0.1 * ce if step else ce
        corr_avg = 0.9 * corr_avg + 0.1 * corr if step else corr
        if step % 25 == 0 or step == config.steps - 1:
            history.append((step, ce_avg, corr_avg))
            log.info("step %d/%d  L_ce %.3f  L_corr %.3f", step, config.steps, ce_avg, corr_avg)
        if progress is not None:
            progress(step + 1, config.steps)
    seconds = time.perf_counter() - start
    model.eval()
    info = {
        "trained_by": "logloc train-seg",
        "train_config": str(asdict(config)),
        "logs": ",".join(Path(p).name for p in data.logs),
        "reference_logs": ",".join(Path(p).name for p in data.reference_logs),
        "label_logs": ",".join(Path(p).name for p in data.label_logs),
        "pairs": str(len(data.pairs)),
        "labeled_images": str(len(data.labeled)),
    }
    seg = Segmenter(model, data.classes, data.palette, size, info=info)
    summary = TrainSummary(None, config.steps, len(data.labeled), len(data.pairs), ce_avg, corr_avg,
                           seconds, images / seconds if seconds > 0 else 0.0, history)
    return seg, summary


def train_seg(
    logs: Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str],
    config: SegTrainConfig = SegTrainConfig(),
    *,
    reference: Sequence[str | os.PathLike[str]] | None = None,
    label_logs: Sequence[str | os.PathLike[str]] | None = None,
    every_n: int = 1,
    correspondences: str = "auto",
    camera: str | None = None,
    init: str | os.PathLike[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> TrainSummary:
    """``logloc train-seg``: read logs, train, write the checkpoint to ``output``.

    With ``config.clusters`` the classes are k-means clusters of the features of ``init``
    (default: the shipped segmenter) and no label channel is needed.
    """
    data = build_training_set(logs, size=config.input_size, reference=reference,
                              label_logs=label_logs, every_n=every_n,
                              correspondences=correspondences, camera=camera)
    init_seg = load_segmenter(init) if init is not None else None
    if config.clusters:
        base = init_seg or default_segmenter()
        data = with_cluster_labels(data, base, config.clusters, seed=config.seed)
    seg, summary = train_segmenter(data, config, init=init_seg, progress=progress)
    summary.path = seg.save(output)
    return summary


# ------------------------------------------------------------------------ evaluation


def confusion(pred: NDArray[np.uint8], gt: NDArray[np.uint8], num_classes: int) -> NDArray[np.int64]:
    """(C, C) counts, rows ground truth, columns prediction; ``unlabeled`` pixels left out."""
    g = np.asarray(gt, np.int64).ravel()
    p = np.asarray(pred, np.int64).ravel()
    keep = (g != IGNORE_CLASS) & (g < num_classes) & (p < num_classes)
    return np.bincount(g[keep] * num_classes + p[keep], minlength=num_classes**2).reshape(num_classes, num_classes)


def mean_iou(conf: NDArray[np.int64]) -> tuple[float, NDArray[np.float64]]:
    """mIoU over classes present in the ground truth, and the per-class IoU (NaN if absent)."""
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - np.diag(conf)
    present = conf.sum(1) > 0
    iou = np.full(conf.shape[0], np.nan)
    iou[present] = tp[present] / np.maximum(union[present], 1)
    return float(np.nanmean(iou)) if present.any() else float("nan"), iou


def consistency(pred_ref: NDArray[np.uint8], pred_tgt: NDArray[np.uint8], corr_xy_ref: NDArray[np.float32],
                corr_xy_tgt: NDArray[np.float32]) -> tuple[int, int]:
    """(same, total): corresponding pixels given the same class in both images."""
    if len(corr_xy_ref) == 0:
        return 0, 0
    h_r, w_r = pred_ref.shape
    h_t, w_t = pred_tgt.shape
    xr, yr = _points(corr_xy_ref, (w_r, h_r))
    xt, yt = _points(corr_xy_tgt, (w_t, h_t))
    a = pred_ref[yr.numpy(), xr.numpy()]
    b = pred_tgt[yt.numpy(), xt.numpy()]
    return int((a == b).sum()), int(a.size)
