"""Segmenter: a PSPNet with its class set, input size and normalisation; checkpoints on disk."""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from logloc.errors import UsageError
from logloc.io.atomic import atomic_path
from logloc.models.segmentation.pspnet import PSPNet, PSPNetConfig

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "logloc.segmentation"
CHECKPOINT_VERSION = 1
DEFAULT_CHECKPOINT = "seg_cpu.pt"
# ImageNet statistics, the usual normalisation for segmentation trunks.
MEAN_RGB = (0.485, 0.456, 0.406)
STD_RGB = (0.229, 0.224, 0.225)


def cluster_palette(n: int) -> tuple[tuple[int, int, int], ...]:
    """Distinct, deterministic colours for ``n`` classes without a palette (k-means clusters)."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    hsv = np.stack([hues * 179, np.full(n, 200), np.where(np.arange(n) % 2, 255, 170)], -1)
    rgb = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0]
    return tuple((int(r), int(g), int(b)) for r, g, b in rgb)


def images_to_tensor(
    images: Sequence[NDArray[np.uint8]], size: tuple[int, int]
) -> torch.Tensor:
    """RGB uint8 images of any size -> normalised (B, 3, H, W) float32 at ``size=(W, H)``."""
    w, h = size
    out = np.empty((len(images), h, w, 3), np.float32)
    for i, img in enumerate(images):
        arr: NDArray[Any] = np.asarray(img)
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
            raise UsageError(f"segmentation input {i} must be (H, W, 3) uint8 RGB, got {arr.dtype} {arr.shape}")
        if arr.shape[:2] != (h, w):
            interp = cv2.INTER_AREA if arr.shape[0] > h else cv2.INTER_LINEAR
            arr = cv2.resize(arr, (w, h), interpolation=interp)
        out[i] = arr
    out /= 255.0
    out -= np.asarray(MEAN_RGB, np.float32)
    out /= np.asarray(STD_RGB, np.float32)
    return torch.from_numpy(out).permute(0, 3, 1, 2).contiguous()


class Segmenter:
    """Callable: RGB images in, (H, W) uint8 class ids out at each input's own size.

    Images are resized to the model's ``input_size`` (W, H), segmented in batches, and the
    class ids resized back with nearest-neighbour sampling.
    """

    def __init__(
        self,
        model: PSPNet,
        classes: Sequence[str],
        palette: Sequence[tuple[int, int, int]],
        input_size: tuple[int, int],
        *,
        batch_size: int = 16,
        info: dict[str, Any] | None = None,
        checkpoint_id: str = "untrained",
    ) -> None:
        if len(classes) != model.config.num_classes or len(palette) != len(classes):
            raise UsageError(
                f"segmenter has {model.config.num_classes} outputs but {len(classes)} class "
                f"names and {len(palette)} colours"
            )
        self.model = model
        self.classes = tuple(classes)
        self.palette = tuple(tuple(int(v) for v in c) for c in palette)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.batch_size = batch_size
        self.info = dict(info or {})
        self.checkpoint_id = checkpoint_id

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def predict_logits(self, images: Sequence[NDArray[np.uint8]]) -> torch.Tensor:
        """(B, C, H, W) logits at the model's input size, in eval mode, without gradients."""
        self.model.eval()
        with torch.inference_mode():
            return self.model(images_to_tensor(images, self.input_size))

    def predict_features(self, images: Sequence[NDArray[np.uint8]]) -> torch.Tensor:
        """(B, C, H/8, W/8) head features (for clustering) at the model's input size."""
        self.model.eval()
        with torch.inference_mode():
            return self.model.forward_features(images_to_tensor(images, self.input_size)).features

    def __call__(self, images: Sequence[NDArray[np.uint8]]) -> list[NDArray[np.uint8]]:
        out: list[NDArray[np.uint8]] = []
        for start in range(0, len(images), self.batch_size):
            chunk = images[start : start + self.batch_size]
            ids = self.predict_logits(chunk).argmax(1).to(torch.uint8).numpy()
            for img, lab in zip(chunk, ids, strict=True):
                h, w = np.asarray(img).shape[:2]
                if lab.shape != (h, w):
                    lab = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
                out.append(np.ascontiguousarray(lab, dtype=np.uint8))
        return out

    def colorize(self, labels: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """(H, W) class ids -> (H, W, 3) RGB with this segmenter's palette; unknown ids black."""
        lut = np.zeros((256, 3), np.uint8)
        lut[: len(self.palette)] = np.asarray(self.palette, np.uint8)
        return lut[np.asarray(labels, np.uint8)]

    # -- checkpoints ------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """The checkpoint dict: config, class names, palette, input size, fp16 weights."""
        weights = {
            k: (v.detach().to(torch.float16) if v.is_floating_point() else v.detach()).clone()
            for k, v in self.model.state_dict().items()
        }
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.model.config.to_dict(),
            "classes": list(self.classes),
            "palette": [list(c) for c in self.palette],
            "input_size": list(self.input_size),
            "info": {str(k): str(v) for k, v in self.info.items()},
            "state_dict": weights,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the checkpoint (weights stored as float16: half the size, same argmax)."""
        out = Path(path)
        with atomic_path(out) as tmp:
            torch.save(self.state(), tmp)
        self.checkpoint_id = file_id(out)
        return out


def file_id(path: str | os.PathLike[str]) -> str:
    """First 12 hex digits of the file's sha256: names the weights in method ids."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:12]


def load_segmenter(path: str | os.PathLike[str]) -> Segmenter:
    """Load a checkpoint written by :meth:`Segmenter.save` (or ``logloc train-seg``).

    Raises:
        UsageError: if the file is missing or is not a logloc segmentation checkpoint.
    """
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"segmentation checkpoint {p} does not exist")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:
        raise UsageError(f"{p}: cannot read segmentation checkpoint: {err}") from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise UsageError(f"{p}: not a logloc segmentation checkpoint")
    if int(ckpt.get("version", 0)) > CHECKPOINT_VERSION:
        raise UsageError(f"{p}: checkpoint version {ckpt['version']} is newer than this logloc reads")
    try:
        config = PSPNetConfig.from_dict(dict(ckpt["config"]))
        model = PSPNet(config)
        weights = {k: v.float() if v.is_floating_point() else v for k, v in ckpt["state_dict"].items()}
        model.load_state_dict(weights)
        palette = [tuple(int(v) for v in c) for c in ckpt["palette"]]
        size = (int(ckpt["input_size"][0]), int(ckpt["input_size"][1]))
        seg = Segmenter(model, list(ckpt["classes"]), palette, size,  # type: ignore[arg-type]
                        info=dict(ckpt.get("info", {})), checkpoint_id=file_id(p))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise UsageError(f"{p}: malformed segmentation checkpoint: {err}") from err
    model.eval()
    log.debug("loaded segmenter %s (%s, %d classes)", p, seg.checkpoint_id, seg.num_classes)
    return seg


# The shipped segmenters, by name. ``camvid``: real street scenes, CamVid's 11 classes
# (scripts/train_default_seg_camvid.py), the default for real logs. ``synth``: the
# synthetic world's Cityscapes-like classes (scripts/train_default_seg.sh), the default for
# logs a synthetic generator wrote, and the class set of hybrid models that name no
# segmenter of their own.
SHIPPED_SEGMENTERS: dict[str, str] = {"camvid": "seg_camvid.pt", "synth": DEFAULT_CHECKPOINT}
REAL_DEFAULT = "camvid"
SYNTH_DEFAULT = "synth"


def shipped_checkpoint_path(name: str) -> Path:
    """Where the shipped segmenter ``name`` (see ``SHIPPED_SEGMENTERS``) lies in the package.

    Raises:
        UsageError: for an unknown name, listing the choices.
    """
    file = SHIPPED_SEGMENTERS.get(name)
    if file is None:
        raise UsageError(f"unknown shipped segmenter {name!r}; choose one of {', '.join(SHIPPED_SEGMENTERS)}")
    return Path(str(importlib.resources.files("logloc").joinpath("data", file)))


@functools.lru_cache(maxsize=len(SHIPPED_SEGMENTERS))
def shipped_segmenter(name: str) -> Segmenter:
    """The shipped segmenter ``name``, loaded once and cached.

    Raises:
        UsageError: unknown name, or its checkpoint missing from the installation.
    """
    return load_segmenter(shipped_checkpoint_path(name))


def resolve_segmenter(spec: str | os.PathLike[str] | None, *, synthetic: bool = False) -> Segmenter:
    """A segmenter from a checkpoint path, a shipped name, or None: the shipped default
    for the kind of log (``synth`` for synthetic logs, ``camvid`` for real ones).

    A path that exists wins over a shipped name of the same spelling.

    Raises:
        UsageError: the checkpoint does not exist or cannot be read.
    """
    if spec is None:
        return shipped_segmenter(SYNTH_DEFAULT if synthetic else REAL_DEFAULT)
    if not Path(spec).exists() and str(spec) in SHIPPED_SEGMENTERS:
        return shipped_segmenter(str(spec))
    return load_segmenter(spec)


def default_checkpoint_path() -> Path:
    """The synthetic-world checkpoint shipped in the package (``logloc/data/seg_cpu.pt``)."""
    return shipped_checkpoint_path(SYNTH_DEFAULT)


def default_segmenter() -> Segmenter:
    """The synthetic-world segmenter (``shipped_segmenter("synth")``), loaded once and cached.

    It is the class set of hybrid models that name no segmenter and of the synthetic
    pipelines; real logs get ``shipped_segmenter("camvid")`` (``resolve_segmenter``).

    Raises:
        UsageError: if the shipped checkpoint is missing from the installation.
    """
    return shipped_segmenter(SYNTH_DEFAULT)
