#!/usr/bin/env python3
"""Speed of the shipped hybrid against the training-free methods: describe images/s at
64x32 (Nordland), 160x120 (corridor, synthetic) and 640x480, and end-to-end
retrieval-only ``localize`` images/s on 640x480 JPEG logs (synthetic, ``logloc synth``:
decode, resize, describe, search, write; ``--refine none``), after ``build-map
--local-features none`` on the reference log, in wall-clock time and per CPU-second of
the process (all its threads: what a loaded machine's wall clock hides).

    python scripts/bench_hybrid.py [--methods hybrid,thumbnail,densevlad] [--frames 200]
        [--images 64] [--threads 2] [--segmenters camvid]

``--segmenters``: the shipped segmenters (``logloc segment --checkpoint NAME``) labelling the
same images, images/s at each size (class ids back at the image's size), one row each.

Prints a table with the load average (the machine is shared: compare rows of one run);
under each method's wall-clock describe rates, the rates per CPU-second of the process
(what one free core would give, all threads counted).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SIZES = ((64, 32), (160, 120), (640, 480))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="hybrid,thumbnail,densevlad")
    ap.add_argument("--frames", type=int, default=200, help="frames per 640x480 log")
    ap.add_argument("--images", type=int, default=64, help="images per describe test")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--segmenters", default="camvid", help="comma-separated; '' for none")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.descriptors import create_method
    from logloc.models.segmentation.segmenter import shipped_segmenter
    from logloc.pipeline import build_map, localize
    from logloc.synth import SynthConfig, generate

    corridor = sorted((DATA / "corridor" / "query").glob("*.jpg"))
    base = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in corridor[: args.images]]
    sets = {s: [cv2.resize(im, s, interpolation=cv2.INTER_AREA if s[0] < 160 else cv2.INTER_LINEAR)
                for im in base] for s in SIZES}
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs, {args.threads} torch threads")
    head = "".join(f" {f'{w}x{h}':>9}" for w, h in SIZES)
    print(f"{'method':<12} describe img/s{head}   localize 640x480 JPEG img/s  id")
    with tempfile.TemporaryDirectory() as tmp:
        logs = generate(Path(tmp) / "s", SynthConfig(frames=args.frames, width=640, height=480,
                                                     query_conditions=("sunny",)))
        for name in args.methods.split(","):
            method = create_method(name)
            if method.needs_fit:
                method.fit(sets[(160, 120)])
            rates = []
            cpu_rates = []
            for s in SIZES:
                method.describe(sets[s][:2])
                t0, c0 = time.perf_counter(), time.process_time()
                method.describe(sets[s])
                rates.append(len(sets[s]) / (time.perf_counter() - t0))
                cpu_rates.append(len(sets[s]) / max(1e-9, time.process_time() - c0))
            out = Path(tmp) / name
            out.mkdir()
            # Retrieval only: no local features in the map, no 6-DoF refinement (the
            # defaults of build-map and localize would add SIFT and PnP to every frame).
            build_map([logs[0]], out / "map.mcap", method=name, local_features="none")
            t0, c0 = time.perf_counter(), time.process_time()
            summary = localize([logs[1]], out / "map.mcap", out / "loc.mcap", out / "poses.txt",
                               refine="none")
            secs, cpu = time.perf_counter() - t0, time.process_time() - c0
            n = sum(summary.queries.values())
            print(f"{name:<12}               " + "".join(f" {r:9.1f}" for r in rates)
                  + f"   {n / secs:10.1f} ({n} frames, {secs:.1f} s; {n / cpu:.0f} per CPU-second)"
                  f"  {method.method_id}", flush=True)
            print(f"{'':<12} per CPU-second" + "".join(f" {r:9.1f}" for r in cpu_rates), flush=True)
    for name in filter(None, args.segmenters.split(",")):
        seg = shipped_segmenter(name)
        rates, cpu_rates = [], []
        for s in SIZES:
            seg(sets[s][:2])
            t0, c0 = time.perf_counter(), time.process_time()
            labels = seg(sets[s])
            assert labels[0].shape == sets[s][0].shape[:2]
            rates.append(len(sets[s]) / (time.perf_counter() - t0))
            cpu_rates.append(len(sets[s]) / max(1e-9, time.process_time() - c0))
        print(f"{'segment:' + name:<12} label img/s   " + "".join(f" {r:9.1f}" for r in rates), flush=True)
        print(f"{'':<12} per CPU-second" + "".join(f" {r:9.1f}" for r in cpu_rates), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
