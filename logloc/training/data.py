"""Posed traversals for training: frames read from logs into memory at the model's size."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from logloc.errors import LoglocError, LogReadError, UsageError
from logloc.io.log import FrameFilter, PoseSpec, open_log
from logloc.models import segmentation
from logloc.models.preprocess import resize_image, resize_labels

logger = logging.getLogger(__name__)

SEMANTIC_AUTO = "auto"  # the log's label channel, else the segmentation model, else none
SEMANTIC_LABELS = "labels"  # the log's label channel only; frames without one get none
SEMANTIC_SEGMENTER = "segmenter"  # always the segmentation model
SEMANTIC_NONE = "none"  # no semantic input (all-"unlabeled" maps)
SEMANTIC_SOURCES = (SEMANTIC_AUTO, SEMANTIC_LABELS, SEMANTIC_SEGMENTER, SEMANTIC_NONE)

Segmenter = Callable[[Sequence[NDArray[np.uint8]]], list[NDArray[np.uint8]]]


@dataclass
class Traversal:
    """One log's posed frames: images (N, H, W, 3), labels (N, H, W), camera centres (N, 3)
    and forward (optical z) unit vectors (N, 3) in the world frame."""

    name: str
    images: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    centres: NDArray[np.float64]
    forwards: NDArray[np.float64]
    has_labels: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.images.shape[0])


def default_segmenter() -> Segmenter | None:
    """The segmentation model of logloc.models.segmentation, or None while it is missing."""
    factory = getattr(segmentation, "default_segmenter", None)
    if factory is None:
        return None
    try:
        seg: Segmenter = factory()
    except LoglocError as err:
        logger.warning("segmentation model unavailable: %s", err)
        return None
    return seg


def read_traversal(
    path: str | Path, width: int, height: int, *, semantic_source: str = SEMANTIC_AUTO,
    every_n: int = 1, camera: str | None = None, segmenter: Segmenter | None = None,
    keep_aspect: bool = False,
) -> Traversal:
    """Posed frames of one log resized to ``width`` x ``height`` (frames without a pose skipped).

    ``keep_aspect``: frames are instead shrunk to fit inside ``width`` x ``height`` with
    their aspect ratio kept, never enlarged (the generic trainer crops them itself).

    Labels come from the log's label channel (``labels``, ``auto``), from ``segmenter``
    (``segmenter``; ``auto`` for frames the log has none for), or are all zero (``none``,
    or no source; ``has_labels`` tells which).

    Raises:
        UsageError: unknown semantic source, or ``segmenter`` asked for and none exists.
        LogReadError: the log has no posed image.
    """
    if semantic_source not in SEMANTIC_SOURCES:
        raise UsageError(f"unknown semantic source '{semantic_source}'; choose one of: "
                         f"{', '.join(SEMANTIC_SOURCES)}")
    if semantic_source == SEMANTIC_SEGMENTER and segmenter is None:
        raise UsageError("--semantic-source segmenter: no segmentation model is available")
    images: list[NDArray[np.uint8]] = []
    labels: list[NDArray[np.uint8]] = []
    has: list[bool] = []
    raw_for_seg: list[int] = []
    raw_images: list[NDArray[np.uint8]] = []
    centres: list[NDArray[np.float64]] = []
    forwards: list[NDArray[np.float64]] = []
    cams = [camera] if camera else None
    with open_log([path]) as lg:
        frames = lg.frames(cams, FrameFilter(every_n=every_n, require_pose=True), poses=PoseSpec(),
                           with_labels=semantic_source in (SEMANTIC_LABELS, SEMANTIC_AUTO))
        for frame in frames:
            assert frame.world_from_camera is not None
            if keep_aspect:
                fh, fw = frame.image.shape[:2]
                scale = min(width / fw, height / fh, 1.0)
                size = (max(1, round(fw * scale)), max(1, round(fh * scale)))
            else:
                size = (width, height)
            images.append(resize_image(frame.image, *size))
            centres.append(np.asarray(frame.world_from_camera.t_xyz, dtype=np.float64))
            forwards.append(np.asarray(frame.world_from_camera.rotation[:, 2], dtype=np.float64))
            if semantic_source != SEMANTIC_SEGMENTER and frame.labels is not None:
                labels.append(resize_labels(frame.labels, *size))
                has.append(True)
            else:
                labels.append(np.zeros((size[1], size[0]), dtype=np.uint8))
                has.append(False)
                if semantic_source in (SEMANTIC_AUTO, SEMANTIC_SEGMENTER) and segmenter is not None:
                    raw_for_seg.append(len(images) - 1)
                    raw_images.append(frame.image)
    if not images:
        raise LogReadError(f"{path}: no image with a pose to train on")
    if raw_for_seg and segmenter is not None:
        for index, predicted in zip(raw_for_seg, segmenter(raw_images), strict=True):
            labels[index] = resize_labels(predicted, images[index].shape[1], images[index].shape[0])
            has[index] = True
    name = Path(path).name
    logger.info("%s: %d posed frames (%d with labels)", name, len(images), sum(has))
    return Traversal(name, np.stack(images), np.stack(labels), np.stack(centres),
                     np.stack(forwards), np.asarray(has, dtype=bool))
