"""SeqSLAM-style thumbnail descriptor: small grey image with per-patch normalisation."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import DescriptorError

from .base import METRIC_L1, DescriptorMethod
from .registry import register

# Patches whose grey-level std is below this (in 0..255 units) are treated as constant;
# normalising them would only amplify JPEG noise, and a zero std would give NaN.
_FLAT_STD = 1e-3


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise DescriptorError(f"thumbnail option {name} must be a positive integer, got {value!r}")
    return int(value)


def patch_normalise(grey: NDArray[np.float32], patch: int) -> NDArray[np.float32]:
    """Each non-overlapping ``patch`` x ``patch`` block to zero mean, unit std.

    ``grey`` is (H, W) with H and W multiples of ``patch``. Constant blocks become zeros.
    """
    height, width = grey.shape
    blocks = grey.reshape(height // patch, patch, width // patch, patch)
    mean = blocks.mean(axis=(1, 3), keepdims=True)
    std = blocks.std(axis=(1, 3), keepdims=True)
    centred = blocks - mean
    safe_std = np.where(std > _FLAT_STD, std, np.float32(1.0))
    normalised = np.where(std > _FLAT_STD, centred / safe_std, np.float32(0.0))
    return normalised.reshape(height, width).astype(np.float32, copy=False)


@register("thumbnail")
class Thumbnail(DescriptorMethod):
    """Grey, INTER_AREA resize to ``width`` x ``height``, patch normalisation, flatten.

    Compared with the L1 distance (SeqSLAM's sum of absolute differences). Needs no fit.

    Args:
        width: thumbnail width in pixels, a multiple of ``patch``.
        height: thumbnail height in pixels, a multiple of ``patch``.
        patch: side of the square normalisation patches.
    """

    metric = METRIC_L1
    needs_fit = False

    def __init__(self, width: int = 32, height: int = 24, patch: int = 8) -> None:
        self.width = _positive_int("width", width)
        self.height = _positive_int("height", height)
        self.patch = _positive_int("patch", patch)
        if self.width % self.patch or self.height % self.patch:
            raise DescriptorError(
                f"thumbnail size {self.width}x{self.height} is not a multiple of patch {self.patch}"
            )

    @property
    def dim(self) -> int:
        return self.width * self.height

    def options(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "patch": self.patch}

    def _describe_one(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        # Resizing in float keeps the sub-grey-level detail that INTER_AREA averages out.
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        small = cv2.resize(grey, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return patch_normalise(np.asarray(small, dtype=np.float32), self.patch).ravel()
