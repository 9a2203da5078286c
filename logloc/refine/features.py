"""Local features: OpenCV SIFT keypoints with uint8 descriptors (stored), RootSIFT for
matching, and mutual-nearest-neighbour + ratio-test matching."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

DEFAULT_MAX_KEYPOINTS = 1024
DEFAULT_RATIO = 0.85
DEFAULT_RESIZE_MAX = 512
DESCRIPTOR_DIM = 128


@dataclass(frozen=True, eq=False)
class LocalFeatures:
    """Keypoints of one image: pixel coordinates (N, 2) float32, SIFT descriptors (N, 128)
    uint8 (OpenCV's 8-bit SIFT: the stored, quantised form), detector response (N,)."""

    keypoints: NDArray[np.float32]
    descriptors: NDArray[np.uint8]
    scores: NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    def subset(self, keep: NDArray[np.intp] | NDArray[np.bool_]) -> LocalFeatures:
        return LocalFeatures(self.keypoints[keep], self.descriptors[keep], self.scores[keep])

    @staticmethod
    def empty() -> LocalFeatures:
        return LocalFeatures(np.zeros((0, 2), np.float32), np.zeros((0, DESCRIPTOR_DIM), np.uint8),
                             np.zeros(0, np.float32))


class SiftExtractor:
    """OpenCV SIFT on the grey image; the ``max_keypoints`` strongest are kept.

    Images larger than ``resize_max`` pixels on their long side are shrunk to it first (as
    hloc's ``resize_max``), which bounds the time per image. ``first_octave`` -1 is OpenCV's
    (and Lowe's) default, the image doubled before the first octave; 0 skips the doubling
    (the image is halved, then doubled back), ~3x faster with half the keypoints.
    """

    name = "sift-opencv"

    def __init__(self, max_keypoints: int = DEFAULT_MAX_KEYPOINTS, first_octave: int = -1,
                 resize_max: int = DEFAULT_RESIZE_MAX) -> None:
        if first_octave not in (-1, 0):
            raise ValueError(f"first_octave must be -1 or 0, got {first_octave}")
        self.max_keypoints = int(max_keypoints)
        self.first_octave = first_octave
        self.resize_max = int(resize_max)
        # positional: only this overload takes descriptorType (8-bit descriptors, the stored form)
        self._sift = cv2.SIFT_create(self.max_keypoints, 3, 0.04, 10.0, 1.6, cv2.CV_8U)  # type: ignore[attr-defined]

    def extract(self, image_rgb: NDArray[np.uint8]) -> LocalFeatures:
        grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY) if image_rgb.ndim == 3 else image_rgb
        h, w = grey.shape[:2]
        if min(h, w) < 16:
            return LocalFeatures.empty()
        scale = min(1.0, self.resize_max / max(h, w))
        if self.first_octave == 0:
            scale *= 0.5
        if scale < 1.0:
            size = (max(8, round(w * scale)), max(8, round(h * scale)))
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        kps, desc = self._sift.detectAndCompute(grey, None)
        if desc is None or not kps:
            return LocalFeatures.empty()
        xy = np.array([k.pt for k in kps], dtype=np.float32)
        if scale < 1.0:
            # pixel centres of the shrunk image in the input's pixels
            xy = (xy + 0.5) * np.array([w / grey.shape[1], h / grey.shape[0]], np.float32) - 0.5
        resp = np.array([k.response for k in kps], dtype=np.float32)
        # nfeatures keeps the strongest but may return a few more (ties, orientations).
        order = np.argsort(-resp, kind="stable")[: self.max_keypoints]
        return LocalFeatures(xy[order], np.ascontiguousarray(desc[order], dtype=np.uint8), resp[order])


def root_sift(desc: NDArray[np.uint8]) -> NDArray[np.float32]:
    """RootSIFT (Arandjelović & Zisserman 2012): L1-normalise, square root; unit L2 norm."""
    d = desc.astype(np.float32)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-6)
    return np.sqrt(d, out=d)


def match_mutual_ratio(
    q: NDArray[np.float32], r: NDArray[np.float32], ratio: float = DEFAULT_RATIO
) -> NDArray[np.intp]:
    """Matches (M, 2) of rows of ``q`` to rows of ``r`` (unit-norm descriptors) that are each
    other's nearest neighbour and pass Lowe's ratio test (best distance < ratio x second)."""
    if q.shape[0] == 0 or r.shape[0] == 0:
        return np.zeros((0, 2), np.intp)
    # cv2.gemm, not numpy's matmul: OpenBLAS's thread pool on small products is ~100x slower
    # on a busy machine (0.4 ms vs 45 ms for 300 x 300 x 128 here).
    sim = np.asarray(cv2.gemm(np.ascontiguousarray(q, np.float32), np.ascontiguousarray(r, np.float32), 1.0,
                              None, 0.0, flags=cv2.GEMM_2_T))  # type: ignore[call-overload]
    nn12 = np.argmax(sim, axis=1)
    nn21 = np.argmax(sim, axis=0)
    rows = np.arange(q.shape[0])
    mutual = nn21[nn12] == rows
    if r.shape[0] >= 2:
        top2 = -np.partition(-sim, 1, axis=1)[:, :2]
        d1 = np.sqrt(np.maximum(2.0 - 2.0 * top2[:, 0], 0.0))
        d2 = np.sqrt(np.maximum(2.0 - 2.0 * top2[:, 1], 0.0))
        ok = mutual & (d1 < ratio * d2)
    else:
        ok = mutual
    return np.stack([rows[ok], nn12[ok]], axis=1).astype(np.intp)


def match_batched(
    q: NDArray[np.float32], r: NDArray[np.float32], offsets: NDArray[np.int64], ratio: float = DEFAULT_RATIO
) -> list[NDArray[np.intp]]:
    """``match_mutual_ratio`` of ``q`` against each of several images at once: ``r`` holds
    their descriptors stacked, image j in rows ``offsets[j]:offsets[j + 1]``. One matrix
    product for all of them (the cost of verifying many retrieved images); matches of image
    j index its own rows."""
    n_img = int(offsets.shape[0]) - 1
    empty = np.zeros((0, 2), np.intp)
    if q.shape[0] == 0 or r.shape[0] == 0:
        return [empty] * n_img
    sim = np.asarray(cv2.gemm(np.ascontiguousarray(q, np.float32), np.ascontiguousarray(r, np.float32), 1.0,
                              None, 0.0, flags=cv2.GEMM_2_T))  # type: ignore[call-overload]
    nn21 = np.argmax(sim, axis=0)  # columns are one image's rows: the mutual check stays per image
    rows = np.arange(q.shape[0])
    out: list[NDArray[np.intp]] = []
    for j in range(n_img):
        a, b = int(offsets[j]), int(offsets[j + 1])
        if b <= a:
            out.append(empty)
            continue
        s = sim[:, a:b]
        nn12 = np.argmax(s, axis=1)
        mutual = nn21[a + nn12] == rows
        if b - a >= 2:
            top2 = -np.partition(-s, 1, axis=1)[:, :2]
            d1 = np.sqrt(np.maximum(2.0 - 2.0 * top2[:, 0], 0.0))
            d2 = np.sqrt(np.maximum(2.0 - 2.0 * top2[:, 1], 0.0))
            ok = mutual & (d1 < ratio * d2)
        else:
            ok = mutual
        out.append(np.stack([rows[ok], nn12[ok]], axis=1).astype(np.intp))
    return out
