"""The hybrid descriptor: a trained RGB + semantic NetVLAD network mapped to 1024-D (L1).

torch and the model modules (logloc.models) are imported inside the methods, on purpose:
the registry imports this module, and listing or creating other methods must not load torch.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from logloc.errors import DescriptorError, UsageError

from .base import METRIC_L1, DescriptorMethod, check_image
from .registry import register

logger = logging.getLogger(__name__)

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "data" / "hybrid_default.pt"
SEMANTIC_SOURCES = ("auto", "labels", "segmenter", "none")
_CONFIG_KEY = "config_json"
_HASH_KEY = "weights_hash"
_WEIGHT_PREFIX = "weight."

Segmenter = Callable[[Sequence[NDArray[np.uint8]]], list[NDArray[np.uint8]]]


def _named_segmenter(name: str) -> Segmenter:
    # deferred: torch (~2 s to import); the training-free methods never load it
    from logloc.models.checkpoint import named_segmenter

    try:
        return named_segmenter(name)
    except UsageError as err:
        raise DescriptorError(f"hybrid: the model's segmenter {name!r}: {err}") from err


def _load_segmenter() -> Segmenter | None:
    try:
        from logloc.models.segmentation import default_segmenter  # deferred: torch
    except ImportError:
        return None
    seg: Segmenter = default_segmenter()
    return seg


def _size_groups(images: Sequence[NDArray[np.uint8]], cfg: Any) -> list[tuple[list[int], tuple[int, int]]]:
    """Indices of ``images`` grouped by their network input size (w, h): the model's
    width x height, or with ``resize`` ``keep`` the aspect-kept size of each image shape."""
    # deferred: torch, which every module of logloc.models imports
    from logloc.models.hybrid import RESIZE_KEEP
    from logloc.models.preprocess import input_size

    if cfg.resize != RESIZE_KEEP:
        return [(list(range(len(images))), (cfg.width, cfg.height))]
    groups: dict[tuple[int, int], list[int]] = {}
    for i, im in enumerate(images):
        groups.setdefault(input_size(im.shape[0], im.shape[1], cfg.width, cfg.height), []).append(i)
    return [(idx, size) for size, idx in groups.items()]


@register("hybrid")
class HybridDescriptor(DescriptorMethod):
    """The paper's hybrid descriptor from a logloc checkpoint (``logloc train``).

    Without ``weights``, the checkpoint shipped in ``logloc/data/`` is used. ``weights``
    may also be a torchvision VGG16 state dict or a pytorch-NetVLAD checkpoint: they fill
    the VGG16 trunks (and NetVLAD layers) of the ``paper`` network, whose head is then
    untrained (a warning says so) until ``logloc train --init-weights`` trains it.

    Semantic input per image: ``auto`` takes the log's label image and predicts one with
    the segmentation model where there is none; ``labels`` requires label images;
    ``segmenter`` always predicts; ``none`` gives the semantic branch an all-"unlabeled"
    map (how training treats label-less logs such as Nordland).

    Args:
        weights: checkpoint path, or None for the shipped default.
        semantic_source: one of auto, labels, segmenter, none.
        batch_size: images per forward pass.
        device: torch device name.
    """

    metric = METRIC_L1
    needs_fit = False
    needs_labels = True
    trained = True

    def __init__(
        self,
        weights: str | None = None,
        semantic_source: str = "auto",
        batch_size: int = 16,
        device: str = "cpu",
    ) -> None:
        if semantic_source not in SEMANTIC_SOURCES:
            raise DescriptorError(
                f"hybrid option semantic_source must be one of "
                f"{', '.join(SEMANTIC_SOURCES)}, got {semantic_source!r}"
            )
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise DescriptorError(
                f"hybrid option batch_size must be a positive integer, got {batch_size!r}"
            )
        self.weights = None if weights is None else str(weights)
        self.semantic_source = semantic_source
        self.batch_size = batch_size
        self.device = device
        self._ckpt: Any = None  # logloc.models.checkpoint.Checkpoint, loaded lazily
        self._model: Any = None
        self._segmenter: Segmenter | None = None

    # -- loading -------------------------------------------------------------------------
    def _checkpoint(self) -> Any:
        if self._ckpt is None:
            self._set_checkpoint(self._read_weights())
        return self._ckpt

    def _read_weights(self) -> Any:
        # deferred: torch (~2 s to import); the training-free methods never load it
        from logloc.models.checkpoint import (
            CHECKPOINT_FORMAT,
            checkpoint_from_payload,
            make_checkpoint,
            read_payload,
        )

        path = Path(self.weights) if self.weights is not None else DEFAULT_CHECKPOINT
        if self.weights is None and not path.is_file():
            raise DescriptorError(
                f"hybrid: the shipped default checkpoint {path} is missing "
                "from this installation; pass weights=FILE (--weights)"
            )
        payload = read_payload(path)
        if payload.get("format") == CHECKPOINT_FORMAT:
            return checkpoint_from_payload(payload, str(path))
        # deferred: torch (see above)
        from logloc.models.checkpoint import PAPER_MODEL
        from logloc.models.hybrid import HybridNet, load_external_weights

        model = HybridNet(PAPER_MODEL)
        try:
            load_external_weights(model, payload)
        except ValueError as err:
            raise DescriptorError(f"{path}: {err}") from err
        logger.warning(
            "%s: external weights fill the trunks only; the hybrid head is untrained "
            "(train it with `logloc train --init-weights %s`)",
            path,
            path,
        )
        return make_checkpoint(model)

    def _set_checkpoint(self, ckpt: Any) -> None:
        import torch  # deferred: see _read_weights

        self._ckpt = ckpt
        self._model = ckpt.build().to(torch.device(self.device))

    # -- DescriptorMethod ----------------------------------------------------------------
    @property
    def dim(self) -> int:
        return int(self._checkpoint().config.out_dim)

    def options(self) -> dict[str, Any]:
        return {
            "weights": self.weights,
            "semantic_source": self.semantic_source,
            "batch_size": self.batch_size,
            "device": self.device,
        }

    @property
    def method_id(self) -> str:
        # The checkpoint hash alone (not a hash of every weight per call): it already covers
        # config and weights; a non-default semantic source changes outputs, so it shows.
        suffix = "" if self.semantic_source == "auto" else f"-{self.semantic_source}"
        return f"{self.name}@{self._checkpoint().hash}{suffix}"

    def get_state(self) -> dict[str, NDArray[Any]]:
        ckpt = self._checkpoint()
        state: dict[str, NDArray[Any]] = {
            _CONFIG_KEY: np.frombuffer(json.dumps(ckpt.config.to_dict()).encode(), dtype=np.uint8),
            _HASH_KEY: np.frombuffer(ckpt.hash.encode(), dtype=np.uint8),
        }
        for key, tensor in ckpt.state_dict.items():
            state[_WEIGHT_PREFIX + key] = tensor.numpy()
        return state

    def set_state(self, state: Mapping[str, NDArray[Any]]) -> None:
        # deferred: torch (~2 s to import); the training-free methods never load it
        import torch

        from logloc.models.checkpoint import (
            CHECKPOINT_FORMAT,
            CHECKPOINT_VERSION,
            checkpoint_from_payload,
        )

        if _CONFIG_KEY not in state or _HASH_KEY not in state:
            raise DescriptorError(
                f"hybrid state has no {_CONFIG_KEY}/{_HASH_KEY}; keys: {sorted(state)[:5]}"
            )
        try:
            config = json.loads(np.asarray(state[_CONFIG_KEY]).tobytes().decode())
            digest = np.asarray(state[_HASH_KEY]).tobytes().decode()
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise DescriptorError(f"hybrid state header is malformed: {err}") from err
        weights = {
            k[len(_WEIGHT_PREFIX) :]: torch.from_numpy(np.array(v))
            for k, v in state.items()
            if k.startswith(_WEIGHT_PREFIX)
        }
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": config,
            "state_dict": weights,
            "hash": digest,
        }
        self._set_checkpoint(checkpoint_from_payload(payload, "hybrid state"))

    def _describe_one(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        return self.describe([image])[0]

    def describe(
        self,
        images: Sequence[NDArray[np.uint8]],
        labels: Sequence[NDArray[np.uint8] | None] | None = None,
    ) -> NDArray[np.float32]:
        """Descriptors (B, dim) of RGB images; ``labels`` are their class-id images (or None).

        Raises:
            DescriptorError: a bad image or label image, or labels are needed and neither
                given nor predictable (no label channel and no segmentation model).
        """
        # deferred: torch (~2 s to import); the training-free methods never load it
        import torch

        from logloc.models.preprocess import label_tensor, rgb_tensor

        checked = [check_image(image, index) for index, image in enumerate(images)]
        ckpt = self._checkpoint()
        cfg = ckpt.config
        out = np.empty((len(checked), cfg.out_dim), dtype=np.float32)
        if not checked:
            return out
        uses_semantic = cfg.uses_semantic
        if uses_semantic and cfg.segmenter and self.semantic_source == "auto":
            # The model's classes are its own segmenter's (e.g. self-supervised clusters),
            # not a log's label channel: always predict them.
            labels = None
        label_maps = self._labels(checked, labels, cfg.num_classes) if uses_semantic else None
        device = torch.device(self.device)
        with torch.no_grad():
            for start in range(0, len(checked), self.batch_size):
                part = checked[start : start + self.batch_size]
                for idx, (w, h) in _size_groups(part, cfg):
                    rgb = rgb_tensor([part[i] for i in idx], w, h).to(device)
                    lab = None
                    if label_maps is not None:
                        lab = label_tensor([label_maps[start + i] for i in idx], w, h).to(device)
                    rows = [start + i for i in idx]
                    out[rows] = self._model(rgb, lab).cpu().numpy()
        return out

    def _labels(
        self,
        images: Sequence[NDArray[np.uint8]],
        labels: Sequence[NDArray[np.uint8] | None] | None,
        num_classes: int,
    ) -> list[NDArray[np.uint8]]:
        if labels is not None and len(labels) != len(images):
            raise DescriptorError(f"hybrid: {len(labels)} label images for {len(images)} images")
        given: list[NDArray[np.uint8] | None] = (
            list(labels) if labels is not None else [None] * len(images)
        )
        if self.semantic_source == "segmenter":
            given = [None] * len(images)
        if self.semantic_source == "none":
            return [np.zeros(im.shape[:2], dtype=np.uint8) for im in images]
        missing = [i for i, lb in enumerate(given) if lb is None]
        if missing:
            if self.semantic_source == "labels":
                raise DescriptorError(
                    f"hybrid: image {missing[0]} has no label image and semantic_source is 'labels'"
                )
            seg = self._get_segmenter()
            for i, predicted in zip(missing, seg([images[i] for i in missing]), strict=True):
                given[i] = predicted
        out: list[NDArray[np.uint8]] = []
        for i, lb in enumerate(given):
            if not isinstance(lb, np.ndarray) or lb.ndim != 2 or lb.dtype != np.uint8:
                raise DescriptorError(
                    f"hybrid: label image {i} must be an (H, W) uint8 array, got "
                    f"{getattr(lb, 'shape', type(lb).__name__)}"
                )
            if lb.size and int(lb.max()) >= num_classes:
                raise DescriptorError(
                    f"hybrid: label image {i} has class id {int(lb.max())}; "
                    f"the model knows {num_classes} classes (0..{num_classes - 1})"
                )
            out.append(lb)
        return out

    def _get_segmenter(self) -> Segmenter:
        if self._segmenter is None:
            name = self._checkpoint().config.segmenter
            seg = _named_segmenter(name) if name else _load_segmenter()
            if seg is None:
                raise DescriptorError(
                    "hybrid: the image has no label channel and no segmentation model is "
                    "available (logloc.models.segmentation); give logs with labels, or use "
                    "semantic_source='none'"
                )
            self._segmenter = seg
        return self._segmenter
