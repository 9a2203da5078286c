#!/usr/bin/env python3
"""Segmentation evidence: mIoU on held-out conditions, cross-condition consistency with and
without L_corr, and images/s. Prints markdown tables.

    scripts/train_default_seg.sh /tmp/seg_nocorr.pt --omega 0      # the ablation
    python experiments/eval_segmentation.py --without /tmp/seg_nocorr.pt

Evaluation data is a synthetic world of another seed (places never seen in training):
its overcast reference traversal and one traversal per condition. Conditions marked
"held out" never appear in training; the others were correspondence-only targets there.
Consistency is the share of exact (depth + pose) correspondences between the overcast
image and the nearest image of the other traversal whose two pixels get the same class.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from logloc.models.segmentation import Segmenter, default_checkpoint_path, load_segmenter
from logloc.synth import CLASSES, SynthConfig, generate
from logloc.training.correspondence import make_pairs, read_posed_images
from logloc.training.segmentation import confusion, consistency, mean_iou

HELD_OUT = ("low_sun", "dusk", "fog", "snow", "autumn")
SEEN = ("sunny", "night", "rain", "winter")


def _ensure_data(folder: Path, frames: int, seed: int) -> list[Path]:
    conds = HELD_OUT + SEEN
    if not (folder / "map_overcast.mcap").is_file():
        generate(folder, SynthConfig(frames=frames, seed=seed, query_conditions=conds))
    return sorted(folder.glob("*.mcap"))


def _condition(path: Path) -> str:
    name = path.stem.split("_", 1)[1]
    aliases = {"no_foliage+snow_cover": "winter", "mixed_foliage": "autumn"}
    return aliases.get(name, name)


def evaluate(seg: Segmenter, logs: list[Path], size: tuple[int, int]) -> dict[str, dict[str, float]]:
    ref_path = next(p for p in logs if p.stem.startswith("map_"))
    refs = read_posed_images(ref_path, size)
    ref_pred = {id(r): lab for r, lab in zip(refs, seg([r.image for r in refs]), strict=True)}
    out: dict[str, dict[str, float]] = {}
    for path in logs:
        ims = refs if path == ref_path else read_posed_images(path, size)
        preds = list(ref_pred.values()) if path == ref_path else seg([im.image for im in ims])
        conf = np.zeros((len(CLASSES), len(CLASSES)), np.int64)
        for im, pred in zip(ims, preds, strict=True):
            assert im.labels is not None
            conf += confusion(pred, im.labels, len(CLASSES))
        miou, _ = mean_iou(conf)
        row = {"miou": miou, "acc": float(np.diag(conf).sum() / max(conf.sum(), 1))}
        if path != ref_path:
            same = tot = gt_same = 0
            pred_of = {id(im): p for im, p in zip(ims, preds, strict=True)}
            for pair in make_pairs(refs, ims, method="depth", stride=4):
                s, t = consistency(ref_pred[id(pair.ref)], pred_of[id(pair.tgt)],
                                   pair.corr.xy_ref, pair.corr.xy_tgt)
                g, _ = consistency(pair.ref.labels, pair.tgt.labels,  # type: ignore[arg-type]
                                   pair.corr.xy_ref, pair.corr.xy_tgt)
                same, tot, gt_same = same + s, tot + t, gt_same + g
            row["consistency"] = same / max(tot, 1)
            row["gt_consistency"] = gt_same / max(tot, 1)
            row["correspondences"] = float(tot)
        out[_condition(path) if path != ref_path else "overcast (reference)"] = row
    return out


def hybrid_recall(logs: list[Path], weights: str | None, radius_m: float = 5.0) -> dict[str, dict[str, float]]:
    """Recall@1 (matched map camera within ``radius_m``) of the hybrid descriptor per query
    condition, with the semantic branch fed GT labels, predicted labels, or nothing."""
    from logloc.descriptors.hybrid import HybridDescriptor

    size = (320, 240)
    ref_path = next(p for p in logs if p.stem.startswith("map_"))
    traversals = {p: read_posed_images(p, size) for p in logs}
    out: dict[str, dict[str, float]] = {}
    for source in ("labels", "segmenter", "none"):
        method = HybridDescriptor(weights=weights, semantic_source=source)

        def describe(ims: list, method: HybridDescriptor = method) -> np.ndarray:
            return method.describe([im.image for im in ims], labels=[im.labels for im in ims])

        refs = traversals[ref_path]
        db = describe(refs)
        centres = np.stack([im.world_from_camera.t_xyz for im in refs])
        for path, ims in traversals.items():
            if path == ref_path:
                continue
            q = describe(ims)
            best = np.abs(q[:, None, :] - db[None]).sum(-1).argmin(1)
            gt = np.stack([im.world_from_camera.t_xyz for im in ims])
            hit = np.linalg.norm(centres[best] - gt, axis=1) <= radius_m
            out.setdefault(_condition(path), {})[source] = float(hit.mean())
    return out


def throughput(seg: Segmenter, size: tuple[int, int], threads: int, n: int = 64) -> float:
    prev = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        rng = np.random.default_rng(0)
        imgs = [rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]
        seg(imgs[:16])
        t0 = time.perf_counter()
        seg(imgs)
        return n / (time.perf_counter() - t0)
    finally:
        torch.set_num_threads(prev)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--with", dest="with_corr", default=str(default_checkpoint_path()),
                    help="checkpoint trained with L_corr (default: the shipped one)")
    ap.add_argument("--without", default=None, help="checkpoint trained with omega = 0")
    ap.add_argument("--data", default="/tmp/logloc_seg_eval_seed1", help="evaluation logs (made if missing)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1, help="synthetic world seed of the evaluation data")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--hybrid", action="store_true",
                    help="also score the hybrid descriptor with GT vs predicted semantics")
    ap.add_argument("--hybrid-weights", default=None, help="hybrid checkpoint (default: the shipped one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    size = (320, 240)
    logs = _ensure_data(Path(args.data), args.frames, args.seed)
    runs = {"CE + L_corr": load_segmenter(args.with_corr)}
    if args.without:
        runs = {"CE only": load_segmenter(args.without), **runs}
    results = {name: evaluate(seg, logs, size) for name, seg in runs.items()}
    names = list(runs)
    conds = list(next(iter(results.values())))

    def kind(c: str) -> str:
        return "reference" if c.startswith("overcast") else ("held out" if c in HELD_OUT else "seen (corr only)")

    print(f"## mIoU (%) on world seed {args.seed}, {args.frames} frames per traversal, 320x240\n")
    print("| condition | in training | " + " | ".join(names) + " |")
    print("|---|---|" + "---|" * len(names))
    for c in conds:
        print(f"| {c} | {kind(c)} | " + " | ".join(f"{100 * results[n][c]['miou']:.1f}" for n in names) + " |")
    for group in ("held out", "seen (corr only)"):
        cs = [c for c in conds if kind(c) == group]
        print(f"| **mean {group}** | | " + " | ".join(
            f"**{100 * np.mean([results[n][c]['miou'] for c in cs]):.1f}**" for n in names) + " |")

    print("\n## Cross-condition consistency (%): corresponding pixels given the same class\n")
    print("| overcast vs | in training | correspondences | GT labels | " + " | ".join(names) + " |")
    print("|---|---|---|---|" + "---|" * len(names))
    qs = [c for c in conds if not c.startswith("overcast")]
    for c in qs:
        r0 = results[names[0]][c]
        print(f"| {c} | {kind(c)} | {int(r0['correspondences'])} | {100 * r0['gt_consistency']:.1f} | "
              + " | ".join(f"{100 * results[n][c]['consistency']:.1f}" for n in names) + " |")
    for group in ("held out", "seen (corr only)"):
        cs = [c for c in qs if kind(c) == group]
        print(f"| **mean {group}** | | | {100 * np.mean([results[names[0]][c]['gt_consistency'] for c in cs]):.1f} | "
              + " | ".join(f"**{100 * np.mean([results[n][c]['consistency'] for c in cs]):.1f}**" for n in names)
              + " |")

    if args.hybrid:
        rec = hybrid_recall(logs, args.hybrid_weights)
        print("\n## Hybrid descriptor recall@1 (%, matched map camera within 5 m), overcast map\n")
        print("| query | in training (seg) | GT labels | predicted (shipped segmenter) | no semantics |")
        print("|---|---|---|---|---|")
        for c, r in rec.items():
            print(f"| {c} | {kind(c)} | {100 * r['labels']:.1f} | {100 * r['segmenter']:.1f} | {100 * r['none']:.1f} |")
        print("| **mean** | | " + " | ".join(
            f"**{100 * np.mean([r[s] for r in rec.values()]):.1f}**" for s in ("labels", "segmenter", "none")) + " |")

    seg = runs["CE + L_corr"]
    print(f"\n## Segmentation speed (model input {seg.input_size[0]}x{seg.input_size[1]}, CPU, batch 16)\n")
    print("| input | torch threads | images/s |")
    print("|---|---|---|")
    for threads in sorted({1, args.threads, 2}):
        print(f"| 320x240 | {threads} | {throughput(seg, size, threads):.1f} |")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
