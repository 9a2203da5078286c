"""Top-k nearest-neighbour search over one camera's map descriptors (L1 or L2), several backends.

``NNIndex(descriptors, metric, backend=...)`` is the one entry point:

- ``exact`` (default): brute force in float32 with torch/numpy; exact (logloc.localize.search_flat).
- ``faiss``: faiss-cpu ``IndexFlat`` (``METRIC_L1`` / L2); exact; needs the ``search`` extra.
- ``quantized``: uint8 codes (one global offset and scale, so L1 and L2 order is kept up to
  rounding) searched with OpenCV's sum-of-absolute-differences kernels for a few queries,
  or a matrix-product shortlist for batches, in bf16 where the CPU has AMX/AVX512-BF16 and
  float32 elsewhere (``kernel``; logloc.localize.search_quantized); every returned distance is
  re-computed exactly in float32. Approximate only in which candidates survive the shortlist.
- ``ivf``: inverted file built in memory (coarse k-means, probe the nearest lists, exact
  rerank); torch/numpy, approximate (logloc.localize.search_ivf).
- ``stored``: the map's own index, trained at build time and memory-mapped from beside the
  map (logloc.mapdb.index): IVF cells of 4-bit product codes scanned with faiss's fast-scan
  kernels, their shortlist ranked again by finer in-memory codes, and its best few re-ranked
  exactly (L1 or L2) from the memory-mapped descriptors, so a query reads only those rows.
- ``auto`` (localize's default): ``stored`` where the map has one, else ``exact`` below
  :data:`AUTO_QUANTIZED_ROWS` rows, ``quantized`` up to :data:`AUTO_IVF_ROWS` and ``ivf`` beyond.

``storage="float16"`` halves the memory of the ``exact`` backend (distances still in float32).
"""

from __future__ import annotations

import logging
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRICS
from logloc.errors import DescriptorError, UsageError
from logloc.localize.search_flat import (
    ExactBackend,
    FaissFlatBackend,
    Result,
    rerank,
    topk_from_distances,
)
from logloc.localize.search_ivf import IVFBackend
from logloc.localize.search_quantized import (
    KERNEL_AUTO,
    KERNELS,
    QuantizedBackend,
    cpu_capability,
    default_kernel,
)

log = logging.getLogger(__name__)

BACKEND_AUTO = "auto"
BACKEND_EXACT = "exact"
BACKEND_FAISS = "faiss"
BACKEND_QUANTIZED = "quantized"
BACKEND_IVF = "ivf"
BACKEND_STORED = "stored"
BACKENDS = (BACKEND_AUTO, BACKEND_EXACT, BACKEND_FAISS, BACKEND_QUANTIZED, BACKEND_IVF, BACKEND_STORED)
STORAGES = ("float32", "float16")
# Below this many rows ``auto`` searches exactly: a small map's exact scan takes well under a
# millisecond, and results stay those of exact search.
AUTO_QUANTIZED_ROWS = 5_000
# Beyond this many rows (a map without a stored index) ``auto`` builds the in-memory ivf:
# the quantized backend keeps float32 rows + codes (5 bytes a dimension) in memory.
AUTO_IVF_ROWS = 300_000
# Map matches kept per query (the localization channel's matched stamps, recall@N up to it):
# one default for the CLI, the API and fleet runs.
DEFAULT_TOP_K = 10

__all__ = ["BACKENDS", "DEFAULT_TOP_K", "KERNELS", "STORAGES", "NNIndex", "StoredIndex", "cpu_capability",
           "default_kernel", "faiss_available", "topk_from_distances"]


def faiss_available() -> bool:
    """True when faiss-cpu (the ``search`` extra) can be imported."""
    try:
        import faiss  # deferred: probes for the optional extra  # noqa: F401
    except ImportError:
        return False
    return True


class StoredIndex(Protocol):
    """A map camera's stored index (logloc.mapdb.index.CameraIndex): approximate candidates
    and the (memory-mapped) descriptors they are re-ranked from."""

    kind: str
    shortlist: int

    @property
    def descriptors(self) -> NDArray[Any]: ...

    @property
    def nbytes(self) -> int: ...

    def candidates(self, q: NDArray[np.float32], c: int) -> NDArray[np.int64]: ...

    def rows(self, ids: NDArray[np.int64]) -> NDArray[np.float32]: ...


class _Backend(Protocol):
    nbytes: int

    @property
    def db(self) -> NDArray[Any]: ...

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]: ...

    def search(self, q: NDArray[np.float32], k: int) -> Result: ...


class _RowReader:
    """``reader[ids]``: the stored index's rows ``ids`` (sorted, unique) read by
    :meth:`StoredIndex.rows`, so re-ranking never maps the descriptor file into the process."""

    def __init__(self, stored: StoredIndex) -> None:
        self.stored = stored

    def __getitem__(self, ids: NDArray[np.int64]) -> NDArray[np.float32]:
        return self.stored.rows(ids)


class _StoredBackend:
    """A stored index's candidates (``shortlist`` per query), re-ranked exactly."""

    def __init__(self, stored: StoredIndex, metric: str, shortlist: int | None) -> None:
        self.stored = stored
        self.metric = metric
        self.shortlist = shortlist or stored.shortlist
        self.nbytes = int(stored.nbytes)

    @property
    def db(self) -> NDArray[Any]:
        return self.stored.descriptors

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        return ExactBackend(self.stored.descriptors, self.metric, "float32", 64 << 20).distances(q)

    def _ranked(self, q: NDArray[np.float32], c: int) -> Result:
        # 8 queries a faiss call: cheaper per query than one (its fast-scan kernels take queries
        # in groups), while a call of 128 was not (busy 2-core EPYC); the (Q, c, D) rows gathered
        # for the rerank stay small (c is 32 with refinement codes)
        g = 8 if c <= 64 else 4
        if q.shape[0] > g:
            parts = [self._ranked(q[i : i + g], c) for i in range(0, q.shape[0], g)]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        cand = self.stored.candidates(q, c)
        # faiss pads a short list with -1: repeat the best candidate (its distance is kept)
        bad = cand < 0
        if bad.any():
            cand = np.where(bad, cand[:, :1], cand)
            cand[cand < 0] = 0
        return rerank(_RowReader(self.stored), q, cand, c, self.metric)  # type: ignore[arg-type]

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        n = self.stored.descriptors.shape[0]
        d, idx = self._ranked(q, min(n, max(self.shortlist, k)))
        out_d, out_i = np.full((q.shape[0], k), np.inf, np.float32), np.full((q.shape[0], k), -1, np.int64)
        for r in range(q.shape[0]):  # drop the repeats of the padding
            _, first = np.unique(idx[r], return_index=True)
            keep = np.sort(first)[:k]
            out_d[r, : keep.size], out_i[r, : keep.size] = d[r, keep], idx[r, keep]
        return out_d, out_i

    def search_rows(self, q: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        """Top-k, and each query's (N,) row for sequence matching: the exact distances of its
        short list, every other map image at the largest of them (a lower bound of its own:
        the index ranks it behind the whole list)."""
        n = self.stored.descriptors.shape[0]
        d, idx = self._ranked(q, min(n, max(self.shortlist, k)))
        rows = np.repeat(d.max(axis=1, initial=0.0)[:, None], n, axis=1).astype(np.float32)
        np.put_along_axis(rows, idx, d, axis=1)
        top_d, top_i = self.search(q, k)
        return top_d, top_i, rows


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
        kernel: the quantized backend's matrix-product kernel: ``auto`` (bf16 where the CPU
            has bf16 units, else float32), ``bf16`` or ``float32``.
        stored: the map camera's stored index (backends ``stored`` and ``auto``).

    Raises:
        DescriptorError: unknown metric, or descriptors not (N, D).
        UsageError: unknown backend, storage or kernel, faiss asked for but not installed,
            or ``stored`` without a stored index.
    """

    def __init__(
        self,
        descriptors: NDArray[np.float32],
        metric: str,
        block_bytes: int = 256 << 20,
        *,
        backend: str = BACKEND_EXACT,
        storage: str = "float32",
        shortlist: int | None = None,
        nlist: int | None = None,
        nprobe: int = 16,
        kernel: str = KERNEL_AUTO,
        stored: StoredIndex | None = None,
    ) -> None:
        if metric not in METRICS:
            raise DescriptorError(f"unknown metric '{metric}'; choose one of: {', '.join(METRICS)}")
        if backend not in BACKENDS:
            raise UsageError(f"unknown search index '{backend}'; choose one of: {', '.join(BACKENDS)}")
        if storage not in STORAGES:
            raise UsageError(f"unknown descriptor storage '{storage}'; choose one of: {', '.join(STORAGES)}")
        if kernel not in KERNELS:
            raise UsageError(f"unknown search kernel '{kernel}'; choose one of: {', '.join(KERNELS)}")
        db = descriptors if stored is not None else np.asarray(descriptors)
        if db.ndim != 2:
            raise DescriptorError(f"map descriptors must be (N, D), got shape {db.shape}")
        if backend == BACKEND_FAISS and not faiss_available():
            raise UsageError("search index 'faiss' needs faiss-cpu: pip install 'logloc[search]'")
        if backend == BACKEND_STORED and stored is None:
            raise UsageError("search index 'stored' needs a map with a stored index (logloc map info shows it)")
        if backend == BACKEND_AUTO:
            n = db.shape[0]
            backend = (BACKEND_STORED if stored is not None else BACKEND_EXACT if n < AUTO_QUANTIZED_ROWS else
                       BACKEND_QUANTIZED if n <= AUTO_IVF_ROWS else BACKEND_IVF)
        self.metric = metric
        self.backend = backend
        self.dim = int(db.shape[1])
        self._n = int(db.shape[0])
        self._impl: _Backend
        if backend == BACKEND_STORED:
            assert stored is not None
            self._impl = _StoredBackend(stored, metric, shortlist)
            log.debug("index stored %s over %d x %d (%s)", stored.kind, self._n, self.dim, metric)
            return
        db32 = np.ascontiguousarray(db, dtype=np.float32)
        if backend == BACKEND_EXACT:
            self._impl = ExactBackend(db32, metric, storage, block_bytes)
        elif backend == BACKEND_FAISS:
            self._impl = FaissFlatBackend(db32, metric, storage)
        elif backend == BACKEND_QUANTIZED:
            self._impl = QuantizedBackend(db32, metric, shortlist=shortlist or 64, kernel=kernel)
        else:
            self._impl = IVFBackend(db32, metric, nlist, nprobe, kernel=kernel)
        log.debug("index %s over %d x %d (%s), %.1f MB", backend, self._n, self.dim, metric, self._impl.nbytes / 1e6)

    @property
    def db(self) -> NDArray[Any]:
        """The stored map descriptors (float32, or float16 with that storage)."""
        return self._impl.db

    @property
    def nbytes(self) -> int:
        return self._impl.nbytes

    @property
    def kernel(self) -> str | None:
        """The quantized backend's matrix-product kernel (None for the other backends)."""
        impl = self._impl
        return impl.kernel if isinstance(impl, QuantizedBackend) else None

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
        rows are the approximate L2 distances of its matrix product (no extra pass over the
        map), and the ``stored`` one, whose rows are exact on each query's short list of
        candidates (see :meth:`_StoredBackend.search_rows`)."""
        q = self._check(queries)
        impl = self._impl
        if isinstance(impl, (QuantizedBackend, _StoredBackend)) and self._n > 0 and k > 0:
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
