"""Model checkpoints: the hybrid network's file format (config + weights + a hash, the method
id), reading and writing it, and the shipped segmenter checkpoints by name.

Inference (``descriptors``) reads checkpoints here; training writes them and keeps its
resumable state beside them (``logloc.training.checkpoint``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from logloc.errors import DescriptorError
from logloc.io.atomic import atomic_path
from logloc.models.hybrid import HybridConfig, HybridNet
from logloc.models.segmentation import load_segmenter

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "logloc-hybrid"
CHECKPOINT_VERSION = 1
HASH_CHARS = 10
SHIPPED = Path(__file__).resolve().parents[1] / "data"
# The paper's network (VGG16 trunks, 640x480): the one that external weights (a torchvision
# VGG16 state dict, a pytorch-NetVLAD checkpoint) fill; training's "paper" preset trains it.
PAPER_MODEL = HybridConfig(backbone="vgg16", num_clusters=32, width=640, height=480, head="local",
                           fusion="energy")
# Config fields added after checkpoints were shipped, with the value older models had: left
# out of the hash at that value, so an older checkpoint keeps its hash (and method id).
_LATER_FIELDS: dict[str, object] = {"input_norm": "imagenet", "segmenter": "", "coord_weight": 0.0,
                                     "sem_backbone": "", "head": "pool", "sem_scale": 1.0,
                                     "resize": "stretch"}


def weights_hash(config: HybridConfig, state_dict: Mapping[str, Tensor]) -> str:
    """Short sha256 of the model config and every tensor (name, dtype, shape, bytes)."""
    digest = hashlib.sha256()
    fields = {k: v for k, v in config.to_dict().items()
              if not (k in _LATER_FIELDS and v == _LATER_FIELDS[k])}
    digest.update(json.dumps(fields, sort_keys=True).encode())
    for key in sorted(state_dict):
        t = state_dict[key].detach().cpu().contiguous()
        digest.update(key.encode())
        digest.update(str(t.dtype).encode())
        digest.update(repr(tuple(t.shape)).encode())
        digest.update(t.numpy().tobytes())
    return digest.hexdigest()[:HASH_CHARS]


@dataclass
class Checkpoint:
    """A trained model: its config, weights, their hash and how it was trained."""

    config: HybridConfig
    state_dict: dict[str, Tensor]
    hash: str
    epoch: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    train: dict[str, Any] = field(default_factory=dict)

    def build(self) -> HybridNet:
        """The network with these weights, in eval mode."""
        model = HybridNet(self.config)
        model.load_state_dict(self.state_dict)
        return model.eval()


def make_checkpoint(model: HybridNet, epoch: int = 0, history: list[dict[str, Any]] | None = None,
                    train: Mapping[str, Any] | None = None) -> Checkpoint:
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    return Checkpoint(model.config, state, weights_hash(model.config, state), epoch,
                      list(history or []), dict(train or {}))


def _payload(ckpt: Checkpoint) -> dict[str, Any]:
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
            "config": ckpt.config.to_dict(), "state_dict": ckpt.state_dict, "hash": ckpt.hash,
            "epoch": ckpt.epoch, "history": ckpt.history, "train": ckpt.train}


def save_checkpoint(path: str | Path, ckpt: Checkpoint, extra: Mapping[str, Any] | None = None) -> None:
    """Write ``ckpt`` (plus ``extra`` entries, e.g. optimizer state) atomically to ``path``."""
    payload = _payload(ckpt)
    payload.update(extra or {})
    with atomic_path(Path(path)) as tmp:
        torch.save(payload, tmp)


def read_payload(path: str | Path) -> dict[str, Any]:
    """The raw dict of a checkpoint file (tensors and plain values only; no pickled code).

    Raises:
        DescriptorError: the file is missing or not a torch file.
    """
    try:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError as err:
        raise DescriptorError(f"{path}: weights file not found") from err
    except Exception as err:  # torch raises many types for a foreign file
        raise DescriptorError(f"{path}: not a readable torch weights file: {err}") from err
    if not isinstance(payload, dict):
        raise DescriptorError(f"{path}: weights file holds a {type(payload).__name__}, not a dict")
    return payload


def checkpoint_from_payload(payload: Mapping[str, Any], source: str) -> Checkpoint:
    """A Checkpoint from a logloc checkpoint dict, checking its hash.

    Raises:
        DescriptorError: not a logloc checkpoint, unsupported version, or a hash mismatch.
    """
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise DescriptorError(f"{source}: not a logloc hybrid checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise DescriptorError(f"{source}: checkpoint version {payload.get('version')!r} "
                              f"is not supported (expected {CHECKPOINT_VERSION})")
    try:
        config = HybridConfig.from_dict(payload["config"])
        state = dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError) as err:
        raise DescriptorError(f"{source}: checkpoint config is malformed: {err}") from err
    digest = weights_hash(config, state)
    if digest != payload.get("hash"):
        raise DescriptorError(f"{source}: checkpoint hash {payload.get('hash')!r} does not match "
                              f"its weights ({digest}); the file is damaged")
    return Checkpoint(config, state, digest, int(payload.get("epoch", 0)),
                      list(payload.get("history", [])), dict(payload.get("train", {})))


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a checkpoint written by ``save_checkpoint``.

    Raises:
        DescriptorError: unreadable, not a logloc checkpoint, or damaged.
    """
    return checkpoint_from_payload(read_payload(path), str(path))


def named_segmenter(name: str) -> Callable[[Sequence[NDArray[np.uint8]]], list[NDArray[np.uint8]]]:
    """The segmenter checkpoint ``name``: a file in logloc/data, else a path.

    Raises:
        UsageError: the file is missing or not a segmentation checkpoint.
    """
    shipped = SHIPPED / name
    seg: Callable[[Sequence[NDArray[np.uint8]]], list[NDArray[np.uint8]]] = load_segmenter(
        shipped if shipped.is_file() else Path(name))
    return seg
