#!/usr/bin/env python3
"""Recall@1 within 25 m on the held-out part of nordland-train, single frame and sequences.

Held out: the last 20% of the frame indices (images-14310.png .. images-17880.png, 358
places), never used to train the shipped hybrid checkpoint or its cluster segmenter.
Database: summer; queries: winter (the same file name is the same place; names are ~10 m
apart, so within 25 m is |index difference| <= 2). Methods: the shipped hybrid (or
``--weights``), further checkpoints given with ``--model NAME=PATH``, densevlad
(vocabulary fitted on the summer database), thumbnail (raw pixels, nearest neighbour).
``--sequence N`` adds recall with N-frame sequence matching (logloc's SeqSLAM-style
``match_sequences``, causal, on each method's distance matrix).

Not a test and never a tuning loop: run it once per trained model.

    python experiments/eval_nordland.py [--weights MODEL.pt] [--model NAME=PATH ...]
        [--sequence 10] [--methods hybrid,densevlad,thumbnail]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py

import _nordland

RADIUS_M = 25.0


def recalls(d: np.ndarray, pos: np.ndarray, sequence: int) -> tuple[float, float | None]:
    """(single-frame recall@1, recall@1 with ``sequence``-frame matching or None)."""
    single = float(np.mean(np.abs(pos[np.argmin(d, axis=1)] - pos) <= RADIUS_M))
    if sequence <= 1:
        return single, None
    from logloc.localize.sequence import SequenceConfig, match_sequences

    idx, _ = match_sequences(d.astype(np.float32), SequenceConfig(length=sequence))
    return single, float(np.mean(np.abs(pos[idx[:, 0]] - pos) <= RADIUS_M))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="hybrid checkpoint (default: the shipped one)")
    ap.add_argument("--model", action="append", default=[], metavar="NAME=PATH",
                    help="a further hybrid checkpoint to score (repeatable)")
    ap.add_argument("--methods", default="hybrid,densevlad,thumbnail")
    ap.add_argument("--sequence", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.descriptors import create_method, pairwise_distances
    from logloc.descriptors.hybrid import HybridDescriptor

    _, held = _nordland.split()
    summer = [_nordland.read_rgb(_nordland.ROOT / "summer" / n) for n in held]
    winter = [_nordland.read_rgb(_nordland.ROOT / "winter" / n) for n in held]
    pos = np.array([_nordland.position_m(n) for n in held])
    print(f"held-out nordland: {held[0]} .. {held[-1]}: {len(held)} summer (database) + "
          f"{len(held)} winter (queries); recall@1 within {RADIUS_M:.0f} m")
    methods: list[tuple[str, object]] = []
    for name in args.methods.split(","):
        if name == "hybrid":
            methods.append(("hybrid" + (" (shipped)" if args.weights is None else ""),
                            HybridDescriptor(weights=args.weights)))
        elif name:
            methods.append((name, create_method(name)))
    for spec in args.model:
        name, _, path = spec.partition("=")
        methods.append((name, HybridDescriptor(weights=path)))
    seq_col = f"seq {args.sequence}" if args.sequence > 1 else ""
    print(f"{'method':<28} {'single':>7} {seq_col:>7} {'img/s':>7}  id")
    for name, m in methods:
        assert hasattr(m, "describe")
        if m.needs_fit:  # type: ignore[attr-defined]
            m.fit(summer)  # type: ignore[attr-defined]
        t0 = time.perf_counter()
        q = m.describe(winter)  # type: ignore[attr-defined]
        rate = len(winter) / (time.perf_counter() - t0)
        db = m.describe(summer)  # type: ignore[attr-defined]
        d = pairwise_distances(q, db, m.metric)  # type: ignore[attr-defined]
        single, seq = recalls(d, pos, args.sequence)
        seq_s = f"{seq:7.3f}" if seq is not None else ""
        print(f"{name:<28} {single:7.3f} {seq_s:>7} {rate:7.1f}  {m.method_id}",  # type: ignore[attr-defined]
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
