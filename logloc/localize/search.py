"""Exact top-k nearest-neighbour search over one camera's map descriptors (L1 or L2)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRIC_L1, METRIC_L2, METRICS
from logloc.errors import DescriptorError


class NNIndex:
    """Brute-force search; exact, with queries processed in blocks to bound memory."""

    def __init__(self, descriptors: NDArray[np.float32], metric: str, block_bytes: int = 256 << 20) -> None:
        if metric not in METRICS:
            raise DescriptorError(f"unknown metric '{metric}'; choose one of: {', '.join(METRICS)}")
        self.db = np.ascontiguousarray(descriptors, dtype=np.float32)
        self.metric = metric
        self.block_bytes = block_bytes
        if metric == METRIC_L2:
            self._sq = np.einsum("ij,ij->i", self.db, self.db)

    def __len__(self) -> int:
        return int(self.db.shape[0])

    def distances(self, queries: NDArray[np.float32]) -> NDArray[np.float32]:
        """(Q, N) distances from each query to every map descriptor."""
        q = np.ascontiguousarray(queries, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != self.db.shape[1]:
            raise DescriptorError(f"query descriptors {q.shape} do not match the map's {self.db.shape}")
        if self.metric == METRIC_L2:
            sq = np.einsum("ij,ij->i", q, q)[:, None] - 2.0 * (q @ self.db.T) + self._sq[None, :]
            return np.sqrt(np.maximum(sq, 0.0)).astype(np.float32)
        assert self.metric == METRIC_L1
        import torch

        # torch's cdist runs the L1 reduction in tight native loops, far faster than numpy
        # broadcasting; blocks keep the Q x N x D intermediate out of memory.
        db = torch.from_numpy(self.db)
        out = np.empty((q.shape[0], self.db.shape[0]), dtype=np.float32)
        rows = max(1, self.block_bytes // max(1, self.db.nbytes))
        for i in range(0, q.shape[0], rows):
            out[i : i + rows] = torch.cdist(torch.from_numpy(q[i : i + rows]), db, p=1.0).numpy()
        return out

    def search(self, queries: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
        """Top-k (distances, indices), best first, each (Q, min(k, N))."""
        d = self.distances(queries)
        k = min(k, d.shape[1])
        if k <= 0:
            return np.empty((d.shape[0], 0), np.float32), np.empty((d.shape[0], 0), np.int64)
        if k < d.shape[1]:
            part = np.argpartition(d, k - 1, axis=1)[:, :k]
        else:
            part = np.tile(np.arange(d.shape[1]), (d.shape[0], 1))
        pd = np.take_along_axis(d, part, axis=1)
        order = np.argsort(pd, axis=1, kind="stable")
        return np.take_along_axis(pd, order, axis=1), np.take_along_axis(part, order, axis=1).astype(np.int64)
