#!/usr/bin/env python3
"""Ablation over lambda1 (RGB weight; lambda2 = 1 - lambda1) on synthetic seasons logs.

For each lambda1 in 0.0, 0.1, ..., 1.0 a `cpu`-preset hybrid model is trained on the
synthetic world of seed 1 (never evaluated on), then a map is built from the reference
traversal of the seed-0 world and its query traversals are localized against it. Prints
the paper's Table-7 layout: share of queries within (0.25 m, 2 deg) / (0.5 m, 5 deg) /
(5 m, 10 deg) per condition and region, then one summary row per lambda1 (with
recall@1 within 25 m). lambda1 = 1 is RGB-only, lambda1 = 0 semantic-only.

    python experiments/ablation_lambda.py [--epochs 1] [--tuples 64] [--frames 60]

With ``--real``, the paper's Table 7 on real cross-season data instead: for each lambda1 in
0, 0.2, 0.5, 0.8, 0.9, 1 a `cpu`-preset model is trained on nordland-train's training part
(summer and winter, images-00010 .. 14300; frames read once, in memory) for the same fixed
time budget (``--budget`` minutes of training each), its semantic branch fed by the
self-supervised cluster segmenter ``--segmenter`` (experiments/train_seg_nordland.py; its
classes are stored in each model), then scored on the held-out split (images-14310 ..
17880: summer database, winter queries, recall@1 within 25 m, single frame and with
10-frame sequences). Nothing is tuned on the held-out split.

    python experiments/ablation_lambda.py --real --segmenter SEG.pt [--budget 6] [--lambdas ...]

With ``--two-stage``, the paper's own recipe instead of one joint training per lambda1:
the lambda1 = 1 (RGB) and lambda1 = 0 (semantic) models of that table (trained for
``--budget`` if not in ``--work`` yet) give their branches, frozen; for each lambda1 the two
16K vectors are fused and a fresh head is trained on them alone for ``--head-budget``
minutes (``logloc.training.head_stage``), the untrained head counting as epoch 0 of the
validation choice. Every row has the same branches and the same head minutes.

    python experiments/ablation_lambda.py --real --segmenter SEG.pt --budget 12 --two-stage

A mix there stands on two branch trainings, RGB-only on one. ``--control-rgb`` adds the
control that separates the two: the same head stage with a second RGB-only model (another
seed's ``hybrid_l1.0.pt``) in the semantic slot, at ``--control-lambdas``. What a mix gains
over these rows is the semantic branch's own; what it gains over RGB-only but not over
them is a second training's (``--lambdas ''`` runs only the control rows).

On a machine shared with other work, equal minutes buy unequal training (the semantic
branch also costs steps: 1.12x an RGB-only step with the preset's light semantic trunk on
the half-size class map, 1.26-1.32x on the whole-size one (``--sem-scale 1``), 1.80x with
``--sem-backbone fine`` on that; scripts/bench_train_step.py); ``--equal-tuples N`` trains
every lambda1 on exactly N tuples instead (the preset's epochs of 2,000 tuples, as many as
make N, or one epoch of N below that; no time limit), and the table says how many tuples
each run got either way.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    import numpy as np

    from logloc.models.hybrid import HybridNet
    from logloc.training.config import TrainConfig
    from logloc.training.head_stage import HeadResult
    from logloc.training.mining import FramePool


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", default="/tmp/logloc-ablation")
    ap.add_argument("--frames", type=int, default=60, help="frames per traversal (both worlds)")
    ap.add_argument("--epochs", type=int, default=1)
    ap.add_argument("--tuples", type=int, default=64, help="tuples per epoch")
    ap.add_argument("--lambdas", default=",".join(f"{i / 10:.1f}" for i in range(11)))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--real", action="store_true", help="Nordland instead of synthetic logs")
    ap.add_argument("--segmenter", default=None, help="--real: the cluster segmenter checkpoint")
    ap.add_argument("--budget", type=float, default=6.0, help="--real: training minutes per lambda1")
    ap.add_argument("--equal-tuples", type=int, default=0,
                    help="--real: train each lambda1 on exactly this many tuples (one epoch) "
                         "instead of for --budget minutes: equal training on a loaded machine")
    ap.add_argument("--sem-backbone", default=None, choices=["fine", "light"],
                    help="--real: the semantic trunk (default: the cpu preset's)")
    ap.add_argument("--sem-scale", type=float, default=None,
                    help="--real: the semantic branch's input scale (default: the cpu preset's)")
    ap.add_argument("--branch-loss", type=float, default=None,
                    help="--real: weight of the per-branch triplet losses (default: the cpu preset's)")
    ap.add_argument("--seed", type=int, default=0, help="--real: the training seed (tuples, augmentation)")
    ap.add_argument("--two-stage", action="store_true",
                    help="--real: the paper's way: the branches of the lambda1 = 1 and lambda1 = 0 "
                         "models (trained for --budget if missing) frozen and fused at each "
                         "lambda1, only a fresh head trained on them, for --head-budget minutes")
    ap.add_argument("--head-budget", type=float, default=2.0,
                    help="--two-stage: head-training minutes per lambda1")
    ap.add_argument("--control-rgb", default=None, metavar="PATH",
                    help="--two-stage: also the ensembling control, rows whose semantic slot holds "
                         "a second RGB-only model's vectors (another seed's hybrid_l1.0.pt)")
    ap.add_argument("--control-lambdas", default="0.5,0.8",
                    help="--control-rgb: the lambda1 of its rows")
    ap.add_argument("--reuse", action="store_true",
                    help="--real: score a lambda1's model already in --work instead of training it "
                         "again (a run cut off after its training)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.real:
        if args.lambdas == ap.get_default("lambdas"):
            args.lambdas = "0,0.2,0.5,0.8,0.9,1"
        return real(args)

    from logloc.descriptors.hybrid import HybridDescriptor
    from logloc.evaluation.metrics import DEFAULT_THRESHOLDS, recall_column, threshold_column
    from logloc.pipeline import build_map, evaluate, localize
    from logloc.synth import SynthConfig, generate
    from logloc.training.config import preset
    from logloc.training.data import read_traversal
    from logloc.training.loop import train

    work = Path(args.work)

    def world(seed: int) -> list[Path]:
        folder = work / f"synth_seed{seed}_f{args.frames}"
        found = sorted(folder.glob("*.mcap"))
        if found:
            return found
        return list(generate(folder, SynthConfig(frames=args.frames, width=160, height=120, seed=seed)))

    train_logs, eval_logs = world(1), world(0)
    ref = next(p for p in eval_logs if p.name.startswith("map_"))
    queries = [p for p in eval_logs if p != ref]
    base = preset("cpu", epochs=args.epochs, tuples_per_epoch=args.tuples)
    travs = [[read_traversal(p, base.model.width, base.model.height, semantic_source="labels")
              for p in train_logs]]
    cols = [threshold_column(*t) for t in DEFAULT_THRESHOLDS]
    summary: list[tuple[float, list[float], float, float]] = []
    print(f"train: {len(train_logs)} traversals of world seed 1; eval: map {ref.name}, "
          f"{len(queries)} query traversals of world seed 0; {args.epochs} epoch(s) x "
          f"{args.tuples} tuples per lambda1")
    print(f"{'lambda1':>7}  {'condition':<28} {'region':<9} {'queries':>7}  "
          "(0.25m,2°) / (0.5m,5°) / (5m,10°)  recall@1")
    for lam in (float(v) for v in args.lambdas.split(",")):
        t0 = time.perf_counter()
        cfg = preset("cpu", epochs=args.epochs, tuples_per_epoch=args.tuples,
                     model={"lambda1": lam})
        model_path = work / f"hybrid_l{lam:.1f}.pt"
        train([], model_path, cfg, traversals=travs)
        method = HybridDescriptor(weights=str(model_path), semantic_source="labels")
        out = work / f"l{lam:.1f}"
        out.mkdir(parents=True, exist_ok=True)
        build_map([ref], out / "map.mcap", method=method)
        localize(queries, out / "map.mcap", out / "loc.mcap", out / "poses.txt")
        table = evaluate(out / "poses.txt", queries, localized=[out / "loc.mcap"],
                         by=("condition", "region"))
        for row in table.iter_rows(named=True):
            shares = " / ".join(f"{100 * row[c]:5.1f}" for c in cols)
            print(f"{lam:7.1f}  {row['condition']:<28} {row['region'] or '-':<9} {row['queries']:7d}  "
                  f"{shares:>30}  {100 * (row[recall_column(1)] or 0):7.1f}")
            if row["condition"] == "all":
                summary.append((lam, [row[c] for c in cols], row[recall_column(1)] or 0.0,
                                time.perf_counter() - t0))
        sys.stdout.flush()
    print("\nsummary (all conditions and regions)")
    print(f"{'lambda1':>7}  (0.25m,2°) / (0.5m,5°) / (5m,10°)  recall@1  seconds")
    for lam, shares, r1, secs in summary:
        print(f"{lam:7.1f}  {' / '.join(f'{100 * s:5.1f}' for s in shares):>30}  {100 * r1:7.1f}  {secs:7.0f}")
    return 0


def real(args: argparse.Namespace) -> int:
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))  # scripts/_nordland.py
    import _nordland
    from eval_nordland import recalls

    from logloc.descriptors import pairwise_distances
    from logloc.descriptors.hybrid import HybridDescriptor
    from logloc.models.preprocess import resize_image, resize_labels
    from logloc.models.segmentation import load_segmenter
    from logloc.training.checkpoint import resume_path
    from logloc.training.config import PRESETS, preset
    from logloc.training.data import Traversal
    from logloc.training.loop import train

    if not args.segmenter:
        raise SystemExit("--real needs --segmenter SEG.pt (experiments/train_seg_nordland.py)")
    seg_path = str(Path(args.segmenter).resolve())
    seg = load_segmenter(seg_path)
    work = Path(args.work) / ((f"real_t{args.equal_tuples}" if args.equal_tuples else "real")
                              + (f"_seed{args.seed}" if args.seed else ""))
    work.mkdir(parents=True, exist_ok=True)
    base = preset("cpu")
    per_epoch = PRESETS["cpu"].tuples_per_epoch
    w, h = base.model.width, base.model.height
    train_names, held = _nordland.split()
    travs = []
    for season in _nordland.SEASONS:
        raw = [_nordland.read_rgb(_nordland.ROOT / season / n) for n in train_names]
        labels = seg(raw)
        n = len(raw)
        centres = np.array([[_nordland.position_m(x), 0.0, 0.0] for x in train_names])
        travs.append(Traversal(f"nordland_{season}", np.stack([resize_image(im, w, h) for im in raw]),
                               np.stack([resize_labels(lb, w, h) for lb in labels]), centres,
                               np.tile([1.0, 0.0, 0.0], (n, 1)), np.ones(n, dtype=bool)))
    summer = [_nordland.read_rgb(_nordland.ROOT / "summer" / n) for n in held]
    winter = [_nordland.read_rgb(_nordland.ROOT / "winter" / n) for n in held]
    pos = np.array([_nordland.position_m(n) for n in held])
    extra = {} if args.branch_loss is None else {"branch_loss": args.branch_loss}
    print(f"train: nordland {train_names[0]} .. {train_names[-1]} (summer + winter, "
          f"{len(train_names)} places); held out {held[0]} .. {held[-1]} ({len(held)} places); "
          f"segmenter {Path(seg_path).name} ({seg.num_classes} clusters), semantic trunk "
          f"{args.sem_backbone or base.model.semantic_backbone} at scale "
          f"{args.sem_scale if args.sem_scale is not None else base.model.sem_scale:g}; "
          + (f"{args.equal_tuples} tuples" if args.equal_tuples else f"{args.budget:g} min")
          + f" of training per lambda1, branch loss {extra.get('branch_loss', base.branch_loss):g}, "
          f"{torch.get_num_threads()} torch thread(s)")
    print(f"{'lambda1':>7} {'epochs':>6} {'tuples':>6} {'val r@1':>8} {'r@1':>7} {'seq10':>7}  model")
    sem: dict[str, object] = {"sem_backbone": args.sem_backbone} if args.sem_backbone else {}
    if args.sem_scale is not None:
        sem["sem_scale"] = args.sem_scale
    lambdas = [float(v) for v in args.lambdas.split(",") if v.strip()]  # --two-stage: may be none
    if args.control_rgb and not args.two_stage:
        raise SystemExit("--control-rgb is a row of the --two-stage table")
    if args.two_stage:
        if args.equal_tuples:
            raise SystemExit("--two-stage trains on --budget minutes, not --equal-tuples")
        args.reuse = True  # the branch models are trained once, then only read
        wanted, lambdas = lambdas, [1.0, 0.0]
    for lam in lambdas:
        if args.equal_tuples:
            # the preset's epochs of 2,000 tuples (its curriculum and validation per epoch),
            # as many as make N; fewer than 2,000: one epoch of N
            epochs = max(1, args.equal_tuples // per_epoch)
            cfg = preset("cpu", epochs=epochs, tuples_per_epoch=args.equal_tuples // epochs, seed=args.seed,
                         model={"lambda1": lam, "segmenter": seg_path, **sem}, **extra)
        else:
            cfg = preset("cpu", seed=args.seed, model={"lambda1": lam, "segmenter": seg_path, **sem},
                         **extra)
        out = work / f"hybrid_l{lam:.1f}.pt"
        if args.reuse and out.exists():
            from logloc.training.checkpoint import load_checkpoint

            history = load_checkpoint(resume_path(out)).history
        else:
            budget_s = None if args.equal_tuples else 60.0 * args.budget
            history = train([], out, cfg, traversals=[travs], time_budget_s=budget_s).history
        method = HybridDescriptor(weights=str(out))
        d = pairwise_distances(method.describe(winter), method.describe(summer), method.metric)
        single, seq = recalls(d, pos, 10)
        best = max((hh["val_recall_at_1"] for hh in history), default=float("nan"))
        # A time budget on a shared machine buys different amounts of training: say how much.
        tuples = sum(int(hh["tuples"]) for hh in history)
        print(f"{lam:7.1f} {len(history):6d} {tuples:6d} {best:8.3f} {single:7.3f} {seq or 0.0:7.3f}  {out}",
              flush=True)
    if args.two_stage:
        two_stage(args, work, seg_path, travs, wanted, winter, summer, pos)
    return 0


def two_stage(args: argparse.Namespace, work: Path, seg_path: str, travs: list, lambdas: list[float],
              winter: list, summer: list, pos: np.ndarray) -> None:
    """The paper's Table 7: the two single-branch models' branches frozen, fused at each
    lambda1, a fresh head trained on the fusion for the same minutes; every row the same
    branches. Rows print as the main table's (epochs and tuples: the head's)."""
    from eval_nordland import recalls

    from logloc.descriptors import pairwise_distances
    from logloc.descriptors.hybrid import HybridDescriptor
    from logloc.training.checkpoint import load_checkpoint, save_checkpoint
    from logloc.training.config import preset
    from logloc.training.head_stage import branch_vectors, compose, train_head
    from logloc.training.mining import FramePool

    rgb = load_checkpoint(work / "hybrid_l1.0.pt").build()
    sem = load_checkpoint(work / "hybrid_l0.0.pt").build()
    if Path(sem.config.segmenter).resolve() != Path(seg_path):
        raise SystemExit(f"{work / 'hybrid_l0.0.pt'} was trained on the classes of "
                         f"{sem.config.segmenter}, not of --segmenter {seg_path}: use another --work")
    cfg = preset("cpu", seed=args.seed)
    pool = FramePool([travs], cfg.val_fraction)
    vectors = branch_vectors(compose(rgb, sem, 0.5), pool, torch.device("cpu"))
    print(f"two-stage: branches of {work / 'hybrid_l1.0.pt'} (RGB) and {work / 'hybrid_l0.0.pt'} "
          f"(semantic) frozen; a fresh head per lambda1, {args.head_budget:g} min each")
    print(f"{'lambda1':>7} {'epochs':>6} {'tuples':>6} {'val r@1':>8} {'r@1':>7} {'seq10':>7}  model "
          "(val of the untrained head)")
    for lam in lambdas:
        model = compose(rgb, sem, lam, seed=args.seed)
        result = train_head(model, pool, cfg, time_budget_s=60.0 * args.head_budget, vectors=vectors)
        out = work / f"two_stage_l{lam:.1f}.pt"
        save_checkpoint(out, result.checkpoint)
        method = HybridDescriptor(weights=str(out))
        d = pairwise_distances(method.describe(winter), method.describe(summer), method.metric)
        _head_row(lam, result, *recalls(d, pos, 10), str(out))
    if args.control_rgb:
        control(args, work, rgb, sem, pool, vectors[0], winter, summer, pos, cfg)


def _head_row(lam: float, result: HeadResult, single: float, seq: float | None, name: str) -> None:
    """One row of the two-stage table (epochs and tuples: the head's)."""
    hist, best = result.history, result.best_epoch
    tuples = sum(int(h["tuples"]) for h in hist)
    print(f"{lam:7.1f} {len(hist) - 1:6d} {tuples:6d} {hist[best]['val_recall_at_1']:8.3f} {single:7.3f} "
          f"{seq or 0.0:7.3f}  {name} ({hist[0]['val_recall_at_1']:.3f}, best epoch {best})", flush=True)


def control(args: argparse.Namespace, work: Path, rgb: HybridNet, sem: HybridNet, pool: FramePool,
            pool_rgb: torch.Tensor, winter: list, summer: list, pos: np.ndarray, cfg: TrainConfig) -> None:
    """The ensembling control: the same head stage with a second RGB-only model's vectors in
    the semantic slot. The mixes above stand on two branch trainings, RGB-only on one; a
    mix's lead over these rows is what the semantic branch adds beyond a second training."""
    from eval_nordland import recalls

    from logloc.descriptors import pairwise_distances
    from logloc.descriptors.hybrid import HybridDescriptor
    from logloc.training.checkpoint import load_checkpoint
    from logloc.training.head_stage import (
        branch_vectors,
        compose,
        head_descriptors,
        image_vectors,
        train_head,
    )

    path = Path(args.control_rgb).resolve()
    if path == (work / "hybrid_l1.0.pt").resolve():
        raise SystemExit("--control-rgb must be another RGB-only model than the table's own "
                         f"({path}): another seed's hybrid_l1.0.pt")
    other = load_checkpoint(path).build()
    if other.config.lambda1 != 1.0:
        raise SystemExit(f"--control-rgb {path} is not an RGB-only model (lambda1 {other.config.lambda1:g})")
    compose(rgb, other, 0.5)  # the same layout, or a UsageError
    cpu = torch.device("cpu")
    vectors = (pool_rgb, branch_vectors(other, pool, cpu)[0])
    queries = (image_vectors(rgb, winter, cpu)[0], image_vectors(other, winter, cpu)[0])
    database = (image_vectors(rgb, summer, cpu)[0], image_vectors(other, summer, cpu)[0])
    print(f"control: the semantic slot holds {path} (RGB-only) instead; same head minutes")
    for lam in [float(v) for v in args.control_lambdas.split(",") if v.strip()]:
        model = compose(rgb, sem, lam, seed=args.seed)
        result = train_head(model, pool, cfg, time_budget_s=60.0 * args.head_budget, vectors=vectors)
        d = pairwise_distances(head_descriptors(model, *queries), head_descriptors(model, *database),
                               HybridDescriptor.metric)
        _head_row(lam, result, *recalls(d, pos, 10), "RGB + RGB")


if __name__ == "__main__":
    sys.exit(main())
