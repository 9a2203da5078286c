"""PSPNet: a dilated residual trunk, the pyramid pooling module and a per-pixel classifier."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from logloc.errors import UsageError


@dataclass(frozen=True)
class PSPNetConfig:
    """Shape of a PSPNet. Stages after the first stride-2 ones are dilated (output stride 8).

    ``block`` is ``basic`` (two 3x3 convs, ResNet-18/34) or ``bottleneck`` (1x1-3x3-1x1 with
    4x expansion, ResNet-50/101). ``widths`` are the stage widths before expansion,
    ``depths`` the blocks per stage, ``strides``/``dilations`` per stage.
    """

    num_classes: int
    block: str = "basic"
    stem_channels: int = 16
    widths: tuple[int, ...] = (16, 32, 64, 96)
    depths: tuple[int, ...] = (1, 1, 1, 1)
    strides: tuple[int, ...] = (1, 2, 1, 1)
    dilations: tuple[int, ...] = (1, 1, 2, 4)
    bins: tuple[int, ...] = (1, 2, 3, 6)
    ppm_channels: int = 24  # per bin
    head_channels: int = 64
    dropout: float = 0.1
    deep_stem: bool = False  # three 3x3 convs instead of one 7x7 (PSPNet's ResNet)

    def validate(self) -> None:
        n = len(self.widths)
        if not (len(self.depths) == len(self.strides) == len(self.dilations) == n) or n == 0:
            raise UsageError(
                f"PSPNet config needs equal, non-empty widths/depths/strides/dilations, got {self}"
            )
        if self.block not in _BLOCKS:
            raise UsageError(f"unknown PSPNet block {self.block!r}; choose one of {', '.join(_BLOCKS)}")
        if self.num_classes < 2:
            raise UsageError(f"PSPNet needs at least 2 classes, got {self.num_classes}")
        if not self.bins or min(self.bins) < 1:
            raise UsageError(f"PSPNet pyramid bins must be positive, got {self.bins}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PSPNetConfig:
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise UsageError(f"unknown PSPNet config keys {sorted(unknown)}")
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**kw)


def preset(name: str, num_classes: int) -> PSPNetConfig:
    """Named shapes: ``cpu`` (about 0.4 M parameters), ``street`` (1.4 M, the CamVid
    segmenter) and ``paper`` (dilated ResNet-50 PSPNet).

    Raises:
        UsageError: for an unknown name, listing the choices.
    """
    factory = PRESETS.get(name)
    if factory is None:
        raise UsageError(f"unknown PSPNet preset {name!r}; choose one of {', '.join(PRESETS)}")
    return factory(num_classes)


def _cpu(num_classes: int) -> PSPNetConfig:
    return PSPNetConfig(num_classes=num_classes)


def _paper(num_classes: int) -> PSPNetConfig:
    # Zhao et al. 2017: ResNet-50 with a deep stem, dilation 2 and 4 in the last two stages,
    # 2048-channel features reduced to 512 per pyramid level, a 512-channel 3x3 head.
    return PSPNetConfig(
        num_classes=num_classes, block="bottleneck", stem_channels=128, widths=(64, 128, 256, 512),
        depths=(3, 4, 6, 3), strides=(1, 2, 1, 1), dilations=(1, 1, 2, 4), ppm_channels=512,
        head_channels=512, dropout=0.1, deep_stem=True,
    )


def _street(num_classes: int) -> PSPNetConfig:
    # The real-image (CamVid) segmenter: about 1.4 M parameters, two blocks in the first
    # three stages, sized so a 70-minute single-thread CPU training sees ~65 CamVid epochs.
    return PSPNetConfig(
        num_classes=num_classes, stem_channels=32, widths=(32, 64, 128, 160), depths=(2, 2, 2, 1),
        ppm_channels=32, head_channels=96,
    )


PRESETS = {"cpu": _cpu, "paper": _paper, "street": _street}


def _bn_relu(channels: int) -> list[nn.Module]:
    return [nn.BatchNorm2d(channels), nn.ReLU(inplace=True)]


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int, dilation: int) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, cout, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.down(x), inplace=True)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int, dilation: int) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = F.relu(self.bn2(self.conv2(y)), inplace=True)
        y = self.bn3(self.conv3(y))
        return F.relu(y + self.down(x), inplace=True)


_BLOCKS: dict[str, type[BasicBlock] | type[Bottleneck]] = {"basic": BasicBlock, "bottleneck": Bottleneck}


class Trunk(nn.Module):
    """Residual feature extractor at output stride 8 (stem /4, then the configured stages)."""

    def __init__(self, config: PSPNetConfig) -> None:
        super().__init__()
        c = config.stem_channels
        stem: list[nn.Module]
        if config.deep_stem:
            stem = [nn.Conv2d(3, c // 2, 3, 2, 1, bias=False), *_bn_relu(c // 2),
                    nn.Conv2d(c // 2, c // 2, 3, 1, 1, bias=False), *_bn_relu(c // 2),
                    nn.Conv2d(c // 2, c, 3, 1, 1, bias=False), *_bn_relu(c)]
        else:
            stem = [nn.Conv2d(3, c, 7, 2, 3, bias=False), *_bn_relu(c)]
        self.stem = nn.Sequential(*stem, nn.MaxPool2d(3, 2, 1))
        block = _BLOCKS[config.block]
        stages: list[nn.Module] = []
        cin = c
        for width, depth, stride, dilation in zip(
            config.widths, config.depths, config.strides, config.dilations, strict=True
        ):
            blocks: list[nn.Module] = []
            for i in range(depth):
                blocks.append(block(cin, width, stride if i == 0 else 1, dilation))
                cin = width * block.expansion
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.Sequential(*stages)
        self.out_channels = cin

    def forward(self, x: Tensor) -> Tensor:
        return self.stages(self.stem(x))


class PyramidPooling(nn.Module):
    """Average-pool the features to b x b for each bin, reduce, upsample, concatenate."""

    def __init__(self, cin: int, bins: tuple[int, ...], channels: int) -> None:
        super().__init__()
        self.bins = bins
        self.levels = nn.ModuleList(
            nn.Sequential(nn.Conv2d(cin, channels, 1, bias=False), *_bn_relu(channels)) for _ in bins
        )
        self.out_channels = cin + channels * len(bins)

    def forward(self, x: Tensor) -> Tensor:
        h, w = x.shape[-2:]
        outs = [x]
        for b, level in zip(self.bins, self.levels, strict=True):
            y = level(F.adaptive_avg_pool2d(x, b))
            outs.append(F.interpolate(y, size=(h, w), mode="bilinear", align_corners=False))
        return torch.cat(outs, dim=1)


@dataclass
class PSPNetOutput:
    """Logits at the input size, and the head features (B, C, H/8, W/8) before the classifier."""

    logits: Tensor
    features: Tensor = field(repr=False)


class PSPNet(nn.Module):
    """Trunk -> pyramid pooling (bins 1, 2, 3, 6) -> 3x3 conv head -> 1x1 classifier."""

    def __init__(self, config: PSPNetConfig) -> None:
        super().__init__()
        config.validate()
        self.config = config
        self.trunk = Trunk(config)
        self.ppm = PyramidPooling(self.trunk.out_channels, config.bins, config.ppm_channels)
        self.head = nn.Sequential(
            nn.Conv2d(self.ppm.out_channels, config.head_channels, 3, 1, 1, bias=False),
            *_bn_relu(config.head_channels),
        )
        self.dropout = nn.Dropout2d(config.dropout)
        self.classifier = nn.Conv2d(config.head_channels, config.num_classes, 1)
        self.feature_channels = config.head_channels
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward_features(self, x: Tensor) -> PSPNetOutput:
        """Normalised (B, 3, H, W) images -> logits upsampled to (H, W) and head features."""
        feats = self.head(self.ppm(self.trunk(x)))
        low = self.classifier(self.dropout(feats))
        logits = F.interpolate(low, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return PSPNetOutput(logits, feats)

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_features(x).logits


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
