#!/usr/bin/env python3
"""Where a hybrid model's recall goes: its descriptor against its branches' 16K vectors.

For each checkpoint, recall@1 within 25 m (winter queries against the summer database,
single frame) of:

- ``desc``: the model's 1024-D descriptor (the method's metric, L1);
- ``rgb`` / ``sem``: each branch's own 16K NetVLAD vector (L2);
- ``fused@W``: the two branch vectors fused with RGB share ``W`` of the squared distance
  (weights sqrt(W), sqrt(1 - W): the ``energy`` fusion), for the model's own share and for
  ``--shares``; under the plain ``sum`` fusion a model's own share is lambda1^2 /
  (lambda1^2 + lambda2^2);
- ``randhead``: the model's fused vector through a freshly initialised head of its layout
  (what the compression to 1024-D costs before any head training).

``--split val`` (default): the places the training loop validates on (the last 10% of
nordland-train's training part, images-12880 .. 14300), which decisions may use. The
database is those places' summer frames only (the training loop's validation searches the
whole summer traversal), so the numbers run higher than the loop's validation recall.
``--split held``: the evaluation split, for reporting only; never choose on it.

    python experiments/branch_diag.py MODEL.pt [MODEL.pt ...] [--split val] [--shares 0.5,0.8]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py

import _nordland
from eval_nordland import recalls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+")
    ap.add_argument("--split", choices=["val", "held"], default="val")
    ap.add_argument("--shares", default="0.5,0.8,0.9", help="RGB shares of the fused 16K vector")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    from logloc.models.fusion import FUSION_SUM, fuse
    from logloc.models.head import HybridHead
    from logloc.models.preprocess import label_tensor, rgb_tensor
    from logloc.training.checkpoint import load_checkpoint
    from logloc.training.loop import named_segmenter

    train, held = _nordland.split()
    names = held if args.split == "held" else train[-max(1, round(0.1 * len(train))):]
    pos = np.array([_nordland.position_m(n) for n in names])
    images = {s: [_nordland.read_rgb(_nordland.ROOT / s / n) for n in names] for s in _nordland.SEASONS}
    shares = [float(v) for v in args.shares.split(",") if v]

    def recall(a: torch.Tensor, b: torch.Tensor, p: float = 2.0) -> float:
        return recalls(torch.cdist(a.float(), b.float(), p=p).numpy(), pos, 1)[0]

    print(f"split {args.split}: {names[0]} .. {names[-1]} ({len(names)} places), recall@1 within 25 m")
    for path in args.models:
        ckpt = load_checkpoint(Path(path))
        cfg = ckpt.config
        net = ckpt.build().eval()
        seg = named_segmenter(cfg.segmenter) if cfg.segmenter and cfg.uses_semantic else None
        out: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        with torch.no_grad():
            for season, ims in images.items():
                rgb = rgb_tensor(ims, cfg.width, cfg.height)
                lab = label_tensor(seg(ims), cfg.width, cfg.height) if seg is not None else None
                desc, v_rgb, v_sem = net.forward_branches(rgb, lab)
                out[season] = (desc, v_rgb, v_sem)
        (dq, rq, sq), (dd, rd, sd) = out["winter"], out["summer"]
        res = {"desc": recall(dq, dd, 1.0), "rgb": recall(rq, rd)}
        lam = cfg.lambda1
        own = lam * lam / (lam * lam + (1 - lam) ** 2) if cfg.fusion == FUSION_SUM else lam
        if 0.0 < lam < 1.0:
            res["sem"] = recall(sq, sd)
            for w in sorted({round(own, 3), *shares}):
                res[f"fused@{w:g}"] = recall(w ** 0.5 * rq + (1 - w) ** 0.5 * sq,
                                             w ** 0.5 * rd + (1 - w) ** 0.5 * sd)
        elif lam == 0.0:
            res = {"desc": res["desc"], "sem": recall(sq, sd)}
        torch.manual_seed(0)
        head = HybridHead(net.branch_dim, net.head.channels, cfg.out_dim, kind=cfg.head).eval()
        with torch.no_grad():
            res["randhead"] = recall(head(fuse(rq, sq, lam, cfg.fusion)), head(fuse(rd, sd, lam, cfg.fusion)), 1.0)
        print(f"{path}  lambda1 {lam:g} ({cfg.fusion}, RGB share {own:.2f}): "
              + "  ".join(f"{k} {v:.3f}" for k, v in res.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
