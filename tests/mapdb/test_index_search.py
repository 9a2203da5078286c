"""The stored index's query path (logloc.mapdb.index): 4-bit codes searched with faiss's
fast-scan kernels, the shortlist ranked again by the refinement codes, the best few
re-ranked exactly; L1 and L2; the stored faiss index not kept beside the fast-scan one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from logloc.localize.search import NNIndex, faiss_available
from logloc.mapdb.index import (
    CameraRows,
    IndexParams,
    add_rows,
    open_index,
    train_ivfpq,
    train_refine,
    training_sample,
    write_index_file,
)

pytestmark = pytest.mark.skipif(not faiss_available(), reason="faiss-cpu not installed")


def _places(n: int, dim: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rows near a random walk of places (4 views each) and queries near some places."""
    rng = np.random.default_rng(seed)
    spec = np.arange(1, dim + 1, dtype=np.float32) ** -0.6
    places = np.cumsum(rng.standard_normal((n // 4, dim), dtype=np.float32) * spec * 0.3, axis=0)
    rows = np.repeat(places, 4, axis=0) + 0.3 * rng.standard_normal((n, dim), dtype=np.float32) * spec
    q = places[rng.integers(0, n // 4, 64)] + 0.3 * rng.standard_normal((64, dim), dtype=np.float32) * spec
    return rows.astype(np.float32), q.astype(np.float32)


@pytest.mark.parametrize("metric", ["l1", "l2"])
def test_fast_scan_with_refinement_agrees_with_exact_search(tmp_path: Path, metric: str) -> None:
    db, q = _places(12_000, 64)
    params = IndexParams.for_size(db.shape[0], db.shape[1])
    assert params.nbits == 4 and params.refine_m > 0 and params.exact_rows == params.rerank
    sample = training_sample(db, params)
    index, refine = train_ivfpq(sample, params), train_refine(sample, params)
    add_rows(index, db, 0, params.spill, refine=refine)
    path = tmp_path / "m.index"
    write_index_file(path, "b", metric, [CameraRows("/cam0", np.arange(db.shape[0], dtype=np.int64), iter([db]),
                                                    index, params, db.shape[1], refine)])
    cam = open_index(path, "b").cameras["/cam0"]
    assert cam.refine is not None and cam.refine.ntotal == db.shape[0]
    stored = NNIndex(cam.descriptors, metric, backend="stored", stored=cam)
    d, idx = stored.search(q, 5)
    exact_d, exact_i = NNIndex(db, metric).search(q, 5)
    assert np.mean(idx[:, 0] == exact_i[:, 0]) >= 0.95
    hit = idx[:, 0] == exact_i[:, 0]
    np.testing.assert_allclose(d[hit, 0], exact_d[hit, 0], rtol=3e-3)  # re-ranked exactly (L2 exact: float32 expansion)
    assert type(cam._search_index()).__name__ == "IndexRefine" and cam._index is None  # fast-scan only
    assert np.all(np.diff(d, axis=1) >= 0) and all(len(set(r)) == 5 for r in idx.tolist())
    np.testing.assert_array_equal(stored.search(q[:1], 5)[1], idx[:1])  # single = batched
    assert cam.index.ntotal == db.shape[0] * params.spill  # the stored form read again for an append


def test_an_index_without_refinement_codes_still_searches(tmp_path: Path) -> None:
    db, q = _places(4_000, 32, seed=1)
    params = IndexParams(nlist=32, m=8, nprobe=8, shortlist=128, nbits=8, spill=1)  # an earlier file's shape
    index = train_ivfpq(training_sample(db, params), params)
    add_rows(index, db, 0, params.spill)
    write_index_file(tmp_path / "m.index", "b", "l2",
                     [CameraRows("/cam0", np.arange(db.shape[0], dtype=np.int64), iter([db]), index, params, 32)])
    cam = open_index(tmp_path / "m.index").cameras["/cam0"]
    assert cam.refine is None and cam.shortlist == 128
    idx = NNIndex(cam.descriptors, "l2", backend="stored", stored=cam).search(q, 1)[1][:, 0]
    assert np.mean(idx == NNIndex(db, "l2").search(q, 1)[1][:, 0]) >= 0.9
