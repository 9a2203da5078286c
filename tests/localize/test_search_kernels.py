"""The quantized backend's batch path by kernel (bf16, float32) and by map size: forced onto
the matrix product, both kernels keep the exact top-1; a small float32 map answers a batch
with the SAD scan (cheaper there than the product: issue 32)."""

from __future__ import annotations

import numpy as np
import pytest

import logloc.localize.search_quantized as sq
from logloc.localize.search_quantized import PRODUCT_MIN_ROWS, QuantizedBackend


def _data(n: int, dim: int, nq: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    db = np.cumsum(rng.standard_normal((n, dim), dtype=np.float32) * 0.1, axis=0)
    q = db[rng.integers(0, n, nq)] + 0.05 * rng.standard_normal((nq, dim), dtype=np.float32)
    return db.astype(np.float32), q.astype(np.float32)


@pytest.mark.parametrize("kernel", ["bf16", "float32"])
@pytest.mark.parametrize("metric", ["l1", "l2"])
def test_product_path_keeps_the_exact_top1(kernel: str, metric: str) -> None:
    db, q = _data(3000, 64, 80)
    ref = (np.abs(db[None] - q[:, None]).sum(2) if metric == "l1" else ((db[None] - q[:, None]) ** 2).sum(2))
    be = QuantizedBackend(db, metric, kernel=kernel, product_min_rows=0)
    assert be.batch_threshold <= q.shape[0]  # the product path
    _, idx = be.search(q, 3)
    assert np.mean(idx[:, 0] == ref.argmin(1)) >= 0.99


def test_small_float32_map_answers_a_batch_by_sad(monkeypatch: pytest.MonkeyPatch) -> None:
    db, q = _data(2000, 32, 80)
    be = QuantizedBackend(db, "l1", kernel="float32")
    assert be.product_min_rows == PRODUCT_MIN_ROWS["float32"] > db.shape[0]

    def no_product(*_a: object) -> None:
        raise AssertionError("matrix-product path taken")

    monkeypatch.setattr(be, "_shortlist", no_product)
    single = np.concatenate([be.search(q[i : i + 1], 3)[1] for i in range(q.shape[0])])
    np.testing.assert_array_equal(be.search(q, 3)[1], single)


@pytest.mark.parametrize("metric", ["l1", "l2"])
def test_blocked_batch_scan_equals_one_query_at_a_time(metric: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A batch's SAD scan in blocks of rows (cache-sized) keeps what the single scans keep."""
    monkeypatch.setattr(sq, "_SCAN_BLOCK_ROWS", 300)  # 7 blocks, the last one short
    db, q = _data(1900, 48, 40, seed=3)
    be = QuantizedBackend(db, metric, kernel="float32")
    qc = be.quant.encode(q)
    blocked = be._scan(qc, 32)
    assert blocked.shape == (40, 32) and blocked.max() >= 1800  # candidates from the last block too
    for i in range(q.shape[0]):
        one = be._scan(qc[i : i + 1], 32)[0]
        codes = be.codes.astype(np.int64)
        dist = (np.abs(codes - qc[i].astype(np.int64)).sum(1) if metric == "l1"
                else ((codes - qc[i].astype(np.int64)) ** 2).sum(1))
        # the same distances kept (ties at the last place may pick other rows of equal distance)
        assert np.array_equal(np.sort(dist[blocked[i]]), np.sort(dist[one]))
    _, idx = be.search(q, 3)
    assert np.array_equal(idx, np.concatenate([be.search(q[i : i + 1], 3)[1] for i in range(q.shape[0])]))
