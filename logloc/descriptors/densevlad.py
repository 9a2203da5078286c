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
from .registry import register

logger = logging.getLogger(__name__)

SIFT_DIM = 128
_KMEANS_TOL = 1e-4  # relative change of the mean squared error that ends Lloyd iterations
_PCA_EPS = 1e-6  # added to each eigenvalue (relative to the largest) so whitening stays bounded
_NORM_EPS = 1e-12
_MAX_CACHED_GRIDS = 32  # keypoint grids kept, one per resized image shape


def _int_option(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise DescriptorError(
            f"densevlad option {name} must be an integer >= {minimum}, got {value!r}"
        )
    return int(value)


def l2_normalise_rows(x: NDArray[np.float32]) -> NDArray[np.float32]:
    """Rows scaled to unit L2 norm; all-zero rows stay zero."""
    norms = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.asarray(x / np.maximum(norms, _NORM_EPS), dtype=np.float32)


def root_sift(descriptors: NDArray[np.float32]) -> NDArray[np.float32]:
    """RootSIFT (Arandjelovic & Zisserman): L1-normalise, then elementwise sqrt.

    Rows that are all zero (flat image regions) are dropped: they carry no appearance and
    would otherwise all vote, with the same residual, for one visual word.
    """
    sums = np.abs(descriptors).sum(axis=1)
    keep = descriptors[sums > _NORM_EPS]
    return np.sqrt(keep / sums[sums > _NORM_EPS, None]).astype(np.float32)


def nearest_centroid(
    x: NDArray[np.float32], centroids: NDArray[np.float32], centroid_sq: NDArray[np.float32]
) -> NDArray[np.intp]:
    """Index of the nearest centroid per row, via ||c||^2 - 2 x.c (||x||^2 is constant)."""
    scores = centroid_sq[None, :] - 2.0 * (x @ centroids.T)
    return np.argmin(scores, axis=1)


def cluster_sums(
    x: NDArray[np.float32], assignment: NDArray[np.intp], k: int
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """Per-cluster sum of the rows of ``x`` and the count of rows, for ``k`` clusters."""
    counts = np.bincount(assignment, minlength=k).astype(np.int64)
    sums = np.zeros((k, x.shape[1]), dtype=np.float32)
    if x.shape[0]:
        order = np.argsort(assignment, kind="stable")
        present = np.flatnonzero(counts)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))[present]
        sums[present] = np.add.reduceat(x[order], starts, axis=0)
    return sums, counts


def vlad(
    x: NDArray[np.float32], centroids: NDArray[np.float32], power: float = 1.0
) -> NDArray[np.float32]:
    """VLAD of local descriptors ``x`` (N, d): residual sums per nearest centroid.

    Optional signed power normalisation (``power`` < 1), then intra-normalisation (each of
    the K blocks to unit L2 norm, empty blocks stay zero), then global L2 normalisation.
    Returns a (K * d,) float32 vector.
    """
    k = centroids.shape[0]
    if x.shape[0] == 0:
        return np.zeros(k * centroids.shape[1], dtype=np.float32)
    centroid_sq = np.einsum("ij,ij->i", centroids, centroids)
    assignment = nearest_centroid(x, centroids, centroid_sq)
    sums, counts = cluster_sums(x, assignment, k)
    residuals = sums - counts[:, None].astype(np.float32) * centroids
    if power != 1.0:
        residuals = np.sign(residuals) * np.abs(residuals) ** np.float32(power)
    flat = l2_normalise_rows(residuals).ravel()
    return l2_normalise_rows(flat[None, :])[0]


class _Reservoir:
    """A uniform sample without replacement of at most ``capacity`` items from a stream.

    Each item gets a random key; the sample is the items with the smallest keys, so the
    result depends only on the seed and the stream, never on when compaction happens.
    """

    def __init__(self, capacity: int, rng: np.random.Generator) -> None:
        self.capacity = capacity
        self.rng = rng
        self.keys: list[NDArray[np.float64]] = []
        self.items: list[NDArray[Any]] = []
        self.size = 0

    def add(self, items: NDArray[Any]) -> None:
        if items.shape[0] == 0:
            return
        self.keys.append(np.asarray(self.rng.random(items.shape[0]), dtype=np.float64))
        self.items.append(items)
        self.size += items.shape[0]
        if self.size > 2 * self.capacity:
            self._compact()

    def _compact(self) -> None:
        keys = np.concatenate(self.keys)
        items = np.concatenate(self.items)
        if keys.shape[0] > self.capacity:
            keep = np.argpartition(keys, self.capacity - 1)[: self.capacity]
            keep.sort()
            keys, items = keys[keep], items[keep]
        self.keys, self.items, self.size = [keys], [items], keys.shape[0]

    def sample(self) -> NDArray[Any]:
        if not self.items:
            return np.zeros((0,), dtype=np.float32)
        self._compact()
        return self.items[0]


def kmeans(
    x: NDArray[np.float32], k: int, iterations: int, rng: np.random.Generator
) -> NDArray[np.float32]:
    """Lloyd's k-means with k-means++ seeding; deterministic for a given ``rng`` state."""
    n = x.shape[0]
    x_sq = np.einsum("ij,ij->i", x, x)
    centroids = np.empty((k, x.shape[1]), dtype=np.float32)
    centroids[0] = x[rng.integers(n)]
    closest_sq = np.maximum(x_sq - 2.0 * (x @ centroids[0]) + centroids[0] @ centroids[0], 0.0)
    for index in range(1, k):
        total = float(closest_sq.sum())
        if total <= 0.0:
            pick = int(rng.integers(n))
        else:
            pick = int(np.searchsorted(np.cumsum(closest_sq), rng.random() * total))
            pick = min(pick, n - 1)
        centroids[index] = x[pick]
        new_sq = np.maximum(x_sq - 2.0 * (x @ centroids[index]) + x_sq[pick], 0.0)
        np.minimum(closest_sq, new_sq, out=closest_sq)
    previous_error = np.inf
    for _ in range(iterations):
        centroid_sq = np.einsum("ij,ij->i", centroids, centroids)
        scores = centroid_sq[None, :] - 2.0 * (x @ centroids.T)
        assignment = np.argmin(scores, axis=1)
        point_sq = np.maximum(scores[np.arange(n), assignment] + x_sq, 0.0)
        error = float(point_sq.mean())
        sums, counts = cluster_sums(x, assignment, k)
        nonempty = counts > 0
        centroids[nonempty] = sums[nonempty] / counts[nonempty, None].astype(np.float32)
        # An empty cluster restarts at the point worst served by its current centroid.
        for empty in np.flatnonzero(~nonempty):
            worst = int(np.argmax(point_sq))
            centroids[empty] = x[worst]
            point_sq[worst] = 0.0
        if previous_error - error <= _KMEANS_TOL * error:
            break
        previous_error = error
    return centroids


@register("densevlad")
class DenseVLAD(DescriptorMethod):
    """DenseVLAD: dense multi-scale RootSIFT, hard-assigned VLAD, optional PCA whitening.

    Images are turned grey and resized so the long side is ``long_side``; SIFT
    descriptors (OpenCV) are computed on a grid with spacing ``step`` px at each keypoint
    size in ``sizes``; RootSIFT; hard assignment to a ``k``-word vocabulary learned by
    k-means on at most ``max_fit_descriptors`` descriptors sampled from the fit images;
    VLAD with intra-normalisation and global L2 (k * 128 dims). With ``pca_dim`` > 0 the
    VLAD vectors are PCA-whitened to ``pca_dim`` dims (learned on at most
    ``pca_max_images`` fit images) and L2-normalised again; the dimension is capped at
    (number of PCA images - 1), the rank of the centred data, so a small fit set gives
    fewer dims. Compared with the L2 distance.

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
        self._grids: dict[tuple[int, int], list[cv2.KeyPoint]] = {}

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
        # cv2.KeyPoint grids do not pickle; they are a cache rebuilt on demand.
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

    def _grid(self, height: int, width: int) -> list[cv2.KeyPoint]:
        grid = self._grids.get((height, width))
        if grid is None:
            # One grid for all sizes, inset by half the largest size, as in vl_phow.
            margin = max(self.sizes) / 2.0
            xs = np.arange(margin, width - margin + 1e-6, self.step)
            ys = np.arange(margin, height - margin + 1e-6, self.step)
            grid = [
                cv2.KeyPoint(float(x), float(y), float(size), 0.0)
                for size in self.sizes
                for y in ys
                for x in xs
            ]
            if len(self._grids) >= _MAX_CACHED_GRIDS:
                self._grids.clear()
            self._grids[(height, width)] = grid
        return grid

    def local_descriptors(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Dense RootSIFT descriptors of one (H, W, 3) uint8 image, shape (N, 128)."""
        return self._grey_descriptors(self._prepare(check_image(image)))

    # -- fit and describe --------------------------------------------------------------

    def _fit(self, images: Iterable[NDArray[np.uint8]]) -> None:
        rng = np.random.default_rng(self.seed)
        descriptor_pool = _Reservoir(self.max_fit_descriptors, rng)
        # The PCA needs each image's VLAD, which needs the vocabulary first, so sampled
        # images are kept (grey and resized, the cheapest form) for a second pass.
        image_pool: list[tuple[float, NDArray[np.uint8]]] = []
        n_images = 0
        for index, image in enumerate(images):
            grey = self._prepare(check_image(image, index))
            descriptor_pool.add(self._grey_descriptors(grey))
            if self.pca_dim:
                image_pool.append((float(rng.random()), grey))
                if len(image_pool) > 2 * self.pca_max_images:
                    image_pool = sorted(image_pool, key=lambda pair: pair[0])[: self.pca_max_images]
            n_images += 1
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
            vlads = np.stack(
                [vlad(self._grey_descriptors(grey), centroids, self.power) for grey in pca_images]
            )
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

    def _grey_descriptors(self, grey: NDArray[np.uint8]) -> NDArray[np.float32]:
        grid = self._grid(*grey.shape)
        if not grid:
            return np.zeros((0, SIFT_DIM), dtype=np.float32)
        _, descriptors = cv2.SIFT.create().compute(grey, grid)
        if descriptors is None:
            return np.zeros((0, SIFT_DIM), dtype=np.float32)
        return root_sift(np.asarray(descriptors, dtype=np.float32))

    def _describe_one(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        if self._centroids is None:
            raise DescriptorError("densevlad needs fit() (or a saved state) before describe()")
        vector = vlad(self._grey_descriptors(self._prepare(image)), self._centroids, self.power)
        if self._pca_mean is None or self._pca_projection is None:
            return vector
        projected = np.asarray((vector - self._pca_mean) @ self._pca_projection, np.float32)
        return l2_normalise_rows(projected[None, :])[0]


def fit_pca_whitening(
    vectors: NDArray[np.float32], dim: int
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Mean (D,) and whitening projection (D, d) of ``vectors`` (n, D), d <= min(dim, n-1).

    Uses the n x n Gram matrix, so the cost is O(n^2 D) and suits n much smaller than D.
    Each projected component has unit variance on the fit vectors (up to a small
    regulariser that keeps near-null directions from exploding).
    """
    n = vectors.shape[0]
    mean = vectors.mean(axis=0, dtype=np.float64).astype(np.float32)
    centred = vectors - mean
    gram = (centred @ centred.T).astype(np.float64)
    eigenvalues, eigenvectors = np.linalg.eigh(gram)
    order = np.argsort(eigenvalues)[::-1]
    eigenvalues, eigenvectors = eigenvalues[order], eigenvectors[:, order]
    positive = eigenvalues > eigenvalues[0] * 1e-9 if eigenvalues[0] > 0 else eigenvalues > 0
    keep = int(min(dim, n - 1, int(positive.sum())))
    if keep < 1:
        raise DescriptorError(f"densevlad PCA: the {n} fit vectors are all identical")
    eigenvalues, eigenvectors = eigenvalues[:keep], eigenvectors[:, :keep]
    # Principal directions are X^T u / sqrt(lambda); whitening divides by the std, the
    # square root of lambda / (n - 1), regularised.
    directions = (centred.T.astype(np.float64) @ eigenvectors) / np.sqrt(eigenvalues)
    variances = eigenvalues / max(n - 1, 1)
    scale = 1.0 / np.sqrt(variances + _PCA_EPS * variances[0])
    return mean, (directions * scale).astype(np.float32)
