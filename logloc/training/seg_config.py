"""What a segmentation training run takes: its hyper-parameters (SegTrainConfig) and which
logs and frames it reads (SegTrainData), each field the one declaration of a `logloc
train-seg` option (logloc.options). Light on purpose: no torch, so the CLI builds the
command's parser from these at no cost; the training itself is logloc.training.segmentation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from logloc.errors import UsageError
from logloc.options import internal, option, positive_int

__all__ = ["SegTrainConfig", "SegTrainData", "size_wh"]


def size_wh(text: str) -> tuple[int, int]:
    """The type of ``--size``: ``WxH`` as (W, H)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must be WxH, e.g. 160x120, got {text!r}") from None
    return w, h


@dataclass(frozen=True)
class SegTrainConfig:
    """Hyper-parameters of one training run (defaults: the shipped CPU checkpoint)."""

    preset: str = option("cpu", "--preset", "the PSPNet's size (default cpu)", choices=("cpu", "paper"))
    input_size: tuple[int, int] = option((160, 120), "--size", "model input WxH (default 160x120)",
                                         type=size_wh)  # (W, H) the model sees
    steps: int = option(400, "--steps", "optimizer steps (default 400)")
    batch_labeled: int = option(6, "--batch", "labelled images per step")
    batch_pairs: int = option(3, "--pairs", "correspondence pairs per step")
    lr: float = option(2e-3, "--lr", "learning rate (default 0.002)")
    weight_decay: float = internal(1e-4, "a constant of the shipped recipe, not a knob users turn")
    omega: float = option(1.0, "--omega", "weight of the correspondence loss (0: off)")
    # L_corr's targets are the network's own predictions, which are noise at the start:
    # its weight ramps linearly from 0 to omega over this share of the steps.
    corr_warmup: float = option(0.3, "--corr-warmup", "share of the steps over which that weight ramps up "
                                "from 0 (default 0.3)")
    corr_points: int = internal(2048, "correspondences sampled per pair and step: a constant of the recipe")
    augment: bool = internal(True, "the recipe's season/light augmentation; off only in experiments")
    clusters: int = option(0, "--clusters", "k-means classes instead of labels (FGSN)")
    seed: int = option(0, "--seed", "random seed (default 0)")
    # more threads slow training down on a shared 2-core machine
    threads: int = option(1, "--threads", "torch threads (default 1)")

    def validate(self) -> None:
        if self.steps < 1 or self.batch_labeled < 1 or self.batch_pairs < 0:
            raise UsageError(f"segmentation training needs steps >= 1, batch_labeled >= 1, got {self}")
        if self.omega < 0:
            raise UsageError(f"correspondence loss weight must be >= 0, got {self.omega}")
        if not 0.0 <= self.corr_warmup <= 1.0:
            raise UsageError(f"correspondence warm-up must be a share of the steps (0-1), got {self.corr_warmup}")
        if min(self.input_size) < 16:
            raise UsageError(f"segmentation input size must be at least 16x16, got {self.input_size}")


@dataclass(frozen=True)
class SegTrainData:
    """Which logs and frames a run reads: the keyword arguments of
    ``logloc.training.segmentation.train_seg`` (``keywords()``), with its defaults."""

    reference: tuple[str, ...] | None = option(
        None, "--reference", "traversal correspondences point into (repeatable; default: the synthetic "
        "reference traversal, else the first log)", action="append")
    label_logs: tuple[str, ...] | None = option(
        None, "--label-log", "use labels only from these logs (repeatable; default: all)", action="append",
        dest="label_log")
    correspondences: str = option("auto", "--correspondences", "exact from depth, SIFT matching, or depth "
                                  "where present (default)", choices=("auto", "depth", "sift"))
    init: str | None = option(None, "--init", "start from this checkpoint")
    camera: str | None = option(None, "--camera", "camera name, namespace or topic")
    every_n: int = option(1, "--every-n", "use every N-th frame", type=positive_int)

    def keywords(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
