"""Training a generic descriptor on a mix of sources: augmented positive pairs, in-batch negatives.

The loop of the shipped default hybrid (``scripts/train_default_hybrid.py``) and of
fine-tuning it on a user's posed logs (``logloc train --finetune``). Unlike
``training.loop`` (triplets mined per route against an embedding cache), every step
draws one source of the mix (by weight), ``pairs`` positive pairs from it, one
augmented view each (``augment.fleet_view``, at one input size with the source's aspect
ratio, jittered), and trains with a symmetric InfoNCE loss: each view must pick its own
partner among all views of the other side of the batch. The views of places closer than
the source's ``neg_span`` are masked, never negatives. The same loss is put on the
RGB branch's NetVLAD vector (``branch_loss``), as the ``cpu`` preset does.

Checkpoints: every ``eval_every_s`` seconds of training the model is scored on the
validation sets (recall@1, L1, their mean); the best so far is written to ``out``.
Every ``save_every_s`` seconds (and at the end) the resumable state is written to
``out`` + ".state": calling ``train_generic`` again with the same config continues it,
budget included (the seconds already trained count).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor

from logloc.errors import UsageError
from logloc.models.checkpoint import Checkpoint, make_checkpoint, read_payload, save_checkpoint
from logloc.models.hybrid import RESIZE_KEEP, HybridConfig, HybridNet
from logloc.models.preprocess import input_size, keep_aspect_batches, rgb_tensor

from .augment import FleetAugmentConfig, fleet_view
from .sources import Image, Source, ValSet

logger = logging.getLogger(__name__)

STATE_SUFFIX = ".state"
_EMBED_BATCH = 32


def generic_model() -> HybridConfig:
    """The generic descriptor's network: the ``cpu`` preset's RGB branch (fine trunk,
    NetVLAD 64 x 256, the local head) at 96x64 pixels with the aspect ratio kept."""
    return HybridConfig(backbone="fine", width=96, height=64, input_norm="image", coord_weight=1.5,
                        sem_backbone="light", head="local", fusion="sum", lambda1=1.0,
                        sem_scale=1.0, resize=RESIZE_KEEP)


@dataclass(frozen=True)
class GenericConfig:
    """How ``train_generic`` trains (JSON-serialisable; stored in the checkpoint)."""

    model: HybridConfig = field(default_factory=generic_model)
    lr: float = 3e-4  # peak; cosine decay to lr_floor x lr over the budget
    lr_floor: float = 0.1
    pairs: int = 24  # positive pairs per step (2x views)
    temperature: float = 0.05
    branch_loss: float = 1.0
    aspect_jitter: float = 0.25  # log-uniform factor on the source's aspect ratio
    budget_s: float = 3600.0  # seconds of training (resumes count what was done)
    eval_every_s: float = 420.0
    save_every_s: float = 180.0
    seed: int = 0
    weights: tuple[float, ...] = ()  # per source; empty: equal
    augment: FleetAugmentConfig = field(default_factory=FleetAugmentConfig)

    def __post_init__(self) -> None:
        if self.pairs < 2:
            raise UsageError(f"pairs must be >= 2 (in-batch negatives), got {self.pairs}")
        if self.temperature <= 0 or self.lr <= 0 or self.budget_s <= 0:
            raise UsageError("temperature, lr and the time budget must be positive")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["weights"] = list(self.weights)
        return out


@dataclass
class GenericResult:
    path: Path
    checkpoint: Checkpoint | None
    best_score: float
    history: list[dict[str, Any]]
    steps: int
    trained_s: float


def info_nce(a: Tensor, b: Tensor, blocked: Tensor, temperature: float) -> Tensor:
    """Symmetric InfoNCE of matched rows of ``a`` and ``b`` (B, D), unit vectors;
    ``blocked`` (B, B) True where an off-diagonal pair must not count as a negative."""
    logits = (a @ b.t()) / temperature
    logits = logits.masked_fill(blocked, float("-inf"))
    target = torch.arange(a.shape[0], device=a.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.t(), target))


def pair_step(model: torch.nn.Module, optimizer: torch.optim.Optimizer, desc: Tensor, branch: Tensor,
              blocked: Tensor, n: int, cfg: GenericConfig) -> float:
    """One optimizer step on ``n`` view pairs (rows i and n + i): InfoNCE on the descriptor,
    plus ``cfg.branch_loss`` times InfoNCE on the branch vector; returns the loss."""
    loss = info_nce(desc[:n], desc[n:], blocked, cfg.temperature)
    if cfg.branch_loss > 0:
        loss = loss + cfg.branch_loss * info_nce(branch[:n], branch[n:], blocked, cfg.temperature)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
    optimizer.step()
    return float(loss.detach())


def negative_block(groups: NDArray[np.int64], positions: NDArray[np.float64], span: float) -> Tensor:
    """(B, B) True for pairs of one group closer than ``span`` (the diagonal excluded)."""
    same = groups[:, None] == groups[None, :]
    close = np.abs(positions[:, None] - positions[None, :]) <= span
    block = same & close
    np.fill_diagonal(block, False)
    return torch.from_numpy(block)


@torch.no_grad()
def describe_images(model: HybridNet, images: Sequence[Image]) -> NDArray[np.float32]:
    """Descriptors of ``images`` (any sizes) as the hybrid method computes them."""
    was = model.training
    model.eval()
    cfg = model.config
    out = np.empty((len(images), cfg.out_dim), dtype=np.float32)
    for lo in range(0, len(images), _EMBED_BATCH):
        part = list(images[lo:lo + _EMBED_BATCH])
        if cfg.resize == RESIZE_KEEP:
            for idx, rgb in keep_aspect_batches(part, cfg.width, cfg.height):
                out[[lo + i for i in idx]] = model(rgb, None).numpy()
        else:
            out[lo:lo + len(part)] = model(rgb_tensor(part, cfg.width, cfg.height), None).numpy()
    model.train(was)
    return out


DescribeFn = Callable[[Sequence[Image]], NDArray[np.float32]]


def score_valsets(describe: DescribeFn, valsets: Sequence[ValSet],
                  metric: str = "l1") -> dict[str, float]:
    """Recall@1 on each validation set under ``describe`` (any method), and their mean."""
    scores = {v.name: v.recall_at_1(describe(v.database), describe(v.queries), metric)
              for v in valsets}
    scores["mean"] = float(np.mean(list(scores.values()))) if scores else float("nan")
    return scores


def _views(source: Source, cfg: GenericConfig, rng: np.random.Generator
           ) -> tuple[list[Image], NDArray[np.int64], NDArray[np.float64], tuple[int, int]]:
    """2 x ``pairs`` views (all a's, then all b's) at one input size, with their keys."""
    pairs = [source.pair(rng) for _ in range(cfg.pairs)]
    h, w = pairs[0].a.shape[:2]
    jitter = float(np.exp(rng.uniform(-cfg.aspect_jitter, cfg.aspect_jitter)))
    ow, oh = input_size(h, round(w * jitter), cfg.model.width, cfg.model.height)
    views = [fleet_view(p.a, rng, ow, oh, cfg.augment) for p in pairs]
    views += [fleet_view(p.b, rng, ow, oh, cfg.augment) for p in pairs]
    groups = np.array([p.group for p in pairs], dtype=np.int64)
    positions = np.array([p.position for p in pairs], dtype=np.float64)
    return views, groups, positions, (ow, oh)


@torch.no_grad()
def init_centroids(model: HybridNet, sources: Sequence[Source], rng: np.random.Generator,
                   per_source: int = 24) -> None:
    """NetVLAD centroids from k-means of trunk features of plain views of every source."""
    feats = []
    for src in sources:
        images = src.sample_images(per_source, rng)
        for _, rgb in keep_aspect_batches(images, model.config.width, model.config.height):
            rgb_in = rgb
            if model.config.input_norm == "image":
                rgb_in = (rgb - rgb.mean(dim=(2, 3), keepdim=True)) / (
                    rgb.std(dim=(2, 3), keepdim=True) + 0.05)
            f = model.rgb_pool.local_features(model.rgb_trunk(rgb_in))
            feats.append(f.permute(0, 2, 3, 1).reshape(-1, f.shape[1]))
    flat = torch.cat(feats)
    take = torch.from_numpy(rng.choice(flat.shape[0], min(30000, flat.shape[0]), replace=False))
    model.rgb_pool.init_centroids(flat[take], seed=0)


def _same(saved: object, cfg: GenericConfig) -> bool:
    if not isinstance(saved, dict):
        return False
    ours = cfg.to_dict()
    skip = ("budget_s", "eval_every_s", "save_every_s")  # a longer budget extends the run
    return {k: v for k, v in saved.items() if k not in skip} == {
        k: v for k, v in ours.items() if k not in skip}


def train_generic(
    sources: Sequence[Source], valsets: Sequence[ValSet], out: str | Path, cfg: GenericConfig,
    *, init: Mapping[str, Tensor] | None = None, on_eval: Callable[[dict[str, Any]], None] | None = None,
) -> GenericResult:
    """Train (or continue) the generic descriptor; ``out`` holds the best-validated model.

    ``init``: start from this state dict (fine-tuning, or a warm start from a model of the
    same layout), else from scratch (NetVLAD centroids from k-means). A state file from
    another config is refused.

    Raises:
        UsageError: no source, a resume state of another config, or ``init`` does not fit
            ``cfg.model``'s network.
    """
    if not sources:
        raise UsageError("train_generic needs at least one source")
    out = Path(out)
    state_path = out.with_name(out.name + STATE_SUFFIX)
    torch.manual_seed(cfg.seed)
    model = HybridNet(cfg.model)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    step, trained_s, best, evals = 0, 0.0, -1.0, 0
    history: list[dict[str, Any]] = []
    if state_path.exists():
        payload = read_payload(state_path)
        if not _same(payload.get("generic_config"), cfg):
            raise UsageError(f"{state_path}: resume state of another training config; "
                             "remove it or use the same options")
        model.load_state_dict(payload["state_dict"])
        optimizer.load_state_dict(payload["optimizer"])
        step, trained_s = int(payload["step"]), float(payload["trained_s"])
        best, evals = float(payload["best_score"]), int(payload["evals"])
        history = list(payload.get("history", []))
        rng.bit_generator.state = payload["rng"]
        logger.info("resuming %s at step %d, %.0f s trained, best %.3f", state_path, step,
                    trained_s, best)
    elif init is not None:
        try:
            model.load_state_dict(dict(init))
        except RuntimeError as err:
            raise UsageError(f"the starting weights do not fit the network: {err}") from err
    else:
        init_centroids(model, sources, rng)
    weights = np.asarray(cfg.weights or [1.0] * len(sources), dtype=np.float64)
    if weights.size != len(sources):
        raise UsageError(f"{weights.size} source weights for {len(sources)} sources")
    weights = weights / weights.sum()
    ckpt: Checkpoint | None = None

    def save_state() -> None:
        save_checkpoint(state_path, make_checkpoint(model, evals, history, cfg.to_dict()), {
            "optimizer": optimizer.state_dict(), "generic_config": cfg.to_dict(), "step": step,
            "trained_s": trained_s, "best_score": best, "evals": evals,
            "rng": rng.bit_generator.state})

    def evaluate() -> None:
        nonlocal best, evals, ckpt
        evals += 1
        scores = score_valsets(lambda ims: describe_images(model, ims), valsets)
        entry = {"eval": evals, "step": step, "trained_s": round(trained_s), **scores,
                 "loss": float(np.mean(losses)) if losses else float("nan")}
        history.append(entry)
        logger.info("eval %d at step %d (%.0f s): %s", evals, step, trained_s, ", ".join(
            f"{k} {v:.3f}" for k, v in scores.items()))
        if on_eval is not None:
            on_eval(entry)
        if scores["mean"] > best:
            best = scores["mean"]
            ckpt = make_checkpoint(model, evals, history, {"generic": cfg.to_dict()})
            save_checkpoint(out, ckpt)
            logger.info("new best %.3f: %s (hybrid@%s)", best, out, ckpt.hash)

    losses: list[float] = []
    if valsets and step == 0:
        evaluate()  # the starting point (a fine-tune never ends below it)
    last_eval = last_save = trained_s
    model.train()
    while trained_s < cfg.budget_s:
        t0 = time.perf_counter()
        progress = min(1.0, trained_s / cfg.budget_s)
        rate = cfg.lr * (cfg.lr_floor + (1 - cfg.lr_floor) * 0.5 * (1 + np.cos(np.pi * progress)))
        for group in optimizer.param_groups:
            group["lr"] = float(rate)
        source = sources[int(rng.choice(len(sources), p=weights))]
        views, groups, positions, (ow, oh) = _views(source, cfg, rng)
        rgb = rgb_tensor(views, ow, oh)
        desc, v_rgb, _ = model.forward_branches(rgb, None)
        block = negative_block(groups, positions, source.neg_span)
        losses.append(pair_step(model, optimizer, desc, v_rgb, block, cfg.pairs, cfg))
        step += 1
        trained_s += time.perf_counter() - t0
        if step % 50 == 0:
            logger.info("step %d: loss %.3f (last 50), %.0f s trained", step,
                        float(np.mean(losses[-50:])), trained_s)
        if valsets and trained_s - last_eval >= cfg.eval_every_s:
            evaluate()
            losses = []
            last_eval = trained_s
            save_state()
            last_save = trained_s
        elif trained_s - last_save >= cfg.save_every_s:
            save_state()
            last_save = trained_s
    if valsets and (not history or history[-1]["step"] != step):
        evaluate()
    save_state()
    logger.info("done: %d steps, %.0f s trained, best validation mean %.3f", step, trained_s, best)
    return GenericResult(out, ckpt, best, history, step, trained_s)
