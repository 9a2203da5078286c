"""The in-memory ``ivf`` search backend: k-means coarse cells, probed cells scanned on uint8
codes with SAD kernels, exact float32 re-rank (torch/numpy; no faiss needed)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import METRIC_L1
from logloc.localize.search_flat import ExactBackend, Result
from logloc.localize.search_quantized import KERNEL_AUTO, KERNEL_BF16, Quantizer, resolve_kernel


def kmeans(x: NDArray[np.float32], k: int, iters: int, seed: int, kernel: str = KERNEL_AUTO) -> NDArray[np.float32]:
    """Lloyd's k-means (L2) in torch; empty clusters are re-seeded from random points."""
    import torch  # deferred on purpose: numpy-only callers never pay torch's import

    rng = np.random.default_rng(seed)
    xt = torch.from_numpy(x)
    cent = xt[torch.from_numpy(rng.choice(x.shape[0], k, replace=False))].clone()
    for _ in range(iters):
        assign = assign_cells(xt, cent, kernel=kernel)
        sums = torch.zeros_like(cent).index_add_(0, assign, xt)
        counts = torch.bincount(assign, minlength=k).to(torch.float32)
        empty = counts == 0
        cent = sums / counts.clamp(min=1)[:, None]
        if bool(empty.any()):
            cent[empty] = xt[torch.from_numpy(rng.choice(x.shape[0], int(empty.sum()), replace=False))]
    return cent.numpy()


def assign_cells(xt: Any, cent: Any, rows: int = 16384, kernel: str = KERNEL_AUTO) -> Any:
    """Nearest centroid (L2) of each row; bf16 products where the CPU has bf16 units (a
    coarse cell needs no more), float32 elsewhere (bf16 without hardware is ~30x slower)."""
    import torch  # deferred on purpose (see kmeans)

    bf16 = resolve_kernel(kernel) == KERNEL_BF16
    c_sq = (cent * cent).sum(1)
    ct = (cent.to(torch.bfloat16) if bf16 else cent).t().contiguous()
    out = []
    for i in range(0, xt.shape[0], rows):
        blk = xt[i : i + rows]
        ip = (blk.to(torch.bfloat16) @ ct).float() if bf16 else blk @ ct
        out.append((c_sq[None, :] - 2.0 * ip).argmin(1))
    return torch.cat(out)


class IVFBackend:
    """Inverted file: k-means coarse cells (L2, torch), probe the nearest cells, exact rerank.

    Approximate: a neighbour in an unprobed cell is missed. The map rows are stored sorted
    by cell, so each probed cell is one contiguous block; cells are scanned on uint8 codes
    with OpenCV's kernels and the best candidates re-ranked exactly in float32. (faiss's
    IndexIVFFlat with METRIC_L1 also trains and assigns with L1, which took ~40 s on a 20k
    map here, against a few seconds for this.)
    """

    def __init__(self, db: NDArray[np.float32], metric: str, nlist: int | None, nprobe: int, seed: int = 0,
                 kernel: str = KERNEL_AUTO) -> None:
        import torch  # deferred on purpose (see kmeans)

        self.metric = metric
        n = db.shape[0]
        self.nlist = max(1, min(n, nlist if nlist else int(round(4 * math.sqrt(n)))))
        self.nprobe = max(1, min(self.nlist, nprobe))
        rng = np.random.default_rng(seed)
        train = np.ascontiguousarray(db[np.sort(rng.choice(n, min(n, 16 * self.nlist), replace=False))], dtype=np.float32)
        self.centroids = kmeans(train, self.nlist, iters=6, seed=seed, kernel=kernel)
        assign = assign_cells(torch.from_numpy(np.ascontiguousarray(db, dtype=np.float32)),
                              torch.from_numpy(self.centroids), kernel=kernel).numpy()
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
        d_sorted = ExactBackend(self.sorted_db, self.metric, "float32", 256 << 20).distances(q)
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
