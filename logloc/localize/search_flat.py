"""Exact flat search kernels: float32/float16 brute force (torch/numpy) and faiss IndexFlat."""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRIC_L1, METRIC_L2
from logloc.descriptors.blas import blas_threads
from logloc.errors import UsageError

Result = tuple[NDArray[np.float32], NDArray[np.int64]]
_SMALL_PRODUCT = 1 << 28  # multiply-adds (~3 ms on one core) below which one BLAS thread is used


def topk_from_distances(d: NDArray[np.float32], k: int) -> Result:
    """Top-k (distances, indices) of each row of a (Q, N) distance matrix, best first.

    Ties keep the lower index first, so results are deterministic.
    """
    k = min(k, d.shape[1])
    if k <= 0:
        return np.empty((d.shape[0], 0), np.float32), np.empty((d.shape[0], 0), np.int64)
    if k < d.shape[1]:
        part = np.argpartition(d, k - 1, axis=1)[:, :k]
    else:
        part = np.tile(np.arange(d.shape[1]), (d.shape[0], 1))
    pd = np.take_along_axis(d, part, axis=1)
    # lexsort by (distance, index) so equal distances come out in index order
    order = np.lexsort((part, pd), axis=1)
    return (
        np.take_along_axis(pd, order, axis=1).astype(np.float32, copy=False),
        np.take_along_axis(part, order, axis=1).astype(np.int64),
    )


def rerank(db: NDArray[Any], q: NDArray[np.float32], cand: NDArray[np.int64], k: int, metric: str) -> Result:
    """Exact float32 distances from each query to its (Q, C) candidate rows of ``db``, best k
    first (ties by index). ``db`` may be a memory map: only the candidates' rows are read."""
    flat = cand.reshape(-1)
    # sorted row reads touch a memory map's pages in file order
    uniq, inv = np.unique(flat, return_inverse=True)
    rows = np.asarray(db[uniq], dtype=np.float32)[inv].reshape(cand.shape[0], cand.shape[1], -1)
    diff = rows - q[:, None, :]
    if metric == METRIC_L1:
        d = np.abs(diff, out=diff).sum(axis=2, dtype=np.float32)
    else:
        d = np.sqrt(np.einsum("qcd,qcd->qc", diff, diff)).astype(np.float32)
    order = np.lexsort((cand, d), axis=1)[:, :k]
    return np.take_along_axis(d, order, axis=1), np.take_along_axis(cand, order, axis=1)


def exact_block(q: NDArray[np.float32], db: NDArray[np.float32], metric: str,
                db_sq: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
    """Exact float32 (Q, n) distances between queries and one block of map rows."""
    if metric == METRIC_L2:
        sq = db_sq if db_sq is not None else np.einsum("ij,ij->i", db, db)
        # A small product gains nothing from BLAS threads, and their spinning cost 60x its
        # time on a loaded machine (descriptors/blas.py); big ones keep every thread.
        small = q.shape[0] * db.shape[0] * db.shape[1] < _SMALL_PRODUCT
        with blas_threads(1) if small else contextlib.nullcontext():
            d2 = np.einsum("ij,ij->i", q, q)[:, None] - 2.0 * (q @ db.T) + sq[None, :]
        return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32, copy=False)
    import torch  # deferred on purpose: numpy-only callers never pay torch's import

    # torch's cdist runs the L1 reduction in tight native loops, far faster than numpy
    # broadcasting (which also builds a Q x N x D intermediate).
    return torch.cdist(torch.from_numpy(q), torch.from_numpy(db), p=1.0).numpy()


class ExactBackend:
    """Brute force in float32 over map blocks; storage float32 or float16."""

    def __init__(self, db: NDArray[np.float32], metric: str, storage: str, block_bytes: int) -> None:
        self.metric = metric
        self.db = np.ascontiguousarray(db, dtype=np.float16 if storage == "float16" else np.float32)
        self.block_bytes = block_bytes
        self._sq = (np.einsum("ij,ij->i", db, db).astype(np.float32) if metric == METRIC_L2 else None)
        self.nbytes = int(self.db.nbytes)

    def _map_blocks(self) -> list[tuple[int, int]]:
        n, dim = self.db.shape
        if self.db.dtype == np.float32:
            return [(0, n)]
        rows = max(1, (64 << 20) // max(1, 4 * dim))  # upcast ~64 MB of float16 at a time
        return [(i, min(n, i + rows)) for i in range(0, n, rows)]

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        n = self.db.shape[0]
        out = np.empty((q.shape[0], n), dtype=np.float32)
        for a, b in self._map_blocks():
            blk = self.db[a:b].astype(np.float32, copy=False)
            sq = None if self._sq is None else self._sq[a:b]
            # query blocks bound the (rows, b - a) intermediate to ~block_bytes
            rows = max(1, self.block_bytes // max(1, 4 * (b - a)))
            for i in range(0, q.shape[0], rows):
                out[i : i + rows, a:b] = exact_block(q[i : i + rows], blk, self.metric, sq)
        return out

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        # Bound the (Q, N) distance matrix held at once to ~block_bytes.
        rows = max(1, self.block_bytes // max(1, 4 * self.db.shape[0]))
        parts = [topk_from_distances(self.distances(q[i : i + rows]), k) for i in range(0, q.shape[0], rows)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


class FaissFlatBackend:
    """faiss IndexFlat: exact L1 (METRIC_L1) or L2; float16 storage only for L2."""

    def __init__(self, db: NDArray[np.float32], metric: str, storage: str) -> None:
        import faiss  # deferred on purpose: an optional dependency (the search extra)

        self.metric = metric
        dim = db.shape[1]
        faiss_metric = faiss.METRIC_L1 if metric == METRIC_L1 else faiss.METRIC_L2
        if storage == "float16":
            if metric == METRIC_L1:
                raise UsageError("faiss has no float16 storage for L1; use --index exact with float16 storage")
            self.index: Any = faiss.IndexScalarQuantizer(dim, faiss.ScalarQuantizer.QT_fp16, faiss_metric)
        else:
            self.index = faiss.IndexFlat(dim, faiss_metric)
        self.index.add(np.ascontiguousarray(db, dtype=np.float32))
        self.nbytes = int(db.shape[0] * dim * (2 if storage == "float16" else 4))
        self.db = db

    def _fix(self, d: NDArray[np.float32]) -> NDArray[np.float32]:
        # faiss reports squared L2
        return np.sqrt(np.maximum(d, 0.0)).astype(np.float32) if self.metric == METRIC_L2 else d

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        import faiss  # deferred on purpose: optional dependency

        faiss_metric = faiss.METRIC_L1 if self.metric == METRIC_L1 else faiss.METRIC_L2
        return self._fix(faiss.pairwise_distances(q, np.ascontiguousarray(self.db, np.float32), faiss_metric))

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        k = min(k, self.index.ntotal)
        d, i = self.index.search(q, k)
        return self._fix(d.astype(np.float32)), i.astype(np.int64)
