"""Pipeline benchmark: describe and localize images/s per descriptor method on synthetic
logs, and the time to load a 20,000-image map.

    python scripts/bench_pipeline.py [--frames 120] [--map-size 20000] [--methods thumbnail densevlad]

Prints a table. Everything is written to a temporary folder.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from logloc.descriptors import available_methods, create_method, save_state
from logloc.io.mcap_out import McapOut
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, load_map
from logloc.pipeline import build_map, describe, localize
from logloc.synth import SynthConfig, generate
from logloc.types import Pose


def timed(fn, *args, **kw):  # type: ignore[no-untyped-def]
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def write_big_map(path: Path, n: int) -> None:
    """A thumbnail-method map file of n random descriptors (only its size matters here)."""
    method = create_method("thumbnail")
    rng = np.random.default_rng(0)
    vecs = rng.standard_normal((n, method.dim)).astype(np.float32)
    with McapOut(path) as mo:
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 100_000_000
            mo.write_descriptor("/cam0", log_time_ns=t, stamp_ns=t, frame_id="cam0", source_topic="/cam0/image",
                                method=method.method_id, metric=method.metric, vector=vecs[i])
            mo.write_pose("/cam0/logloc/map_pose", log_time_ns=t, stamp_ns=t, frame_id="world",
                          world_from_camera=Pose(np.array([1.0, 0, 0, 0]), np.array([i * 1.0, 0, 0])))
        mo.add_metadata(MAP_METADATA, {"format_version": "1", "method": method.name, "method_id": method.method_id,
                                       "metric": method.metric, "dim": str(method.dim), "cameras": "[]", "sources": "[]"})
        mo.add_attachment(METHOD_ATTACHMENT, save_state(method))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=120, help="frames per synthetic traversal")
    ap.add_argument("--map-size", type=int, default=20000)
    ap.add_argument("--methods", nargs="+", default=available_methods())
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        logs = generate(d / "logs", SynthConfig(frames=args.frames, query_conditions=("sunny",)))
        map_log, query_log = logs[0], logs[1]
        for m in args.methods:
            s, t_build = timed(build_map, [map_log], d / f"map_{m}.mcap", method=m)
            _, t_desc = timed(describe, [query_log], d / f"desc_{m}.mcap", method=m, map_path=d / f"map_{m}.mcap")
            _, t_loc = timed(localize, [query_log], d / f"map_{m}.mcap", d / f"loc_{m}.mcap", d / f"poses_{m}.txt")
            n = sum(s.frames.values())
            rows.append((m, n, n / t_build, args.frames / t_desc, args.frames / t_loc))
        big = d / "big_map.mcap"
        write_big_map(big, args.map_size)
        mp, t_load = timed(load_map, big)
        assert mp.size == args.map_size
    print("synthetic 320x240 JPEG logs, this machine (2 cores)")
    print(f"{'method':<11} {'map imgs':>8} {'build-map img/s':>16} {'describe img/s':>15} {'localize img/s':>15}")
    for m, n, b, de, lo in rows:
        print(f"{m:<11} {n:>8} {b:>16.1f} {de:>15.1f} {lo:>15.1f}")
    print(f"load {args.map_size}-image map ({mp.dim}-D): {t_load * 1000:.0f} ms")


if __name__ == "__main__":
    main()
