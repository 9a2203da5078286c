#!/usr/bin/env python3
"""Self-supervised semantic classes for real logs without labels (FGSN), and their evidence.

1. Classes: k-means (``--clusters``) of the shipped PSPNet's (seg_cpu.pt) head features on
   summer frames of nordland-train's training part (images-00010 .. 14300), at the input
   size ``--size`` (``cluster_segmenter``: the PSPNet with its classifier replaced by the
   unit centroids).
2. Pairs: each summer frame of the training part with the winter frame of the same name
   (the same place); dense correspondences from the best global shift and scale
   (``alignment_correspondences``: gradient cross-correlation), pairs below the
   correlation threshold (tunnels, blank frames) dropped.
3. Two trainings from that cluster segmenter, the same steps and seed: CE only (cross-
   entropy on the summer frames' cluster maps) and CE + L_corr (the cross-condition
   correspondence loss on the pairs, omega = 1). Written to ``--out-dir`` as
   seg_nordland_ce.pt and seg_nordland_corr.pt.
4. Evaluation only, on the held-out pairs (images-14310 .. 17880, never trained on),
   aligned the same way: the share of aligned pixels given the same cluster in summer and
   winter, and the normalised mutual information of the two cluster maps at those pixels
   (a model that gives every pixel one cluster scores 1.0 agreement but 0 NMI), plus the
   clusters used. Prints a markdown table.

    python experiments/train_seg_nordland.py [--out-dir DIR] [--steps 300] [--clusters 12]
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

from logloc.training.seg_real import season_consistency

REPO = Path(__file__).resolve().parents[1]


def load_pairs(names: list[str], size: tuple[int, int]) -> list[tuple[np.ndarray, np.ndarray]]:
    from logloc.models.preprocess import resize_image

    w, h = size
    return [(resize_image(_nordland.read_rgb(_nordland.ROOT / "summer" / n), w, h),
             resize_image(_nordland.read_rgb(_nordland.ROOT / "winter" / n), w, h)) for n in names]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", default=str(REPO / "logloc" / "data"))
    ap.add_argument("--clusters", type=int, default=12)
    ap.add_argument("--size", default="96x64")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--train-pairs", type=int, default=700, help="training-part places used (spread evenly)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--eval-only", action="store_true", help="score existing checkpoints in --out-dir")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.models.segmentation import default_segmenter, load_segmenter
    from logloc.models.segmentation.clusters import cluster_segmenter
    from logloc.training.correspondence import Pair, PosedImage, alignment_correspondences
    from logloc.training.segmentation import SegTrainConfig, SegTrainingSet, train_segmenter

    w, h = (int(v) for v in args.size.lower().split("x"))
    size = (w, h)
    out_dir = Path(args.out_dir)
    train_names, held = _nordland.split()
    pick = np.linspace(0, len(train_names) - 1, min(args.train_pairs, len(train_names))).astype(int)
    names = [train_names[i] for i in pick]
    out_ce, out_corr = out_dir / "seg_nordland_ce.pt", out_dir / "seg_nordland_corr.pt"
    init_path = out_dir / "seg_nordland_init.pt"
    if not args.eval_only:
        t0 = time.perf_counter()
        raw = load_pairs(names, size)
        init = cluster_segmenter(default_segmenter(), [s for s, _ in raw], args.clusters,
                                 input_size=size)
        init.save(init_path)
        pairs: list[Pair] = []
        labeled: list[PosedImage] = []
        summer_labels = init([s for s, _ in raw])
        for i, ((s_img, w_img), lab) in enumerate(zip(raw, summer_labels, strict=True)):
            ref = PosedImage(s_img, lab, None, None, None, "nordland_summer", i)
            labeled.append(ref)
            corr, _ = alignment_correspondences(s_img, w_img)
            if len(corr) >= 64:
                pairs.append(Pair(ref, PosedImage(w_img, None, None, None, None, "nordland_winter", i), corr))
        print(f"{len(raw)} training places, {len(pairs)} aligned summer/winter pairs, "
              f"{args.clusters} clusters ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        data = SegTrainingSet(labeled, pairs, init.classes, init.palette,
                              ["nordland_summer", "nordland_winter"], ["nordland_summer"],
                              ["nordland_summer"])
        for omega, path in ((0.0, out_ce), (1.0, out_corr)):
            cfg = SegTrainConfig(input_size=size, steps=args.steps, omega=omega,
                                 clusters=args.clusters, threads=args.threads)
            seg, summary = train_segmenter(data, cfg, init=init)
            seg.info["trained_by"] = "experiments/train_seg_nordland.py"
            seg.save(path)
            print(f"{path}: omega {omega}, {summary.steps} steps, L_ce {summary.loss_ce:.3f}, "
                  f"L_corr {summary.loss_corr:.3f}, {summary.seconds:.0f} s", file=sys.stderr)

    held_pairs = load_pairs(held, size)
    print(f"\nheld-out nordland pairs {held[0]} .. {held[-1]} ({len(held)} places), "
          f"{args.clusters} clusters at {w}x{h}\n")
    print("| model | aligned-pixel agreement | NMI | clusters used | pairs aligned |")
    print("|---|---|---|---|---|")
    for label, path in (("k-means of seg_cpu features (no training)", init_path),
                        ("CE only", out_ce), ("CE + L_corr", out_corr)):
        if not path.is_file():
            continue
        r = season_consistency(load_segmenter(path), held_pairs)
        print(f"| {label} | {r['agreement']:.3f} | {r['nmi']:.3f} | {r['classes_used']:.0f} | "
              f"{r['pairs']:.0f} ({r['pixels']:.0f} px) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
