"""Semantic classes of the synthetic world: fixed ids, Cityscapes-like names and colours."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

CLASSES: tuple[str, ...] = (
    "unlabeled",
    "road",
    "sidewalk",
    "building",
    "wall",
    "fence",
    "pole",
    "traffic sign",
    "vegetation",
    "terrain",
    "sky",
    "car",
)

UNLABELED = 0
ROAD = 1
SIDEWALK = 2
BUILDING = 3
WALL = 4
FENCE = 5
POLE = 6
TRAFFIC_SIGN = 7
VEGETATION = 8
TERRAIN = 9
SKY = 10
CAR = 11

# Cityscapes colours for the same classes, so label images look familiar in viewers.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 0, 0),
    (128, 64, 128),
    (244, 35, 232),
    (70, 70, 70),
    (102, 102, 156),
    (190, 153, 153),
    (153, 153, 153),
    (220, 220, 0),
    (107, 142, 35),
    (152, 251, 152),
    (70, 130, 180),
    (0, 0, 142),
)

assert len(PALETTE) == len(CLASSES)


def colorize_labels(labels: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W) class ids -> (H, W, 3) RGB palette image; unknown ids map to black."""
    lut = np.zeros((256, 3), dtype=np.uint8)
    lut[: len(PALETTE)] = np.asarray(PALETTE, dtype=np.uint8)
    return lut[np.asarray(labels, dtype=np.uint8)]
