#!/usr/bin/env python3
"""Recall@1 within 25 m on the held-out part of nordland-train, and describe throughput.

Held out: the last 20% of the frame indices (images-14310.png .. images-17880.png, 358
places), never used to train the shipped hybrid checkpoint. Database: summer; queries:
winter (the same file name is the same place; names are ~10 m apart, so within 25 m is
|index difference| <= 2). Methods: the shipped hybrid (lambda1 as trained), an RGB-only
hybrid (the same training command with --lambda1 1, if given with --rgb-only), densevlad
(vocabulary fitted on the summer database) and thumbnail. Nordland has no labels: without
a segmentation model the hybrid's semantic branch sees an all-"unlabeled" map, as in
training (semantic_source none). Then describe images/s per preset (cpu: the shipped
model; paper: VGG16 at 640x480, untrained weights, a few images).

    python scripts/eval_nordland.py [--rgb-only MODEL.pt] [--paper-images 4]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

RADIUS_M = 25.0


def recall_at_1(db: np.ndarray, q: np.ndarray, metric: str, pos: np.ndarray) -> float:
    from logloc.descriptors import pairwise_distances

    d = pairwise_distances(q, db, metric)
    best = np.argmin(d, axis=1)
    return float(np.mean(np.abs(pos[best] - pos) <= RADIUS_M))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rgb-only", default=None, help="an RGB-only (lambda1 = 1) hybrid checkpoint")
    ap.add_argument("--weights", default=None, help="hybrid checkpoint (default: the shipped one)")
    ap.add_argument("--paper-images", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.descriptors import create_method
    from logloc.descriptors.hybrid import HybridDescriptor
    from logloc.models.hybrid import HybridNet
    from logloc.training.checkpoint import make_checkpoint, save_checkpoint
    from logloc.training.config import PRESETS

    _, held = _nordland.split()
    summer = [_nordland.read_rgb(_nordland.ROOT / "summer" / n) for n in held]
    winter = [_nordland.read_rgb(_nordland.ROOT / "winter" / n) for n in held]
    pos = np.array([_nordland.position_m(n) for n in held])
    print(f"held-out nordland: {held[0]} .. {held[-1]}: {len(held)} summer (database) + "
          f"{len(held)} winter (queries)")
    methods: list[tuple[str, object]] = [
        ("hybrid (shipped)", HybridDescriptor(weights=args.weights, semantic_source="none")),
        # the semantic branch fed by the shipped PSPNet (trained on synthetic classes)
        ("hybrid, predicted semantics", HybridDescriptor(weights=args.weights, semantic_source="segmenter")),
    ]
    if args.rgb_only:
        methods.append(("hybrid RGB-only", HybridDescriptor(weights=args.rgb_only, semantic_source="none")))
    methods += [("densevlad", create_method("densevlad")), ("thumbnail", create_method("thumbnail"))]
    print(f"{'method':<20} {'recall@1 (25 m)':>16} {'describe img/s':>15}  id")
    for name, m in methods:
        assert hasattr(m, "describe")
        if m.needs_fit:  # type: ignore[attr-defined]
            m.fit(summer)  # type: ignore[attr-defined]
        t0 = time.perf_counter()
        q = m.describe(winter)  # type: ignore[attr-defined]
        rate = len(winter) / (time.perf_counter() - t0)
        db = m.describe(summer)  # type: ignore[attr-defined]
        r1 = recall_at_1(db, q, m.metric, pos)  # type: ignore[attr-defined]
        print(f"{name:<20} {100 * r1:15.1f}% {rate:15.1f}  {m.method_id}")  # type: ignore[attr-defined]

    print("\ndescribe throughput per preset (this machine, "
          f"{torch.get_num_threads()} torch threads; RGB + labels input)")
    rng = np.random.default_rng(0)
    for preset_name in ("cpu", "paper"):
        if preset_name == "cpu":
            method = HybridDescriptor(weights=args.weights, semantic_source="labels")
            n = 64
        else:
            tmp = Path("/tmp/logloc_paper_untrained.pt")
            torch.manual_seed(0)
            save_checkpoint(tmp, make_checkpoint(HybridNet(PRESETS["paper"].model)))
            method = HybridDescriptor(weights=str(tmp), semantic_source="labels", batch_size=2)
            n = args.paper_images
        cfg = method._checkpoint().config
        images = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(n)]
        labels = [rng.integers(0, cfg.num_classes, (480, 640), dtype=np.uint8) for _ in range(n)]
        method.describe(images[:1], labels=labels[:1])
        t0 = time.perf_counter()
        method.describe(images, labels=labels)
        rate = n / (time.perf_counter() - t0)
        print(f"  {preset_name:<6} {cfg.backbone:<6} {cfg.width}x{cfg.height}: {rate:7.2f} images/s "
              f"({n} images of 640x480)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
