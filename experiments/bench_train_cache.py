#!/usr/bin/env python3
"""Training's hard-negative embedding cache: seconds per full-pool refresh, in this process and
on executors (LocalExecutor session, Ray actors), and the largest difference from in-process.

The pool is the posed frames of synthetic seasons logs (``--frames`` per traversal) at the
``cpu`` preset's input size; the model is the ``cpu`` preset's HybridNet with random weights
(refresh time does not depend on the weights). Each path is timed over ``--repeats`` refreshes
after one warm-up refresh (which for Ray includes starting the actors and shipping the frames;
shown apart as "first").

    experiments/bench_train_cache.py [--frames 100] [--repeats 3] [--executors inprocess,local,ray]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per synthetic traversal")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--executors", default="inprocess,local,ray")
    ap.add_argument("--ray-cpus", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args()

    import numpy as np
    import torch

    from logloc.distributed import create_executor
    from logloc.synth import SynthConfig, generate
    from logloc.training.config import preset
    from logloc.training.data import SEMANTIC_LABELS, read_traversal
    from logloc.training.loop import PoolEmbedder, embed_pool
    from logloc.training.mining import FramePool

    cfg = preset("cpu").model
    with tempfile.TemporaryDirectory(prefix="bench-train-cache-") as tmp:
        logs = generate(Path(tmp), SynthConfig(frames=args.frames))
        pool = FramePool([[read_traversal(p, cfg.width, cfg.height, semantic_source=SEMANTIC_LABELS)
                           for p in logs]])
    torch.manual_seed(0)
    from logloc.models.hybrid import HybridNet

    model = HybridNet(cfg)
    cpu = torch.device("cpu")
    reference = embed_pool(model, pool, cpu)
    rows: list[tuple[str, float, float, float]] = []
    for name in args.executors.split(","):
        if name == "inprocess":
            t0 = time.perf_counter()
            embed_pool(model, pool, cpu)
            first = time.perf_counter() - t0
            times = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                got = embed_pool(model, pool, cpu)
                times.append(time.perf_counter() - t0)
            rows.append((name, first, statistics.median(times), float(np.abs(got - reference).max())))
            continue
        if name == "ray":
            import ray

            ray.init(num_cpus=args.ray_cpus, include_dashboard=False, log_to_driver=False)
        ex = create_executor(name)
        try:
            with PoolEmbedder(ex, pool, cfg) as embedder:
                t0 = time.perf_counter()
                embedder.embed(model)
                first = time.perf_counter() - t0
                times = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    got = embedder.embed(model)
                    times.append(time.perf_counter() - t0)
            rows.append((name, first, statistics.median(times), float(np.abs(got - reference).max())))
        finally:
            ex.close()
            if name == "ray":
                import ray

                ray.shutdown()
    print(f"pool: {len(pool)} frames at {cfg.width}x{cfg.height}, {os.cpu_count()} CPUs, "
          f"torch threads {torch.get_num_threads()}")
    print(f"{'path':<10} {'first s':>8} {'refresh s':>10} {'frames/s':>9} {'max |diff|':>11}")
    for name, first, med, diff in rows:
        print(f"{name:<10} {first:>8.2f} {med:>10.3f} {len(pool) / med:>9.0f} {diff:>11.2e}")


if __name__ == "__main__":
    main()
