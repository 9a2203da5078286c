#!/usr/bin/env python3
"""Reproduce the shipped hybrid checkpoint (logloc/data/hybrid_default.pt).

Writes its training logs to a work folder (synthetic seasons logs, world seed 1, so the
seed-0 world of the demo and of scripts/ablation_lambda.py stays unseen; and the first
80% of nordland-train, summer and winter, as MCAP logs), then runs exactly:

    logloc train SYNTH_LOGS... --route NORDLAND_SUMMER NORDLAND_WINTER \
        -o logloc/data/hybrid_default.pt --preset cpu --semantic-source labels \
        --epochs 3 --tuples-per-epoch 96 --every-n 2 --seed 0 --threads 2

(--every-n 2: every other frame of each log, about 20 m spacing on Nordland; the run
takes about 15 minutes on 2 shared cores.)

Nordland frames have no label channel: with --semantic-source labels they get an
all-"unlabeled" semantic map (the PSPNet of issue 5 is not used, so the run is the same
whether or not it is installed). The held-out nordland part (the last 20% of frame
indices, images-14310.png .. images-17880.png) is never written to the training logs.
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
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--tuples-per-epoch", type=int, default=96)
    ap.add_argument("--synth-frames", type=int, default=120)
    ap.add_argument("--lambda1", type=float, default=None,
                    help="override the RGB weight (1 = the RGB-only baseline of eval_nordland.py)")
    args = ap.parse_args()

    from logloc.synth import SynthConfig, generate

    work = Path(args.work)
    synth_dir = work / "synth_seed1"
    synth = sorted(synth_dir.glob("*.mcap"))
    if not synth:
        synth = generate(synth_dir, SynthConfig(frames=args.synth_frames, width=160, height=120, seed=1))
    train_names, held_out = _nordland.split()
    print(f"nordland: training on {train_names[0]} .. {train_names[-1]} ({len(train_names)} places); "
          f"held out {held_out[0]} .. {held_out[-1]} ({len(held_out)} places)", file=sys.stderr)
    nordland = []
    for season in _nordland.SEASONS:
        path = work / f"nordland_{season}.mcap"
        if not path.exists():
            _nordland.write_log(path, season, train_names)
        nordland.append(path)
    cmd = ["logloc", "train", *map(str, synth), "--route", *map(str, nordland),
           "-o", args.output, "--preset", "cpu", "--semantic-source", "labels",
           "--epochs", str(args.epochs), "--tuples-per-epoch", str(args.tuples_per_epoch),
           "--every-n", "2", "--seed", "0", "--threads", "2"]
    if args.lambda1 is not None:
        cmd += ["--lambda1", str(args.lambda1)]
    print(shlex.join(cmd), file=sys.stderr)
    rc = subprocess.call(cmd)
    # The resume state (optimizer moments, 3x the model) must not ship inside the package.
    resume = Path(args.output + ".last")
    if rc == 0 and resume.exists():
        resume.unlink()
    return rc


if __name__ == "__main__":
    sys.exit(main())
