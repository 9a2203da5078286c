#!/usr/bin/env python3
"""The README's method table: recall@1 of every descriptor method, single frame, on

- corridor (../shared/data/corridor: 111 references, 111 queries; a query is right when
  its nearest reference is within two frames, the data set's ground truth);
- Nordland held-out (nordland-train images-14310 .. 17880, never trained on: summer
  database, winter queries, within 25 m);
- synthetic seasons (``logloc synth`` world seed 0, never trained on: the overcast map
  traversal against every query traversal, within 25 m and within 5 m).

Methods: every registered one (``--methods`` to choose; hybrid = the shipped checkpoint, or
``--weights FILE``).
Densevlad fits its vocabulary on each set's database images. Not a test.

    python scripts/method_table.py [--methods thumbnail,densevlad,hybrid] [--synth-frames 120]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _folder(path: Path) -> list[np.ndarray]:
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted(path.iterdir())]


def _nearest(method: object, db: list[np.ndarray], q: list[np.ndarray],
             db_labels: list[np.ndarray] | None = None,
             q_labels: list[np.ndarray] | None = None) -> np.ndarray:
    from logloc.descriptors import pairwise_distances

    def describe(images: list[np.ndarray], labels: list[np.ndarray] | None) -> np.ndarray:
        if labels is not None and getattr(method, "needs_labels", False):
            return method.describe(images, labels=labels)  # type: ignore[attr-defined,no-any-return]
        return method.describe(images)  # type: ignore[attr-defined,no-any-return]

    if method.needs_fit:  # type: ignore[attr-defined]
        method.fit(db)  # type: ignore[attr-defined]
    d = pairwise_distances(describe(q, q_labels), describe(db, db_labels), method.metric)  # type: ignore[attr-defined]
    return np.asarray(d.argmin(axis=1))


def _describe_traversal(method: object, trav: object) -> np.ndarray:
    """Descriptors of a traversal's frames, with its label images where the method takes them."""
    images = list(trav.images)  # type: ignore[attr-defined]
    if getattr(method, "needs_labels", False):
        return method.describe(images, labels=list(trav.labels))  # type: ignore[attr-defined,no-any-return]
    return method.describe(images)  # type: ignore[attr-defined,no-any-return]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="thumbnail,densevlad,hybrid")
    ap.add_argument("--synth-frames", type=int, default=120)
    ap.add_argument("--work", default="/tmp/logloc-method-table")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", default=None,
                    help="hybrid checkpoint to score (default: the shipped one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.descriptors import create_method
    from logloc.synth import SynthConfig, generate
    from logloc.training.data import read_traversal

    refs = _folder(DATA / "corridor" / "ref")
    queries = _folder(DATA / "corridor" / "query")
    _, held = _nordland.split()
    summer = [_nordland.read_rgb(_nordland.ROOT / "summer" / n) for n in held]
    winter = [_nordland.read_rgb(_nordland.ROOT / "winter" / n) for n in held]
    pos = np.array([_nordland.position_m(n) for n in held])
    folder = Path(args.work) / f"synth_seed0_f{args.synth_frames}"
    logs = sorted(folder.glob("*.mcap")) or list(
        generate(folder, SynthConfig(frames=args.synth_frames, width=160, height=120, seed=0)))
    travs = [read_traversal(p, 160, 120, semantic_source="labels") for p in logs]
    ref_i = next(i for i, p in enumerate(logs) if p.name.startswith("map_"))
    ref = travs[ref_i]
    qs = [t for i, t in enumerate(travs) if i != ref_i]
    print(f"corridor {len(refs)}+{len(queries)}; nordland held-out {held[0]} .. {held[-1]} "
          f"({len(held)}+{len(held)}); synthetic seed 0: map {logs[ref_i].name} + "
          f"{len(qs)} query traversals x {len(ref)} frames")
    print("| method | corridor | Nordland held-out (25 m) | synthetic seasons (25 m) | synthetic (5 m) | id |")
    print("|---|---|---|---|---|---|")
    for name in args.methods.split(","):
        opts = {"weights": args.weights} if name == "hybrid" and args.weights else {}
        method = create_method(name, **opts)
        corr = float(np.mean(np.abs(_nearest(method, refs, queries) - np.arange(len(queries))) <= 2))
        method = create_method(name, **opts)
        nb = _nearest(method, summer, winter)
        nord = float(np.mean(np.abs(pos[nb] - pos) <= 25.0))
        method = create_method(name, **opts)
        if method.needs_fit:
            method.fit(list(ref.images))  # once, on the map traversal, as build-map does
        from logloc.descriptors import pairwise_distances

        db = _describe_traversal(method, ref)
        hits25 = hits5 = total = 0
        for q in qs:
            nb = pairwise_distances(_describe_traversal(method, q), db, method.metric).argmin(axis=1)
            err = np.linalg.norm(ref.centres[nb] - q.centres, axis=1)
            hits25 += int((err <= 25.0).sum())
            hits5 += int((err <= 5.0).sum())
            total += len(q)
        print(f"| {name} | {corr:.3f} | {nord:.3f} | {hits25 / total:.3f} | {hits5 / total:.3f} | "
              f"{method.method_id} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
