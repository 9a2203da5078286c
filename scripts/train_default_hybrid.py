#!/usr/bin/env python3
"""Reproduce the shipped hybrid checkpoint (logloc/data/hybrid_default.pt): the generic descriptor.

    python scripts/train_default_hybrid.py [--work DIR] [-o OUT] [--budget 60] [--threads 1]

Trains ``logloc.training.generic`` on the mix of ``logloc.training.generic_mix``:
nordland-train's training part (never its held-out part images-14310 ..), synthetic
seasons worlds 1001-1016 (every condition family; generated once under ``--work``) and
CamVid train images (no poses), warm-started from the previous shipped model's RGB branch
(``--init``; hybrid@473d5f107d from git), with the fleet augmentation (roll, lenses, night, fog,
glare, motion blur, JPEG, crops, aspect ratios). The checkpoint kept is the one with the
best mean recall@1 over the validation mix (a held-apart Nordland block of the training
part, synthetic worlds 2001-2002, CamVid val frames against augmented copies). Corridor,
kitti07 and Nordland's held-out part are never read.

Resumable: the state is saved every few minutes under ``--work``; running the same
command again continues where it stopped (the seconds already trained count against
``--budget``, minutes of training steps; evaluation and data preparation come on top).
At the end the best checkpoint is copied to ``-o`` (atomically). Records the wall-clock
times in ``--work``/times.json.

The shipped file (hybrid@b9936d237d) was made by ``python scripts/train_default_hybrid.py
--work /tmp/h7/work -o /tmp/h7/hybrid_new.pt --budget 70`` (then copied into logloc/data)
on this 2-core machine with one torch thread at load average 10-39: 70 minutes of steps
(1,588 steps of 24 pairs), 74.4 minutes wall clock with the validations, after the 18
synthetic worlds had been made (about 15 minutes at that load). The best validation mean,
0.592, came at the 8th validation (step 975). The time budget makes the step count depend
on the machine's load; the steps themselves are seeded. Results: docs/hybrid.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
# The commit whose logloc/data/hybrid_default.pt (hybrid@473d5f107d: the RGB branch trained on
# nordland-train's training part by this script's previous version) is the warm start.
PREVIOUS_COMMIT = "a6f0efa"
PREVIOUS_HASH = "473d5f107d"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/logloc-generic-train", help="folder for synthetic logs and state")
    ap.add_argument("-o", "--output", default=str(REPO / "logloc" / "data" / "hybrid_default.pt"))
    ap.add_argument("--data", default=str(DATA), help="the shared data folder")
    ap.add_argument("--budget", type=float, default=70.0, help="minutes of training steps")
    ap.add_argument("--eval-every", type=float, default=7.0, help="minutes between validations")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--init", default=None,
                    help="warm start (default: the previous shipped model, hybrid@473d5f107d, "
                         f"taken from git commit {PREVIOUS_COMMIT})")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")

    import cv2
    import torch

    from logloc.io.atomic import atomic_path
    from logloc.models.checkpoint import load_checkpoint
    from logloc.training.generic import GenericConfig, train_generic
    from logloc.training.generic_mix import SOURCE_WEIGHTS, build_mix

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    mix = build_mix(Path(args.data), work / "synth")
    t_data = time.time() - t0
    cfg = GenericConfig(budget_s=60.0 * args.budget, eval_every_s=60.0 * args.eval_every,
                        weights=SOURCE_WEIGHTS)
    best = work / "best.pt"
    init_path = Path(args.init) if args.init else work / f"hybrid_{PREVIOUS_HASH}.pt"
    if not init_path.exists():
        blob = subprocess.run(["git", "-C", str(REPO), "show",
                               f"{PREVIOUS_COMMIT}:logloc/data/hybrid_default.pt"],
                              check=True, capture_output=True).stdout
        init_path.write_bytes(blob)
    init = load_checkpoint(init_path)
    if not args.init and init.hash != PREVIOUS_HASH:
        raise SystemExit(f"{init_path}: hybrid@{init.hash}, expected hybrid@{PREVIOUS_HASH}")
    result = train_generic(mix.sources, mix.valsets, best, cfg, init=init.state_dict)
    out = Path(args.output)
    with atomic_path(out) as tmp:
        shutil.copyfile(best, tmp)
    times_file = work / "times.json"
    runs = json.loads(times_file.read_text()) if times_file.exists() else []
    runs.append({"data_s": round(t_data), "wall_s": round(time.time() - t0),
                 "trained_s": round(result.trained_s), "steps": result.steps,
                 "best_mean": result.best_score})
    times_file.write_text(json.dumps(runs, indent=1) + "\n")
    print(f"{out}: best validation mean {result.best_score:.3f} after {result.steps} steps "
          f"({result.trained_s / 60:.1f} min of training; this run {(time.time() - t0) / 60:.1f} "
          f"min wall clock, {t_data / 60:.1f} of them preparing data)")
    for h in result.history:
        print(json.dumps(h))
    return 0


if __name__ == "__main__":
    sys.exit(main())
