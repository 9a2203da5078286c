"""The ``quantized`` search backend: uint8 codes scanned with SAD kernels, a matrix-product
shortlist for batches whose kernel (bf16 or float32) is chosen by what the CPU offers, and
an exact float32 re-rank of every returned candidate."""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRIC_L1
from logloc.localize.search_flat import ExactBackend, Result, rerank

KERNEL_AUTO = "auto"
KERNEL_BF16 = "bf16"  # bf16 matrix products: fast where the CPU has AMX or AVX512-BF16
KERNEL_FLOAT32 = "float32"  # float32 matrix products: fast on every CPU with AVX2 (no bf16 units needed)
KERNELS = (KERNEL_AUTO, KERNEL_BF16, KERNEL_FLOAT32)
# Queries at or above which a call takes the matrix-product path, per kernel: below it each
# query is one SAD scan of the codes. Measured on a busy 2-core AVX2 EPYC (scripts/bench_query.py):
# a float32 product reads the float32 map (4x the codes' bytes) once per call, so it wins only
# when enough queries share that read; AMX's bf16 wins from a handful.
BATCH_THRESHOLD = {KERNEL_BF16: 8, KERNEL_FLOAT32: 64}
# Maps below this many rows answer batches with the SAD scan too: on the AVX2 machine the
# float32 product replayed 10k rows at 0.75 ms a query against 0.55 ms single (the 10 MB of
# codes stay in cache), 20k at 0.47 against 1.5 (issue 32: a batch never slower than alone).
PRODUCT_MIN_ROWS = {KERNEL_BF16: 0, KERNEL_FLOAT32: 15_000}
_GROUP = 32  # map columns per group in the shortlist's two-level top-k
# A batch's SAD scan goes over the codes in blocks of this many rows, every query of the
# batch against one block while it sits in the core's cache (2 MB of codes at 1024-D), then
# the blocks' top candidates merged: on the busy AVX2 EPYC a 256-query batch on 10k rows
# took 0.29 ms a query blocked against 0.41 unblocked (2 OpenCV threads).
_SCAN_BLOCK_ROWS = 2048


@functools.cache
def cpu_capability() -> str:
    """What the CPU offers the search kernels: torch's capability (``AVX2``, ``AVX512``, ...)
    plus ``+AMX`` / ``+BF16`` where torch finds AMX tiles or AVX512-BF16."""
    import torch  # deferred on purpose: numpy-only callers never pay torch's import

    cap = str(torch.backends.cpu.get_cpu_capability())
    cpu: Any = torch.cpu
    try:
        if cpu._is_amx_tile_supported():
            return cap + "+AMX"
        if cpu._is_avx512_bf16_supported():
            return cap + "+BF16"
    except AttributeError:  # an older torch without the probes: no bf16 hardware assumed
        pass
    return cap


def default_kernel() -> str:
    """bf16 where the CPU multiplies bf16 in hardware (AMX, AVX512-BF16), else float32."""
    cap = cpu_capability()
    return KERNEL_BF16 if cap.endswith(("+AMX", "+BF16")) else KERNEL_FLOAT32


def resolve_kernel(kernel: str) -> str:
    return default_kernel() if kernel == KERNEL_AUTO else kernel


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
            blk = (np.asarray(x[i : i + chunk_rows], np.float32) - self.offset) * self.scale
            np.clip(np.rint(blk, out=blk), 0, 255, out=blk)
            out[i : i + chunk_rows] = blk
        return out


def _grouped_topk(score: Any, c: int) -> Any:
    """Indices of the c smallest columns of each row of a (B, N) score (N a multiple of _GROUP).

    The c best columns lie in the c groups with the smallest minimum (each such group holds
    one of them), so a top-k over group minima and then over the c * _GROUP columns of those
    groups is exact and much cheaper than one over N."""
    import torch  # deferred on purpose (see cpu_capability)

    b = score.shape[0]
    grouped = score.view(b, -1, _GROUP)
    groups = min(grouped.shape[1], c)
    g = torch.topk(grouped.amin(dim=2), groups, dim=1, largest=False, sorted=False).indices
    sub = torch.gather(grouped, 1, g[:, :, None].expand(-1, -1, _GROUP)).reshape(b, -1)
    best = torch.topk(sub, c, dim=1, largest=False, sorted=False).indices
    return torch.gather(g, 1, best // _GROUP) * _GROUP + best % _GROUP


class QuantizedBackend:
    """uint8 SAD scan (few queries) or matrix-product shortlist (batches), float32 rerank.

    Args:
        shortlist: candidates per query kept by the matrix-product shortlist (batches).
        kernel: ``bf16``, ``float32`` or ``auto`` (by :func:`default_kernel`).
        batch_threshold: queries at or above this many use the matrix-product path
            (default: :data:`BATCH_THRESHOLD` of the kernel) ...
        product_min_rows: ... on maps of at least this many rows (default:
            :data:`PRODUCT_MIN_ROWS` of the kernel).
    """

    def __init__(self, db: NDArray[np.float32], metric: str, shortlist: int = 64, kernel: str = KERNEL_AUTO,
                 batch_threshold: int | None = None, product_min_rows: int | None = None) -> None:
        import torch  # deferred on purpose (see cpu_capability)

        self.metric = metric
        self.db = np.ascontiguousarray(db, dtype=np.float32)
        self.shortlist = shortlist
        self.kernel = resolve_kernel(kernel)
        self.batch_threshold = batch_threshold or BATCH_THRESHOLD[self.kernel]
        self.product_min_rows = PRODUCT_MIN_ROWS[self.kernel] if product_min_rows is None else product_min_rows
        self.quant = Quantizer(self.db[:: max(1, self.db.shape[0] // 20000)])
        self.codes = self.quant.encode(self.db)
        n, dim = self.db.shape
        # Padded to whole groups of _GROUP columns; padding columns score +inf.
        padded = -(-n // _GROUP) * _GROUP
        self._sq = torch.full((padded,), math.inf, dtype=torch.float32)
        if self.kernel == KERNEL_BF16:
            # (D, N) contiguous: the matrix product reads it without a transposed copy, about
            # twice as fast as multiplying by the (N, D) array's transposed view.
            # Centred on the map mean: distances do not change, but the bf16 rounding error of
            # q·d scales with |q||d|, and a common offset would swamp the differences.
            self._mean = self.db.mean(axis=0, dtype=np.float64).astype(np.float32)
            self._db_t = torch.zeros((dim, padded), dtype=torch.bfloat16)
            mean_t = torch.from_numpy(self._mean)
            for i in range(0, n, 65536):  # in chunks: no full-size float32 temporary
                centred = torch.from_numpy(self.db[i : i + 65536]) - mean_t
                self._db_t[:, i : i + centred.shape[0]] = centred.to(torch.bfloat16).t()
                self._sq[i : i + centred.shape[0]] = (centred * centred).sum(1)
            extra = self._db_t.numel() * 2
        else:
            # float32 products are exact enough uncentred and read the map itself (a
            # transposed view multiplies as fast as a (D, N) copy in float32): no extra memory.
            self._mean = np.zeros(dim, np.float32)
            self._db_t = torch.from_numpy(self.db).t()
            for i in range(0, n, 65536):
                blk = torch.from_numpy(self.db[i : i + 65536])
                self._sq[i : i + blk.shape[0]] = (blk * blk).sum(1)
            extra = 0
        self.nbytes = int(self.codes.nbytes + extra + self.db.nbytes)

    @property
    def _cv_norm(self) -> int:
        return int(cv2.NORM_L1 if self.metric == METRIC_L1 else cv2.NORM_L2SQR)

    def distances(self, q: NDArray[np.float32]) -> NDArray[np.float32]:
        # Full rows (sequence matching) are exact; the speed-up is for top-k search.
        return ExactBackend(self.db, self.metric, "float32", 256 << 20).distances(q)

    def _scores(self, q: NDArray[np.float32]) -> Any:
        """(B, N padded) squared L2 distance less the query's norm, from one matrix product."""
        import torch  # deferred on purpose (see cpu_capability)

        # -2 folded into the query (exact in bf16): score = |d|^2 - 2 q.d
        qq = torch.from_numpy(-2.0 * (q - self._mean))
        n = self.db.shape[0]
        if self.kernel == KERNEL_BF16:
            return torch.add(qq.to(torch.bfloat16) @ self._db_t, self._sq)  # bf16 + float32 -> float32, one pass
        score = qq @ self._db_t
        if self._sq.shape[0] > n:
            score = torch.nn.functional.pad(score, (0, self._sq.shape[0] - n), value=math.inf)
        return score.add_(self._sq)

    def search(self, q: NDArray[np.float32], k: int) -> Result:
        n = self.db.shape[0]
        k = min(k, n)
        if k <= 0:
            return np.empty((q.shape[0], 0), np.float32), np.empty((q.shape[0], 0), np.int64)
        # Rerank a few more than k: a rounding tie on the codes must not drop the true k-th.
        keep = min(n, max(2 * k, 32))
        qc = self.quant.encode(q)
        if q.shape[0] < self.batch_threshold or n < self.product_min_rows:
            cand = self._scan(qc, keep)
        else:
            cand = self._shortlist(q, qc, keep)
        return rerank(self.db, q, cand, k, self.metric)

    def _scan(self, qc: NDArray[np.uint8], keep: int) -> NDArray[np.int64]:
        """The ``keep`` nearest codes of each query code by SAD (L1) or squared L2: one
        scan for a single query, blocks of rows for a batch (see ``_SCAN_BLOCK_ROWS``)."""
        n = self.codes.shape[0]
        if qc.shape[0] == 1 or n <= _SCAN_BLOCK_ROWS:
            _, idx = cv2.batchDistance(qc, self.codes, cv2.CV_32S, normType=self._cv_norm, K=keep)
            return idx.astype(np.int64)
        dists, idxs = [], []
        for a in range(0, n, _SCAN_BLOCK_ROWS):
            block = self.codes[a : a + _SCAN_BLOCK_ROWS]
            d, i = cv2.batchDistance(qc, block, cv2.CV_32S, normType=self._cv_norm, K=min(keep, block.shape[0]))
            dists.append(d)
            idxs.append(i.astype(np.int64) + a)
        dist, idx = np.concatenate(dists, axis=1), np.concatenate(idxs, axis=1)
        best = np.argpartition(dist, keep - 1, axis=1)[:, :keep]
        return np.take_along_axis(idx, best, axis=1)

    def search_rows(self, q: NDArray[np.float32], k: int) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]:
        """Top-k as :meth:`search` (exact distances) and every map image's approximate L2
        distance from the one matrix product (sequence matching normalises rows, so their
        scale does not matter; the shortlist comes from the same product)."""
        import torch  # deferred on purpose (see cpu_capability)

        n = self.db.shape[0]
        k = min(k, n)
        keep = min(n, max(2 * k, 32, self.shortlist))
        rows_out = np.empty((q.shape[0], n), np.float32)
        cand = np.empty((q.shape[0], keep), np.int64)
        for i in range(0, q.shape[0], 256):
            qq = q[i : i + 256] - self._mean
            score = self._scores(q[i : i + 256])[:, :n]
            score += torch.from_numpy((qq * qq).sum(1, keepdims=True))
            cand[i : i + 256] = torch.topk(score, keep, dim=1, largest=False, sorted=False).indices.numpy()
            rows_out[i : i + 256] = torch.sqrt(torch.clamp(score, min=0.0)).numpy()
        d, idx = rerank(self.db, q, cand, k, self.metric)
        return d, idx, rows_out

    def _shortlist(self, q: NDArray[np.float32], qc: NDArray[np.uint8], keep: int) -> NDArray[np.int64]:
        n = self.db.shape[0]
        c = min(n, max(self.shortlist, keep))
        out = np.empty((q.shape[0], keep), dtype=np.int64)
        rows = 256  # bounds the (rows, N) score block; fewer rows use the matrix units worse
        for i in range(0, q.shape[0], rows):
            cand = _grouped_topk(self._scores(q[i : i + rows]), c).numpy()
            if c == keep:
                out[i : i + rows] = cand
                continue
            codes = self.codes[cand]  # (b, c, D) uint8
            for r in range(cand.shape[0]):
                _, j = cv2.batchDistance(qc[i + r : i + r + 1], codes[r], cv2.CV_32S, normType=self._cv_norm, K=keep)
                out[i + r] = cand[r, j[0]]
        return out
