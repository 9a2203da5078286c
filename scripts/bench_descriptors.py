"""Benchmark the training-free descriptors: images/s at 320x240 and 640x480, corridor recall@1.

Usage: python scripts/bench_descriptors.py [--methods SPEC ...] [--images N] [--data DIR]

A SPEC is a method name, optionally with JSON options: 'densevlad:{"pca_dim": 4096}'.
Speed is measured on corridor images resized to each size (real texture, not noise); a
method that needs a fit is fitted on the corridor reference traversal first. Recall@1 is
the share of corridor queries whose nearest reference (by the method's metric) lies within
two frames of the query's index, the tolerance of the data set's ground truth.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from logloc.descriptors import DescriptorMethod, create_method, pairwise_distances

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data"
DEFAULT_SPECS = [
    "thumbnail",
    'thumbnail:{"width": 80, "height": 60, "patch": 4}',
    "densevlad",
    'densevlad:{"pca_dim": 4096}',
    'densevlad:{"long_side": 320}',
]
SIZES = [(320, 240), (640, 480)]
TOLERANCE = 2


def read_folder(folder: Path) -> list[NDArray[np.uint8]]:
    """All images of a folder, sorted by name, as RGB uint8 arrays."""
    images = []
    for path in sorted(folder.iterdir()):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SystemExit(f"{path}: not an image")
        images.append(np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    return images


def parse_spec(spec: str) -> DescriptorMethod:
    name, _, options = spec.partition(":")
    return create_method(name, **(json.loads(options) if options else {}))


def recall_at_1(method: DescriptorMethod, refs: list, queries: list) -> float:
    distances = pairwise_distances(method.describe(queries), method.describe(refs), method.metric)
    best = distances.argmin(axis=1)
    return float(np.mean(np.abs(best - np.arange(len(queries))) <= TOLERANCE))


def images_per_second(
    method: DescriptorMethod, images: list, batch: int = 8
) -> tuple[float, float]:
    """Wall-clock images/s, and CPU ms per image (all threads; robust to a busy machine)."""
    method.describe(images[:1])  # warm caches (e.g. DenseVLAD's keypoint grid)
    wall, cpu = time.perf_counter(), time.process_time()
    for first in range(0, len(images), batch):
        method.describe(images[first : first + batch])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return len(images) / wall, 1000.0 * cpu / len(images)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=DEFAULT_SPECS, metavar="SPEC")
    parser.add_argument("--images", type=int, default=16, help="images per speed test")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = parser.parse_args(argv)

    corridor = args.data / "corridor"
    refs = read_folder(corridor / "ref")
    queries = read_folder(corridor / "query")
    speed_sets = {
        size: [
            cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
            for image in queries[: args.images]
        ]
        for size in SIZES
    }

    header = (
        f"{'method':52s} {'dim':>6s} {'fit s':>7s}"
        + "".join(f" {f'img/s {w}x{h}':>15s}" for w, h in SIZES)
        + f" {'corridor r@1':>13s}"
    )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(
        f"cv2 {cv2.__version__}, {cv2.getNumThreads()} cv2 threads; "
        f"corridor {len(refs)} refs, {len(queries)} queries, tolerance +-{TOLERANCE}"
    )
    print(header)
    print("-" * len(header))
    for spec in args.methods:
        method = parse_spec(spec)
        start = time.perf_counter()
        method.fit(refs)
        fit_s = time.perf_counter() - start
        speeds = [images_per_second(method, speed_sets[size]) for size in SIZES]
        recall = recall_at_1(method, refs, queries)
        print(
            f"{spec:52s} {method.dim:6d} {fit_s:7.1f}"
            + "".join(f" {rate:15.1f} {cpu_ms:7.1f}" for rate, cpu_ms in speeds)
            + f" {recall:13.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
