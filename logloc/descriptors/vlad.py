"""VLAD's parts: RootSIFT, k-means vocabulary, residual aggregation and PCA whitening."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import DescriptorError

_KMEANS_TOL = 1e-4  # relative change of the mean squared error that ends Lloyd iterations
_PCA_EPS = 1e-6  # added to each eigenvalue (relative to the largest) so whitening stays bounded
_NORM_EPS = 1e-12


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
    keep = sums > _NORM_EPS
    out = (descriptors / sums[:, None]) if keep.all() else descriptors[keep] / sums[keep, None]
    out = out.astype(np.float32, copy=False)
    return np.sqrt(out, out=out)


def nearest_centroid(
    x: NDArray[np.float32], centroids: NDArray[np.float32], centroid_sq: NDArray[np.float32]
) -> NDArray[np.intp]:
    """Index of the nearest centroid per row, via ||c||^2 - 2 x.c (||x||^2 is constant)."""
    scores = x @ centroids.T
    scores *= np.float32(-2.0)  # in place: the same values as c^2 - 2 x.c, one array fewer
    scores += centroid_sq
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
    return vlad_batch([x], centroids, power)[0]


def vlad_batch(
    descriptors: Sequence[NDArray[np.float32]], centroids: NDArray[np.float32], power: float = 1.0
) -> NDArray[np.float32]:
    """``vlad`` of each image's local descriptors (B, K * d), float32.

    Each image gets its own products of the same shapes as alone (assignment, then the
    residual sums as one-hot @ descriptors: a third faster than sorting and ``reduceat``),
    so a row never depends on the rest of the batch.
    """
    k, d = centroids.shape
    centroid_sq = np.einsum("ij,ij->i", centroids, centroids)
    sums = np.zeros((len(descriptors), k, d), dtype=np.float32)
    counts = np.zeros((len(descriptors), k, 1), dtype=np.float32)
    for b, local in enumerate(descriptors):
        n = local.shape[0]
        if n == 0:
            continue
        local = local.astype(np.float32, copy=False)
        assignment = nearest_centroid(local, centroids, centroid_sq)
        onehot = np.zeros((k, n), dtype=np.float32)
        onehot[assignment, np.arange(n)] = 1.0
        np.matmul(onehot, local, out=sums[b])
        counts[b, :, 0] = np.bincount(assignment, minlength=k)
    residuals = sums - counts * centroids
    if power != 1.0:
        residuals = np.sign(residuals) * np.abs(residuals) ** np.float32(power)
    flat = l2_normalise_rows(residuals).reshape(len(descriptors), k * d)
    return l2_normalise_rows(flat)


class Reservoir:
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
