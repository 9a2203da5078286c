#!/usr/bin/env python3
"""Reproduces the shipped real-image segmenter logloc/data/seg_camvid.pt (CPU, ~90 min, resumable).

Data (see logloc/training/seg_real.py for the loss and the loop):
- CamVid train (367 images, ../shared/data/camvid/train) for L_ce; CamVid val (101) only
  chooses the checkpoint (best val mIoU, checked every ``--val-every`` seconds).
- Synthetic seasons (world seed 5: overcast, sunny, night, fog, winter, dusk, rain, autumn;
  made with ``logloc synth`` when missing) with their labels mapped onto CamVid's classes,
  one image per batch.
- Nordland summer/winter pairs of the training part only (images-00010 .. 14300, spread
  evenly), aligned by ``alignment_correspondences`` at 128x96, for L_corr. The held-out
  part (images-14310 ..) is for experiments/eval_seg_camvid.py only.

The shipped recipe is CE only (omega 0 throughout) for 800 s of training wall time, about
1,300 steps on this 2-core machine at load ~2 (on a busier machine the same wall time buys
fewer steps: give a longer ``--budget-s``): CamVid val chose it (0.481) over CE + L_corr for
the first half then CE only (0.478) and CE + L_corr throughout (0.476), and it holds the
classes across seasons best (docs/segmentation.md). ``--omega 1 --omega-after 1`` trains the
CE + L_corr-throughout model, ``--omega 1`` the half-and-half one (give each its own
``--out`` and ``--resume``); the Nordland pairs are read only when omega is above 0 in a
phase.

Running it again with the same ``--resume`` file continues where it stopped (the budget is
training wall time, kept in the resume files: RESUME.phase1.pt for the first phase,
RESUME for the second); ``--branch-from`` starts a single phase from a copy of another
run's resume file.

    python scripts/train_default_seg_camvid.py [--budget-s 800] [--out logloc/data/seg_camvid.pt]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

from logloc.models.segmentation.camvid import CAMVID_CLASSES
from logloc.training.correspondence import Pair, PosedImage, alignment_correspondences
from logloc.training.seg_real import (
    RealSegConfig,
    RealSegData,
    read_camvid,
    synth_lut,
    train_real_segmenter,
)

REPO = Path(__file__).resolve().parents[1]
CAMVID = REPO.parent / "shared" / "data" / "camvid"
SYNTH_CONDITIONS = ("sunny", "night", "fog", "winter", "dusk", "rain", "autumn")


def synthetic(folder: Path, frames: int) -> list[tuple[np.ndarray, np.ndarray]]:
    from logloc.synth import CLASSES, SynthConfig, generate
    from logloc.training.correspondence import read_posed_images

    if not (folder / "map_overcast.mcap").is_file():
        generate(folder, SynthConfig(frames=frames, seed=5, query_conditions=SYNTH_CONDITIONS))
    lut = synth_lut(CLASSES)
    out = []
    for path in sorted(folder.glob("*.mcap")):
        for im in read_posed_images(path, (320, 240), with_depth=False):
            if im.labels is not None:
                out.append((im.image, lut[im.labels]))
    return out


def nordland_pairs(count: int, size: tuple[int, int]) -> list[Pair]:
    from logloc.models.preprocess import resize_image

    train_names, _ = _nordland.split()
    pick = np.linspace(0, len(train_names) - 1, min(count, len(train_names))).astype(int)
    pairs = []
    for i in pick:
        n = train_names[i]
        s = resize_image(_nordland.read_rgb(_nordland.ROOT / "summer" / n), *size)
        w = resize_image(_nordland.read_rgb(_nordland.ROOT / "winter" / n), *size)
        corr, _ = alignment_correspondences(s, w)
        if len(corr) >= 64:
            pairs.append(Pair(PosedImage(s, None, None, None, None, "nordland_summer", int(i)),
                              PosedImage(w, None, None, None, None, "nordland_winter", int(i)), corr))
    return pairs


def choose_input_size(out: str, val: list[tuple[np.ndarray, np.ndarray]],
                      sizes: list[tuple[int, int]]) -> dict[str, float]:
    """Score the best checkpoint on CamVid val at each input size; keep the best size in ``out``."""
    from logloc.models.segmentation import Segmenter, load_segmenter
    from logloc.training.seg_real import evaluate_split

    seg = load_segmenter(out)
    scores: dict[str, float] = {}
    for w, h in sizes:
        trial = Segmenter(seg.model, seg.classes, seg.palette, (w, h), info=seg.info)
        scores[f"{w}x{h}"] = evaluate_split(trial, val)[0]
        print(f"val mIoU at input {w}x{h}: {scores[f'{w}x{h}']:.4f}", file=sys.stderr, flush=True)
    best = max(scores, key=lambda k: scores[k])
    w, h = (int(v) for v in best.split("x"))
    if (w, h) != seg.input_size:
        info = {**seg.info, "val_miou": f"{scores[best]:.4f}", "input_size_chosen_on_val": json.dumps(scores)}
        Segmenter(seg.model, seg.classes, seg.palette, (w, h), info=info).save(out)
    return scores


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "logloc" / "data" / "seg_camvid.pt"))
    ap.add_argument("--resume", default="/tmp/logloc_seg_camvid_resume.pt")
    ap.add_argument("--record", default=None, help="JSON record of the run (default: RESUME with .json)")
    ap.add_argument("--camvid", default=str(CAMVID))
    ap.add_argument("--synth-dir", default="/tmp/logloc_seg_camvid_synth")
    ap.add_argument("--synth-frames", type=int, default=60)
    ap.add_argument("--no-synth", action="store_true")
    ap.add_argument("--pairs", type=int, default=600, help="Nordland training-part places for L_corr")
    ap.add_argument("--budget-s", type=float, default=800.0)
    ap.add_argument("--val-every", type=float, default=200.0)
    ap.add_argument("--omega", type=float, default=0.0, help="L_corr weight until --switch-at")
    ap.add_argument("--omega-after", type=float, default=0.0, help="L_corr weight after --switch-at")
    ap.add_argument("--switch-at", type=float, default=0.5, help="share of the budget at which omega switches")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--branch-from", default=None,
                    help="start from another run's resume file (e.g. --omega 0 from a copy of the CE + L_corr "
                         "run's resume file taken half-way: the L_corr ablation)")
    ap.add_argument("--sizes", default="240x180,320x240",
                    help="input sizes the best checkpoint is scored at on val after training (the best is kept)")
    ap.add_argument("--choose-only", action="store_true", help="only the input-size choice on an existing OUT")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    sizes = [(int(a), int(b)) for a, b in (v.lower().split("x") for v in args.sizes.split(","))]
    if args.choose_only:
        choose_input_size(args.out, read_camvid(args.camvid, "val"), sizes)
        return 0
    t0 = time.perf_counter()
    data = RealSegData(read_camvid(args.camvid, "train"), read_camvid(args.camvid, "val"))
    if not args.no_synth:
        data.synth = synthetic(Path(args.synth_dir), args.synth_frames)
    if args.omega > 0 or args.omega_after > 0:
        data.pairs = nordland_pairs(args.pairs, (128, 96))
    print(f"data: camvid train {len(data.train)}, val {len(data.val)}, synthetic {len(data.synth)}, "
          f"nordland pairs {len(data.pairs)} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    def config(omega: float) -> RealSegConfig:
        return RealSegConfig(budget_s=args.budget_s, val_every_s=args.val_every, omega=omega,
                             threads=args.threads, synth_per_batch=1 if data.synth else 0)

    if args.branch_from or args.switch_at >= 1.0 or args.omega_after == args.omega:
        record = train_real_segmenter(data, config(args.omega), args.out, args.resume,
                                      branch_from=args.branch_from)
    else:
        # phase 1 (omega) to switch_at of the budget, then phase 2 (omega_after) from its state
        first = Path(args.resume).with_suffix(".phase1.pt")
        train_real_segmenter(data, config(args.omega), Path(args.resume).with_suffix(".phase1_best.pt"), first,
                             stop_at_s=args.switch_at * args.budget_s)
        record = train_real_segmenter(data, config(args.omega_after), args.out, args.resume, branch_from=first)
    record["input_size_scores"] = choose_input_size(args.out, data.val, sizes)
    rec_path = Path(args.record) if args.record else Path(args.resume).with_suffix(".json")
    rec_path.write_text(json.dumps(record, indent=1))
    print(f"{args.out}: best val mIoU {record['best_miou']:.4f} at step {record['best_step']} "
          f"of {record['step']}", file=sys.stderr)
    for name, v in zip(CAMVID_CLASSES, record["best_iou"], strict=True):
        print(f"  {name:12s} {v:.3f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
