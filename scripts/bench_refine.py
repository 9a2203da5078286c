#!/usr/bin/env python3
"""Speed and size of 6-DoF refinement at 640x480 and the default --top-k: build-map images/s
with and without local features (mono map: the depth stream removed, so the map is
triangulated) and of the RGB-D map (depth tracks), localize query images/s without refinement,
refined from the top-k retrieved only (no verification), and refined with retrieval verified by
local features (the default: RefineConfig.verify_k candidates), against the mono and the RGB-D
map; map bytes per image.

Runs the public API in process on a synthetic map and query traversal (rendering is not
timed). Timings on a shared machine are noisy: keep --frames small and run it twice.

    python scripts/bench_refine.py [--frames 60] [--method densevlad] [--top-k 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

from logloc.pipeline import build_map, localize
from logloc.refine.localizer import RefineConfig
from logloc.synth import SynthConfig, generate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_refine import strip_depth

DEFAULT_TOP_K = 10  # the CLI's default


def topic_bytes(path: Path) -> dict[str, int]:
    sizes: dict[str, int] = {}
    with path.open("rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            sizes[ch.topic] = sizes.get(ch.topic, 0) + len(m.data)
    return sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--method", default="densevlad")
    ap.add_argument("--top-k", type=int, default=DEFAULT_TOP_K)
    ap.add_argument("--seed", type=int, default=5)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_refine_") as tmp:
        work = Path(tmp)
        paths = generate(work / "logs", SynthConfig(frames=a.frames, width=640, height=480, seed=a.seed,
                                                    query_conditions=("sunny",)))
        mono = work / "map_mono.mcap"
        strip_depth(paths[0], mono)
        rows = []
        maps = {}
        for lf in ("none", "sift"):
            out = work / f"map_{lf}.mcap"
            t = time.perf_counter()
            build_map([mono], out, method=a.method, local_features=lf)
            dt = time.perf_counter() - t
            maps[lf] = out
            sizes = topic_bytes(out)
            local = sum(v for k, v in sizes.items() if k.endswith(("/local_features", "/map_points")))
            rows.append((f"build-map, local features {lf}", a.frames / dt, out.stat().st_size / a.frames,
                         local / a.frames, None))
        # the map log as recorded, with its depth stream: depth tracks instead of triangulation
        out = work / "map_rgbd.mcap"
        t = time.perf_counter()
        build_map([paths[0]], out, method=a.method)
        dt = time.perf_counter() - t
        maps["rgbd"] = out
        sizes = topic_bytes(out)
        local = sum(v for k, v in sizes.items() if k.endswith(("/local_features", "/map_points")))
        rows.append(("build-map, local features sift, RGB-D", a.frames / dt, out.stat().st_size / a.frames,
                     local / a.frames, None))
        no_verify = RefineConfig(verify_k=0)  # the top-k retrieved only, as before verification
        for name, refine, mp, rc in (("", "none", "sift", None), (", no verification", "auto", "sift", no_verify),
                                     ("", "auto", "sift", None), (", RGB-D, no verification", "auto", "rgbd", no_verify),
                                     (", RGB-D map", "auto", "rgbd", None)):
            t, c = time.perf_counter(), time.process_time()
            s = localize([paths[1]], maps[mp], work / f"loc_{refine}_{mp}.mcap", work / f"loc_{refine}_{mp}.txt",
                         top_k=a.top_k, refine=refine, refine_config=rc)
            dt, dc = time.perf_counter() - t, time.process_time() - c
            n = sum(s.queries.values())
            rows.append((f"localize{name}, refine {refine} ({sum(s.refined.values())}/{n} refined)", n / dt, None,
                         None, n / dc))
    print(f"640x480, {a.frames} frames, method {a.method}, --top-k {a.top_k}")
    # images per CPU-second of this process: what one otherwise idle core would do (wall-clock
    # images/s on a shared machine measure the other work as much as this)
    print(f"{'run':58} {'images/s':>9} {'img/CPU-s':>10} {'map B/img':>10} {'local B/img':>12}")
    for name, ips, b, lb, cps in rows:
        print(f"{name:58} {ips:9.2f} {'' if cps is None else f'{cps:10.2f}':>10} "
              f"{'' if b is None else f'{b:10.0f}':>10} {'' if lb is None else f'{lb:12.0f}':>12}")


if __name__ == "__main__":
    main()
