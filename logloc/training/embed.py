"""Embedding a training pool: descriptors of its frames in batches, in process or sharded
over an executor's workers (the hard-negative cache), and validation recall over them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np
import torch
from numpy.typing import NDArray

from logloc.distributed import Executor, ExecutorSession
from logloc.errors import DescriptorError, UsageError
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.models.preprocess import label_tensor, rgb_tensor

from .mining import FramePool

RECALL_RADIUS_M = 25.0
EMBED_BATCH = 64
# Frames per embedding job: a multiple of EMBED_BATCH, so that sharded embedding batches
# the frames exactly as one pass over the pool does (the same numbers, bit for bit).
SHARD_FRAMES = 256




def to_tensors(model: HybridNet, pool: FramePool, index: NDArray[np.int64],
                device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    return batch_tensors(model.config, pool.images[index], pool.labels[index], device)


def batch_tensors(cfg: HybridConfig, images: NDArray[np.uint8], labels: NDArray[np.uint8],
                   device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    rgb = rgb_tensor(images, cfg.width, cfg.height).to(device)
    lab = label_tensor(labels, cfg.width, cfg.height).to(device)
    return rgb, lab


def pool_shards(n_frames: int, shard_frames: int = SHARD_FRAMES) -> list[tuple[int, int]]:
    """``(start, stop)`` frame ranges that cover a pool of ``n_frames`` in order, at most
    ``shard_frames`` each: the jobs of one embedding refresh.

    Shards are cut from the pool as a whole, not per traversal: the frames are in memory
    already (no log to read per job), and equal shards balance the workers' load.

    Raises:
        UsageError: ``shard_frames`` is not a positive multiple of the embedding batch (64).
    """
    if shard_frames < 1 or shard_frames % EMBED_BATCH:
        raise UsageError(f"shard_frames must be a positive multiple of {EMBED_BATCH}, "
                         f"got {shard_frames}")
    return [(start, min(start + shard_frames, n_frames))
            for start in range(0, n_frames, shard_frames)]


@torch.no_grad()
def _embed_frames(model: HybridNet, images: NDArray[np.uint8], labels: NDArray[np.uint8],
                  start: int, stop: int, device: torch.device) -> NDArray[np.float32]:
    """Descriptors of frames ``start:stop`` in batches of EMBED_BATCH (``model`` in eval mode)."""
    out = np.empty((stop - start, model.config.out_dim), dtype=np.float32)
    for lo in range(start, stop, EMBED_BATCH):
        hi = min(lo + EMBED_BATCH, stop)
        rgb, lab = batch_tensors(model.config, images[lo:hi], labels[lo:hi], device)
        out[lo - start:hi - start] = model(rgb, lab).cpu().numpy()
    return out


@torch.no_grad()
def embed_pool(model: HybridNet, pool: FramePool, device: torch.device,
               index: NDArray[np.int64] | None = None) -> NDArray[np.float32]:
    """Descriptors of the pool's frames (all, or ``index``), in eval mode.

    All frames are embedded shard by shard (``pool_shards``), as the workers of a
    ``PoolEmbedder`` do, so that in-process and executor embeddings agree.
    """
    was_training = model.training
    model.eval()
    if index is None:
        out = np.empty((len(pool), model.config.out_dim), dtype=np.float32)
        for start, stop in pool_shards(len(pool)):
            out[start:stop] = _embed_frames(model, pool.images, pool.labels, start, stop, device)
    else:
        out = np.empty((index.size, model.config.out_dim), dtype=np.float32)
        for start in range(0, index.size, EMBED_BATCH):
            part = index[start:start + EMBED_BATCH]
            rgb, lab = to_tensors(model, pool, part, device)
            out[start:start + part.size] = model(rgb, lab).cpu().numpy()
    model.train(was_training)
    return out


@dataclass
class _EmbedWorker:
    """A worker's context: a CPU model, the pool's frames, and which weights it holds."""

    model: HybridNet
    images: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    version: int = -1


def _embed_setup(payload: tuple[dict[str, Any], NDArray[np.uint8], NDArray[np.uint8]]) -> _EmbedWorker:
    config, images, labels = payload
    # The model's random init is overwritten by every refresh's weights; forking keeps it
    # from drawing on the torch RNG of a training loop in the same process (local executor).
    with torch.random.fork_rng(devices=[]):
        model = HybridNet(HybridConfig.from_dict(config))
    return _EmbedWorker(model.eval(), images, labels)


def _embed_task(worker: _EmbedWorker, shard: tuple[int, int],
                weights: tuple[int, dict[str, torch.Tensor]]) -> NDArray[np.float32]:
    version, state = weights
    if worker.version != version:
        worker.model.load_state_dict(state)
        worker.version = version
    return _embed_frames(worker.model, worker.images, worker.labels, *shard, torch.device("cpu"))


class PoolEmbedder:
    """Descriptors of a whole FramePool computed by an executor's workers, on CPU.

    The hard-negative cache of ``train``: one executor session for the whole run, whose
    workers each build the model once and get the pool's images and labels once (the
    session's payload); every ``embed`` sends the current weights once (the map call's
    shared object) and one job per shard (``pool_shards``), and puts the shards' results
    back in pool order. A ``LocalExecutor`` gives the same numbers as ``embed_pool`` on
    CPU, bit for bit; Ray workers agree to float rounding (their thread counts differ).
    """

    def __init__(self, executor: Executor, pool: FramePool, config: HybridConfig,
                 shard_frames: int = SHARD_FRAMES) -> None:
        self.executor_name = executor.name
        self.shards = pool_shards(len(pool), shard_frames)
        self._size = (len(pool), config.out_dim)
        self._version = 0
        self._session: ExecutorSession = executor.session(
            _embed_setup, (config.to_dict(), pool.images, pool.labels))

    def embed(self, model: HybridNet) -> NDArray[np.float32]:
        """Descriptors of every pool frame under ``model``'s current weights.

        Raises:
            DescriptorError: a shard failed on bad input.
            RuntimeError: a shard failed otherwise (a worker died, a bug): never zeros.
        """
        self._version += 1
        weights = (self._version, {k: v.detach().cpu() for k, v in model.state_dict().items()})
        out = np.empty(self._size, dtype=np.float32)
        done = np.zeros(len(self.shards), dtype=bool)
        for outcome in self._session.map(_embed_task, self.shards, weights):
            start, stop = self.shards[outcome.index]
            if not outcome.ok:
                where = (f"embedding frames {start}-{stop - 1} of {self._size[0]} on the "
                         f"{self.executor_name} executor failed: {outcome.error}")
                if outcome.bad_input:
                    raise DescriptorError(where)
                raise RuntimeError(where + (f"\n{outcome.traceback}" if outcome.traceback else ""))
            out[start:stop] = outcome.result
            done[outcome.index] = True
        if not done.all():
            raise RuntimeError(f"the {self.executor_name} executor returned "
                               f"{int(done.sum())} of {done.size} embedding shards")
        return out

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def validation_recall(pool: FramePool, embeddings: NDArray[np.float32],
                      radius_m: float = RECALL_RADIUS_M) -> tuple[float, int]:
    """Recall@1 (L1) of held-out frames of later traversals against each route's first
    traversal (all its frames); without held-out frames, of every later-traversal frame."""
    per_route = validation_recall_by_route(pool, embeddings, radius_m)
    hits = sum(h for h, _ in per_route.values())
    total = sum(n for _, n in per_route.values())
    return (hits / total if total else float("nan")), total


def validation_recall_by_route(pool: FramePool, embeddings: NDArray[np.float32],
                               radius_m: float = RECALL_RADIUS_M) -> dict[int, tuple[int, int]]:
    """(hits, queries) of ``validation_recall`` per route index."""
    out: dict[int, tuple[int, int]] = {}
    use_val = bool(pool.val.any())
    for r in np.unique(pool.route):
        hits = 0
        total = 0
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
        if total:
            out[int(r)] = (hits, total)
    return out
