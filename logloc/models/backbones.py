"""Convolutional trunks for the hybrid descriptor: VGG16 (torchvision layout) and a light CPU one."""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor, nn

# torchvision's VGG16 "D" configuration; "M" is a 2x2 max pool.
_VGG16_CFG: tuple[int | str, ...] = (
    64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512,
)


class Backbone(nn.Module):
    """A trunk mapping (B, in_channels, H, W) images to (B, out_channels, h, w) features."""

    out_channels: int
    in_channels: int
    features: nn.Sequential

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.features(x)
        return out


class VGG16Trunk(Backbone):
    """VGG16 up to conv5_3 (before its ReLU and the last pool), as NetVLAD crops it.

    Parameters are named ``features.N.weight`` / ``features.N.bias`` with torchvision's
    indices (conv layers at 0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28), so a
    torchvision VGG16 state dict or a pytorch-NetVLAD ``encoder.N`` checkpoint loads
    without renaming beyond the prefix.
    """

    def __init__(self, in_channels: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = in_channels
        for item in _VGG16_CFG:
            if item == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            else:
                assert isinstance(item, int)
                layers += [nn.Conv2d(channels, item, kernel_size=3, padding=1), nn.ReLU(inplace=True)]
                channels = item
        # pytorch-NetVLAD drops the final ReLU: conv5_3 responses go to the pooling signed.
        self.features = nn.Sequential(*layers[:-1])
        self.in_channels = in_channels
        self.out_channels = 512


def _kaiming_init(features: nn.Sequential) -> None:
    """He initialisation for ReLU trunks trained from scratch (no weights can be downloaded)."""
    for m in features:
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            if m.bias is not None:
                nn.init.zeros_(m.bias)


class LightTrunk(Backbone):
    """A small strided CNN for CPU work: 4 conv layers, total stride 8, ``out_channels`` out.

    Same contract as VGG16Trunk (declares ``out_channels``; last conv has no ReLU), so the
    NetVLAD pooling and head are built from it unchanged.
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 256, width: int = 16) -> None:
        super().__init__()
        w = width
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, w, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(4 * w, out_channels, 3, padding=1),
        )
        _kaiming_init(self.features)
        self.in_channels = in_channels
        self.out_channels = out_channels


class FineTrunk(Backbone):
    """A small CNN for low-resolution input (e.g. 64x32 Nordland frames): total stride 8,
    but the first layer keeps full resolution and every stride-2 layer follows a stride-1
    one, so fine structure of a tiny image reaches the features instead of being dropped
    by an early 5x5 stride-2 layer (LightTrunk). Seven 3x3 convs: ``width``, 2w, 2w, 4w,
    4w, 8w, then ``out_channels`` without ReLU (the VGG16Trunk contract).
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 256, width: int = 16) -> None:
        super().__init__()
        w = width
        plan = ((in_channels, w, 1), (w, 2 * w, 2), (2 * w, 2 * w, 1), (2 * w, 4 * w, 2),
                (4 * w, 4 * w, 1), (4 * w, 8 * w, 2), (8 * w, out_channels, 1))
        layers: list[nn.Module] = []
        for cin, cout, stride in plan:
            layers += [nn.Conv2d(cin, cout, 3, stride=stride, padding=1), nn.ReLU(inplace=True)]
        self.features = nn.Sequential(*layers[:-1])
        _kaiming_init(self.features)
        self.in_channels = in_channels
        self.out_channels = out_channels


BACKBONES: dict[str, Callable[[int, int], Backbone]] = {
    "vgg16": lambda width, out: VGG16Trunk(),
    "light": lambda width, out: LightTrunk(width=width, out_channels=out),
    "fine": lambda width, out: FineTrunk(width=width, out_channels=out),
}


def create_backbone(name: str, width: int = 16, out_channels: int = 256) -> Backbone:
    """The trunk called ``name`` ("vgg16", "light" or "fine"); ``width`` sizes the small ones.

    Raises:
        ValueError: unknown name (the message lists the choices).
    """
    factory = BACKBONES.get(name)
    if factory is None:
        raise ValueError(f"unknown backbone '{name}'; choose one of: {', '.join(sorted(BACKBONES))}")
    return factory(width, out_channels)
