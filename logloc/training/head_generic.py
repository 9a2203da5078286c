"""The two-stage hybrid on the generic mix: a bank of augmented view pairs, branches and heads trained on it.

``head_stage`` trains the paper's head on posed routes (triplets mined per route). The
generic descriptor (``training.generic``) has no routes: its mix draws positive pairs
from Nordland, synthetic worlds and CamVid views, with in-batch negatives. This module is
the head stage for that mix. ``make_bank`` draws batches of positive pairs the way
``train_generic`` does (one source per batch by weight, ``pairs`` pairs, one fleet-
augmented view each at the source's jittered aspect ratio) and segments every view with
each given segmenter once, so that the semantic input is what the segmenter says about the
view the network sees. ``train_branch`` trains one branch model (RGB-only, lambda1 1, or
semantic-only, lambda1 0) on the bank with the generic loss (symmetric InfoNCE on the
descriptor and on the branch's NetVLAD vector); ``train_bank_head`` trains a fresh head
on the frozen fused vectors of two branch models (their vectors computed once per view),
the head's checkpoint chosen on held-apart bank batches (the untrained head counts), never
on a validation set that is reported.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from logloc.errors import UsageError
from logloc.io.atomic import atomic_path
from logloc.models.fusion import fuse
from logloc.models.head import HybridHead
from logloc.models.hybrid import HybridNet
from logloc.models.preprocess import input_size, label_tensor, rgb_tensor

from .generic import GenericConfig, _views, info_nce, init_centroids, negative_block, pair_step
from .sources import Image, Source

logger = logging.getLogger(__name__)

Segment = Callable[[Sequence[Image]], list[NDArray[np.uint8]]]
_BATCH = 32


@dataclass
class ViewBatch:
    """2 x n views of n positive pairs (all a's, then all b's) at one size, one source."""

    rgb: NDArray[np.uint8]  # (2n, h, w, 3)
    groups: NDArray[np.int64]  # (n,)
    positions: NDArray[np.float64]  # (n,)
    neg_span: float
    source: str
    labels: dict[str, NDArray[np.uint8]] = field(default_factory=dict)  # name -> (2n, h, w)

    @property
    def pairs(self) -> int:
        return int(self.groups.size)

    def block(self) -> Tensor:
        return negative_block(self.groups, self.positions, self.neg_span)


def make_bank(sources: Sequence[Source], weights: Sequence[float], batches: int,
              cfg: GenericConfig, segmenters: Mapping[str, Segment], seed: int) -> list[ViewBatch]:
    """``batches`` batches drawn as ``train_generic`` draws a step's, each view segmented by
    every segmenter (name -> callable)."""
    if not sources or batches < 1:
        raise UsageError("a view bank needs at least one source and one batch")
    p = np.asarray(weights or [1.0] * len(sources), dtype=np.float64)
    if p.size != len(sources):
        raise UsageError(f"{p.size} source weights for {len(sources)} sources")
    p = p / p.sum()
    rng = np.random.default_rng(seed)
    bank: list[ViewBatch] = []
    for k in range(batches):
        source = sources[int(rng.choice(len(sources), p=p))]
        views, groups, positions, _ = _views(source, cfg, rng)
        batch = ViewBatch(np.stack(views), groups, positions, float(source.neg_span), source.name)
        for name, seg in segmenters.items():
            batch.labels[name] = np.stack(seg(views)).astype(np.uint8)
        bank.append(batch)
        if (k + 1) % 8 == 0:
            logger.info("view bank: %d of %d batches", k + 1, batches)
    return bank


def save_bank(path: str | Path, bank: Sequence[ViewBatch]) -> None:
    """The bank as one .npz (written atomically)."""
    arrays: dict[str, Any] = {"n": np.array(len(bank))}
    for k, b in enumerate(bank):
        arrays[f"{k}_rgb"], arrays[f"{k}_groups"], arrays[f"{k}_positions"] = b.rgb, b.groups, b.positions
        arrays[f"{k}_meta"] = np.array([b.source, repr(b.neg_span), ",".join(b.labels)])
        for name, lab in b.labels.items():
            arrays[f"{k}_lab_{name}"] = lab
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_bank(path: str | Path) -> list[ViewBatch]:
    with np.load(path) as z:
        bank = []
        for k in range(int(z["n"])):
            source, span, names = (str(v) for v in z[f"{k}_meta"])
            labels = {n: z[f"{k}_lab_{n}"] for n in names.split(",") if n}
            bank.append(ViewBatch(z[f"{k}_rgb"], z[f"{k}_groups"], z[f"{k}_positions"],
                                  float(span), source, labels))
    return bank


def _inputs(model: HybridNet, batch: ViewBatch, labels: str | None,
            rows: slice | NDArray[np.int64] = slice(None)) -> tuple[Tensor | None, Tensor | None]:
    h, w = batch.rgb.shape[1:3]
    if labels is None:
        return rgb_tensor(batch.rgb[rows], w, h), None
    if labels not in batch.labels:
        raise UsageError(f"the view bank has no labels from segmenter {labels!r}")
    return None, label_tensor(batch.labels[labels][rows], w, h)


@torch.no_grad()
def _init_semantic_centroids(model: HybridNet, bank: Sequence[ViewBatch], labels: str,
                             rng: np.random.Generator) -> None:
    feats = []
    for b in bank[:8]:
        _, lab = _inputs(model, b, labels, np.arange(min(24, b.rgb.shape[0])))
        assert lab is not None
        f = model.sem_pool.local_features(model.sem_trunk(model.semantic_input(lab)))
        feats.append(f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]))
    flat = torch.cat(feats)
    take = torch.from_numpy(rng.choice(flat.shape[0], min(30000, flat.shape[0]), replace=False))
    model.sem_pool.init_centroids(flat[take], seed=0)


class _BankSource(Source):
    """The bank's images as a source for ``init_centroids`` (k-means of trunk features)."""

    def __init__(self, bank: Sequence[ViewBatch]) -> None:
        self.bank = bank
        self.name = "bank"

    def sample_images(self, n: int, rng: np.random.Generator) -> list[Image]:
        out: list[Image] = []
        for b in self.bank[:8]:
            out += list(b.rgb[:max(1, n // 8)])
        return out[:n]


@dataclass
class BranchRun:
    steps: int
    trained_s: float
    losses: list[float]


def train_branch(model: HybridNet, bank: Sequence[ViewBatch], *, labels: str | None,
                 budget_s: float, cfg: GenericConfig) -> BranchRun:
    """Train ``model`` (from scratch: NetVLAD centroids by k-means on the bank) for
    ``budget_s`` seconds of steps on the bank, one batch a step in a seeded random order:
    RGB-only (``labels`` None; lambda1 must be 1) or semantic-only on the bank's labels of
    segmenter ``labels`` (lambda1 must be 0). ``cfg``: lr, its cosine floor, temperature,
    branch loss, seed."""
    lam = model.config.lambda1
    if (labels is None and lam != 1.0) or (labels is not None and lam != 0.0):
        raise UsageError(f"train_branch trains one branch: lambda1 1 for RGB, 0 for semantic (got {lam:g})")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if labels is None:
        init_centroids(model, [_BankSource(bank)], rng)
    else:
        _init_semantic_centroids(model, bank, labels, rng)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    model.train()
    steps, trained_s, losses = 0, 0.0, []
    order: list[int] = []
    while trained_s < budget_s:
        t0 = time.perf_counter()
        progress = min(1.0, trained_s / budget_s)
        rate = cfg.lr * (cfg.lr_floor + (1 - cfg.lr_floor) * 0.5 * (1 + np.cos(np.pi * progress)))
        for group in optimizer.param_groups:
            group["lr"] = float(rate)
        if not order:
            order = list(rng.permutation(len(bank)))
        batch = bank[order.pop()]
        rgb, lab = _inputs(model, batch, labels)
        desc, v_rgb, v_sem = model.forward_branches(rgb, lab)
        branch = v_rgb if labels is None else v_sem
        losses.append(pair_step(model, optimizer, desc, branch, batch.block(), batch.pairs, cfg))
        steps += 1
        trained_s += time.perf_counter() - t0
        if steps % 50 == 0:
            logger.info("branch step %d: loss %.3f (last 50), %.0f s", steps,
                        float(np.mean(losses[-50:])), trained_s)
    model.eval()
    return BranchRun(steps, trained_s, losses)


@torch.no_grad()
def bank_vectors(model: HybridNet, bank: Sequence[ViewBatch], labels: str | None) -> list[Tensor]:
    """Per bank batch, (2n, 16K) vectors of ``model``'s RGB branch (``labels`` None) or its
    semantic branch on the bank's labels of segmenter ``labels``."""
    model.eval()
    out = []
    for b in bank:
        rgb, lab = _inputs(model, b, labels)
        v_rgb, v_sem = model.branches(rgb, lab)
        out.append((v_rgb if labels is None else v_sem).float())
    return out


@torch.no_grad()
def image_branch_vectors(model: HybridNet, images: Sequence[Image],
                         labels: Sequence[NDArray[np.uint8]] | None = None) -> Tensor:
    """(N, 16K) vectors of images of any sizes, each at its aspect-kept input size (as the
    hybrid method describes): the RGB branch, or with ``labels`` (class ids at each image's
    own size) the semantic branch."""
    model.eval()
    cfg = model.config
    out = torch.zeros(len(images), model.branch_dim)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, im in enumerate(images):
        groups.setdefault(input_size(im.shape[0], im.shape[1], cfg.width, cfg.height), []).append(i)
    for (w, h), idx in groups.items():
        for lo in range(0, len(idx), _BATCH):
            part = idx[lo:lo + _BATCH]
            if labels is None:
                v, _ = model.branches(rgb_tensor([images[i] for i in part], w, h), None)
            else:
                _, v = model.branches(None, label_tensor([labels[i] for i in part], w, h))
            out[part] = v.float()
    return out


def head_embed(head: HybridHead, first: Tensor, second: Tensor, lambda1: float,
               fusion: str) -> NDArray[np.float32]:
    """Descriptors of fused branch vectors under ``head`` (eval mode)."""
    head.eval()
    fused = fuse(first, second, lambda1, fusion).float()
    with torch.no_grad():
        return torch.cat([head(fused[i:i + 512]) for i in range(0, len(fused), 512)]).numpy()


def pair_recall(desc: Sequence[NDArray[np.float32]], bank: Sequence[ViewBatch]) -> float:
    """Recall@1 (L1) of each view's partner among all other-side views of the given batches
    (``desc[k]`` the (2n, D) descriptors of ``bank[k]``); within a batch, views of places
    closer than its negative span count as right too."""
    a = np.concatenate([d[:b.pairs] for d, b in zip(desc, bank, strict=True)])
    bb = np.concatenate([d[b.pairs:] for d, b in zip(desc, bank, strict=True)])
    right = np.zeros((a.shape[0], a.shape[0]), dtype=bool)
    lo = 0
    for b in bank:
        n = b.pairs
        right[lo:lo + n, lo:lo + n] = b.block().numpy() | np.eye(n, dtype=bool)
        lo += n
    hits = 0
    for i in range(a.shape[0]):
        hits += bool(right[i, int(np.argmin(np.abs(bb - a[i]).sum(axis=1)))])
    return hits / a.shape[0]


@dataclass
class HeadRun:
    head: HybridHead
    history: list[dict[str, Any]]
    best_step: int  # 0: the head as initialised


def train_bank_head(first: Sequence[Tensor], second: Sequence[Tensor], bank: Sequence[ViewBatch],
                    train: Sequence[int], held: Sequence[int], *, lambda1: float, fusion: str,
                    kind: str, out_dim: int, budget_s: float, lr: float, temperature: float,
                    seed: int, check_every: int = 60) -> HeadRun:
    """A fresh head (``seed``) trained with InfoNCE on fused frozen vectors (``first`` in the
    RGB slot, ``second`` in the semantic one, per bank batch) of the ``train`` batches for
    ``budget_s`` seconds; every ``check_every`` steps (and at the start and the end) scored
    by ``pair_recall`` on the ``held`` batches, the best kept."""
    if not train or not held:
        raise UsageError("the bank head stage needs training batches and held-apart batches")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    head = HybridHead(first[0].shape[1], 1, out_dim, kind=kind)
    optimizer = torch.optim.Adam(head.parameters(), lr=lr)
    held_bank = [bank[k] for k in held]

    def score() -> float:
        return pair_recall([head_embed(head, first[k], second[k], lambda1, fusion) for k in held],
                           held_bank)

    best = score()
    best_state, best_step, steps, spent = copy.deepcopy(head.state_dict()), 0, 0, 0.0
    history: list[dict[str, Any]] = [{"step": 0, "held_recall": best, "loss": float("nan")}]
    losses: list[float] = []
    order: list[int] = []
    while spent < budget_s:
        t0 = time.perf_counter()
        if not order:
            order = [int(train[i]) for i in rng.permutation(len(train))]
        k = order.pop()
        head.train()
        desc = head(fuse(first[k], second[k], lambda1, fusion))
        n = bank[k].pairs
        loss = info_nce(desc[:n], desc[n:], bank[k].block(), temperature)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
        steps += 1
        spent += time.perf_counter() - t0
        if steps % check_every == 0 or spent >= budget_s:
            recall = score()
            history.append({"step": steps, "held_recall": recall, "loss": float(np.mean(losses))})
            losses = []
            if recall > best:
                best, best_state, best_step = recall, copy.deepcopy(head.state_dict()), steps
    head.load_state_dict(best_state)
    head.eval()
    logger.info("bank head lambda1 %g seed %d: %d steps, best held-apart recall %.3f at step %d",
                lambda1, seed, steps, best, best_step)
    return HeadRun(head, history, best_step)
