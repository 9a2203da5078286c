"""Dense SIFT for a whole grid at once: OpenCV's upright SIFT descriptor as two matrix products.

OpenCV's ``SIFT.compute`` at keypoints of angle 0 (octave 0) weighs each pixel's
gradient by a Gaussian around the keypoint and spreads it trilinearly over 4 x 4 spatial
bins and 8 orientation bins. At angle 0 both the Gaussian and the spatial interpolation
factor into a row part and a column part, so the histogram of every grid point, every
bin and every size is ``A @ O @ B`` for an orientation channel ``O`` (the gradient
magnitude spread over 8 orientation bins): ``A`` holds the row weights of each (grid row,
bin row), ``B`` the column weights of each (grid column, bin column). A batch of images
of one size is two large matrix products instead of a loop over keypoints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

SIFT_DIM = 128
BINS = 4  # spatial bins per axis (OpenCV's SIFT_DESCR_WIDTH)
ORIENTATIONS = 8  # orientation bins (SIFT_DESCR_HIST_BINS)
_BIN_SCALE = 3.0  # a spatial bin is 3 x the keypoint scale (size / 2): SIFT_DESCR_SCL_FCTR
_MAG_CLAMP = 0.2  # SIFT_DESCR_MAG_THR
_INT_SCALE = 512.0  # SIFT_INT_DESCR_FCTR: the descriptor is stored as rounded bytes
_SIGMA = 1.6  # OpenCV's base scale; the input is assumed already blurred by 0.5
_INIT_SIGMA = 0.5
_FLT_EPS = float(np.finfo(np.float32).eps)
# Pixels per matrix product: bounds the orientation channels' memory (8 floats a pixel).
_BATCH_PIXELS = 1 << 20
# A matrix product call costs about as much as this many multiply-adds (numpy + BLAS setup).
_CALL_COST = 1_000_000


def grid_positions(length: int, margin: float, step: int) -> NDArray[np.float64]:
    """Grid coordinates along one axis, inset by ``margin``, as in vl_phow and logloc's v1."""
    return np.arange(margin, length - margin + 1e-6, step)


def axis_weights(length: int, centres: NDArray[np.float64], size: float) -> NDArray[np.float32]:
    """(BINS * len(centres), length) weights of each pixel on each (bin, centre), row (b, i).

    Row ``b * len(centres) + i`` is OpenCV's weight for spatial bin ``b`` of the keypoint
    at ``centres[i]`` (rounded, as OpenCV does): the Gaussian window (sigma = 2 bins) times
    the linear interpolation between neighbouring bin centres, zero outside the descriptor.
    """
    hist_width = _BIN_SCALE * size * 0.5
    radius = int(round(hist_width * math.sqrt(2.0) * (BINS + 1) * 0.5))
    pixels = np.arange(length, dtype=np.float64)
    out = np.zeros((BINS, len(centres), length), dtype=np.float64)
    for i, centre in enumerate(centres):
        offset = pixels - float(np.rint(centre))
        rel = offset / hist_width
        inside = (np.abs(offset) <= radius) & (rel + BINS / 2 - 0.5 > -1) & (
            rel + BINS / 2 - 0.5 < BINS
        )
        gauss = np.exp(-(rel**2) / (BINS * BINS * 0.5))
        bin_pos = rel + BINS / 2 - 0.5
        for b in range(BINS):
            tri = np.maximum(0.0, 1.0 - np.abs(bin_pos - b))
            out[b, i] = np.where(inside, gauss * tri, 0.0)
    return out.reshape(BINS * len(centres), length).astype(np.float32)


@dataclass(frozen=True)
class Band:
    """The weights of a run of grid points ``[first, stop)`` on one axis, cut to the pixels
    ``[lo, hi)`` they touch: (BINS * (stop - first), hi - lo), rows (bin, point)."""

    first: int
    stop: int
    lo: int
    hi: int
    weights: NDArray[np.float32]


def bands(weights: NDArray[np.float32], points: int, other: int) -> tuple[Band, ...]:
    """``weights`` (BINS * points, length) split into runs of grid points, each cut to its
    pixels, so the products skip the zeros outside every descriptor (most of the matrix).

    The run length minimises a cost model: multiply-adds (``other`` is the product's other
    dimension) plus a fixed cost per product call.
    """
    if points == 0:
        return ()
    support: NDArray[np.bool_] = np.any(weights.reshape(BINS, points, -1) != 0, axis=0)
    touched = np.any(support, axis=1)  # (points,): a point with no pixel has an empty band
    lows = np.where(touched, np.argmax(support, axis=1), 0)
    highs = np.where(touched, support.shape[1] - np.argmax(support[:, ::-1], axis=1), 1)

    def runs(run: int) -> list[tuple[int, int, int, int]]:
        out = []
        for first in range(0, points, run):
            stop = min(points, first + run)
            out.append((first, stop, int(lows[first:stop].min()), int(highs[first:stop].max())))
        return out

    def cost(run: int) -> float:
        return sum(BINS * (b - a) * (hi - lo) * other + _CALL_COST for a, b, lo, hi in runs(run))

    best = min(range(1, points + 1), key=cost)
    per_bin = weights.reshape(BINS, points, -1)
    return tuple(
        Band(a, b, lo, hi, np.ascontiguousarray(per_bin[:, a:b, lo:hi].reshape(BINS * (b - a), hi - lo)))
        for a, b, lo, hi in runs(best)
    )


@dataclass(frozen=True)
class DenseGrid:
    """The weights of one image shape: a grid of ``ny`` x ``nx`` points per keypoint size."""

    height: int
    width: int
    ny: int
    nx: int
    row_bands: tuple[tuple[Band, ...], ...]  # per size, over the image rows
    col_bands: tuple[tuple[Band, ...], ...]  # per size, over the image columns

    @property
    def n_sizes(self) -> int:
        return len(self.row_bands)

    @property
    def points(self) -> int:
        """Descriptors per image: every size at every grid point."""
        return self.n_sizes * self.ny * self.nx


def make_grid(height: int, width: int, sizes: Sequence[int], step: int) -> DenseGrid:
    """The weights of a grid with spacing ``step`` for keypoint ``sizes`` on an image shape.

    One grid for all sizes, inset by half the largest size (as OpenCV keypoints of logloc's
    first DenseVLAD were placed).
    """
    margin = max(sizes) / 2.0
    xs = grid_positions(width, margin, step)
    ys = grid_positions(height, margin, step)
    row_bands = tuple(
        bands(axis_weights(height, ys, size), len(ys), ORIENTATIONS * width) for size in sizes
    )
    col_bands = tuple(
        bands(axis_weights(width, xs, size), len(xs), BINS * len(ys) * ORIENTATIONS)
        for size in sizes
    )
    return DenseGrid(height, width, len(ys), len(xs), row_bands, col_bands)


def blurred(grey: NDArray[np.uint8]) -> NDArray[np.float32]:
    """The grey image at OpenCV SIFT's base scale (octave 0, sigma 1.6), float32."""
    sigma = math.sqrt(max(_SIGMA * _SIGMA - _INIT_SIGMA * _INIT_SIGMA, 0.01))
    return np.asarray(cv2.GaussianBlur(grey.astype(np.float32), (0, 0), sigma, sigmaY=sigma))


def orientation_channels(images: NDArray[np.float32]) -> NDArray[np.float32]:
    """(B, H, 8, W) gradient magnitude spread linearly over 8 orientation bins.

    ``images`` is (B, H, W). Gradients are central differences, zero on the outermost rows
    and columns (OpenCV leaves those pixels out); orientation 0 points right, 90 up.
    """
    n, height, width = images.shape
    dx = np.zeros((n * height, width), np.float32)
    dy = np.zeros((n * height, width), np.float32)
    if height > 2 and width > 2:
        dx.reshape(n, height, width)[:, 1:-1, 1:-1] = images[:, 1:-1, 2:] - images[:, 1:-1, :-2]
        dy.reshape(n, height, width)[:, 1:-1, 1:-1] = images[:, :-2, 1:-1] - images[:, 2:, 1:-1]
    # OpenCV's own fast atan2 (SIFT uses it too), ~50x numpy's arctan2 on AVX2.
    magnitude, angle = cv2.cartToPolar(dx, dy, angleInDegrees=True)
    angle *= np.float32(ORIENTATIONS / 360.0)  # [0, 8]: orientation bin units
    low = np.floor(angle)
    upper = np.subtract(angle, low, out=angle)
    upper *= magnitude
    lower = np.subtract(magnitude, upper, out=magnitude)
    low_bin = low.astype(np.int8)
    high_bin = low_bin + np.int8(1)
    low_bin &= ORIENTATIONS - 1  # 8 wraps to 0
    high_bin &= ORIENTATIONS - 1
    out = np.zeros((n * height, ORIENTATIONS, width), np.float32)
    for o in range(ORIENTATIONS):
        np.copyto(out[:, o], lower, where=low_bin == o)
        np.copyto(out[:, o], upper, where=high_bin == o)
    return out.reshape(n, height, ORIENTATIONS, width)


def raw_histograms(images: NDArray[np.float32], grid: DenseGrid) -> NDArray[np.float32]:
    """(B, n_sizes * ny * nx, 128) unnormalised SIFT histograms of blurred ``images`` (B, H, W).

    Descriptor order is size, then grid row, then grid column (OpenCV keypoint order of
    v1); within a descriptor, (bin row, bin column, orientation) as in OpenCV. Each image
    goes through its own matrix products of the same shapes, so an image's descriptors
    do not depend on the batch it came in (BLAS may sum in another order for other shapes).
    """
    n = images.shape[0]
    height, width, ny, nx = grid.height, grid.width, grid.ny, grid.nx
    channels = orientation_channels(images).reshape(n, height, ORIENTATIONS * width)
    out = np.empty((n, grid.n_sizes, ny, nx, BINS, BINS, ORIENTATIONS), np.float32)
    by_rows = np.empty((BINS, ny, ORIENTATIONS * width), np.float32)
    hist = np.empty((BINS * ny * ORIENTATIONS, BINS, nx), np.float32)
    for b in range(n):
        for s in range(grid.n_sizes):
            for band in grid.row_bands[s]:
                part = band.weights @ channels[b, band.lo : band.hi]
                by_rows[:, band.first : band.stop] = part.reshape(BINS, -1, ORIENTATIONS * width)
            flat = by_rows.reshape(BINS * ny * ORIENTATIONS, width)
            for band in grid.col_bands[s]:
                part = flat[:, band.lo : band.hi] @ band.weights.T
                hist[:, :, band.first : band.stop] = part.reshape(-1, BINS, band.stop - band.first)
            # (bin row, y, o, bin col, x) -> (y, x, bin row, bin col, o)
            out[b, s] = hist.reshape(BINS, ny, ORIENTATIONS, BINS, nx).transpose(1, 4, 0, 3, 2)
    return out.reshape(n, grid.points, SIFT_DIM)


def normalise_sift(hist: NDArray[np.float32]) -> NDArray[np.float32]:
    """OpenCV's final step, in place: unit length, clamp at 0.2, rescale to 512, round to bytes."""
    norm = np.sqrt(np.einsum("...i,...i->...", hist, hist))[..., None]
    norm *= np.float32(_MAG_CLAMP)
    clamped = np.minimum(hist, norm, out=hist)
    norm = np.sqrt(np.einsum("...i,...i->...", clamped, clamped))[..., None]
    scale = np.float32(_INT_SCALE) / np.maximum(norm, np.float32(_FLT_EPS))
    clamped *= scale
    np.rint(clamped, out=clamped)
    return np.minimum(clamped, np.float32(255.0), out=clamped)


def dense_sift(greys: Sequence[NDArray[np.uint8]], grid: DenseGrid) -> NDArray[np.float32]:
    """(B, points, 128) SIFT descriptors (byte-valued floats) of grey images of the grid's shape."""
    out = np.empty((len(greys), grid.points, SIFT_DIM), np.float32)
    per_batch = max(1, _BATCH_PIXELS // max(1, grid.height * grid.width))
    for first in range(0, len(greys), per_batch):
        chunk = greys[first : first + per_batch]
        images = np.stack([blurred(grey) for grey in chunk])
        out[first : first + len(chunk)] = normalise_sift(raw_histograms(images, grid))
    return out
