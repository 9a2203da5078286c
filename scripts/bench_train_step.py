#!/usr/bin/env python3
"""What one training step of the ``cpu`` preset costs, per semantic trunk, class-map scale
(``sem_scale``) and lambda1.

A step is the preset's batch (``batch_tuples`` x (anchor, positive, ``num_negatives``
negatives) images at its input size, with class maps) through forward, backward and the
Adam update, under bf16 autocast where the preset's ``amp`` gives it on this CPU. Random
inputs and weights (the cost does not depend on them). Prints milliseconds per step (the
median of ``--steps`` after two warm-up steps) and the cost relative to RGB-only: how many
fewer steps a fixed time budget buys a model with a semantic branch.

    python scripts/bench_train_step.py [--steps 15] [--threads 1]

Compare rows of one run: on a shared machine the absolute times move with the load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.models.hybrid import HybridNet
    from logloc.training.config import preset
    from logloc.training.loop import amp_enabled

    base = preset("cpu")
    n = base.batch_tuples * (2 + base.num_negatives)
    w, h = base.model.width, base.model.height
    gen = torch.Generator().manual_seed(0)
    rgb = torch.randn(n, 3, h, w, generator=gen)
    labels = torch.randint(0, base.model.num_classes, (n, h, w), generator=gen)
    bf16 = amp_enabled(base.amp, torch.device("cpu"))
    print(f"cpu preset step: {n} images at {w}x{h}, bf16 {'on' if bf16 else 'off'}, "
          f"{args.threads} thread(s), load average {os.getloadavg()[0]:.1f}")
    print(f"{'semantic trunk':<15} {'map scale':>9} {'lambda1':>7} {'ms/step':>8} {'vs RGB-only':>11}")
    rows = [("-", 1.0, 1.0)] + [(t, scale, lam) for t in ("fine", "light") for scale in (1.0, 0.5)
                                for lam in (0.8, 0.0)]
    rgb_ms = 0.0
    for trunk, scale, lam in rows:
        model_cfg = {"lambda1": lam, "sem_scale": scale} | ({"sem_backbone": trunk} if trunk != "-" else {})
        model = HybridNet(preset("cpu", model=model_cfg).model).train()
        opt = torch.optim.Adam(model.parameters(), lr=base.lr)
        times = []
        for i in range(args.steps + 2):
            t0 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                out = model(rgb, labels)
            out.float().square().sum().backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            if i >= 2:
                times.append(1000.0 * (time.perf_counter() - t0))
        ms = statistics.median(times)
        rgb_ms = rgb_ms or ms
        print(f"{trunk:<15} {scale:9.2f} {lam:7.1f} {ms:8.0f} {ms / rgb_ms:10.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
