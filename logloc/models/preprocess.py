"""Numpy images and label maps to the network's input tensors (resize, normalise)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from .hybrid import RGB_MEAN, RGB_STD

_MEAN = np.array(RGB_MEAN, dtype=np.float32) * 255.0
_STD = np.array(RGB_STD, dtype=np.float32) * 255.0


def resize_image(image: NDArray[np.uint8], width: int, height: int) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 resized to (height, width, 3) (area when shrinking, linear else)."""
    if image.shape[1] == width and image.shape[0] == height:
        return image
    shrink = image.shape[1] > width and image.shape[0] > height
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(image, (width, height), interpolation=interp), dtype=np.uint8)


def resize_labels(labels: NDArray[np.uint8], width: int, height: int) -> NDArray[np.uint8]:
    """(H, W) class ids resized with nearest neighbour (ids are not averaged)."""
    if labels.shape[1] == width and labels.shape[0] == height:
        return labels
    return np.asarray(cv2.resize(labels, (width, height), interpolation=cv2.INTER_NEAREST),
                      dtype=np.uint8)


def rgb_tensor(images: Sequence[NDArray[np.uint8]] | NDArray[np.uint8], width: int,
               height: int) -> Tensor:
    """(B, 3, height, width) float32, ImageNet-normalised, from uint8 RGB images."""
    batch = np.stack([resize_image(im, width, height) for im in images]).astype(np.float32)
    batch = (batch - _MEAN) / _STD
    return torch.from_numpy(np.ascontiguousarray(batch.transpose(0, 3, 1, 2)))


def label_tensor(labels: Sequence[NDArray[np.uint8]] | NDArray[np.uint8], width: int,
                 height: int) -> Tensor:
    """(B, height, width) int64 class ids from uint8 label images."""
    batch = np.stack([resize_labels(lb, width, height) for lb in labels])
    return torch.from_numpy(batch.astype(np.int64))


def input_size(image_h: int, image_w: int, width: int, height: int) -> tuple[int, int]:
    """(w, h) of an ``image_w`` x ``image_h`` image at the area of ``width`` x ``height``
    with its aspect ratio kept (each side at least 16 pixels, so extreme shapes stay usable)."""
    area = float(width * height)
    aspect = image_w / max(1, image_h)
    w = max(16, round((area * aspect) ** 0.5))
    h = max(16, round((area / aspect) ** 0.5))
    return w, h


def keep_aspect_batches(images: Sequence[NDArray[np.uint8]], width: int,
                        height: int) -> list[tuple[list[int], Tensor]]:
    """The images in groups of one input size (``input_size``): (indices, tensor) each."""
    groups: dict[tuple[int, int], list[int]] = {}
    for i, im in enumerate(images):
        groups.setdefault(input_size(im.shape[0], im.shape[1], width, height), []).append(i)
    return [(idx, rgb_tensor([images[i] for i in idx], w, h)) for (w, h), idx in groups.items()]
