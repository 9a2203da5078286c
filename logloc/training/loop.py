"""The training loop: tuple batches, hard-negative refresh, per-epoch validation, checkpoints."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from logloc.errors import DescriptorError, UsageError
from logloc.models.hybrid import HybridNet, load_external_weights
from logloc.models.losses import triplet_loss

from .checkpoint import (
    Checkpoint,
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
from .mining import FramePool, TupleMiner

logger = logging.getLogger(__name__)

ProgressFn = Callable[[int, int | None], None]
RECALL_RADIUS_M = 25.0
_EMBED_BATCH = 64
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


def _noop(done: int, total: int | None = None) -> None:
    return None


def _to_tensors(model: HybridNet, pool: FramePool, index: NDArray[np.int64],
                device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    from logloc.models.preprocess import label_tensor, rgb_tensor

    cfg = model.config
    rgb = rgb_tensor(pool.images[index], cfg.width, cfg.height).to(device)
    lab = label_tensor(pool.labels[index], cfg.width, cfg.height).to(device)
    return rgb, lab


@torch.no_grad()
def embed_pool(model: HybridNet, pool: FramePool, device: torch.device,
               index: NDArray[np.int64] | None = None) -> NDArray[np.float32]:
    """Descriptors of the pool's frames (all, or ``index``), in eval mode."""
    was_training = model.training
    model.eval()
    idx = np.arange(len(pool)) if index is None else index
    out = np.empty((idx.size, model.config.out_dim), dtype=np.float32)
    for start in range(0, idx.size, _EMBED_BATCH):
        part = idx[start:start + _EMBED_BATCH]
        rgb, lab = _to_tensors(model, pool, part, device)
        out[start:start + part.size] = model(rgb, lab).cpu().numpy()
    model.train(was_training)
    return out


def validation_recall(pool: FramePool, embeddings: NDArray[np.float32],
                      radius_m: float = RECALL_RADIUS_M) -> tuple[float, int]:
    """Recall@1 (L1) of held-out frames of later traversals against each route's first
    traversal (all its frames); without held-out frames, of every later-traversal frame."""
    hits = 0
    total = 0
    use_val = bool(pool.val.any())
    for r in np.unique(pool.route):
        travs = np.unique(pool.trav[pool.route == r])
        if travs.size < 2:
            continue
        db = np.flatnonzero(pool.trav == travs[0])
        q_mask = (pool.route == r) & (pool.trav != travs[0])
        if use_val:
            q_mask &= pool.val
        for q in np.flatnonzero(q_mask):
            best = db[np.argmin(np.abs(embeddings[db] - embeddings[q]).sum(axis=1))]
            total += 1
            hits += int(np.linalg.norm(pool.centres[best] - pool.centres[q]) <= radius_m)
    return (hits / total if total else float("nan")), total


@torch.no_grad()
def init_netvlad(model: HybridNet, pool: FramePool, device: torch.device, seed: int) -> None:
    """Centroids of both NetVLAD layers from k-means on trunk features of sampled frames."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(pool), min(_INIT_IMAGES, len(pool)), replace=False)
    rgb, lab = _to_tensors(model, pool, np.sort(idx), device)
    for trunk, vlad, x in ((model.rgb_trunk, model.rgb_pool, rgb),
                           (model.sem_trunk, model.sem_pool, model.semantic_input(lab))):
        feats = trunk(x)
        flat = feats.permute(0, 2, 3, 1).reshape(-1, feats.shape[1])
        take = torch.from_numpy(rng.choice(flat.shape[0], min(20000, flat.shape[0]), replace=False))
        vlad.init_centroids(flat[take.to(flat.device)].cpu(), seed=seed)


def _same_run(saved: object, config: TrainConfig) -> bool:
    """Whether a resume state fits ``config``; only the epoch count may grow."""
    if not isinstance(saved, dict):
        return False
    ours = config.to_dict()
    return {k: v for k, v in saved.items() if k != "epochs"} == {
        k: v for k, v in ours.items() if k != "epochs"}


def read_routes(routes: Sequence[Sequence[str | Path]], config: TrainConfig,
                semantic_source: str, segmenter: Segmenter | None) -> list[list[Traversal]]:
    cfg = config.model
    return [[read_traversal(p, cfg.width, cfg.height, semantic_source=semantic_source,
                            every_n=config.every_n, segmenter=segmenter) for p in route]
            for route in routes]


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
) -> TrainResult:
    """Train a hybrid model on posed logs and write its checkpoint to ``out`` each epoch.

    ``routes`` groups log paths by route: logs of one route are traversals of the same
    place (positives across them); different routes never give positives. Resumable state
    (optimizer, epoch) lives in ``out`` + ".last"; with ``resume`` training continues from
    it. ``traversals`` (already read) replaces reading ``routes`` (for scripts and tests).

    Raises:
        UsageError: no tuple can be mined, or a resume state from another config.
        LogReadError: a log cannot be read or has no posed image.
    """
    out = Path(out)
    dev = torch.device(device)
    seg = None
    if traversals is None and semantic_source in (SEMANTIC_AUTO, SEMANTIC_SEGMENTER):
        seg = default_segmenter()
    travs = traversals if traversals is not None else read_routes(routes, config, semantic_source, seg)
    pool = FramePool(travs, config.val_fraction)
    miner = TupleMiner(pool, config.pos_radius_m, config.max_heading_deg, config.neg_radius_m,
                       config.num_negatives, config.neg_pool)
    logger.info("training on %d frames (%d held out), %d anchors", len(pool),
                int(pool.val.sum()), miner.anchors.size)
    torch.manual_seed(config.seed)
    model = HybridNet(config.model).to(dev)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict[str, Any]] = []
    start_epoch = 0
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
    embeddings: NDArray[np.float32] | None = None
    for epoch in range(start_epoch, config.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, epoch])
        anchors = rng.choice(miner.anchors, n_tuples, replace=n_tuples > miner.anchors.size)
        if embeddings is None:  # else the previous epoch's final ones: the model is unchanged
            embeddings = embed_pool(model, pool, dev)
        model.train()
        losses: list[float] = []
        for step in range(steps_per_epoch):
            if step and config.refresh_every and step % config.refresh_every == 0:
                embeddings = embed_pool(model, pool, dev)
            batch = anchors[step * config.batch_tuples:(step + 1) * config.batch_tuples]
            tuples = [miner.mine(int(a), embeddings, rng) for a in batch]
            index = np.array([i for t in tuples for i in (t.anchor, t.positive, *t.negatives)],
                             dtype=np.int64)
            rgb, lab = _to_tensors(model, pool, index, dev)
            desc = model(rgb, lab).view(len(tuples), 2 + config.num_negatives, -1)
            loss = triplet_loss(config.loss, desc[:, 0], desc[:, 1], desc[:, 2:],
                                margin=config.margin, p=p_norm)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
            done_steps += 1
            progress(done_steps, total_steps)
        embeddings = embed_pool(model, pool, dev)
        recall, n_val = validation_recall(pool, embeddings)
        stats = EpochStats(epoch + 1, float(np.mean(losses)) if losses else float("nan"), recall,
                           n_val, time.perf_counter() - t0, int(anchors.size))
        history.append(stats.as_dict())
        logger.info("epoch %d: loss %.4f, val recall@1 %.3f (%d queries), %.0f s", stats.epoch,
                    stats.loss, recall, n_val, stats.seconds)
        ckpt = make_checkpoint(model, epoch + 1, history, config.to_dict())
        save_checkpoint(out, ckpt)
        save_checkpoint(state_file, ckpt, {"optimizer": optimizer.state_dict(),
                                           "train_config": config.to_dict()})
        if on_epoch is not None:
            on_epoch(stats)
    if config.epochs == 0 or start_epoch >= config.epochs:
        ckpt = make_checkpoint(model, start_epoch, history, config.to_dict())
        save_checkpoint(out, ckpt)
    return TrainResult(out, ckpt, history, len(pool), int(miner.anchors.size))
