"""PSPNet shapes, the pyramid pooling module's global context, presets and configs."""

from __future__ import annotations

import pytest
import torch

from logloc.errors import UsageError
from logloc.models.segmentation import (
    PSPNet,
    PSPNetConfig,
    PyramidPooling,
    count_parameters,
    preset,
)


@pytest.fixture(scope="module")
def cpu_net() -> PSPNet:
    torch.manual_seed(0)
    return PSPNet(preset("cpu", 12)).eval()


@pytest.mark.parametrize(("h", "w"), [(120, 160), (97, 131), (48, 64)])
def test_logits_at_input_size_and_features_at_stride_8(cpu_net: PSPNet, h: int, w: int) -> None:
    with torch.no_grad():
        out = cpu_net.forward_features(torch.randn(2, 3, h, w))
    assert out.logits.shape == (2, 12, h, w)
    assert out.features.shape[:2] == (2, cpu_net.feature_channels)
    assert out.features.shape[2] == pytest.approx(h / 8, abs=1)
    assert out.features.shape[3] == pytest.approx(w / 8, abs=1)


def test_pyramid_pooling_bins_and_channels() -> None:
    ppm = PyramidPooling(32, (1, 2, 3, 6), 8).eval()
    assert ppm.out_channels == 32 + 4 * 8
    x = torch.randn(1, 32, 15, 20)
    with torch.no_grad():
        y = ppm(x)
    assert y.shape == (1, 64, 15, 20)
    assert torch.equal(y[:, :32], x)  # the features themselves pass through


def test_pyramid_pooling_gives_every_pixel_global_context() -> None:
    # A change confined to one corner reaches the opposite corner through the pooled
    # levels (bin 1 averages the whole map), not through the passed-through features.
    torch.manual_seed(0)
    ppm = PyramidPooling(16, (1, 2, 3, 6), 4).eval()
    x = torch.randn(1, 16, 15, 20)
    y = x.clone()
    y[..., :2, :2] += 5.0
    with torch.no_grad():
        a, b = ppm(x), ppm(y)
    assert torch.equal(a[:, :16, -1, -1], b[:, :16, -1, -1])
    assert not torch.allclose(a[:, 16:, -1, -1], b[:, 16:, -1, -1])


def test_presets_and_unknown_name() -> None:
    cpu = preset("cpu", 12)
    paper = preset("paper", 19)
    assert cpu.bins == paper.bins == (1, 2, 3, 6)
    assert paper.block == "bottleneck" and paper.depths == (3, 4, 6, 3)
    assert count_parameters(PSPNet(cpu)) < 1_000_000
    with pytest.raises(UsageError, match="cpu, paper"):
        preset("huge", 12)


def test_paper_preset_is_resnet50_sized() -> None:
    net = PSPNet(preset("paper", 19))
    assert net.trunk.out_channels == 2048
    assert 40_000_000 < count_parameters(net) < 60_000_000


@pytest.mark.slow
def test_paper_preset_forward() -> None:
    net = PSPNet(preset("paper", 19)).eval()
    with torch.no_grad():
        assert net(torch.randn(1, 3, 65, 81)).shape == (1, 19, 65, 81)


def test_config_round_trip_and_validation() -> None:
    cfg = preset("cpu", 7)
    assert PSPNetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(UsageError, match="unknown PSPNet config keys"):
        PSPNetConfig.from_dict({**cfg.to_dict(), "colour": 1})
    with pytest.raises(UsageError, match="block"):
        PSPNet(PSPNetConfig(num_classes=3, block="vit"))


def test_street_preset_is_the_mid_sized_camvid_trunk() -> None:
    net = PSPNet(preset("street", 11)).eval()
    assert 1_000_000 < count_parameters(net) < 2_000_000 and net.trunk.out_channels == 160
    assert net(torch.zeros(1, 3, 48, 64)).shape == (1, 11, 48, 64)
