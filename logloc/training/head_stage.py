"""The paper's two-stage hybrid: branches trained apart, then only the head on their fusion.

The hybrid descriptor's paper trains each branch (RGB, semantic) as a NetVLAD model of its
own, then fuses their frozen 16K vectors with lambda1 / lambda2 and trains the 3-conv + 2-FC
head on the fused vector with the triplet loss. ``compose`` builds that model from an
RGB-branch checkpoint and a semantic-branch checkpoint of the same layout; ``train_head``
trains its head on branch vectors computed once per frame (the trunks are frozen, so the
vectors do not change), with hard negatives mined on the head's output, validation recall
per epoch on the pool's held-out frames and the best epoch kept: the head as initialised
(epoch 0) counts as a candidate, so a head whose training only loses validation recall is
never kept over it.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from logloc.errors import UsageError
from logloc.models.checkpoint import named_segmenter
from logloc.models.fusion import fuse
from logloc.models.head import HybridHead
from logloc.models.hybrid import HybridNet
from logloc.models.preprocess import label_tensor, rgb_tensor

from .checkpoint import Checkpoint, load_checkpoint, make_checkpoint, save_checkpoint
from .config import TrainConfig
from .data import default_segmenter
from .embed import EMBED_BATCH, validation_recall
from .loop import check_class_range, read_routes, tuple_loss
from .mining import FramePool, TupleMiner

logger = logging.getLogger(__name__)

_RGB_PARTS = ("rgb_trunk.", "rgb_pool.")
_SEM_PARTS = ("sem_trunk.", "sem_pool.", "sem_embed.")


def compose(rgb: HybridNet, semantic: HybridNet, lambda1: float, seed: int = 0) -> HybridNet:
    """A model of ``rgb``'s layout at ``lambda1``: ``rgb``'s RGB branch, ``semantic``'s
    semantic branch (its class embedding and segmenter too) and a freshly initialised head
    (``seed``).

    Raises:
        UsageError: the two models differ in layout (anything but lambda1 and the segmenter).
    """
    a, b = rgb.config, semantic.config
    if replace(a, lambda1=0.0, segmenter="") != replace(b, lambda1=0.0, segmenter=""):
        raise UsageError("the RGB and the semantic branch models must have the same layout "
                         "(preset and model options) apart from lambda1")
    torch.manual_seed(seed)
    model = HybridNet(replace(a, lambda1=lambda1, segmenter=b.segmenter))
    state = model.state_dict()
    for key, value in rgb.state_dict().items():
        if key.startswith(_RGB_PARTS):
            state[key] = value.clone()
    for key, value in semantic.state_dict().items():
        if key.startswith(_SEM_PARTS):
            state[key] = value.clone()
    model.load_state_dict(state)
    return model


def branch_vectors(model: HybridNet, pool: FramePool, device: torch.device) -> tuple[Tensor, Tensor]:
    """(N, 16K) RGB and semantic NetVLAD vectors of every pool frame (eval mode, no
    augmentation); a branch with weight 0 is zeros."""
    return image_vectors(model, pool.images, device, pool.labels)


@torch.no_grad()
def image_vectors(model: HybridNet, images: Sequence[NDArray[np.uint8]] | NDArray[np.uint8],
                  device: torch.device,
                  labels: Sequence[NDArray[np.uint8]] | NDArray[np.uint8] | None = None,
                  ) -> tuple[Tensor, Tensor]:
    """(N, 16K) RGB and semantic vectors of images (eval mode), preprocessed as
    ``HybridDescriptor.describe`` does (resized to the model's input); a branch with weight
    0, or the semantic one without ``labels``, is zeros."""

    model.eval()
    cfg = model.config
    rgb_out, sem_out = [], []
    for lo in range(0, len(images), EMBED_BATCH):
        part = images[lo:lo + EMBED_BATCH]
        rgb = rgb_tensor(part, cfg.width, cfg.height).to(device)
        lab = None
        if labels is not None:
            lab = label_tensor(labels[lo:lo + EMBED_BATCH], cfg.width, cfg.height).to(device)
        v_rgb, v_sem = model.branches(rgb, lab)
        rgb_out.append(v_rgb.float().cpu())
        sem_out.append(v_sem.float().cpu())
    return torch.cat(rgb_out), torch.cat(sem_out)


def head_descriptors(model: HybridNet, first: Tensor, second: Tensor) -> NDArray[np.float32]:
    """``model``'s descriptors of given branch vectors: ``first`` in the RGB slot, ``second``
    in the semantic one, fused at the model's lambda1. With a second RGB model's vectors in
    the semantic slot this is the ensembling control of the two-stage table: what a second
    branch's training gives without any semantics."""
    fused = fuse(first, second, model.config.lambda1, model.config.fusion).float()
    return _embed(model.head.to("cpu"), fused)


@dataclass
class HeadResult:
    checkpoint: Checkpoint
    history: list[dict[str, Any]]
    best_epoch: int  # 0: the head as initialised


def _embed(head: HybridHead, fused: Tensor) -> NDArray[np.float32]:
    head.eval()
    with torch.no_grad():
        return torch.cat([head(fused[i:i + 1024]) for i in range(0, len(fused), 1024)]).numpy()


def _val(pool: FramePool, emb: NDArray[np.float32]) -> float:
    return validation_recall(pool, emb)[0]


def train_head(model: HybridNet, pool: FramePool, config: TrainConfig, *,
               device: str = "cpu", time_budget_s: float | None = None,
               vectors: tuple[Tensor, Tensor] | None = None) -> HeadResult:
    """Train ``model``'s head alone on the fused branch vectors of ``pool``'s frames.

    ``config`` gives the tuples (radii, negatives, ``hard_neg_pool`` candidates), the loss,
    the learning rate, ``epochs`` of ``tuples_per_epoch`` and ``patience``; ``vectors``
    (from ``branch_vectors``) saves computing them again for another lambda1. Returns the
    model with the head of the best validation epoch (in ``model`` as well).

    Raises:
        UsageError: the pool has no held-out frames to choose the epoch on, or no tuple.
    """
    t_start = time.perf_counter()
    if not pool.val.any():
        raise UsageError("the head stage picks its epoch on held-out frames: give val_fraction > 0")
    dev = torch.device(device)
    v_rgb, v_sem = vectors if vectors is not None else branch_vectors(model, pool, dev)
    fused = fuse(v_rgb, v_sem, model.config.lambda1, model.config.fusion).float()
    negatives = config.hard_neg_pool or config.neg_pool
    miner = TupleMiner(pool, config.pos_radius_m, config.max_heading_deg, config.neg_radius_m,
                       config.num_negatives, negatives)
    head = model.head.to("cpu")
    for p in model.parameters():
        p.requires_grad_(False)
    for p in head.parameters():
        p.requires_grad_(True)
    optimizer = torch.optim.Adam(head.parameters(), lr=config.lr)
    p_norm = 1.0 if config.distance == "l1" else 2.0
    emb = _embed(head, fused)
    best = _val(pool, emb)
    best_state = copy.deepcopy(head.state_dict())
    best_epoch = 0
    history: list[dict[str, Any]] = [{"epoch": 0, "loss": float("nan"), "val_recall_at_1": best,
                                      "tuples": 0, "seconds": time.perf_counter() - t_start}]
    logger.info("head stage, lambda1 %g: initial head val recall@1 %.3f", model.config.lambda1, best)
    n_tuples = config.tuples_per_epoch or miner.anchors.size
    bad = 0
    for epoch in range(1, config.epochs + 1):
        if time_budget_s is not None and time.perf_counter() - t_start >= time_budget_s:
            break
        if config.patience and bad >= config.patience:
            break
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, epoch])
        anchors = rng.choice(miner.anchors, n_tuples, replace=n_tuples > miner.anchors.size)
        head.train()
        losses = []
        for lo in range(0, n_tuples, config.batch_tuples):
            if time_budget_s is not None and time.perf_counter() - t_start >= time_budget_s:
                break
            tuples = [miner.mine(int(a), emb, rng) for a in anchors[lo:lo + config.batch_tuples]]
            index = torch.tensor([i for t in tuples for i in (t.anchor, t.positive, *t.negatives)])
            loss = tuple_loss(config, head(fused[index]), len(tuples), p_norm)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
        emb = _embed(head, fused)
        recall = _val(pool, emb)
        history.append({"epoch": epoch, "loss": float(np.mean(losses)) if losses else float("nan"),
                        "val_recall_at_1": recall, "tuples": len(losses) * config.batch_tuples,
                        "seconds": time.perf_counter() - t0})
        logger.info("head stage epoch %d: loss %.4f, val recall@1 %.3f", epoch,
                    history[-1]["loss"], recall)
        if recall > best:
            best, best_state, best_epoch, bad = recall, copy.deepcopy(head.state_dict()), epoch, 0
        else:
            bad += 1
    head.load_state_dict(best_state)
    model.head = head.to(dev)
    for p in model.parameters():
        p.requires_grad_(True)
    train = {**config.to_dict(), "stage": "head", "best_epoch": best_epoch}
    return HeadResult(make_checkpoint(model, best_epoch, history, train), history, best_epoch)


def train_composed(routes: Sequence[Sequence[str | Path]], out: str | Path, rgb_path: str | Path,
                   semantic_path: str | Path, lambda1: float, config: TrainConfig, *,
                   semantic_source: str = "auto", device: str = "cpu",
                   time_budget_s: float | None = None) -> HeadResult:
    """The two-stage recipe on posed logs: ``rgb_path``'s RGB branch and ``semantic_path``'s
    semantic branch (its segmenter too) frozen, a fresh head trained on their fusion at
    ``lambda1`` (``train_head``), the model written atomically to ``out``.

    ``routes`` group the logs as ``train`` does; ``config`` gives the tuples, the loss and
    the epochs (its model layout is the two models'); ``time_budget_s`` counts from this
    call, reading included.

    Raises:
        UsageError: lambda1 outside (0, 1), a model without the branch it is to give, models
            of different layouts, class ids past the semantic model's classes, no tuple.
        DescriptorError: a model file is missing or not a logloc checkpoint.
        LogReadError: a log cannot be read or has no posed image.
    """


    t_start = time.perf_counter()
    if not 0.0 < lambda1 < 1.0:
        raise UsageError(f"a composed model mixes both branches: lambda1 must be in (0, 1), got {lambda1:g}")
    rgb = load_checkpoint(rgb_path).build()
    semantic = load_checkpoint(semantic_path).build()
    if rgb.config.lambda1 == 0.0:
        raise UsageError(f"{rgb_path}: a semantic-only model (lambda1 0) has no trained RGB branch")
    if semantic.config.lambda1 == 1.0:
        raise UsageError(f"{semantic_path}: an RGB-only model (lambda1 1) has no trained semantic branch")
    model = compose(rgb, semantic, lambda1, seed=config.seed)
    config = replace(config, model=model.config)
    seg = None
    if semantic_source in ("auto", "segmenter"):
        seg = named_segmenter(model.config.segmenter) if model.config.segmenter else default_segmenter()
    pool = FramePool(read_routes(routes, config, semantic_source, seg), config.val_fraction)
    check_class_range(model.config, pool)
    budget = None if time_budget_s is None else max(0.0, time_budget_s - (time.perf_counter() - t_start))
    result = train_head(model.to(device), pool, config, device=device, time_budget_s=budget)
    save_checkpoint(out, result.checkpoint)
    logger.info("composed model (lambda1 %g) written to %s: head epoch %d of %d", lambda1, out,
                result.best_epoch, len(result.history) - 1)
    return result
