"""The training loop: tuple batches, hard-negative refresh, per-epoch validation, checkpoints."""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from logloc.distributed import Executor, resolve_executor
from logloc.errors import DescriptorError, UsageError
from logloc.models.checkpoint import named_segmenter
from logloc.models.hybrid import HybridConfig, HybridNet, load_external_weights
from logloc.models.losses import triplet_loss

from .augment import AugmentConfig, augment_batch
from .checkpoint import (
    Checkpoint,
    load_checkpoint,
    make_checkpoint,
    read_payload,
    resume_path,
    save_checkpoint,
)
from .config import TrainConfig
from .data import (
    SEMANTIC_AUTO,
    SEMANTIC_SEGMENTER,
    Segmenter,
    Traversal,
    default_segmenter,
    read_traversal,
)
from .embed import (
    PoolEmbedder,
    batch_tensors,
    embed_pool,
    pool_shards,
    to_tensors,
    validation_recall,
    validation_recall_by_route,
)
from .mining import FramePool, TupleMiner

# Pool embedding moved to .embed; these names stay importable from here.
__all__ = ["EpochStats", "PoolEmbedder", "TrainResult", "embed_pool", "pool_shards", "train",
           "validation_recall"]

logger = logging.getLogger(__name__)

ProgressFn = Callable[[int, int | None], None]
_INIT_IMAGES = 64


@dataclass
class EpochStats:
    epoch: int
    loss: float
    val_recall_at_1: float
    val_queries: int
    seconds: float
    tuples: int

    def as_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "loss": self.loss, "val_recall_at_1": self.val_recall_at_1,
                "val_queries": self.val_queries, "seconds": self.seconds, "tuples": self.tuples}


@dataclass
class TrainResult:
    path: Path
    checkpoint: Checkpoint
    history: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    anchors: int = 0


def tuple_loss(config: TrainConfig, desc: Tensor, n_tuples: int, p_norm: float) -> Tensor:
    """The triplet loss of ``n_tuples`` tuples of (anchor, positive, negatives...) rows."""
    d = desc.float().view(n_tuples, 2 + config.num_negatives, -1)
    return triplet_loss(config.loss, d[:, 0], d[:, 1], d[:, 2:], margin=config.margin, p=p_norm)


def _noop(done: int, total: int | None = None) -> None:
    return None


@torch.no_grad()
def init_netvlad(model: HybridNet, pool: FramePool, device: torch.device, seed: int) -> None:
    """Centroids of both NetVLAD layers from k-means on trunk features of sampled frames."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(pool), min(_INIT_IMAGES, len(pool)), replace=False)
    rgb, lab = to_tensors(model, pool, np.sort(idx), device)
    for trunk, vlad, x in ((model.rgb_trunk, model.rgb_pool, rgb),
                           (model.sem_trunk, model.sem_pool, model.semantic_input(lab))):
        feats = vlad.local_features(trunk(x))
        flat = feats.permute(0, 2, 3, 1).reshape(-1, feats.shape[1])
        take = torch.from_numpy(rng.choice(flat.shape[0], min(20000, flat.shape[0]), replace=False))
        vlad.init_centroids(flat[take.to(flat.device)].cpu(), seed=seed)


def cpu_has_bf16_units() -> bool:
    """Whether this CPU has bfloat16 matrix units (AMX-BF16 or AVX512-BF16), from /proc/cpuinfo."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool(flags & {"amx_bf16", "avx512_bf16"})
    except OSError:
        return False
    return False


def amp_enabled(mode: str, device: torch.device) -> bool:
    """bf16 autocast for ``mode`` (auto: on CUDA, or on a CPU with bf16 matrix units)."""
    if mode == "off":
        return False
    if mode == "bf16":
        return True
    return device.type == "cuda" or (device.type == "cpu" and cpu_has_bf16_units())


def _same_run(saved: object, config: TrainConfig) -> bool:
    """Whether a resume state fits ``config``; only the epoch count may grow."""
    if not isinstance(saved, dict):
        return False
    ours = config.to_dict()
    return {k: v for k, v in saved.items() if k != "epochs"} == {
        k: v for k, v in ours.items() if k != "epochs"}


def _classes_from_segmenter(config: TrainConfig, seg: Segmenter | None) -> TrainConfig:
    """``config`` with the model's class count taken from its named segmenter's.

    A cluster segmenter (``experiments/train_seg_nordland.py --clusters K``) has K classes, not
    the preset's 12; the semantic branch's class lookup must have as many rows.
    """
    if not config.model.segmenter or not config.model.uses_semantic:
        return config
    if seg is None:
        seg = named_segmenter(config.model.segmenter)
    classes = getattr(seg, "num_classes", None)
    if not isinstance(classes, int) or classes == config.model.num_classes:
        return config
    logger.info("semantic branch: %d classes, those of segmenter %s", classes, config.model.segmenter)
    return replace(config, model=replace(config.model, num_classes=classes))


def read_routes(routes: Sequence[Sequence[str | Path]], config: TrainConfig,
                semantic_source: str, segmenter: Segmenter | None) -> list[list[Traversal]]:
    cfg = config.model
    return [[read_traversal(p, cfg.width, cfg.height, semantic_source=semantic_source,
                            every_n=config.every_n, segmenter=segmenter) for p in route]
            for route in routes]


def check_class_range(model: HybridConfig, pool: FramePool) -> None:
    """Raises UsageError if the pool's class maps hold a class id past ``model``'s classes."""
    if model.uses_semantic and pool.labels.size:
        top = int(pool.labels.max())
        if top >= model.num_classes:
            raise UsageError(f"the training frames' class maps hold class id {top}, but the model "
                             f"has {model.num_classes} classes (0..{model.num_classes - 1}); "
                             "give the segmenter that made them (--segmenter) or labels in its range")


def _resolve_executor(executor: str | Executor, address: str | None) -> tuple[Executor | None, bool]:
    """The executor for the embedding cache (None: in-process) and whether train owns it."""
    if executor == "local" and not address:
        return None, False  # in this process, on the training device: no executor needed
    return resolve_executor(executor, address)


def train(
    routes: Sequence[Sequence[str | Path]],
    out: str | Path,
    config: TrainConfig,
    *,
    semantic_source: str = SEMANTIC_AUTO,
    init_weights: str | Path | None = None,
    resume: bool = False,
    device: str = "cpu",
    progress: ProgressFn = _noop,
    on_epoch: Callable[[EpochStats], None] | None = None,
    traversals: Sequence[Sequence[Traversal]] | None = None,
    executor: str | Executor = "local",
    address: str | None = None,
    time_budget_s: float | None = None,
) -> TrainResult:
    """Train a hybrid model on posed logs and write its checkpoint to ``out`` each epoch.

    ``routes`` groups log paths by route: logs of one route are traversals of the same
    place (positives across them); different routes never give positives. Resumable state
    (optimizer, epoch) lives in ``out`` + ".last"; with ``resume`` training continues from
    it. ``traversals`` (already read) replaces reading ``routes`` (for scripts and tests).

    ``executor`` computes the cached embeddings of every frame that hard negatives are
    mined with (at each epoch start, every ``config.refresh_every`` steps, at each epoch
    end): ``local`` (the default) in this process on ``device``; ``ray`` (joining the
    cluster at ``address``, else a local Ray) or an Executor given here on its workers, on
    CPU, through one session for the run (``PoolEmbedder``). An executor named here is
    closed at the end; one passed in is left open. The optimizer steps stay in this process.

    ``out`` always holds the epoch with the best validation recall so far (the last epoch
    without held-out frames); ``config.patience`` epochs without a better one stop the run.
    ``time_budget_s`` (seconds of this call, reading included) ends the run cleanly: the
    epoch under way stops at the next step, is validated and checkpointed like any other.

    Raises:
        UsageError: no tuple can be mined, a resume state from another config, an unknown
            executor, ``address`` with the local executor, or Ray missing.
        LogReadError: a log cannot be read or has no posed image.
        RuntimeError: an embedding shard failed on a worker (e.g. a Ray actor died).
    """
    ex, owned = _resolve_executor(executor, address)
    with contextlib.ExitStack() as closing:  # the embedding session first, then the executor
        if owned and ex is not None:
            closing.callback(ex.close)
        return _train(routes, out, config, semantic_source=semantic_source,
                      init_weights=init_weights, resume=resume, device=device,
                      progress=progress, on_epoch=on_epoch, traversals=traversals,
                      executor=ex, closing=closing, time_budget_s=time_budget_s)


def _train(
    routes: Sequence[Sequence[str | Path]],
    out: str | Path,
    config: TrainConfig,
    *,
    semantic_source: str,
    init_weights: str | Path | None,
    resume: bool,
    device: str,
    progress: ProgressFn,
    on_epoch: Callable[[EpochStats], None] | None,
    traversals: Sequence[Sequence[Traversal]] | None,
    executor: Executor | None,
    closing: contextlib.ExitStack,
    time_budget_s: float | None = None,
) -> TrainResult:
    t_start = time.perf_counter()
    deadline = None if time_budget_s is None else t_start + time_budget_s
    out = Path(out)
    dev = torch.device(device)
    seg = None
    if traversals is None and semantic_source in (SEMANTIC_AUTO, SEMANTIC_SEGMENTER):
        seg = named_segmenter(config.model.segmenter) if config.model.segmenter else default_segmenter()
    travs = traversals if traversals is not None else read_routes(routes, config, semantic_source, seg)
    config = _classes_from_segmenter(config, seg)
    pool = FramePool(travs, config.val_fraction)
    check_class_range(config.model, pool)
    miner = TupleMiner(pool, config.pos_radius_m, config.max_heading_deg, config.neg_radius_m,
                       config.num_negatives, config.neg_pool)
    logger.info("training on %d frames (%d held out), %d anchors", len(pool),
                int(pool.val.sum()), miner.anchors.size)
    torch.manual_seed(config.seed)
    model = HybridNet(config.model).to(dev)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict[str, Any]] = []
    start_epoch = 0
    best_recall = -1.0
    bad_epochs = 0
    state_file = resume_path(out)
    if resume and state_file.exists():
        payload = read_payload(state_file)
        if not _same_run(payload.get("train_config"), config):
            raise UsageError(f"{state_file}: resume state was made with another training "
                             "config (only --epochs may change); use the same preset and "
                             "options, or drop --resume")
        model.load_state_dict(payload["state_dict"])
        optimizer.load_state_dict(payload["optimizer"])
        start_epoch = int(payload["epoch"])
        history = list(payload.get("history", []))
        best_recall = float(payload.get("best_recall", -1.0))
        bad_epochs = int(payload.get("bad_epochs", 0))
        logger.info("resuming from %s at epoch %d", state_file, start_epoch)
    else:
        if init_weights is not None:
            try:
                load_external_weights(model, read_payload(init_weights))
            except ValueError as err:
                raise DescriptorError(f"{init_weights}: {err}") from err
        else:
            init_netvlad(model, pool, dev, config.seed)
    n_tuples = config.tuples_per_epoch or miner.anchors.size
    steps_per_epoch = (n_tuples + config.batch_tuples - 1) // config.batch_tuples
    total_steps = steps_per_epoch * config.epochs
    done_steps = steps_per_epoch * start_epoch
    p_norm = 1.0 if config.distance == "l1" else 2.0
    if executor is None:
        def embed() -> NDArray[np.float32]:
            return embed_pool(model, pool, dev)
    else:
        embedder = closing.enter_context(PoolEmbedder(executor, pool, config.model))
        logger.info("embedding cache: %d shards on the %s executor", len(embedder.shards),
                    executor.name)

        def embed() -> NDArray[np.float32]:
            return embedder.embed(model)

    use_bf16 = amp_enabled(config.amp, dev)
    logger.info("optimizer steps in %s", "bfloat16 autocast" if use_bf16 else "float32")
    aug_cfg = AugmentConfig() if config.augment else None
    embeddings: NDArray[np.float32] | None = None
    ckpt: Checkpoint | None = None
    stop_reason = ""
    for epoch in range(start_epoch, config.epochs):
        if bad_epochs and config.patience and bad_epochs >= config.patience:
            stop_reason = f"no better validation recall in {bad_epochs} epochs"
            break
        if deadline is not None and time.perf_counter() >= deadline:
            stop_reason = "time budget spent"
            break
        t0 = time.perf_counter()
        if config.hard_neg_after and config.hard_neg_pool and epoch >= config.hard_neg_after:
            if miner.neg_pool != config.hard_neg_pool:
                logger.info("epoch %d on: negatives the hardest among %d candidates",
                            epoch + 1, config.hard_neg_pool)
            miner.neg_pool = config.hard_neg_pool
        rng = np.random.default_rng([config.seed, epoch])
        anchors = rng.choice(miner.anchors, n_tuples, replace=n_tuples > miner.anchors.size)
        if embeddings is None:  # else the previous epoch's final ones: the model is unchanged
            embeddings = embed()
        model.train()
        losses: list[float] = []
        cut_short = False
        for step in range(steps_per_epoch):
            if deadline is not None and time.perf_counter() >= deadline:
                cut_short = True
                break
            if step and config.refresh_every and step % config.refresh_every == 0:
                embeddings = embed()
            batch = anchors[step * config.batch_tuples:(step + 1) * config.batch_tuples]
            tuples = [miner.mine(int(a), embeddings, rng) for a in batch]
            index = np.array([i for t in tuples for i in (t.anchor, t.positive, *t.negatives)],
                             dtype=np.int64)
            images = pool.images[index]
            if aug_cfg is not None:
                images = augment_batch(images, rng, aug_cfg)
            rgb, lab = batch_tensors(model.config, images, pool.labels[index], dev)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=use_bf16):
                desc, v_rgb, v_sem = model.forward_branches(rgb, lab)
            loss = tuple_loss(config, desc, len(tuples), p_norm)
            if config.branch_loss > 0.0:
                # Each weighted branch's own NetVLAD vector also gets the triplet loss, so
                # neither branch leans on the other to separate places (gradient blending).
                for vec, used in zip((v_rgb, v_sem), model.active_branches(), strict=True):
                    if used:
                        loss = loss + config.branch_loss * tuple_loss(config, vec, len(tuples), p_norm)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
            done_steps += 1
            progress(done_steps, total_steps)
        if cut_short and not losses:
            stop_reason = "time budget spent"
            break
        embeddings = embed()
        per_route = validation_recall_by_route(pool, embeddings)
        n_val = sum(n for _, n in per_route.values())
        recall = sum(h for h, _ in per_route.values()) / n_val if n_val else float("nan")
        logger.info("validation recall@1 per route: %s", ", ".join(
            f"route {r}: {h / n:.3f} ({n})" for r, (h, n) in per_route.items()))
        stats = EpochStats(epoch + 1, float(np.mean(losses)) if losses else float("nan"), recall,
                           n_val, time.perf_counter() - t0, len(losses) * config.batch_tuples)
        history.append(stats.as_dict())
        logger.info("epoch %d: loss %.4f, val recall@1 %.3f (%d queries), %.0f s%s", stats.epoch,
                    stats.loss, recall, n_val, stats.seconds,
                    " (cut short by the time budget)" if cut_short else "")
        last = make_checkpoint(model, epoch + 1, history, config.to_dict())
        # Without held-out frames recall is nan: every epoch counts as the best so far.
        better = not recall <= best_recall
        if better:
            best_recall = recall if recall == recall else best_recall
            bad_epochs = 0
            ckpt = last
            save_checkpoint(out, ckpt)
        else:
            bad_epochs += 1
            if config.lr_drop_after and bad_epochs % config.lr_drop_after == 0:
                for group in optimizer.param_groups:
                    group["lr"] *= config.lr_drop_factor
                logger.info("%d epochs without a better validation recall: learning rate %.2e",
                            bad_epochs, optimizer.param_groups[0]["lr"])
        save_checkpoint(state_file, last, {"optimizer": optimizer.state_dict(),
                                           "train_config": config.to_dict(),
                                           "best_recall": best_recall, "bad_epochs": bad_epochs})
        if on_epoch is not None:
            on_epoch(stats)
        if cut_short:
            stop_reason = "time budget spent"
            break
    if stop_reason:
        logger.info("stopping: %s; %s holds the best epoch (val recall@1 %.3f)", stop_reason,
                    out, best_recall)
    if ckpt is None:
        if out.exists() and start_epoch > 0:
            ckpt = load_checkpoint(out)
        else:
            ckpt = make_checkpoint(model, start_epoch, history, config.to_dict())
            save_checkpoint(out, ckpt)
    return TrainResult(out, ckpt, history, len(pool), int(miner.anchors.size))
