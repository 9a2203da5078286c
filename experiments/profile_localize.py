#!/usr/bin/env python3
"""Where the time of retrieval-only `localize` goes on 640x480 JPEG logs (issue 13's 100 img/s).

Writes a synthetic world at 640x480 (JPEG, as `logloc synth` does), builds a map of its
reference traversal with ``--method``, then localizes one query traversal with
``refine="none"``, once timed and once under cProfile, and prints images/s, the CPU time per image (all threads, the calling thread: what a
loaded machine's wall clock hides) and the functions with the most
cumulative and own time (to stderr: the profile; to stdout: one summary line).

    python experiments/profile_localize.py [--frames 300] [--method thumbnail] [--threads 1]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--method", default="thumbnail")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--work", default=None, help="keep the logs here (default: a temporary folder)")
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from logloc.pipeline import build_map, localize
    from logloc.synth import SynthConfig, generate

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work or tmp)
        logs_dir = work / f"synth640_f{args.frames}"
        logs = sorted(logs_dir.glob("*.mcap")) or list(generate(
            logs_dir, SynthConfig(frames=args.frames, width=640, height=480,
                                  query_conditions=("sunny",))))
        ref = next(p for p in logs if p.name.startswith("map_"))
        query = next(p for p in logs if p != ref)
        map_path = work / f"map_{args.method}.mcap"
        if not map_path.exists():
            build_map([ref], map_path, method=args.method, local_features="none")
        t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
        summary = localize([query], map_path, work / "loc.mcap", work / "poses.txt", refine="none")
        plain = time.perf_counter() - t0
        cpu, main_cpu = time.process_time() - c0, time.thread_time() - m0
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        summary = localize([query], map_path, work / "loc.mcap", work / "poses.txt", refine="none")
        prof.disable()
        secs = time.perf_counter() - t0
        n = sum(summary.queries.values())
        for key in ("cumulative", "tottime"):
            buf = io.StringIO()
            pstats.Stats(prof, stream=buf).sort_stats(key).print_stats(args.top)
            print(f"--- by {key} ---\n{buf.getvalue()}", file=sys.stderr)
        print(f"{args.method}: localize {n} images of 640x480 JPEG (refine none, "
              f"{args.threads} torch thread(s)): {n / plain:.1f} images/s "
              f"({n / secs:.1f} under the profiler); CPU time {1e3 * cpu / n:.2f} ms per image "
              f"in all, {1e3 * main_cpu / n:.2f} ms on the calling thread, "
              f"{1e3 * (cpu - main_cpu) / n:.2f} ms on others (read-ahead and decoding): "
              f"{n / max(main_cpu, cpu - main_cpu):.0f} images/s on two free cores at best, "
              f"{n / cpu:.0f} on one")
    return 0


if __name__ == "__main__":
    sys.exit(main())
