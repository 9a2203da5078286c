#!/usr/bin/env python3
"""How long appending a traversal takes as the map grows: 1,000 new frames appended
(``build_map(..., append_to=MAP)``, as ``logloc map add``) to maps of 10k and 100k images.

The base maps are written with logloc's own map writer (McapOut: descriptor and map-pose
channels, the ``logloc.map`` record, the thumbnail method's state) from random-walk
descriptors along a route: a real map file, not built from images (describing 100k images
would take hours here). The new traversal is a real log of 1,000 images (tests.logfactory's
writer) described with the map's method. Retrieval-only maps (``--local-features none``),
with and without a stored index (``--index-kind ivfpq`` trains it on the base map once; the
append then only encodes the new rows). The issue asks appending to 100k to take <= 1.5x
appending to 10k.

    python scripts/bench_append.py [--sizes 10k,100k] [--new 1000] [--index none,ivfpq]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from logloc import __version__
from logloc.descriptors import create_method, save_state
from logloc.io.mcap_out import McapOut
from logloc.io.topics import logloc_topic
from logloc.mapdb import MAP_METADATA, METHOD_ATTACHMENT, load_map
from logloc.mapdb.mapdb import MAP_FORMAT_VERSION, traversal_runs
from logloc.pipeline import build_map
from logloc.types import Pose

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.logfactory import FrameSpec, LogSpec, line_poses, smooth_image, write_log


def parse_size(s: str) -> int:
    s = s.strip().lower()
    return int(float(s.rstrip("km")) * {"k": 1_000, "m": 1_000_000}.get(s[-1], 1))


def write_base_map(path: Path, n: int, index_kind: str) -> float:
    """A map of ``n`` images written with logloc's writer; with ``ivfpq`` its stored index,
    trained on these rows with logloc.mapdb.index as build-map trains it. Returns seconds."""
    m = create_method("thumbnail")
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    walk = np.cumsum(rng.standard_normal((n, m.dim)).astype(np.float32) * 0.05, axis=0)
    walk = np.abs(walk) % 1.0
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    stamps = 1_600_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 10**8
    with McapOut(path) as mo:
        for i in range(n):
            mo.write_descriptor("/cam0", log_time_ns=int(stamps[i]), stamp_ns=int(stamps[i]), frame_id="cam0",
                                source_topic="/cam0/image_raw/compressed", method=m.method_id, metric=m.metric,
                                vector=walk[i])
            mo.write_pose(logloc_topic("/cam0", "map_pose"), log_time_ns=int(stamps[i]), stamp_ns=int(stamps[i]),
                          frame_id="world", world_from_camera=Pose.from_rt(r, [float(i), 0.0, 1.5]))
        mo.add_metadata(MAP_METADATA, {
            "format_version": MAP_FORMAT_VERSION, "logloc_version": __version__, "method": m.name,
            "method_id": m.method_id, "metric": m.metric, "dim": str(m.dim),
            "cameras": json.dumps([{"name": "cam0", "namespace": "/cam0", "topic": "/cam0/image_raw/compressed",
                                    "frames": n, "without_pose": 0, "damaged": {}}]),
            "local_features": "none", "sources": json.dumps([{"path": "/synthetic/base.mcap", "sha256": "0" * 64}]),
            "traversals": json.dumps({"/cam0": traversal_runs(stamps, np.zeros(n, np.int64))}),
            "frames": str(n), "without_pose": "0", **_index_record(path, walk, stamps, index_kind)})
        mo.add_attachment(METHOD_ATTACHMENT, save_state(m))
    return time.perf_counter() - t0


def _index_record(path: Path, rows: np.ndarray, stamps: np.ndarray, kind: str) -> dict[str, str]:
    if kind == "none":
        return {}
    from logloc.mapdb.index import (
        CameraRows,
        IndexParams,
        add_rows,
        index_file_name,
        new_build_id,
        train_ivfpq,
        train_refine,
        training_sample,
        write_index_file,
    )

    params = IndexParams.for_size(rows.shape[0], rows.shape[1])
    sample = training_sample(rows, params)
    index, refine = train_ivfpq(sample, params), train_refine(sample, params)
    add_rows(index, rows, 0, params.spill, refine=refine)
    build = new_build_id()
    name = index_file_name(path.name, build)
    write_index_file(path.parent / name, build, "l1", [CameraRows("/cam0", stamps, iter([rows]), index, params,
                                                                   rows.shape[1], refine)])
    return {"index": json.dumps({"file": name, "build_id": build, "kind": kind, "cameras": {"/cam0": len(rows)}})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10k,100k")
    ap.add_argument("--new", type=int, default=1000)
    ap.add_argument("--index", default="none,ivfpq")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_append.") as tmp:
        work = Path(tmp)
        poses = line_poses(args.new)
        frames = [FrameSpec(1_900_000_000 * 10**9 + i * 10**8, smooth_image(i), poses[i]) for i in range(args.new)]
        new_log = write_log(work, "ros2-mcap", LogSpec(frames=frames), name="new")
        print(f"# appending {args.new} frames (thumbnail method, retrieval-only map); busy shared machine")
        results: dict[tuple[str, int], float] = {}
        for kind in [k for k in args.index.split(",") if k]:
            for n in [parse_size(s) for s in args.sizes.split(",") if s]:
                base = work / f"base_{n}.mcap"
                write_s = write_base_map(base, n, kind)
                t = time.perf_counter()
                build_map([new_log], work / "grown.mcap", append_to=base, index_kind=kind, local_features="none")
                dt = time.perf_counter() - t
                results[(kind, n)] = dt
                grown = load_map(work / "grown.mcap").cameras["cam0"]  # the append did add every frame
                if len(grown) != n + args.new or (kind != "none") != (grown.index is not None):
                    raise SystemExit(f"grown map has {len(grown)} images (index {grown.index is not None}), "
                                     f"not {n + args.new}")
                print(json.dumps({"index": kind, "map": n, "new": args.new, "append_s": round(dt, 2),
                                  "base_written_s": round(write_s, 1)}), flush=True)
                for p in work.glob("grown.mcap*"):
                    p.unlink()
            sizes = sorted(n for k, n in results if k == kind)
            if len(sizes) >= 2:
                print(f"# {kind}: {sizes[-1]} / {sizes[0]} append time ratio "
                      f"{results[(kind, sizes[-1])] / results[(kind, sizes[0])]:.2f} (issue: <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
