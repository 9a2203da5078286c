"""The `logloc train` subcommand (argument parsing and terminal output only).

Every `logloc` call builds this parser, so the training modules (torch, ~2 s) are imported
inside the functions that run a training, on purpose (each import marked ``deferred``); errors
and progress are light and imported here.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import Any

from logloc.errors import UsageError
from logloc.progress import Progress

PRESET_NAMES = ("paper", "cpu", "cpu-legacy")
SEMANTIC_CHOICES = ("auto", "labels", "segmenter", "none")


def add_train_command(sub: Any) -> None:
    """Add `train` to the `logloc` subparsers ``sub`` (imports nothing heavy)."""
    p = sub.add_parser("train", help="train the hybrid descriptor on posed logs (triplet loss)")
    p.add_argument("logs", nargs="+", help="traversals of one route (positives across them)")
    p.add_argument("-o", "--output", required=True, help="model checkpoint to write (.pt)")
    p.add_argument("--route", nargs="+", action="append", default=[], metavar="LOG",
                   help="traversals of a further route (repeatable; never paired with others)")
    p.add_argument("--preset", default="cpu", choices=PRESET_NAMES, help="default cpu")
    p.add_argument("--semantic-source", default="auto", choices=SEMANTIC_CHOICES,
                   help="labels: the log's label channel; segmenter: the segmentation model; "
                        "auto: labels, else the segmenter, else none; none: no semantic input")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--tuples-per-epoch", type=int, default=None, help="0: one per anchor")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--batch", type=int, default=None, help="tuples per step")
    p.add_argument("--negatives", type=int, default=None, help="negatives per tuple")
    p.add_argument("--lambda1", type=float, default=None, help="RGB weight (lambda2 = 1 - lambda1)")
    p.add_argument("--fusion", default=None, choices=["sum", "energy", "concat"])
    p.add_argument("--sem-backbone", default=None, choices=["fine", "light", "vgg16"],
                   help="the semantic branch's trunk (default: the preset's)")
    p.add_argument("--sem-scale", type=float, default=None,
                   help="the semantic branch sees its class map at this fraction of the input size "
                        "(default: the preset's)")
    p.add_argument("--head", default=None, choices=["local", "pool"],
                   help="the head's layout (default: the preset's, local)")
    p.add_argument("--branch-loss", type=float, default=None,
                   help="weight of the triplet loss on each branch's own vector (default: the preset's)")
    p.add_argument("--loss", default=None, choices=["ratio", "margin"])
    p.add_argument("--size", default=None, help="input WIDTHxHEIGHT")
    p.add_argument("--every-n", type=int, default=None, help="use every N-th frame")
    p.add_argument("--val-fraction", type=float, default=None, help="last share of each traversal held out")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--time-budget", type=float, default=None, metavar="MINUTES",
                   help="stop cleanly after MINUTES (the epoch under way is validated and "
                        "checkpointed); OUTPUT holds the best epoch so far")
    p.add_argument("--patience", type=int, default=None,
                   help="stop after N epochs without a better validation recall (0: never)")
    p.add_argument("--augment", default=None, choices=["on", "off"],
                   help="season/weather/light and small-viewpoint augmentation (cpu preset: on)")
    p.add_argument("--amp", default=None, choices=["auto", "bf16", "off"],
                   help="bfloat16 autocast for the optimizer steps (auto: where the CPU has "
                        "AMX / AVX512-BF16 units)")
    p.add_argument("--segmenter", default=None,
                   help="segmentation checkpoint (file in logloc/data, or a path) whose class "
                        "ids feed the semantic branch; stored in the model")
    p.add_argument("--init-weights", default=None,
                   help="start from a torchvision VGG16 / pytorch-NetVLAD / logloc checkpoint")
    p.add_argument("--finetune", nargs="?", const="shipped", default=None, metavar="CHECKPOINT",
                   help="continue an RGB-only logloc checkpoint (default: the shipped generic "
                        "model) on these posed logs with the generic recipe: minutes "
                        "(--time-budget, default 10), the best on their last 10%% kept")
    p.add_argument("--compose", nargs=2, default=None, metavar=("RGB", "SEMANTIC"),
                   help="the paper's two-stage recipe: RGB's RGB branch and SEMANTIC's semantic "
                        "branch (and segmenter), two models trained apart (--lambda1 1 and 0), "
                        "frozen; only a fresh head is trained on their fusion at --lambda1")
    p.add_argument("--resume", action="store_true", help="continue from OUTPUT.last")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--executor", default=None, choices=["local", "ray"],
                   help="where the hard-negative embedding cache is refreshed: local (this "
                        "process, on --device; the default) or ray (CPU actors that keep the "
                        "model and frames for the whole run; pip install 'logloc[fleet]')")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join (implies --executor ray); default: a local Ray")
    p.set_defaults(func=run_train)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:

    over: dict[str, Any] = {}
    for attr, key in (("epochs", "epochs"), ("tuples_per_epoch", "tuples_per_epoch"), ("lr", "lr"),
                      ("batch", "batch_tuples"), ("negatives", "num_negatives"), ("loss", "loss"),
                      ("every_n", "every_n"), ("val_fraction", "val_fraction"), ("seed", "seed"),
                      ("patience", "patience"), ("amp", "amp"), ("branch_loss", "branch_loss")):
        if getattr(args, attr) is not None:
            over[key] = getattr(args, attr)
    if args.augment is not None:
        over["augment"] = args.augment == "on"
    if args.time_budget is not None and not args.time_budget > 0:
        raise UsageError(f"--time-budget must be a positive number of minutes, got {args.time_budget}")
    model: dict[str, Any] = {}
    if args.segmenter is not None:
        model["segmenter"] = args.segmenter
    if args.lambda1 is not None:
        model["lambda1"] = args.lambda1
    if args.fusion is not None:
        model["fusion"] = args.fusion
    if args.sem_backbone is not None:
        model["sem_backbone"] = args.sem_backbone
    if args.sem_scale is not None:
        model["sem_scale"] = args.sem_scale
    if args.head is not None:
        model["head"] = args.head
    if args.size:
        try:
            w, h = (int(v) for v in args.size.lower().split("x"))
        except ValueError:
            raise UsageError(f"--size {args.size!r}: expected WIDTHxHEIGHT, e.g. 96x72") from None
        model["width"], model["height"] = w, h
    if model:
        over["model"] = model
    return over


def run_train(args: argparse.Namespace) -> int:
    # deferred: torch and the training modules (see the module's docstring)
    import torch

    from logloc.training.config import preset
    from logloc.training.loop import EpochStats, train

    if args.threads:
        import cv2  # deferred: as torch

        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)  # augmentation and resizing
    overrides = _overrides(args)
    routes = [list(args.logs), *[list(r) for r in args.route]]
    if args.compose:
        return _run_compose(args, routes, overrides)
    if args.finetune:
        return _run_finetune(args, routes, overrides)
    config = preset(args.preset, **overrides)

    def on_epoch(s: EpochStats) -> None:
        if not args.quiet:
            sys.stderr.write(f"epoch {s.epoch}/{config.epochs}: loss {s.loss:.4f}, val recall@1 "
                             f"{s.val_recall_at_1:.3f} ({s.val_queries} queries), {s.seconds:.0f} s\n")

    with Progress("train steps", enabled=not args.quiet) as progress:
        result = train(routes, args.output, config, semantic_source=args.semantic_source,
                       init_weights=args.init_weights, resume=args.resume, device=args.device,
                       progress=progress, on_epoch=on_epoch,
                       executor=args.executor or ("ray" if args.address else "local"),
                       address=args.address,
                       time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget)
    print(f"{result.path}: hybrid@{result.checkpoint.hash} ({result.frames} frames, "
          f"{result.anchors} anchors, epoch {result.checkpoint.epoch})")
    return 0


def _run_compose(args: argparse.Namespace, routes: list[list[str]], overrides: dict[str, Any]) -> int:
    # deferred: torch and the training modules (see the module's docstring)
    from logloc.training.config import preset
    from logloc.training.head_stage import train_composed

    layout = sorted(set(overrides.get("model", {})) - {"lambda1"})
    if layout:
        raise UsageError(f"--compose takes the layout of its two models: drop the options that set "
                         f"{', '.join(layout)}")
    for flag, given in (("--resume", args.resume), ("--init-weights", args.init_weights),
                        ("--executor/--address", args.executor or args.address)):
        if given:
            raise UsageError(f"--compose trains only a head on frozen branches: {flag} does not apply")
    lambda1 = overrides.pop("model", {}).get("lambda1")
    if lambda1 is None:
        raise UsageError("--compose needs --lambda1, the RGB branch's weight of the mix (e.g. 0.8)")
    result = train_composed(routes, args.output, args.compose[0], args.compose[1], lambda1,
                            preset(args.preset, **overrides), semantic_source=args.semantic_source,
                            device=args.device,
                            time_budget_s=None if args.time_budget is None else 60.0 * args.time_budget)
    history = result.history
    if not args.quiet:
        for h in history:
            sys.stderr.write(f"head epoch {h['epoch']}: val recall@1 {h['val_recall_at_1']:.3f}\n")
    print(f"{args.output}: hybrid@{result.checkpoint.hash} (lambda1 {lambda1:g}, head epoch "
          f"{result.best_epoch} of {len(history) - 1})")
    return 0


def _run_finetune(args: argparse.Namespace, routes: list[list[str]], overrides: dict[str, Any]) -> int:

    from logloc.training.finetune import FinetuneConfig, finetune  # deferred: torch

    allowed = {"lr", "seed", "val_fraction"}
    extra = sorted(set(overrides) - allowed)
    if extra or args.compose or args.init_weights:
        raise UsageError("--finetune keeps its checkpoint's network and the generic recipe: only "
                         "--time-budget, --lr, --seed, --val-fraction and --resume apply")
    cfg = replace(FinetuneConfig(), **{k: overrides[k] for k in allowed if k in overrides})
    if args.time_budget is not None:
        cfg = replace(cfg, minutes=float(args.time_budget))
    start = None if args.finetune == "shipped" else args.finetune
    result = finetune(routes, args.output, start, cfg, resume=args.resume)
    if not args.quiet:
        for h in result.history:
            sys.stderr.write(f"step {h['step']}: validation recall@1 {h['mean']:.3f}\n")
    digest = result.checkpoint.hash if result.checkpoint is not None else "unchanged"
    print(f"{args.output}: hybrid@{digest} (best validation recall@1 {result.best_score:.3f}, "
          f"{result.steps} steps, {result.trained_s / 60:.1f} min)")
    return 0
