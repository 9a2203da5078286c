"""NNIndex backends: exact ones agree with a float64 reference, quantized keeps the top-1."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from logloc.errors import DescriptorError, UsageError
from logloc.localize import search
from logloc.localize.search import NNIndex, faiss_available, topk_from_distances

HAS_FAISS = faiss_available()


def _route_data(n: int, dim: int, q: int, noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Map descriptors along a route (neighbours alike) and queries near random map rows."""
    rng = np.random.default_rng(seed)
    anchors = rng.standard_normal((n // 10 + 2, dim)).astype(np.float32)
    t = np.arange(n)
    f = ((t % 10) / 10.0).astype(np.float32)[:, None]
    db = anchors[t // 10] * (1 - f) + anchors[t // 10 + 1] * f + 0.5 * rng.standard_normal((n, dim)).astype(np.float32)
    truth = rng.integers(0, n, q)
    queries = db[truth] + noise * rng.standard_normal((q, dim)).astype(np.float32)
    return db.astype(np.float32), queries.astype(np.float32), truth


def _reference(db: np.ndarray, q: np.ndarray, metric: str) -> np.ndarray:
    """Exact float64 distances (torch's cdist in double precision)."""
    import torch

    p = 1.0 if metric == "l1" else 2.0
    return torch.cdist(torch.from_numpy(q.astype(np.float64)), torch.from_numpy(db.astype(np.float64)), p=p).numpy()


EXACT = ["exact", pytest.param("faiss", marks=pytest.mark.skipif(not HAS_FAISS, reason="faiss-cpu not installed"))]


@pytest.mark.parametrize("metric", ["l1", "l2"])
@pytest.mark.parametrize("backend", EXACT)
def test_exact_backends_agree_with_float64(backend: str, metric: str) -> None:
    db, q, _ = _route_data(600, 48, 40, noise=1.0)
    ref = _reference(db, q, metric)
    index = NNIndex(db, metric, backend=backend)
    d, idx = index.search(q, 5)
    np.testing.assert_array_equal(idx, np.argsort(ref, axis=1, kind="stable")[:, :5])
    np.testing.assert_allclose(d, np.sort(ref, axis=1)[:, :5], rtol=1e-4)
    np.testing.assert_allclose(index.distances(q), ref, rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("metric", ["l1", "l2"])
def test_float16_storage_is_close_and_half_the_memory(metric: str) -> None:
    db, q, truth = _route_data(500, 64, 30, noise=0.3)
    full = NNIndex(db, metric)
    half = NNIndex(db, metric, storage="float16")
    assert half.nbytes == full.nbytes // 2
    assert half.db.dtype == np.float16
    np.testing.assert_allclose(half.distances(q), full.distances(q), rtol=2e-2)
    np.testing.assert_array_equal(half.search(q, 1)[1][:, 0], truth)


@pytest.mark.parametrize("metric", ["l1", "l2"])
@pytest.mark.parametrize("n_queries", [3, 64], ids=["single-path", "batch-path"])
def test_quantized_top1_agrees_with_float64(metric: str, n_queries: int) -> None:
    # noise large enough that neighbouring map rows compete for the top-1
    db, q, _ = _route_data(3000, 256, n_queries, noise=1.2, seed=1)
    ref = _reference(db, q, metric)
    d, idx = NNIndex(db, metric, backend="quantized").search(q, 5)
    agree = float(np.mean(idx[:, 0] == ref.argmin(axis=1)))
    assert agree >= 0.99 if n_queries >= 64 else agree == 1.0
    # returned distances are exact float32 ones, best first
    np.testing.assert_allclose(d, np.take_along_axis(ref, idx, axis=1), rtol=1e-4)
    assert np.all(np.diff(d, axis=1) >= 0)


def test_topk_order_and_ties() -> None:
    d = np.array([[3.0, 1.0, 2.0, 1.0, 0.5]], dtype=np.float32)
    dist, idx = topk_from_distances(d, 4)
    assert idx.tolist() == [[4, 1, 3, 2]]  # the tie 1.0 keeps index order
    assert dist.tolist() == [[0.5, 1.0, 1.0, 2.0]]
    dist, idx = topk_from_distances(d, 10)
    assert idx.shape == (1, 5)


@pytest.mark.parametrize("backend", ["exact", "quantized", "ivf"])
def test_topk_is_sorted_and_k_is_capped(backend: str) -> None:
    db, q, _ = _route_data(200, 32, 10, noise=1.0)
    d, idx = NNIndex(db, "l1", backend=backend, nprobe=1000).search(q, 500)
    assert idx.shape == (10, 200) and d.shape == (10, 200)
    assert np.all(np.diff(d, axis=1) >= 0)
    assert all(len(set(row)) == 200 for row in idx.tolist())


@pytest.mark.parametrize("metric", ["l1", "l2"])
def test_ivf_probing_every_cell_is_exact_and_few_cells_find_most(metric: str) -> None:
    db, q, _ = _route_data(2000, 32, 50, noise=0.5)
    ref = _reference(db, q, metric).argmin(axis=1)
    every = NNIndex(db, metric, backend="ivf", nlist=20, nprobe=20)
    np.testing.assert_array_equal(every.search(q, 1)[1][:, 0], ref)
    some = NNIndex(db, metric, backend="ivf", nlist=20, nprobe=4)
    assert np.mean(some.search(q, 1)[1][:, 0] == ref) >= 0.9


def test_fallback_without_faiss(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "faiss", None)  # import faiss now raises ImportError
    assert not search.faiss_available()
    with pytest.raises(UsageError, match="faiss-cpu"):
        NNIndex(np.zeros((3, 4), np.float32), "l1", backend="faiss")
    db, q, truth = _route_data(300, 16, 8, noise=0.1)
    for backend in ("exact", "quantized", "ivf"):
        np.testing.assert_array_equal(NNIndex(db, "l1", backend=backend).search(q, 1)[1][:, 0], truth)


def test_bad_arguments() -> None:
    db = np.zeros((5, 4), np.float32)
    with pytest.raises(UsageError, match="unknown search index 'annoy'"):
        NNIndex(db, "l1", backend="annoy")
    with pytest.raises(UsageError, match="storage"):
        NNIndex(db, "l1", storage="int4")
    with pytest.raises(DescriptorError, match="metric"):
        NNIndex(db, "cosine")
    with pytest.raises(DescriptorError, match=r"do not match the map's \(5, 4\)"):
        NNIndex(db, "l1").search(np.zeros((2, 3), np.float32), 1)
