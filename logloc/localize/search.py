"""Top-k nearest-neighbour search over one camera's map descriptors (L1 or L2), several backends.

``NNIndex(descriptors, metric, backend=...)`` is the one entry point:

- ``exact`` (default): brute force in float32 with torch/numpy; exact.
- ``faiss``: faiss-cpu ``IndexFlat`` (``METRIC_L1`` / L2); exact; needs the ``search`` extra.
- ``quantized``: uint8 codes (one global offset and scale, so L1 and L2 order is kept up to
  rounding) searched with OpenCV's sum-of-absolute-differences kernels for a few queries,
  or a bf16 matrix-product shortlist for batches; every returned distance is re-computed
  exactly in float32 from the original descriptors. Approximate only in which candidates
  survive the shortlist.
- ``ivf``: inverted file (coarse k-means, probe the nearest lists, exact rerank) for maps
  past a million images; torch/numpy, approximate.

``storage="float16"`` halves the memory of the ``exact`` backend (distances still in float32).
"""

from __future__ import annotations

import logging
import math
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRIC_L1, METRIC_L2, METRICS
from logloc.errors import DescriptorError, UsageError

log = logging.getLogger(__name__)

BACKEND_EXACT = "exact"
BACKEND_FAISS = "faiss"
BACKEND_QUANTIZED = "quantized"
BACKEND_IVF = "ivf"
BACKENDS = (BACKEND_EXACT, BACKEND_FAISS, BACKEND_QUANTIZED, BACKEND_IVF)
STORAGES = ("float32", "float16")
# Map matches kept per query (the localization channel's matched stamps, recall@N up to it):
# one default for the CLI, the API and fleet runs.
DEFAULT_TOP_K = 10

Result = tuple[NDArray[np.float32], NDArray[np.int64]]


def faiss_available() -> bool:
    """True when faiss-cpu (the ``search`` extra) can be imported."""
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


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


class _Backend(Protocol):
    nbytes: int

    @property
    def db(self) -> NDArray[Any]: ...

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]: ...

    def search(self, q: NDArray[np.float32], k: int) -> Result: ...


def _exact_block(q: NDArray[np.float32], db: NDArray[np.float32], metric: str,
                 db_sq: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
    """Exact float32 (Q, n) distances between queries and one block of map rows."""
    if metric == METRIC_L2:
        sq = db_sq if db_sq is not None else np.einsum("ij,ij->i", db, db)
        d2 = np.einsum("ij,ij->i", q, q)[:, None] - 2.0 * (q @ db.T) + sq[None, :]
        return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32, copy=False)
    import torch

    # torch's cdist runs the L1 reduction in tight native loops, far faster than numpy
    # broadcasting (which also builds a Q x N x D intermediate).
    return torch.cdist(torch.from_numpy(q), torch.from_numpy(db), p=1.0).numpy()


class _ExactBackend:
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
                out[i : i + rows, a:b] = _exact_block(q[i : i + rows], blk, self.metric, sq)
        return out

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        # Bound the (Q, N) distance matrix held at once to ~block_bytes.
        rows = max(1, self.block_bytes // max(1, 4 * self.db.shape[0]))
        parts = [topk_from_distances(self.distances(q[i : i + rows]), k) for i in range(0, q.shape[0], rows)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


class _FaissFlatBackend:
    """faiss IndexFlat: exact L1 (METRIC_L1) or L2; float16 storage only for L2."""

    def __init__(self, db: NDArray[np.float32], metric: str, storage: str) -> None:
        import faiss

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
        import faiss

        faiss_metric = faiss.METRIC_L1 if self.metric == METRIC_L1 else faiss.METRIC_L2
        return self._fix(faiss.pairwise_distances(q, np.ascontiguousarray(self.db, np.float32), faiss_metric))

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        k = min(k, self.index.ntotal)
        d, i = self.index.search(q, k)
        return self._fix(d.astype(np.float32)), i.astype(np.int64)


class Quantizer:
    """uint8 codes with one offset and one scale for all dimensions.

    A single scale keeps the L1 and L2 order of the float vectors up to rounding (a
    per-dimension scale would change the metric). The range is a robust percentile of the
    map's values; the rare values outside it are clipped.
    """

    def __init__(self, sample: NDArray[np.float32], clip_percentile: float = 0.05) -> None:
        flat = sample.reshape(-1)
        if flat.size > 4_000_000:
            flat = flat[:: flat.size // 4_000_000]
        lo, hi = np.percentile(flat, [clip_percentile, 100.0 - clip_percentile])
        if not hi > lo:
            hi = lo + 1.0
        self.offset = float(lo)
        self.scale = float(255.0 / (hi - lo))

    def encode(self, x: NDArray[np.float32], chunk_rows: int = 65536) -> NDArray[np.uint8]:
        out = np.empty(x.shape, dtype=np.uint8)
        for i in range(0, x.shape[0], chunk_rows):
            blk = (x[i : i + chunk_rows] - self.offset) * self.scale
            np.clip(np.rint(blk, out=blk), 0, 255, out=blk)
            out[i : i + chunk_rows] = blk
        return out


_GROUP = 32  # map columns per group in the shortlist's two-level top-k


class _QuantizedBackend:
    """uint8 SAD scan (few queries) or bf16 matrix-product shortlist (batches), float32 rerank.

    Args:
        shortlist: candidates per query kept by the bf16 shortlist (batches).
        batch_threshold: queries at or above this many use the matrix-product path.
    """

    def __init__(self, db: NDArray[np.float32], metric: str, shortlist: int = 64, batch_threshold: int = 8) -> None:
        import torch

        self.metric = metric
        self.db = np.ascontiguousarray(db, dtype=np.float32)
        self.shortlist = shortlist
        self.batch_threshold = batch_threshold
        self.quant = Quantizer(self.db[:: max(1, self.db.shape[0] // 20000)])
        self.codes = self.quant.encode(self.db)
        # (D, N) contiguous: the matrix product reads it without a transposed copy, about
        # twice as fast as multiplying by the (N, D) array's transposed view.
        # Centred on the map mean: distances do not change, but the bf16 rounding error of
        # q·d scales with |q||d|, and a common offset would swamp the differences.
        self._mean = self.db.mean(axis=0, dtype=np.float64).astype(np.float32)
        n, dim = self.db.shape
        # Padded to whole groups of _GROUP columns; padding columns score +inf.
        padded = -(-n // _GROUP) * _GROUP
        self._db_t = torch.zeros((dim, padded), dtype=torch.bfloat16)
        self._sq = torch.full((padded,), math.inf, dtype=torch.float32)
        mean_t = torch.from_numpy(self._mean)
        for i in range(0, n, 65536):  # in chunks: no full-size float32 temporary
            centred = torch.from_numpy(self.db[i : i + 65536]) - mean_t
            self._db_t[:, i : i + centred.shape[0]] = centred.to(torch.bfloat16).t()
            self._sq[i : i + centred.shape[0]] = (centred * centred).sum(1)
        self.nbytes = int(self.codes.nbytes + self._db_t.numel() * 2 + self.db.nbytes)

    @property
    def _cv_norm(self) -> int:
        return int(cv2.NORM_L1 if self.metric == METRIC_L1 else cv2.NORM_L2SQR)

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        # Full rows (sequence matching) are exact; the speed-up is for top-k search.
        return _ExactBackend(self.db, self.metric, "float32", 256 << 20).distances(q)

    def _rerank(self, q: NDArray[np.float32], cand: NDArray[np.int64], k: int) -> Result:
        """Exact float32 distances to each query's candidates, best k first."""
        rows = self.db[cand]  # (Q, C, D)
        diff = rows - q[:, None, :]
        if self.metric == METRIC_L1:
            d = np.abs(diff, out=diff).sum(axis=2, dtype=np.float32)
        else:
            d = np.sqrt(np.einsum("qcd,qcd->qc", diff, diff)).astype(np.float32)
        order = np.lexsort((cand, d), axis=1)[:, :k]
        return np.take_along_axis(d, order, axis=1), np.take_along_axis(cand, order, axis=1)

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        n = self.db.shape[0]
        k = min(k, n)
        if k <= 0:
            return np.empty((q.shape[0], 0), np.float32), np.empty((q.shape[0], 0), np.int64)
        # Rerank a few more than k: a rounding tie on the codes must not drop the true k-th.
        keep = min(n, max(2 * k, 8))
        qc = self.quant.encode(q)
        if q.shape[0] < self.batch_threshold:
            _, idx = cv2.batchDistance(qc, self.codes, cv2.CV_32S, normType=self._cv_norm, K=keep)
            cand = idx.astype(np.int64)
        else:
            cand = self._shortlist(q, qc, keep)
        return self._rerank(q, cand, k)

    def search_rows(self, q: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        """Top-k as :meth:`search` (exact distances) and every map image's approximate L2
        distance from the one bf16 matrix product (sequence matching normalises rows, so
        their scale does not matter; the shortlist comes from the same product)."""
        import torch

        n = self.db.shape[0]
        k = min(k, n)
        keep = min(n, max(2 * k, 8, self.shortlist))
        rows_out = np.empty((q.shape[0], n), np.float32)
        cand = np.empty((q.shape[0], keep), np.int64)
        for i in range(0, q.shape[0], 256):
            qq = q[i : i + 256] - self._mean
            qt = torch.from_numpy(-2.0 * qq).to(torch.bfloat16)
            score = torch.add(qt @ self._db_t, self._sq)[:, :n]
            score += torch.from_numpy((qq * qq).sum(1, keepdims=True))
            cand[i : i + 256] = torch.topk(score, keep, dim=1, largest=False, sorted=False).indices.numpy()
            rows_out[i : i + 256] = torch.sqrt(torch.clamp(score, min=0.0)).numpy()
        d, idx = self._rerank(q, cand, k)
        return d, idx, rows_out

    def _shortlist(self, q: NDArray[np.float32], qc: NDArray[np.uint8], keep: int) -> NDArray[np.int64]:
        import torch

        n = self.db.shape[0]
        c = min(n, max(self.shortlist, keep))
        groups = min(self._sq.shape[0] // _GROUP, c)
        out = np.empty((q.shape[0], keep), dtype=np.int64)
        rows = 256  # bounds the (rows, N) score block; fewer rows use the matrix units worse
        for i in range(0, q.shape[0], rows):
            # -2 folded into the query (exact in bf16): score = |d|^2 - 2 q.d, the squared L2
            # distance less the query's constant norm.
            qt = torch.from_numpy(-2.0 * (q[i : i + rows] - self._mean)).to(torch.bfloat16)
            score = torch.add(qt @ self._db_t, self._sq)  # bf16 + float32 -> float32, one pass
            # The c best columns lie in the c groups with the smallest minimum (each such
            # group holds one of them), so a top-k over group minima and then over the
            # c * _GROUP columns of those groups is exact and much cheaper than one over N.
            b = score.shape[0]
            grouped = score.view(b, -1, _GROUP)
            g = torch.topk(grouped.amin(dim=2), groups, dim=1, largest=False, sorted=False).indices
            sub = torch.gather(grouped, 1, g[:, :, None].expand(-1, -1, _GROUP)).reshape(b, -1)
            best = torch.topk(sub, c, dim=1, largest=False, sorted=False).indices
            cand = (torch.gather(g, 1, best // _GROUP) * _GROUP + best % _GROUP).numpy()
            if c == keep:
                out[i : i + rows] = cand
                continue
            codes = self.codes[cand]  # (b, c, D) uint8
            for r in range(b):
                _, j = cv2.batchDistance(qc[i + r : i + r + 1], codes[r], cv2.CV_32S, normType=self._cv_norm, K=keep)
                out[i + r] = cand[r, j[0]]
        return out


def _kmeans(x: NDArray[np.float32], k: int, iters: int, seed: int) -> NDArray[np.float32]:
    """Lloyd's k-means (L2) in torch; empty clusters are re-seeded from random points."""
    import torch

    rng = np.random.default_rng(seed)
    xt = torch.from_numpy(x)
    cent = xt[torch.from_numpy(rng.choice(x.shape[0], k, replace=False))].clone()
    for _ in range(iters):
        assign = _assign(xt, cent)
        sums = torch.zeros_like(cent).index_add_(0, assign, xt)
        counts = torch.bincount(assign, minlength=k).to(torch.float32)
        empty = counts == 0
        cent = sums / counts.clamp(min=1)[:, None]
        if bool(empty.any()):
            cent[empty] = xt[torch.from_numpy(rng.choice(x.shape[0], int(empty.sum()), replace=False))]
    return cent.numpy()


def _assign(xt: Any, cent: Any, rows: int = 16384) -> Any:
    """Nearest centroid (L2) of each row; bf16 products, as a coarse cell needs no more."""
    import torch

    c_sq = (cent * cent).sum(1)
    ct = cent.to(torch.bfloat16).t().contiguous()
    out = []
    for i in range(0, xt.shape[0], rows):
        ip = (xt[i : i + rows].to(torch.bfloat16) @ ct).float()
        out.append((c_sq[None, :] - 2.0 * ip).argmin(1))
    return torch.cat(out)


class _IVFBackend:
    """Inverted file: k-means coarse cells (L2, torch), probe the nearest cells, exact rerank.

    Approximate: a neighbour in an unprobed cell is missed. The map rows are stored sorted
    by cell, so each probed cell is one contiguous block; cells are scanned on uint8 codes
    with OpenCV's kernels and the best candidates re-ranked exactly in float32. (faiss's
    IndexIVFFlat with METRIC_L1 also trains and assigns with L1, which took ~40 s on a 20k
    map here, against a few seconds for this.)
    """

    def __init__(self, db: NDArray[np.float32], metric: str, nlist: int | None, nprobe: int, seed: int = 0) -> None:
        import torch

        self.metric = metric
        n = db.shape[0]
        self.nlist = max(1, min(n, nlist if nlist else int(round(4 * math.sqrt(n)))))
        self.nprobe = max(1, min(self.nlist, nprobe))
        rng = np.random.default_rng(seed)
        train = np.ascontiguousarray(db[np.sort(rng.choice(n, min(n, 16 * self.nlist), replace=False))], dtype=np.float32)
        self.centroids = _kmeans(train, self.nlist, iters=6, seed=seed)
        assign = _assign(torch.from_numpy(np.ascontiguousarray(db, dtype=np.float32)), torch.from_numpy(self.centroids)).numpy()
        self.order = np.argsort(assign, kind="stable").astype(np.int64)
        self.sorted_db = np.ascontiguousarray(db[self.order], dtype=np.float32)
        self.quant = Quantizer(self.sorted_db[:: max(1, n // 20000)])
        self.codes = self.quant.encode(self.sorted_db)
        self.starts = np.searchsorted(assign[self.order], np.arange(self.nlist + 1))
        self._c_sq = np.einsum("ij,ij->i", self.centroids, self.centroids)
        self.nbytes = int(self.sorted_db.nbytes + self.codes.nbytes + self.order.nbytes)

    @property
    def db(self) -> NDArray[np.float32]:
        out = np.empty_like(self.sorted_db)
        out[self.order] = self.sorted_db
        return out

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        d_sorted = _ExactBackend(self.sorted_db, self.metric, "float32", 256 << 20).distances(q)
        out = np.empty_like(d_sorted)
        out[:, self.order] = d_sorted
        return out

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        n = self.sorted_db.shape[0]
        k = min(k, n)
        keep = min(n, max(2 * k, 8))
        norm = cv2.NORM_L1 if self.metric == METRIC_L1 else cv2.NORM_L2SQR
        cell_d = self._c_sq[None, :] - 2.0 * (q @ self.centroids.T)
        probes = np.argsort(cell_d, axis=1)[:, : self.nprobe]
        qc = self.quant.encode(q)
        out_d = np.full((q.shape[0], k), np.inf, dtype=np.float32)
        out_i = np.full((q.shape[0], k), -1, dtype=np.int64)
        for r in range(q.shape[0]):
            ds, js = [], []
            for c in probes[r]:
                a, b = int(self.starts[c]), int(self.starts[c + 1])
                if b <= a:
                    continue
                d, j = cv2.batchDistance(qc[r : r + 1], self.codes[a:b], cv2.CV_32S, normType=norm, K=min(keep, b - a))
                ds.append(d[0])
                js.append(j[0].astype(np.int64) + a)
            if not ds:
                continue
            d_all, j_all = np.concatenate(ds), np.concatenate(js)
            cand = j_all[np.argsort(d_all, kind="stable")[:keep]]
            diff = self.sorted_db[cand] - q[r]
            exact = np.abs(diff).sum(1) if self.metric == METRIC_L1 else np.sqrt(np.einsum("ij,ij->i", diff, diff))
            ids = self.order[cand]
            sel = np.lexsort((ids, exact))[:k]
            out_d[r, : sel.size], out_i[r, : sel.size] = exact[sel], ids[sel]
        return out_d, out_i


class NNIndex:
    """Top-k search over map descriptors with a chosen backend (see the module docstring).

    Args:
        descriptors: (N, D) map descriptors.
        metric: ``l1`` or ``l2``.
        block_bytes: memory bound for the exact backend's distance blocks.
        backend: one of :data:`BACKENDS`.
        storage: ``float32`` or ``float16`` (exact and faiss-L2 backends).
        shortlist: candidates per query of the quantized backend's batch path.
        nlist, nprobe: cells and probed cells of the ivf backend (nlist default 4·√N).

    Raises:
        DescriptorError: unknown metric, or descriptors not (N, D).
        UsageError: unknown backend or storage, or faiss asked for but not installed.
    """

    def __init__(
        self,
        descriptors: NDArray[np.float32],
        metric: str,
        block_bytes: int = 256 << 20,
        *,
        backend: str = BACKEND_EXACT,
        storage: str = "float32",
        shortlist: int = 64,
        nlist: int | None = None,
        nprobe: int = 16,
    ) -> None:
        if metric not in METRICS:
            raise DescriptorError(f"unknown metric '{metric}'; choose one of: {', '.join(METRICS)}")
        if backend not in BACKENDS:
            raise UsageError(f"unknown search index '{backend}'; choose one of: {', '.join(BACKENDS)}")
        if storage not in STORAGES:
            raise UsageError(f"unknown descriptor storage '{storage}'; choose one of: {', '.join(STORAGES)}")
        db = np.asarray(descriptors)
        if db.ndim != 2:
            raise DescriptorError(f"map descriptors must be (N, D), got shape {db.shape}")
        if backend == BACKEND_FAISS and not faiss_available():
            raise UsageError("search index 'faiss' needs faiss-cpu: pip install 'logloc[search]'")
        self.metric = metric
        self.backend = backend
        self.dim = int(db.shape[1])
        self._n = int(db.shape[0])
        db32 = np.ascontiguousarray(db, dtype=np.float32)
        self._impl: _Backend
        if backend == BACKEND_EXACT:
            self._impl = _ExactBackend(db32, metric, storage, block_bytes)
        elif backend == BACKEND_FAISS:
            self._impl = _FaissFlatBackend(db32, metric, storage)
        elif backend == BACKEND_QUANTIZED:
            self._impl = _QuantizedBackend(db32, metric, shortlist=shortlist)
        else:
            self._impl = _IVFBackend(db32, metric, nlist, nprobe)
        log.debug("index %s over %d x %d (%s), %.1f MB", backend, self._n, self.dim, metric, self._impl.nbytes / 1e6)

    @property
    def db(self) -> NDArray[Any]:
        """The stored map descriptors (float32, or float16 with that storage)."""
        return self._impl.db

    @property
    def nbytes(self) -> int:
        return self._impl.nbytes

    def __len__(self) -> int:
        return self._n

    def _check(self, queries: NDArray[np.float32]) -> NDArray[np.float32]:
        q = np.ascontiguousarray(queries, dtype=np.float32)
        if q.ndim == 1:
            q = q[None, :]
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise DescriptorError(f"query descriptors {q.shape} do not match the map's ({self._n}, {self.dim})")
        return q

    def distances(self, queries: NDArray[np.float32]) -> NDArray[np.float32]:
        """(Q, N) exact float32 distances from each query to every map descriptor."""
        return self._impl.distances(self._check(queries))

    def search_rows(self, queries: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        """Top-k as :meth:`search`, plus each query's (N,) row of distances to every map image,
        as sequence matching needs them: exact, except for the ``quantized`` backend, whose
        rows are the approximate L2 distances of its bf16 product (no extra pass over the map)."""
        q = self._check(queries)
        impl = self._impl
        if isinstance(impl, _QuantizedBackend) and self._n > 0 and k > 0:
            return impl.search_rows(q, k)
        rows = self.distances(q)
        d, idx = topk_from_distances(rows, k)
        return d, idx, rows

    def search(self, queries: NDArray[np.float32], k: int) -> Result:
        """Top-k (distances, indices), best first, each (Q, min(k, N)); distances in float32."""
        q = self._check(queries)
        if self._n == 0 or k <= 0:
            return np.empty((q.shape[0], 0), np.float32), np.empty((q.shape[0], 0), np.int64)
        return self._impl.search(q, k)
