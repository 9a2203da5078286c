"""Fine-tuning the shipped generic descriptor on a user's own posed logs (``logloc train --finetune``).

The logs of each route are read at the training store size, the last ``val_fraction``
of every traversal is held apart (database: the first traversal's held-apart frames,
queries: the others'), and ``generic.train_generic`` continues from the starting
checkpoint on the rest, with the starting checkpoint's network. The model written is
the best on that validation, the starting point included: fine-tuning never hands back
a model that validates worse than the one it started from.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from logloc.errors import UsageError
from logloc.models.checkpoint import Checkpoint, load_checkpoint

from .data import Traversal
from .generic import STATE_SUFFIX, GenericConfig, GenericResult, train_generic
from .sources import PosedSource, ValSet, posed_valset, read_route

logger = logging.getLogger(__name__)

SHIPPED = Path(__file__).resolve().parents[1] / "data" / "hybrid_default.pt"


@dataclass(frozen=True)
class FinetuneConfig:
    """What fine-tuning changes of ``GenericConfig`` (the rest is the generic recipe)."""

    minutes: float = 10.0
    lr: float = 1e-4
    val_fraction: float = 0.1
    pos_radius_m: float = 10.0
    max_heading_deg: float = 30.0
    neg_radius_m: float = 50.0
    eval_every_min: float = 2.0
    seed: int = 0


def _split(trav: Traversal, val_fraction: float) -> tuple[Traversal, Traversal]:
    n = len(trav)
    cut = n - int(round(n * val_fraction))
    if cut < 1:
        raise UsageError(f"{trav.name}: {n} frames leave none to train on")

    def part(sl: slice, suffix: str) -> Traversal:
        return Traversal(trav.name + suffix, trav.images[sl], trav.labels[sl], trav.centres[sl],
                         trav.forwards[sl], trav.has_labels[sl])

    return part(slice(0, cut), ""), part(slice(cut, n), ":val")


def finetune_routes(routes: Sequence[Sequence[Traversal]], out: str | Path, start: Checkpoint,
                    cfg: FinetuneConfig, resume: bool = False) -> GenericResult:
    """Fine-tune ``start`` on posed traversals grouped by route; write the best to ``out``.
    ``resume``: continue the run whose state is beside ``out``, else start afresh.

    Raises:
        UsageError: ``start`` is not an RGB-only model, or no route has two traversals
            with frames close in position and heading.
    """
    if start.config.uses_semantic:
        raise UsageError("--finetune continues an RGB-only model (lambda1 = 1), such as the "
                         "shipped one; this checkpoint has a semantic branch")
    train_routes: list[list[Traversal]] = []
    valsets: list[ValSet] = []
    for r, route in enumerate(routes):
        parts = [_split(t, cfg.val_fraction) for t in route]
        train_routes.append([p[0] for p in parts])
        if cfg.val_fraction > 0 and len(route) > 1:
            v = posed_valset(f"route{r}-val", [p[1] for p in parts], radius_m=25.0)
            if v.queries:
                valsets.append(v)
    source = PosedSource(train_routes, name="logs", pos_radius_m=cfg.pos_radius_m,
                         max_heading_deg=cfg.max_heading_deg, neg_radius_m=cfg.neg_radius_m)
    gcfg = GenericConfig(model=start.config, lr=cfg.lr, budget_s=60.0 * cfg.minutes,
                         eval_every_s=60.0 * cfg.eval_every_min, seed=cfg.seed)
    logger.info("fine-tuning hybrid@%s on %d frames (%d validation queries) for %.1f min",
                start.hash, sum(len(t) for r in train_routes for t in r),
                sum(len(v.queries) for v in valsets), cfg.minutes)
    state = Path(out).with_name(Path(out).name + STATE_SUFFIX)
    if not resume:
        state.unlink(missing_ok=True)
    return train_generic([source], valsets, out, gcfg, init=start.state_dict)


def finetune(routes: Sequence[Sequence[str | Path]], out: str | Path,
             start: str | Path | None = None, cfg: FinetuneConfig | None = None,
             resume: bool = False) -> GenericResult:
    """``finetune_routes`` on log files (``routes``: the logs of each route); ``start``:
    a logloc checkpoint, default the shipped one."""
    cfg = cfg or FinetuneConfig()
    ckpt = load_checkpoint(SHIPPED if start is None else start)
    travs = [read_route([Path(p) for p in route]) for route in routes]
    return finetune_routes(travs, out, ckpt, cfg, resume)

