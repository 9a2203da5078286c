"""Trunks: torchvision layout of VGG16, declared out_channels, and loading outside weights."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from logloc.models.backbones import LightTrunk, VGG16Trunk, create_backbone
from logloc.models.hybrid import HybridConfig, HybridNet, load_external_weights

TORCHVISION_CONV_INDICES = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]


@pytest.fixture(scope="module")
def donor() -> VGG16Trunk:
    return VGG16Trunk()


@pytest.fixture(scope="module")
def vgg_net() -> HybridNet:
    return HybridNet(HybridConfig(backbone="vgg16", num_clusters=32, width=64, height=48))


def test_vgg16_parameter_names_follow_torchvision(donor: VGG16Trunk) -> None:
    trunk = donor
    convs = [i for i, m in enumerate(trunk.features) if isinstance(m, nn.Conv2d)]
    assert convs == TORCHVISION_CONV_INDICES
    assert set(trunk.state_dict()) == {f"features.{i}.{p}" for i in convs for p in ("weight", "bias")}
    assert trunk.out_channels == 512
    # Four 2x2 pools: stride 16; conv5_3 is last (no ReLU after it, as NetVLAD crops).
    assert isinstance(trunk.features[-1], nn.Conv2d)
    assert trunk(torch.randn(1, 3, 64, 48)).shape == (1, 512, 4, 3)


def test_fine_trunk_keeps_a_64x32_frame() -> None:
    trunk = create_backbone("fine", 8)
    assert isinstance(trunk.features[0], nn.Conv2d) and trunk.features[0].stride == (1, 1)
    assert trunk.out_channels == 256
    # total stride 8: a 64x32 Nordland frame at 96x64 still gives a 12x8 grid of features
    assert trunk(torch.randn(2, 3, 64, 96)).shape == (2, 256, 8, 12)
    assert trunk(torch.randn(1, 3, 32, 64)).shape == (1, 256, 4, 8)


def test_light_trunk_declares_its_channels() -> None:
    trunk = LightTrunk(out_channels=256, width=8)
    assert trunk.out_channels == 256
    assert trunk(torch.randn(2, 3, 72, 96)).shape == (2, 256, 9, 12)
    with pytest.raises(ValueError, match="choose one of"):
        create_backbone("resnet")


def test_torchvision_state_dict_fills_both_trunks(donor: VGG16Trunk, vgg_net: HybridNet) -> None:
    state = {k: torch.randn_like(v) for k, v in donor.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(4096, 25088)[:2]  # ignored
    net = vgg_net
    loaded = load_external_weights(net, state)
    assert "rgb_trunk.features.28.weight" in loaded and "sem_trunk.features.0.bias" in loaded
    assert torch.equal(net.rgb_trunk.features[28].weight, state["features.28.weight"])
    assert torch.equal(net.sem_trunk.features[0].bias, state["features.0.bias"])


def test_pytorch_netvlad_checkpoint_fills_trunks_and_pools(donor: VGG16Trunk,
                                                          vgg_net: HybridNet) -> None:
    state: dict[str, torch.Tensor] = {f"encoder.{k[len('features.'):]}": torch.randn_like(v)
                                      for k, v in donor.state_dict().items()}
    state["pool.centroids"] = torch.randn(32, 512)
    state["pool.conv.weight"] = torch.randn(32, 512, 1, 1)
    net = vgg_net
    load_external_weights(net, {"state_dict": state, "epoch": 5})  # type: ignore[dict-item]
    assert torch.equal(net.rgb_trunk.features[2].weight, state["encoder.2.weight"])
    assert torch.equal(net.sem_pool.centroids, state["pool.centroids"])
    assert torch.equal(net.rgb_pool.conv.weight, state["pool.conv.weight"])


def test_foreign_or_misshapen_weights_are_refused(vgg_net: HybridNet) -> None:
    net = vgg_net
    with pytest.raises(ValueError, match="no tensor"):
        load_external_weights(net, {"fc.weight": torch.zeros(3)})
    with pytest.raises(ValueError, match="shape"):
        load_external_weights(net, {"features.0.weight": torch.zeros(64, 1, 3, 3)})
