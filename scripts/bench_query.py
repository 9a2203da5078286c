#!/usr/bin/env python3
"""Query-time benchmark of the search backends (logloc.localize.search) at map scale.

For maps of 10k, 20k, 100k and 1M descriptors of 1,024-D (L1, as the paper's descriptor):
ms per query single (one query per call) and replayed (a log's queries in one call), for
each backend, the top-1 agreement with exact float64 L1, beside the memory-pass floor and
the paper's figures. The last line is the summary the issue asks for.

Data: map descriptors along a route (neighbouring rows alike, like a driven log), queries
near random map rows with noise large enough that neighbouring rows compete for the top-1.
Not a test; timings on a shared machine are noisy: run it a few times.

    python scripts/bench_query.py [--sizes 10k,20k,100k,1m] [--queries 256] [--single 20]
"""

from __future__ import annotations

import argparse
import gc
import resource
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from logloc.localize.search import NNIndex, faiss_available
from logloc.localize.sequence import SEARCH_FLEX, SEARCHES, SequenceConfig
from logloc.localize.sequence.camera import CameraSequencer

DIM = 1024
PAPER_MS = {10_000: "31.42 (10,338 imgs)", 20_000: "52.17 (20,862 imgs)"}


def parse_size(s: str) -> int:
    s = s.strip().lower()
    mult = {"k": 1_000, "m": 1_000_000}.get(s[-1], 1)
    return int(float(s.rstrip("km")) * mult)


def route_map(n: int, dim: int, route_noise: float, seed: int = 0) -> np.ndarray:
    """(n, dim) float32: a piecewise-linear route through descriptor space, plus noise."""
    rng = np.random.default_rng(seed)
    step = 40
    anchors = rng.standard_normal((n // step + 2, dim), dtype=np.float32)
    out = np.empty((n, dim), dtype=np.float32)
    for a in range(0, n, 65536):
        t = np.arange(a, min(n, a + 65536))
        f = ((t % step) / step).astype(np.float32)[:, None]
        blk = anchors[t // step] * (1 - f)
        blk += anchors[t // step + 1] * f
        blk += route_noise * rng.standard_normal(blk.shape, dtype=np.float32)
        out[t[0] : t[-1] + 1] = blk
    return out


def queries_near(db: np.ndarray, q: int, noise: float, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = rng.integers(0, db.shape[0], q)
    return (db[truth] + noise * rng.standard_normal((q, db.shape[1]), dtype=np.float32)).astype(np.float32), truth


def reference_top1(db: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, str]:
    """Exact float64 L1 top-1. Full float64 up to 20k; beyond, float64 over the float32 top-32."""
    qt = torch.from_numpy(q.astype(np.float64))
    if db.shape[0] <= 20_000:
        d = torch.cdist(qt, torch.from_numpy(db.astype(np.float64)), p=1.0)
        return d.argmin(1).numpy(), "float64 full"
    out = np.empty(q.shape[0], dtype=np.int64)
    idx = NNIndex(db, "l1", backend="faiss" if faiss_available() else "exact").search(q, 32)[1]
    for r in range(q.shape[0]):
        d = np.abs(db[idx[r]].astype(np.float64) - q[r].astype(np.float64)).sum(1)
        out[r] = idx[r][np.argmin(d)]
    return out, "float64 over float32 top-32"


def timed(fn: Callable[[], Any], repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def memory_floor_ms(db: np.ndarray) -> tuple[float, float]:
    """ms for one pass over the float32 map's bytes: warm (repeated) and after evicting caches."""
    words = db.reshape(-1).view(np.uint64)
    warm = timed(lambda: np.bitwise_or.reduce(words), 5) * 1e3
    evict = np.ones(64 << 20, dtype=np.uint8)  # 64 MB, larger than the caches it must flush
    cold = []
    for _ in range(3):
        evict += 1
        t = time.perf_counter()
        np.bitwise_or.reduce(words)
        cold.append(time.perf_counter() - t)
    return warm, statistics.median(cold) * 1e3


def sequence_replay_ms(index: NNIndex, db: np.ndarray, q: np.ndarray, length: int,
                       search: str = SEARCH_FLEX, two_sided: bool = False) -> tuple[float, float]:
    """ms per query of replay in localize's batches of 16: single frame (top-5 search) and
    with ``--sequence length`` (causal: the backend's rows for a batch, then the sequence
    matcher per query, as localize runs it, with the ``search`` named). Medians of 3 runs."""
    n = db.shape[0]
    positions = np.c_[np.arange(n, dtype=np.float64), np.zeros((n, 2))]  # the route: 1 m apart
    stamps = np.arange(n, dtype=np.int64) * 100_000_000

    def run() -> None:
        cfg = SequenceConfig(length=length, search=search, two_sided=two_sided)
        sq: CameraSequencer[int] = CameraSequencer(cfg, db, "l1", positions, stamps)
        for a in range(0, q.shape[0], 16):  # localize's batches
            _, _, rows = index.search_rows(q[a : a + 16], 5)
            for j in range(rows.shape[0]):
                sq.push(a + j, q[a + j], rows[j], (a + j) * 100_000_000, 5)
        sq.finish(5)

    def single() -> None:
        for a in range(0, q.shape[0], 16):
            index.search(q[a : a + 16], 5)

    run()  # warm-up
    single()
    return timed(single, 3) / q.shape[0] * 1e3, timed(run, 3) / q.shape[0] * 1e3


def rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10k,20k,100k,1m")
    ap.add_argument("--queries", type=int, default=256, help="queries replayed per map (fewer for slow backends at 1M)")
    ap.add_argument("--single", type=int, default=20, help="single queries timed (median)")
    ap.add_argument("--noise", type=float, default=1.0, help="query noise per dimension")
    ap.add_argument("--route-noise", type=float, default=0.05, help="map row noise per dimension")
    ap.add_argument("--backends", default="exact,faiss,quantized,ivf")
    ap.add_argument("--sequence", type=int, default=10, help="window of the sequence row (quantized; 1: no row)")
    args = ap.parse_args()
    sizes = [parse_size(s) for s in args.sizes.split(",") if s]
    backends = [b for b in args.backends.split(",") if b and (b != "faiss" or faiss_available())]
    print(f"# {DIM}-D L1, torch threads {torch.get_num_threads()}, faiss {'yes' if faiss_available() else 'no'}; "
          "medians; shared machine, timings noisy")
    header = f"{'map':>6} {'backend':>10} {'build s':>8} {'MB':>7} {'single ms':>10} {'replay ms/q':>12} {'top1 agree':>11} {'floor ms warm/cold':>19} {'paper ms':>20}"
    print(header)
    summary: dict[str, float] = {}
    for n in sizes:
        t = time.perf_counter()
        db = route_map(n, DIM, args.route_noise)
        gen_s = time.perf_counter() - t
        nq = args.queries if n <= 100_000 else min(args.queries, 64)  # the float32 reference is slow at 1M
        q, truth = queries_near(db, nq, args.noise)
        ref, ref_kind = reference_top1(db, q)
        warm, cold = memory_floor_ms(db)
        print(f"# {n}: generated in {gen_s:.1f} s; exact top-1 is the query's own row for "
              f"{np.mean(ref == truth):.0%} (the rest: a neighbouring row); reference {ref_kind}")
        for backend in backends:
            slow = backend in ("exact", "faiss") and n >= 100_000
            t = time.perf_counter()
            index = NNIndex(db, "l1", backend=backend)
            build = time.perf_counter() - t
            n_rep = 8 if slow else nq
            n_single = 3 if slow else args.single
            index.search(q[:2], 5)  # warm-up (threads, caches)
            replay = timed(lambda index=index, n_rep=n_rep, q=q: index.search(q[:n_rep], 5), 1 if slow else 3) / n_rep * 1e3
            singles = [timed(lambda index=index, r=r, q=q: index.search(q[r : r + 1], 5), 1) for r in range(n_single)]
            single = statistics.median(singles) * 1e3
            top1 = index.search(q[:n_rep], 1)[1][:, 0]
            agree = float(np.mean(top1 == ref[:n_rep]))
            print(f"{n:>6} {backend:>10} {build:>8.2f} {index.nbytes / 1e6:>7.0f} {single:>10.2f} {replay:>12.3f} "
                  f"{agree:>10.1%}{'*' if slow else ' '} {warm:>9.2f}/{cold:<9.2f} {PAPER_MS.get(n, '-'):>20}")
            if n == 20_000 and backend == "quantized":
                summary = {"replay": replay, "single": single, "floor": warm, "agree": agree}
            if backend == "quantized" and n <= 100_000 and args.sequence > 1:
                for search, two in [(s, t) for t in (False, True) for s in SEARCHES]:
                    base, seq = sequence_replay_ms(index, db, q[:n_rep], args.sequence, search, two)
                    label = f"+seq{args.sequence} {search}{' 2s' if two else ''}"
                    print(f"{n:>6} {label:>10} {'':>8} {'':>7} {'':>10} {seq:>12.3f} "
                          f"{'':>11} {'':>19} {f'(single {base:.3f} in 16s)':>20}")
                    if n == 20_000 and not two:
                        summary[f"seq_replay_{search}"], summary["batch_replay"] = seq, base
            sys.stdout.flush()
            del index
            gc.collect()
        del db
        gc.collect()
    print(f"# peak RSS {rss_gb():.1f} GB; * = on {8} queries only (slow exact backends at >= 100k)")
    if summary:
        print(f"ms_per_query_20k_replay={summary['replay']:.3f} ms_per_query_20k_single={summary['single']:.2f} "
              f"floor_ms_20k={summary['floor']:.2f} top1_agreement={summary['agree']:.4f}")
        for search in SEARCHES:
            if f"seq_replay_{search}" in summary:
                seq = summary[f"seq_replay_{search}"]
                print(f"ms_per_query_20k_sequence_replay_{search}={seq:.3f} "
                      f"ms_per_query_20k_single_in_16s={summary['batch_replay']:.3f} "
                      f"sequence_{search}_adds_ms={seq - summary['batch_replay']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
