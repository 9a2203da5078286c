"""Training's side of checkpoints: where the resumable state lives beside a model file.

The checkpoint format itself (reading, writing, the hash) is ``logloc.models.checkpoint``;
its names are re-exported here for the callers that import them from training.
"""

from __future__ import annotations

from pathlib import Path

from logloc.models.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    HASH_CHARS,
    Checkpoint,
    checkpoint_from_payload,
    load_checkpoint,
    make_checkpoint,
    read_payload,
    save_checkpoint,
    weights_hash,
)

__all__ = [
    "CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "HASH_CHARS", "RESUME_SUFFIX", "Checkpoint",
    "checkpoint_from_payload", "load_checkpoint", "make_checkpoint", "read_payload",
    "resume_path", "save_checkpoint", "weights_hash",
]

RESUME_SUFFIX = ".last"


def resume_path(out: str | Path) -> Path:
    """Where training keeps its resumable state beside the model file ``out``."""
    out = Path(out)
    return out.with_name(out.name + RESUME_SUFFIX)
