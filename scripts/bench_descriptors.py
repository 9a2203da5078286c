"""Benchmark the training-free descriptors: images/s at 320x240 and 640x480, corridor and
Nordland held-out recall@1.

Usage: python scripts/bench_descriptors.py [--methods SPEC ...] [--images N] [--data DIR]
    [--no-nordland]

A SPEC is a method name, optionally with JSON options: 'densevlad:{"pca_dim": 4096}'.
``densevlad-v1`` is the reference DenseVLAD version 1 computed (``cv2.SIFT.compute`` at
every grid keypoint, one image at a time, as logloc did before version 2): the same
method and options with the local descriptors made the old way, for before/after rows.
Speed is measured on corridor images resized to each size (real texture, not noise) in
batches of 16 (the pipeline's batch), one BLAS thread; ``cpu ms`` is the process CPU time
per image (all threads), which a busy machine's wall clock hides. A method that needs a
fit is fitted on each set's database images. Corridor recall@1: the nearest reference lies
within two frames of the query's index (the set's ground truth). Nordland held-out
(nordland-train images-14310..17880, summer database, winter queries): within 25 m.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

from logloc.descriptors import DenseVLAD, DescriptorMethod, create_method, pairwise_distances
from logloc.descriptors.dense_sift import SIFT_DIM, grid_positions
from logloc.descriptors.vlad import root_sift

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data"
DEFAULT_SPECS = [
    "thumbnail",
    "densevlad-v1",
    "densevlad",
    'densevlad:{"long_side": 320}',
]
SIZES = [(320, 240), (640, 480)]
TOLERANCE = 2
BATCH = 16


class OpenCVDenseVLAD(DenseVLAD):
    """DenseVLAD version 1's local descriptors: cv2.SIFT.compute at the grid keypoints."""

    def _grey_descriptors(self, greys):  # type: ignore[no-untyped-def]
        out = []
        for grey in greys:
            margin = max(self.sizes) / 2.0
            xs = grid_positions(grey.shape[1], margin, self.step)
            ys = grid_positions(grey.shape[0], margin, self.step)
            grid = [cv2.KeyPoint(float(x), float(y), float(s), 0.0)
                    for s in self.sizes for y in ys for x in xs]
            _, d = cv2.SIFT.create().compute(grey, grid) if grid else (None, None)
            out.append(np.zeros((0, SIFT_DIM), np.float32) if d is None
                       else root_sift(np.asarray(d, np.float32)))
        return out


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
    kwargs = json.loads(options) if options else {}
    if name == "densevlad-v1":
        return OpenCVDenseVLAD(**kwargs)
    return create_method(name, **kwargs)


def nearest(method: DescriptorMethod, db: list, queries: list) -> NDArray[np.intp]:
    method.fit(db)
    out = [method.describe(queries[i : i + BATCH]) for i in range(0, len(queries), BATCH)]
    ref = [method.describe(db[i : i + BATCH]) for i in range(0, len(db), BATCH)]
    d = pairwise_distances(np.concatenate(out), np.concatenate(ref), method.metric)
    return np.asarray(d.argmin(axis=1))


def images_per_second(method: DescriptorMethod, images: list) -> tuple[float, float]:
    """Wall-clock images/s, and CPU ms per image (all threads; robust to a busy machine)."""
    method.describe(images[:1])  # warm caches (e.g. DenseVLAD's weight matrices)
    wall, cpu = time.perf_counter(), time.process_time()
    for first in range(0, len(images), BATCH):
        method.describe(images[first : first + BATCH])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return len(images) / wall, 1000.0 * cpu / len(images)


def interleaved(old: DescriptorMethod, new: DescriptorMethod, images: list, rounds: int) -> tuple[float, float]:
    """Wall-clock and CPU speed-up of ``new`` over ``old``, batches taken in turn, so both
    see the same load (a busy machine's share of a core drifts between rows)."""
    wall = {"old": 0.0, "new": 0.0}
    cpu = {"old": 0.0, "new": 0.0}
    for _ in range(rounds):
        for key, method in (("old", old), ("new", new)):
            w, c = time.perf_counter(), time.process_time()
            method.describe(images)
            wall[key] += time.perf_counter() - w
            cpu[key] += time.process_time() - c
    return wall["old"] / wall["new"], cpu["old"] / cpu["new"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=DEFAULT_SPECS, metavar="SPEC")
    parser.add_argument("--images", type=int, default=32, help="images per speed test")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--no-nordland", action="store_true", help="skip the Nordland column")
    args = parser.parse_args(argv)
    from logloc.descriptors.blas import blas_threads

    corridor = args.data / "corridor"
    refs = read_folder(corridor / "ref")
    queries = read_folder(corridor / "query")
    speed_sets = {
        size: [cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
               for image in (queries * 4)[: args.images]]
        for size in SIZES
    }
    speed_sets[(160, 120)] = (queries * 4)[: args.images]
    sizes = [(160, 120), *SIZES]
    summer = winter = None
    if not args.no_nordland:
        _, held = _nordland.split(args.data / "nordland-train")
        root = args.data / "nordland-train"
        summer = [_nordland.read_rgb(root / "summer" / n) for n in held]
        winter = [_nordland.read_rgb(root / "winter" / n) for n in held]
        pos = np.array([_nordland.position_m(n) for n in held])

    header = (f"{'method':34s} {'dim':>6s}"
              + "".join(f" {f'img/s {w}x{h}':>15s} {'cpu ms':>7s}" for w, h in sizes)
              + f" {'corridor r@1':>13s}" + ("" if summer is None else f" {'nordland r@1':>13s}"))
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"cv2 {cv2.__version__}, {cv2.getNumThreads()} cv2 threads, one BLAS thread, batches of {BATCH}")
    print(f"corridor {len(refs)} refs + {len(queries)} queries (+-{TOLERANCE} frames)"
          + ("" if summer is None else f"; nordland held-out {len(summer)} + {len(winter or [])} (25 m)"))
    print(header)
    print("-" * len(header))
    fitted: dict[str, DescriptorMethod] = {}
    for spec in args.methods:
        method = parse_spec(spec)
        fitted[spec] = method
        with blas_threads(1):
            best = nearest(method, refs, queries)
            corridor_hits = int(np.sum(np.abs(best - np.arange(len(queries))) <= TOLERANCE))
            speeds = [images_per_second(method, speed_sets[size]) for size in sizes]
            nord = ""
            if summer is not None and winter is not None:
                nb = nearest(parse_spec(spec), summer, winter)
                hits = int(np.sum(np.abs(pos[nb] - pos) <= 25.0))
                nord = f" {hits / len(winter):6.3f} ({hits:3d})"
        print(f"{spec:34s} {method.dim:6d}"
              + "".join(f" {rate:15.1f} {cpu_ms:7.1f}" for rate, cpu_ms in speeds)
              + f" {corridor_hits / len(queries):6.3f} ({corridor_hits:3d}){nord}", flush=True)
    if "densevlad-v1" in fitted and "densevlad" in fitted:
        old, new = fitted["densevlad-v1"], parse_spec("densevlad")
        new.set_state(old.get_state())  # one vocabulary: only the local descriptors differ
        with blas_threads(1):
            for size in sizes:
                batch = speed_sets[size][:BATCH]
                wall_x, cpu_x = interleaved(old, new, batch, rounds=3)
                print(f"densevlad over densevlad-v1, {size[0]}x{size[1]}, batches taken in turn: "
                      f"{wall_x:.1f}x wall-clock, {cpu_x:.1f}x CPU time", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
