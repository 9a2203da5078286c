#!/usr/bin/env python3
"""Reproduce the shipped hybrid checkpoint (logloc/data/hybrid_default.pt) and its segmenter.

Training data (nothing of the evaluation split, nothing of the seed-0 synthetic world):

- synthetic seasons logs, world seed 1 (``logloc synth``; the seed-0 world of the demo
  and of scripts/ablation_lambda.py stays unseen);
- nordland-train's training part, summer and winter, every frame (images-00010 ..
  images-14300, as MCAP logs). The last 10% of each traversal (a contiguous block at the
  end of that training part, images-12880 .. 14300 on Nordland) is the validation set of
  the per-epoch recall and of early stopping; the evaluation split images-14310 ..
  images-17880 is never written to the training logs.

Steps:

1. with a semantic branch (``--lambda1`` below 1), its classes: k-means (12 clusters,
   the model's class count) of the shipped PSPNet's (seg_cpu.pt) features on
   training-log frames, at the hybrid's input size, written as a segmenter checkpoint
   (``--segmenter-out``, default logloc/data/seg_clusters.pt): self-supervised classes
   for logs without a label channel (FGSN), used for every log, synthetic ones included;
2. exactly this command (``--resume`` continues the run after an interruption):

    logloc -v train SYNTH_LOGS... --route NORDLAND_SUMMER NORDLAND_WINTER \
        -o logloc/data/hybrid_default.pt --preset cpu --semantic-source none \
        --fusion sum --sem-scale 1 --lambda1 1.0 --seed 0 --threads 1 --time-budget 75 --resume

   (with ``--lambda1`` below 1: ``--semantic-source segmenter --segmenter seg_clusters.pt``).

The shipped model is RGB-only (lambda1 = 1): at equal minutes the semantic branch ties it
on validation and trails it held out (scripts/ablation_lambda.py --real; README), and it
describes at half the speed. With one torch thread the run takes at most the time budget
(75 minutes, log reading included); early stopping usually ends it first, and the
checkpoint is the epoch with the best validation recall. The shipped file
(hybrid@473d5f107d, the cpu preset's ``local`` head and branch loss) was made by
``python scripts/train_default_hybrid.py -o /tmp/shipH/hybrid_default.pt --time-budget 60``
(then copied into logloc/data) on this 2-core machine with a 12-minute lambda-table run
beside it: early stopping ended it after 17 epochs of 500 optimizer steps (8,500 steps,
34,000 tuples; 40 minutes of training, 41 in all), the best validation recall, 0.815, at
epoch 11. Its predecessor (hybrid@eb94a73aa6, the first head) had 68,000 tuples in 75
minutes and 0.610. The time budget makes the epoch count depend on the machine's load;
the epochs themselves are seeded.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _nordland

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/logloc-hybrid-train", help="folder for the training logs")
    ap.add_argument("-o", "--output", default=str(REPO / "logloc" / "data" / "hybrid_default.pt"))
    ap.add_argument("--segmenter-out", default=str(REPO / "logloc" / "data" / "seg_clusters.pt"))
    ap.add_argument("--synth-frames", type=int, default=240)
    ap.add_argument("--time-budget", type=float, default=75.0, help="minutes")
    ap.add_argument("--lambda1", type=float, default=1.0)
    ap.add_argument("--segmenter", default=None,
                    help="with --lambda1 below 1: this segmenter's classes feed the semantic branch "
                         "(e.g. seg_nordland_corr.pt of scripts/train_seg_nordland.py) instead of "
                         "step 1's untrained k-means classes")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-resume", action="store_true")
    ap.add_argument("--extra", default="", help="further `logloc train` options (quoted)")
    args = ap.parse_args()

    import numpy as np
    import torch

    from logloc.models.segmentation import default_segmenter
    from logloc.models.segmentation.clusters import cluster_segmenter
    from logloc.synth import SynthConfig, generate
    from logloc.training.config import PRESETS

    torch.set_num_threads(args.threads)
    work = Path(args.work)
    synth_dir = work / f"synth_seed1_f{args.synth_frames}"
    synth = sorted(synth_dir.glob("*.mcap"))
    if not synth:
        synth = generate(synth_dir, SynthConfig(frames=args.synth_frames, width=160, height=120, seed=1))
    train_names, held_out = _nordland.split()
    print(f"nordland: training on {train_names[0]} .. {train_names[-1]} ({len(train_names)} places); "
          f"held out {held_out[0]} .. {held_out[-1]} ({len(held_out)} places), never read here",
          file=sys.stderr)
    nordland = []
    for season in _nordland.SEASONS:
        path = work / f"nordland_{season}_all.mcap"
        if not path.exists():
            _nordland.write_log(path, season, train_names)
        nordland.append(path)

    seg_out = Path(args.segmenter_out)
    model_cfg = PRESETS["cpu"].model
    semantic = args.lambda1 < 1.0
    if semantic and args.segmenter:
        seg_out = Path(args.segmenter).resolve()
        if not seg_out.is_file():
            raise SystemExit(f"{seg_out}: no such segmenter checkpoint")
    if semantic and not seg_out.exists():
        rng = np.random.default_rng(0)
        sample_names = [train_names[i] for i in np.sort(rng.choice(len(train_names), 300, replace=False))]
        images = [_nordland.read_rgb(_nordland.ROOT / s / n) for s in _nordland.SEASONS for n in sample_names]
        from logloc.io.log import open_log

        with open_log([synth[0]]) as lg:
            images += [f.image for i, f in enumerate(lg.frames()) if i % 4 == 0]
        seg = cluster_segmenter(default_segmenter(), images, model_cfg.num_classes,
                                input_size=(model_cfg.width, model_cfg.height))
        seg.save(seg_out)
        print(f"{seg_out}: {model_cfg.num_classes} k-means classes of {len(images)} training images",
              file=sys.stderr)

    cmd = [sys.executable, "-m", "logloc", "-v", "train", *map(str, synth), "--route", *map(str, nordland),
           "-o", args.output, "--preset", "cpu"]
    if semantic:
        cmd += ["--semantic-source", "segmenter", "--segmenter",
                seg_out.name if seg_out.parent == REPO / "logloc" / "data" else str(seg_out)]
    else:
        # No semantic branch: the preset's fusion and class-map scale change nothing in an
        # RGB-only model's training, and the shipped one was made before the preset took
        # "energy" and 0.5; its values keep the checkpoint's hash reproducible.
        cmd += ["--semantic-source", "none", "--fusion", "sum", "--sem-scale", "1"]
    cmd += ["--lambda1", str(args.lambda1), "--seed", "0", "--threads", str(args.threads),
           "--time-budget", str(args.time_budget)]
    if not args.no_resume:
        cmd.append("--resume")
    cmd += shlex.split(args.extra)
    print(shlex.join(cmd), file=sys.stderr, flush=True)
    rc = subprocess.call(cmd)
    # The resume state (optimizer moments, 3x the model) must not ship inside the package.
    resume = Path(args.output + ".last")
    if rc == 0 and resume.exists() and resume.parent == REPO / "logloc" / "data":
        resume.rename(work / resume.name)
    return rc


if __name__ == "__main__":
    sys.exit(main())
