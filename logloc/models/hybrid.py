"""The hybrid network: RGB and semantic trunks, NetVLAD each, weighted fusion, 1024-D head."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .backbones import Backbone, create_backbone
from .fusion import LEGACY_FUSION, SUM_FUSIONS, check_fusion, fuse, fused_channels
from .head import HEAD_POOL, HEADS, HybridHead
from .pooling import NetVLAD

logger = logging.getLogger(__name__)

# ImageNet statistics: the VGG16 weights users bring were trained with them.
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
INPUT_NORMS = ("imagenet", "image")
# How an image becomes the network's input: ``stretch`` to width x height (the first
# models'), or ``keep`` its aspect ratio at the area of width x height (any size and shape
# keeps its content: a 2:1 frame is not squashed into 3:2; NetVLAD pools any grid).
RESIZE_STRETCH = "stretch"
RESIZE_KEEP = "keep"
RESIZES = (RESIZE_STRETCH, RESIZE_KEEP)


@dataclass(frozen=True)
class HybridConfig:
    """Everything that shapes the network (JSON-serialisable; stored in checkpoints).

    ``width`` x ``height`` is the input size images are resized to; ``num_classes`` the
    label ids the semantic branch accepts (one-hot, then a learned 1x1 embedding to 3
    channels so the semantic trunk is a standard RGB trunk that takes VGG16 weights).

    ``input_norm``: ``imagenet`` feeds the RGB trunk ImageNet-normalised pixels (what VGG16
    weights expect); ``image`` also standardises each image per channel (zero mean, unit
    spread), which removes a global brightness, contrast or colour cast (day/dusk, snow)
    before the trunk sees it. ``segmenter``: the segmentation checkpoint (a file name in
    logloc/data, or a path) whose class ids the semantic branch was trained on, e.g. the
    self-supervised cluster segmenter for logs without labels; empty: the log's labels or
    the default segmenter, in the synthetic class set. ``head``: the head's layout,
    ``local`` (the presets') or ``pool`` (the first shipped models'; see ``head.py``).
    """

    backbone: str = "light"
    num_clusters: int = 64
    width: int = 96
    height: int = 72
    num_classes: int = 12
    # "sum" and "pool" below are the first shipped models' layout, kept so that configs recorded
    # before these fields existed read back as they were; both lost their ablations, and the
    # presets (training/config.py) and PAPER_MODEL choose "energy" and "local".
    fusion: str = LEGACY_FUSION
    lambda1: float = 0.5
    out_dim: int = 1024
    trunk_width: int = 16  # first-layer channels of the light trunk (VGG16 ignores it)
    input_norm: str = "imagenet"
    segmenter: str = ""
    # > 0: NetVLAD's local features carry their image position (light / fine trunks; the
    # trunk gives 2 channels fewer), so the descriptor keeps the scene's layout.
    coord_weight: float = 0.0
    # The semantic branch's trunk; empty: the same as ``backbone``. Its input is a map of a
    # few classes, piecewise constant, so a cheaper trunk than the RGB one loses little
    # and keeps the semantic branch from halving the training steps a minute buys.
    sem_backbone: str = ""
    # The head's layout (``head.py``): "pool", the first heads shipped, or "local", which
    # keeps what the branches learned (the presets' choice).
    head: str = HEAD_POOL
    # The semantic branch sees its class map at this fraction of width x height (nearest
    # neighbour). A segmenter's map has far less detail than the image: the cluster
    # segmenter's Nordland maps keep 99% of their pixels through a halving and back (200
    # random training frames), and at 0.5 the semantic trunk costs a quarter as much.
    sem_scale: float = 1.0
    # ``stretch`` or ``keep`` (RESIZES): whether inputs are squashed to width x height or
    # keep their aspect ratio at that many pixels (``models/preprocess.py: input_size``).
    resize: str = RESIZE_STRETCH

    def __post_init__(self) -> None:
        check_fusion(self.fusion, self.lambda1)
        if self.width < 16 or self.height < 16:
            raise ValueError(f"input size {self.width}x{self.height} is too small (min 16x16)")
        if self.num_classes < 1 or self.num_clusters < 1 or self.out_dim < 1:
            raise ValueError("num_classes, num_clusters and out_dim must be positive")
        for name in (self.backbone, self.semantic_backbone):
            if name not in ("fine", "light", "vgg16"):
                raise ValueError(f"unknown backbone '{name}'; choose one of: fine, light, vgg16")
        if self.coord_weight < 0 or (self.coord_weight > 0 and "vgg16" in (
                self.backbone, self.semantic_backbone)):
            raise ValueError("coord_weight must be >= 0, and 0 with a vgg16 backbone")
        if not 0.0 < self.sem_scale <= 1.0:
            raise ValueError(f"sem_scale must be in (0, 1], got {self.sem_scale}")
        if self.head not in HEADS:
            raise ValueError(f"unknown head '{self.head}'; choose one of: {', '.join(HEADS)}")
        if self.resize not in RESIZES:
            raise ValueError(f"unknown resize '{self.resize}'; choose one of: {', '.join(RESIZES)}")
        if self.input_norm not in INPUT_NORMS:
            raise ValueError(f"unknown input_norm '{self.input_norm}'; choose one of: "
                             f"{', '.join(INPUT_NORMS)}")

    @property
    def uses_semantic(self) -> bool:
        """Whether the descriptor depends on the semantic branch (its weight > 0, or a
        concatenation, which computes both branches)."""
        return self.fusion not in SUM_FUSIONS or self.lambda1 < 1.0

    @property
    def semantic_backbone(self) -> str:
        """The semantic branch's trunk (``sem_backbone``, else ``backbone``)."""
        return self.sem_backbone or self.backbone

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> HybridConfig:
        """Build from a dict, ignoring keys this version does not know.

        Raises:
            ValueError: a value out of range.
        """
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


class _ClassLookup(torch.autograd.Function):
    """``table[labels]`` laid out channels-first, plus a bias: (B, H, W) ids -> (B, C, H, W).

    F.embedding does the same, but its backward (a scatter-add into the table) and the
    permute to channels-first took 28 ms of a 28-image training batch at 96x64 on one CPU
    thread, a third of the semantic branch's step; here the gradient of each table column is a
    weighted bincount of the ids (3.5 ms).
    """

    @staticmethod
    def forward(ctx: Any, labels: Tensor, table: Tensor, bias: Tensor) -> Tensor:
        ctx.save_for_backward(labels)
        ctx.classes = table.shape[0]
        flat = labels.reshape(-1)
        out = torch.stack([table[:, c].index_select(0, flat).view(labels.shape)
                           for c in range(table.shape[1])], dim=1)
        return out + bias.view(1, -1, 1, 1)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[None, Tensor, Tensor]:
        (labels,) = ctx.saved_tensors
        flat = labels.reshape(-1)
        columns = [torch.bincount(flat, weights=grad[:, c].reshape(-1).float(), minlength=ctx.classes)
                   for c in range(grad.shape[1])]
        return None, torch.stack(columns, dim=1).to(grad.dtype), grad.sum(dim=(0, 2, 3))


class HybridNet(nn.Module):
    """``model(rgb, labels) -> (B, out_dim)`` L2-normalised descriptors.

    ``rgb`` is (B, 3, H, W) float, already normalised with RGB_MEAN / RGB_STD; ``labels`` is
    (B, H', W') int64 class ids (None, or ignored, when lambda2 = 0). Under the weighted sum
    a branch whose weight is 0 is not computed.
    """

    def __init__(self, config: HybridConfig) -> None:
        super().__init__()
        self.config = config
        extra = 2 if config.coord_weight > 0 else 0
        self.rgb_trunk: Backbone = create_backbone(config.backbone, config.trunk_width, 256 - extra)
        self.sem_trunk: Backbone = create_backbone(config.semantic_backbone, config.trunk_width,
                                                   256 - extra)
        if self.sem_trunk.out_channels != self.rgb_trunk.out_channels:
            raise ValueError(f"the {config.semantic_backbone} semantic trunk gives "
                             f"{self.sem_trunk.out_channels} channels, the {config.backbone} "
                             f"RGB trunk {self.rgb_trunk.out_channels}: the branches must match")
        self.sem_embed = nn.Conv2d(config.num_classes, 3, kernel_size=1)
        channels = self.rgb_trunk.out_channels + extra
        self.rgb_pool = NetVLAD(config.num_clusters, channels, coord_weight=config.coord_weight)
        self.sem_pool = NetVLAD(config.num_clusters, channels, coord_weight=config.coord_weight)
        self.head = HybridHead(self.rgb_pool.out_dim, fused_channels(config.fusion), config.out_dim,
                               kind=config.head)

    @property
    def branch_dim(self) -> int:
        return self.rgb_pool.out_dim

    def semantic_input(self, labels: Tensor) -> Tensor:
        """(B, H, W) class ids -> (B, 3, h, w) embedded semantic image (h x w: H x W
        scaled by ``sem_scale``, nearest neighbour).

        The 1x1 convolution of the one-hot map, computed as the lookup it is (column
        ``label`` of the weights plus the bias): the same values and gradients without
        building the (B, classes, H, W) one-hot tensor (``_ClassLookup``).
        """
        if self.config.sem_scale < 1.0:
            size = (max(8, round(labels.shape[1] * self.config.sem_scale)),
                    max(8, round(labels.shape[2] * self.config.sem_scale)))
            labels = F.interpolate(labels[:, None].float(), size=size, mode="nearest")[:, 0]
        table = self.sem_embed.weight.flatten(1).t()  # (classes, 3)
        bias = self.sem_embed.bias
        assert bias is not None
        out: Tensor = _ClassLookup.apply(labels.long(), table, bias)
        return out

    def branches(self, rgb: Tensor | None, labels: Tensor | None) -> tuple[Tensor, Tensor]:
        """The two 16K NetVLAD vectors; a branch not needed is zeros."""
        lam = self.config.lambda1
        sparse = self.config.fusion in SUM_FUSIONS
        batch = (rgb if rgb is not None else labels)
        assert batch is not None
        zeros = torch.zeros(batch.shape[0], self.branch_dim, device=batch.device)
        if rgb is not None and not (sparse and lam == 0.0):
            if self.config.input_norm == "image":
                mean = rgb.mean(dim=(2, 3), keepdim=True)
                std = rgb.std(dim=(2, 3), keepdim=True)
                rgb = (rgb - mean) / (std + 0.05)
            v_rgb = self.rgb_pool(self.rgb_trunk(rgb))
        else:
            v_rgb = zeros
        if labels is not None and not (sparse and lam == 1.0):
            v_sem = self.sem_pool(self.sem_trunk(self.semantic_input(labels)))
        else:
            v_sem = zeros
        return v_rgb, v_sem

    def forward_branches(self, rgb: Tensor | None, labels: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """(descriptor, RGB NetVLAD vector, semantic NetVLAD vector): ``forward`` and the two
        branch vectors it fused (training puts a loss on each branch as well)."""
        v_rgb, v_sem = self.branches(rgb, labels)
        fused = fuse(v_rgb, v_sem, self.config.lambda1, self.config.fusion)
        out: Tensor = self.head(fused)
        return out, v_rgb, v_sem

    def active_branches(self) -> tuple[bool, bool]:
        """(RGB, semantic): whether each branch has a weight > 0 in the descriptor."""
        lam = self.config.lambda1
        return lam > 0.0, lam < 1.0

    def forward(self, rgb: Tensor | None, labels: Tensor | None) -> Tensor:
        return self.forward_branches(rgb, labels)[0]


def load_external_weights(model: HybridNet, state: Mapping[str, Tensor]) -> list[str]:
    """Load a torchvision VGG16 state dict or a pytorch-NetVLAD checkpoint into both branches.

    torchvision keys ``features.N.*`` fill both trunks (classifier keys are ignored);
    pytorch-NetVLAD keys ``encoder.N.*`` fill both trunks and ``pool.centroids`` /
    ``pool.conv.*`` both NetVLAD layers. A full HybridNet state dict loads as is. Returns
    the model keys that were filled.

    Raises:
        ValueError: nothing in ``state`` fits, or a tensor's shape differs from the model's.
    """
    if "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]
    own = model.state_dict()
    mapped: dict[str, Tensor] = {}
    if any(k in own for k in state):
        mapped = {k: v for k, v in state.items() if k in own}
    else:
        for key, value in state.items():
            for prefix in ("features.", "encoder.", "module.encoder.", "module.features."):
                if key.startswith(prefix):
                    rest = "features." + key[len(prefix):]
                    mapped[f"rgb_trunk.{rest}"] = value
                    mapped[f"sem_trunk.{rest}"] = value
            for prefix in ("pool.", "module.pool."):
                if key.startswith(prefix):
                    rest = key[len(prefix):]
                    mapped[f"rgb_pool.{rest}"] = value
                    mapped[f"sem_pool.{rest}"] = value
    mapped = {k: v for k, v in mapped.items() if k in own}
    if not mapped:
        raise ValueError(
            "no tensor in the weights fits this model (expected torchvision 'features.N.*', "
            "pytorch-NetVLAD 'encoder.N.*' / 'pool.*', or a logloc hybrid state dict)"
        )
    for key, value in mapped.items():
        if tuple(value.shape) != tuple(own[key].shape):
            raise ValueError(
                f"weight {key} has shape {tuple(value.shape)}, the model expects {tuple(own[key].shape)}"
            )
    model.load_state_dict(mapped, strict=False)
    logger.info("loaded %d of %d tensors from external weights", len(mapped), len(own))
    return sorted(mapped)
