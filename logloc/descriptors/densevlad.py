"""DenseVLAD (Torii et al.): dense multi-scale RootSIFT, VLAD on a k-means vocabulary."""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.errors import DescriptorError

from .base import METRIC_L2, DescriptorMethod, check_image
from .blas import blas_threads
from .dense_sift import SIFT_DIM, DenseGrid, dense_sift, make_grid
from .registry import register
from .vlad import (
    Reservoir,
    fit_pca_whitening,
    kmeans,
    l2_normalise_rows,
    root_sift,
    vlad_batch,
)

logger = logging.getLogger(__name__)

_MAX_CACHED_GRIDS = 32  # dense-SIFT weight matrices kept, one per resized image shape
_FIT_BATCH = 32  # fit images described together


def _int_option(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise DescriptorError(
            f"densevlad option {name} must be an integer >= {minimum}, got {value!r}"
        )
    return int(value)


@register("densevlad")
class DenseVLAD(DescriptorMethod):
    """DenseVLAD: dense multi-scale RootSIFT, hard-assigned VLAD, optional PCA whitening.

    Images are turned grey and resized so the long side is ``long_side``; upright SIFT
    descriptors are computed on a grid with spacing ``step`` px at each keypoint size in
    ``sizes`` (OpenCV's SIFT descriptor, for the whole grid and batch at once: see
    ``dense_sift``); RootSIFT; hard assignment to a ``k``-word vocabulary learned by
    k-means on at most ``max_fit_descriptors`` descriptors sampled from the fit images;
    VLAD with intra-normalisation and global L2 (k * 128 dims). With ``pca_dim`` > 0 the
    VLAD vectors are PCA-whitened to ``pca_dim`` dims (learned on at most
    ``pca_max_images`` fit images) and L2-normalised again; the dimension is capped at
    (number of PCA images - 1), the rank of the centred data, so a small fit set gives
    fewer dims. Compared with the L2 distance.

    Version 2 (this one) computes the descriptors as matrix products, with 12-14x less
    CPU per image than version 1's ``cv2.SIFT.compute`` at keypoints (docs/methods.md); its bytes match OpenCV's but for
    rounding in under 0.01 % of them, and the vocabulary a fit learns differs slightly, so
    maps of version 1 are refused (rebuild them).

    Args:
        long_side: long side in pixels after resizing; 0 keeps the image size. The
            default, 160, retrieved best on the corridor set (0.88 recall@1, against 0.86
            at 240 and 0.81-0.87 at 320 for 2-4 times the cost) and bounds the cost per
            image whatever the camera's resolution.
        sizes: OpenCV keypoint sizes (px) of the dense grids. OpenCV's spatial bin is
            1.5 x size, so a descriptor covers about 6 x size px.
        step: grid spacing in pixels (6 retrieved as well as 4 on corridor at half the
            cost).
        k: vocabulary size.
        pca_dim: output dims after PCA whitening; 0 (the default) turns PCA off.
            Whitening learned on 111 corridor or 160 Nordland images (110 / 159 dims)
            halved recall@1; learned on 800 Nordland images (512 dims) it raised it from
            0.41 to 0.47. Turn it on for maps of many hundreds of images or more.
        power: signed power normalisation exponent applied before intra-normalisation;
            1.0 (the default) turns it off; 0.5 gained one corridor query and lost on
            Nordland.
        seed: seed of the descriptor sampling and k-means.
        max_fit_descriptors: cap on the descriptors k-means sees.
        kmeans_iterations: cap on Lloyd iterations.
        pca_max_images: cap on the fit images the PCA is learned from.
    """

    metric = METRIC_L2
    needs_fit = True
    version = 2

    def __init__(
        self,
        long_side: int = 160,
        sizes: Sequence[int] = (4, 6, 8, 10),
        step: int = 6,
        k: int = 128,
        pca_dim: int = 0,
        power: float = 1.0,
        seed: int = 0,
        max_fit_descriptors: int = 100_000,
        kmeans_iterations: int = 30,
        pca_max_images: int = 5000,
    ) -> None:
        self.long_side = _int_option("long_side", long_side, 0)
        if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Sequence) or not sizes:
            raise DescriptorError(f"densevlad option sizes must be a list of ints, got {sizes!r}")
        self.sizes = tuple(_int_option("sizes", size, 1) for size in sizes)
        self.step = _int_option("step", step, 1)
        self.k = _int_option("k", k, 1)
        self.pca_dim = _int_option("pca_dim", pca_dim, 0)
        if isinstance(power, bool) or not isinstance(power, (int, float)) or not 0 < power <= 1:
            raise DescriptorError(f"densevlad option power must be in (0, 1], got {power!r}")
        self.power = float(power)
        self.seed = _int_option("seed", seed, 0)
        self.max_fit_descriptors = _int_option("max_fit_descriptors", max_fit_descriptors, 1)
        self.kmeans_iterations = _int_option("kmeans_iterations", kmeans_iterations, 1)
        self.pca_max_images = _int_option("pca_max_images", pca_max_images, 2)
        self._centroids: NDArray[np.float32] | None = None
        self._pca_mean: NDArray[np.float32] | None = None
        self._pca_projection: NDArray[np.float32] | None = None
        self._grids: dict[tuple[int, int], DenseGrid] = {}

    # -- configuration ---------------------------------------------------------------

    @property
    def vlad_dim(self) -> int:
        """Length of the VLAD vector before PCA."""
        return self.k * SIFT_DIM

    @property
    def dim(self) -> int:
        """Output length; with PCA and before a fit, the requested ``pca_dim``."""
        if self._pca_projection is not None:
            return int(self._pca_projection.shape[1])
        return self.pca_dim if self.pca_dim else self.vlad_dim

    @property
    def fitted(self) -> bool:
        if self._centroids is None:
            return False
        return self.pca_dim == 0 or self._pca_projection is not None

    def options(self) -> dict[str, Any]:
        return {
            "long_side": self.long_side,
            "sizes": list(self.sizes),
            "step": self.step,
            "k": self.k,
            "pca_dim": self.pca_dim,
            "power": self.power,
            "seed": self.seed,
            "max_fit_descriptors": self.max_fit_descriptors,
            "kmeans_iterations": self.kmeans_iterations,
            "pca_max_images": self.pca_max_images,
        }

    def __getstate__(self) -> dict[str, Any]:
        # The weight matrices are a cache rebuilt on demand; workers need not get them.
        state = self.__dict__.copy()
        state["_grids"] = {}
        return state

    # -- state -------------------------------------------------------------------------

    def get_state(self) -> dict[str, NDArray[Any]]:
        state: dict[str, NDArray[Any]] = {}
        if self._centroids is not None:
            state["centroids"] = self._centroids
        if self._pca_mean is not None and self._pca_projection is not None:
            state["pca_mean"] = self._pca_mean
            state["pca_projection"] = self._pca_projection
        return state

    def set_state(self, state: Mapping[str, NDArray[Any]]) -> None:
        unknown = set(state) - {"centroids", "pca_mean", "pca_projection"}
        if unknown:
            raise DescriptorError(f"densevlad state has unknown keys {sorted(unknown)}")
        centroids = state.get("centroids")
        if centroids is None:
            raise DescriptorError("densevlad state has no centroids")
        if centroids.shape != (self.k, SIFT_DIM):
            raise DescriptorError(
                f"densevlad centroids have shape {centroids.shape}, expected ({self.k}, {SIFT_DIM})"
            )
        mean = state.get("pca_mean")
        projection = state.get("pca_projection")
        for key, array in state.items():
            if not np.issubdtype(array.dtype, np.floating) or not np.all(np.isfinite(array)):
                raise DescriptorError(f"densevlad state {key} is not finite floating point")
        if self.pca_dim:
            if mean is None or projection is None:
                raise DescriptorError("densevlad state has no PCA but pca_dim is set")
            if (
                mean.shape != (self.vlad_dim,)
                or projection.ndim != 2
                or not (
                    projection.shape[0] == self.vlad_dim
                    and 1 <= projection.shape[1] <= self.pca_dim
                )
            ):
                raise DescriptorError(
                    f"densevlad PCA has mean {mean.shape} and projection {projection.shape}, "
                    f"expected ({self.vlad_dim},) and ({self.vlad_dim}, <= {self.pca_dim})"
                )
        elif mean is not None or projection is not None:
            raise DescriptorError("densevlad state has a PCA but pca_dim is 0")
        self._install(centroids, mean, projection)

    # -- local features ----------------------------------------------------------------

    def _prepare(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        height, width = grey.shape
        long = max(height, width)
        if self.long_side and long != self.long_side:
            scale = self.long_side / long
            size = (max(1, round(width * scale)), max(1, round(height * scale)))
            interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
            grey = cv2.resize(grey, size, interpolation=interpolation)
        return np.asarray(grey, dtype=np.uint8)

    def _grid(self, height: int, width: int) -> DenseGrid:
        grid = self._grids.get((height, width))
        if grid is None:
            grid = make_grid(height, width, self.sizes, self.step)
            if len(self._grids) >= _MAX_CACHED_GRIDS:
                self._grids.clear()
            self._grids[(height, width)] = grid
        return grid

    def local_descriptors(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Dense RootSIFT descriptors of one (H, W, 3) uint8 image, shape (N, 128)."""
        with blas_threads(1):
            return self._grey_descriptors([self._prepare(check_image(image))])[0]

    # -- fit and describe --------------------------------------------------------------

    def _fit(self, images: Iterable[NDArray[np.uint8]]) -> None:
        rng = np.random.default_rng(self.seed)
        descriptor_pool = Reservoir(self.max_fit_descriptors, rng)
        # The PCA needs each image's VLAD, which needs the vocabulary first, so sampled
        # images are kept (grey and resized, the cheapest form) for a second pass.
        image_pool: list[tuple[float, NDArray[np.uint8]]] = []
        n_images = 0
        pending: list[NDArray[np.uint8]] = []
        for index, image in enumerate(images):
            grey = self._prepare(check_image(image, index))
            pending.append(grey)
            if len(pending) == _FIT_BATCH:
                with blas_threads(1):
                    for local in self._grey_descriptors(pending):
                        descriptor_pool.add(local)
                pending = []
            if self.pca_dim:
                image_pool.append((float(rng.random()), grey))
                if len(image_pool) > 2 * self.pca_max_images:
                    image_pool = sorted(image_pool, key=lambda pair: pair[0])[: self.pca_max_images]
            n_images += 1
        with blas_threads(1):
            for local in self._grey_descriptors(pending):
                descriptor_pool.add(local)
        samples = descriptor_pool.sample()
        if samples.shape[0] < self.k:
            raise DescriptorError(
                f"densevlad fit got {samples.shape[0]} local descriptors from {n_images} "
                f"images, fewer than k={self.k}"
            )
        logger.info(
            "densevlad: k-means with k=%d on %d descriptors from %d images",
            self.k,
            samples.shape[0],
            n_images,
        )
        # Fitted values are installed only once all of them exist, so a failed fit
        # leaves the previous state (or none) untouched.
        centroids = kmeans(samples.astype(np.float32), self.k, self.kmeans_iterations, rng)
        mean = projection = None
        if self.pca_dim:
            pca_images = [grey for _, grey in sorted(image_pool, key=lambda pair: pair[0])]
            pca_images = pca_images[: self.pca_max_images]
            if len(pca_images) < 2:
                raise DescriptorError(
                    f"densevlad PCA needs at least 2 fit images, got {len(pca_images)}"
                )
            with blas_threads(1):
                vlads = np.concatenate([
                    vlad_batch(self._grey_descriptors(pca_images[i : i + _FIT_BATCH]), centroids, self.power)
                    for i in range(0, len(pca_images), _FIT_BATCH)
                ])
            mean, projection = fit_pca_whitening(vlads, self.pca_dim)
            logger.info(
                "densevlad: PCA whitening to %d dims from %d images",
                projection.shape[1],
                len(pca_images),
            )
        self._install(centroids, mean, projection)

    def _install(
        self,
        centroids: NDArray[Any],
        mean: NDArray[Any] | None,
        projection: NDArray[Any] | None,
    ) -> None:
        # Read-only arrays make the identity-keyed method_id cache sound.
        def frozen(array: NDArray[Any]) -> NDArray[np.float32]:
            out = np.array(array, dtype=np.float32, order="C", copy=True)
            out.flags.writeable = False
            return out

        self._centroids = frozen(centroids)
        self._pca_mean = None if mean is None else frozen(mean)
        self._pca_projection = None if projection is None else frozen(projection)

    def _grey_descriptors(self, greys: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.float32]]:
        """Dense RootSIFT of each prepared grey image; images of one shape go together."""
        out: list[NDArray[np.float32]] = [np.zeros((0, SIFT_DIM), np.float32)] * len(greys)
        by_shape: dict[tuple[int, int], list[int]] = {}
        for index, grey in enumerate(greys):
            by_shape.setdefault((grey.shape[0], grey.shape[1]), []).append(index)
        for (height, width), indices in by_shape.items():
            grid = self._grid(height, width)
            if not grid.points:
                continue
            sift = dense_sift([greys[i] for i in indices], grid)
            for index, descriptors in zip(indices, sift, strict=True):
                out[index] = root_sift(descriptors)
        return out

    def describe(
        self,
        images: Sequence[NDArray[np.uint8]],
        labels: Sequence[NDArray[np.uint8] | None] | None = None,
    ) -> NDArray[np.float32]:
        """Descriptors of a batch of images (sizes may differ), shape (B, dim), float32.

        The batch is described together: the dense SIFT of all images of one size, then
        one vocabulary assignment for all. ``labels`` is ignored.

        Raises:
            DescriptorError: no fit (or saved state) yet, or an image is not (H, W, 3) uint8.
        """
        if self._centroids is None or not self.fitted:
            raise DescriptorError("densevlad needs fit() (or a saved state) before describe()")
        greys = [self._prepare(check_image(image, index)) for index, image in enumerate(images)]
        with blas_threads(1):
            vectors = vlad_batch(self._grey_descriptors(greys), self._centroids, self.power)
        if self._pca_mean is None or self._pca_projection is None:
            return vectors
        # Row by row: a (1, D) product does not depend on the rest of the batch.
        centred = vectors - self._pca_mean
        projected = np.stack([row @ self._pca_projection for row in centred]) if len(centred) else (
            np.zeros((0, self.dim), np.float32))
        return l2_normalise_rows(np.asarray(projected, np.float32))

    def _describe_one(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        return self.describe([image])[0]
