#!/usr/bin/env python3
"""Query-time benchmark of map search (logloc.localize.search, logloc.mapdb.index) at map scale.

For maps of 10k, 20k, 100k and 1M descriptors of 1,024-D (L1, as the paper's descriptor):
the backend logloc picks for that size (``auto``: the quantized flat search with the kernel
the CPU supports below logloc.mapdb.index.INDEX_MIN_ROWS rows, else the IVF-PQ index that
build-map stores beside the map), measured in a SEPARATE process that opens the stored map
part (the index file, or for small maps the descriptors, as localize loads them) and answers
the queries: ms per query single (one query per call) and replayed (a log's queries in one
call), top-1 agreement with exact float64 L1, and that process's peak RSS. With
``--backends`` the in-process table also times the other backends. One JSON line per size:
``{"size", "backend", "single_ms", "replay_ms", "top1", "rss_mb", ...}``.

Data, and why it is honest about structure: a model of a fleet's map whose neighbour
statistics were measured against real descriptors. The paper's hybrid descriptor (logloc's
shipped model, 1,024-D L1) of nordland-train (1,200 summer map images, winter queries) gives:
nearest / median distance 0.574, second / first nearest 1.073, consecutive-image step /
median 0.84, 11 / 157 principal components for 50% / 90% of the variance. The model: places
along a route (a piecewise-linear path through a space whose per-dimension scale decays as
j^-0.6, as a descriptor's PCA spectrum does, then a fixed random rotation and L2
normalisation, as the hybrid's), each place seen by 8 traversals, each traversal with its
own condition offset and per-image noise; queries are a place under a new condition. Its
own statistics (50k map, ``--stats``): over 1,200 rows of one traversal nearest / median
0.691, second / first 1.024, step / median 0.673, 9 / 166 components; over 6,000 rows
0.632 / 1.038 / 0.674 / 9 / 227. As on the real set, the exact L2 top-8 holds the exact L1
top-1 (real: 98% in the top 8, 100% in the top 32). Its second nearest is closer to the
first than the real set's: a harder top-1. Not isotropic noise. Timings on a shared machine are noisy: run it a few
times; the CPU's capability is printed with them.

The stored index's defaults (logloc.mapdb.index.IndexParams.for_size: probes, candidates,
refinement) were tuned on other queries than these: ``queries_for(..., seed=2)``
(``--query-seed 2`` prints their figures); the reported ones are seed 1 (docs/big-maps.md).

    python scripts/bench_query.py [--sizes 10k,20k,100k,1m] [--queries 256] [--single 20]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from logloc.localize.search import NNIndex, cpu_capability, default_kernel, faiss_available
from logloc.mapdb.index import (
    INDEX_MIN_ROWS,
    CameraRows,
    IndexParams,
    add_rows,
    open_index,
    train_ivfpq,
    train_refine,
    training_sample,
    write_index_file,
)

DIM = 1024
PAPER_MS = {10_000: "31.42 (10,338 imgs)", 20_000: "52.17 (20,862 imgs)"}
ALPHA, STEP, TRAVERSALS, ROW_NOISE, CONDITION, QUERY_NOISE = 0.6, 2, 8, 0.6, 0.5, 0.7


def parse_size(s: str) -> int:
    s = s.strip().lower()
    mult = {"k": 1_000, "m": 1_000_000}.get(s[-1], 1)
    return int(float(s.rstrip("km")) * mult)


def _spectrum(dim: int) -> np.ndarray:
    spec = np.arange(1, dim + 1, dtype=np.float32) ** -ALPHA
    return (spec / np.sqrt((spec**2).mean())).astype(np.float32)


def fleet_map(n: int, dim: int = DIM, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, dim) float32 map rows (TRAVERSALS traversals of n / TRAVERSALS places), the place
    embeddings and the condition offsets (one more than traversals: the queries')."""
    rng = np.random.default_rng(seed)
    spec = _spectrum(dim)
    places = max(1, n // TRAVERSALS)
    anchors = rng.standard_normal((places // STEP + 2, dim), dtype=np.float32) * spec
    t = np.arange(places)
    f = ((t % STEP) / STEP).astype(np.float32)[:, None]
    place = anchors[t // STEP] * (1 - f) + anchors[t // STEP + 1] * f
    offsets = CONDITION * rng.standard_normal((TRAVERSALS + 1, dim), dtype=np.float32) * spec
    out = np.empty((n, dim), dtype=np.float32)
    rot = _rotation(dim)
    for a in range(0, n, 65536):
        rows = np.arange(a, min(n, a + 65536))
        blk = place[rows % places] + offsets[np.minimum(rows // places, TRAVERSALS - 1)]
        blk += ROW_NOISE * rng.standard_normal(blk.shape, dtype=np.float32) * spec
        out[a : a + rows.size] = _finish(blk, rot)
    return out, place, offsets


def _rotation(dim: int) -> np.ndarray:
    """A fixed random rotation: a descriptor's variance lies along mixed directions, not along
    its coordinates (which matters for L1, not rotation-invariant)."""
    q, _ = np.linalg.qr(np.random.default_rng(7).standard_normal((dim, dim)))
    return q.astype(np.float32)


def _finish(x: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Rotated and L2-normalised, as the hybrid descriptor is."""
    y = x @ rot
    return (y / np.linalg.norm(y, axis=1, keepdims=True)).astype(np.float32)


def queries_for(place: np.ndarray, offsets: np.ndarray, q: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    truth = rng.integers(0, place.shape[0], q)
    noise = QUERY_NOISE * rng.standard_normal((q, place.shape[1]), dtype=np.float32) * _spectrum(place.shape[1])
    return _finish(place[truth] + offsets[-1] + noise, _rotation(place.shape[1]))


def neighbour_stats(db: np.ndarray, q: np.ndarray) -> str:
    """The statistics the docstring compares with the real descriptors (L1, float64)."""
    d = torch.cdist(torch.from_numpy(q.astype(np.float64)), torch.from_numpy(db.astype(np.float64)), p=1.0).numpy()
    srt = np.sort(d, axis=1)
    med = np.median(d, axis=1)
    step = np.median(np.abs(np.diff(db.astype(np.float64), axis=0)).sum(1)) / np.median(med)
    x = db[:: max(1, db.shape[0] // 3000)].astype(np.float64)
    ev = np.linalg.svd(x - x.mean(0), compute_uv=False) ** 2
    c = np.cumsum(ev / ev.sum())
    return (f"nearest/median {np.median(srt[:, 0] / med):.3f}, second/first {np.median(srt[:, 1] / srt[:, 0]):.4f}, "
            f"step/median {step:.3f}, components 50%/90% {np.searchsorted(c, .5) + 1}/{np.searchsorted(c, .9) + 1}")


def reference_top1(db: np.ndarray, q: np.ndarray, block: int = 65536) -> np.ndarray:
    """Exact float64 L1 top-1: float64 over the float32 exact top-32 (torch, map in blocks:
    no copy of the map)."""
    out = np.empty(q.shape[0], dtype=np.int64)
    qt = torch.from_numpy(q)
    best_d = torch.full((q.shape[0], 0), np.inf)
    best_i = torch.zeros((q.shape[0], 0), dtype=torch.int64)
    for a in range(0, db.shape[0], block):
        d = torch.cdist(qt, torch.from_numpy(db[a : a + block]), p=1.0)
        top = torch.topk(d, min(32, d.shape[1]), dim=1, largest=False)
        best_d = torch.cat([best_d, top.values], 1)
        best_i = torch.cat([best_i, top.indices + a], 1)
        keep = torch.topk(best_d, min(32, best_d.shape[1]), dim=1, largest=False).indices
        best_d, best_i = torch.gather(best_d, 1, keep), torch.gather(best_i, 1, keep)
    idx = best_i.numpy()
    for r in range(q.shape[0]):
        d = np.abs(db[idx[r]].astype(np.float64) - q[r].astype(np.float64)).sum(1)
        out[r] = idx[r][np.argmin(d)]
    return out


def timed(fn: Callable[[], Any], repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def store(db: np.ndarray, work: Path) -> tuple[Path, str, float]:
    """The map's search part on disk as build-map leaves it: an index file (big maps), or
    the descriptors (small maps: localize builds its in-memory index from them)."""
    t = time.perf_counter()
    if db.shape[0] < INDEX_MIN_ROWS:
        path = work / "descriptors.npy"
        np.save(path, db)
        return path, "auto", time.perf_counter() - t
    params = IndexParams.for_size(db.shape[0], db.shape[1])
    sample = training_sample(db, params)
    index, refine = train_ivfpq(sample, params), train_refine(sample, params)
    add_rows(index, db, 0, params.spill, refine=refine)
    path = work / "map.mcap.bench.index"
    stamps = np.arange(db.shape[0], dtype=np.int64)
    write_index_file(path, "bench", "l1", [CameraRows("/cam0", stamps, iter([db]), index, params, db.shape[1], refine)])
    return path, "stored", time.perf_counter() - t


def serve(path: Path, queries: Path, ref: Path, n_single: int) -> dict[str, Any]:
    """The query process: open the stored map part, answer the queries, report."""
    q = np.load(queries)
    ref_top1 = np.load(ref)
    if path.suffix == ".index":
        cam = open_index(path).cameras["/cam0"]
        index = NNIndex(cam.descriptors, "l1", backend="auto", stored=cam)
    else:
        index = NNIndex(np.load(path), "l1", backend="auto")
    index.search(q[:2], 5)  # warm-up (threads, caches)
    replay = timed(lambda: index.search(q, 5), 3) / q.shape[0] * 1e3
    singles = [timed(lambda r=r: index.search(q[r : r + 1], 5), 1) for r in range(min(n_single, q.shape[0]))]
    top1 = index.search(q, 1)[1][:, 0]
    return {"backend": index.backend if index.kernel is None else f"{index.backend}/{index.kernel}",
            "single_ms": round(statistics.median(singles) * 1e3, 3), "replay_ms": round(replay, 3),
            "top1": round(float(np.mean(top1 == ref_top1)), 4),
            "rss_mb": round(_peak_rss_mb(), 1)}


def _peak_rss_mb() -> float:
    """This process's peak RSS: VmHWM, the high-water mark of its own memory since exec
    (ru_maxrss would carry the forking parent's RSS over into the child)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def in_process_rows(db: np.ndarray, q: np.ndarray, ref: np.ndarray, backends: list[str], n_single: int) -> None:
    for backend in backends:
        slow = backend in ("exact", "faiss") and db.shape[0] >= 100_000
        kernels = ["bf16", "float32"] if backend == "quantized" else [None]
        for kernel in kernels:
            t = time.perf_counter()
            index = NNIndex(db, "l1", backend=backend, **({"kernel": kernel} if kernel else {}))
            build = time.perf_counter() - t
            n_rep = 8 if slow else q.shape[0]
            index.search(q[:2], 5)
            replay = timed(lambda index=index, n_rep=n_rep: index.search(q[:n_rep], 5), 1 if slow else 3) / n_rep * 1e3
            singles = [timed(lambda index=index, r=r: index.search(q[r : r + 1], 5), 1)
                       for r in range(3 if slow else n_single)]
            agree = float(np.mean(index.search(q[:n_rep], 1)[1][:, 0] == ref[:n_rep]))
            label = backend + (f"/{kernel}" if kernel else "")
            print(f"{db.shape[0]:>8} {label:>18} {build:>8.2f} {index.nbytes / 1e6:>7.0f} "
                  f"{statistics.median(singles) * 1e3:>10.2f} {replay:>12.3f} {agree:>10.1%}{'*' if slow else ' '} "
                  f"{PAPER_MS.get(db.shape[0], '-'):>20}", flush=True)
            del index


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10k,20k,100k,1m")
    ap.add_argument("--queries", type=int, default=256, help="queries replayed per map")
    ap.add_argument("--single", type=int, default=20, help="single queries timed (median)")
    ap.add_argument("--backends", default="", help="also time these backends in-process, e.g. exact,faiss,quantized,ivf")
    ap.add_argument("--query-seed", type=int, default=1, help="queries' seed (1: reported; 2: the index was tuned on)")
    ap.add_argument("--stats", action="store_true", help="print the model's neighbour statistics (first 6,000 rows)")
    ap.add_argument("--serve", nargs=4, metavar=("STORED", "QUERIES", "REF", "SINGLE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        print(json.dumps(serve(Path(args.serve[0]), Path(args.serve[1]), Path(args.serve[2]), int(args.serve[3]))))
        return 0
    sizes = [parse_size(s) for s in args.sizes.split(",") if s]
    backends = [b for b in args.backends.split(",") if b and (b != "faiss" or faiss_available())]
    print(f"# {DIM}-D L1; CPU capability {cpu_capability()} (quantized kernel {default_kernel()}); torch threads "
          f"{torch.get_num_threads()}; faiss {'yes' if faiss_available() else 'no'}; medians; shared machine")
    if backends:
        print(f"{'map':>8} {'backend':>18} {'build s':>8} {'MB':>7} {'single ms':>10} {'replay ms/q':>12} "
              f"{'top1 agree':>11} {'paper ms':>20}")
    for n in sizes:
        t = time.perf_counter()
        db, place, offsets = fleet_map(n)
        q = queries_for(place, offsets, args.queries, seed=args.query_seed)
        del place
        gen_s = time.perf_counter() - t
        if args.stats:
            print(f"# model statistics, one traversal: {neighbour_stats(db[: min(n, 6000) // TRAVERSALS], q)}")
            print(f"# model statistics, all traversals: {neighbour_stats(db[: min(n, 6000)], q)}")
        t = time.perf_counter()
        ref = reference_top1(db, q)
        ref_s = time.perf_counter() - t
        in_process_rows(db, q, ref, backends, args.single)
        with tempfile.TemporaryDirectory(prefix="bench_query.") as tmp:
            work = Path(tmp)
            stored, _, store_s = store(db, work)
            del db  # the query process reads only what is stored
            np.save(work / "q.npy", q)
            np.save(work / "ref.npy", ref)
            out = subprocess.run([sys.executable, __file__, "--serve", str(stored), str(work / "q.npy"),
                                  str(work / "ref.npy"), str(args.single)], capture_output=True, text=True)
            if out.returncode != 0:
                sys.stderr.write(out.stderr)
                raise SystemExit(f"the query process failed (exit {out.returncode})")
            row = json.loads(out.stdout.strip().splitlines()[-1])
            size_mb = stored.stat().st_size / 1e6
        print(f"# {n}: generated {gen_s:.0f} s, exact reference {ref_s:.0f} s, stored in {store_s:.0f} s ({size_mb:.0f} MB)")
        print(json.dumps({"size": n, **row, "cpu": cpu_capability(), "queries": int(q.shape[0])}), flush=True)
    print(f"# peak RSS of this (generating) process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.1f} GB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
