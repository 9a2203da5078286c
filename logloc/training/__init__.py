"""Training the hybrid descriptor: posed traversals, tuple mining, the loop, checkpoints.

Names are imported lazily so that `logloc.training.cli` (used by every `logloc` call to
build its parser) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Checkpoint": "checkpoint", "load_checkpoint": "checkpoint", "make_checkpoint": "checkpoint",
    "resume_path": "checkpoint", "save_checkpoint": "checkpoint", "weights_hash": "checkpoint",
    "PRESETS": "config", "TrainConfig": "config", "preset": "config",
    "SEMANTIC_SOURCES": "data", "Traversal": "data", "read_traversal": "data",
    "EpochStats": "loop", "TrainResult": "loop", "embed_pool": "embed", "train": "loop",
    "validation_recall": "embed",
    "FramePool": "mining", "Tuple": "mining", "TupleMiner": "mining",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'logloc.training' has no attribute {name!r}")
    return getattr(importlib.import_module(f"logloc.training.{module}"), name)
