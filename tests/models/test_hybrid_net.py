"""Fusion, head and the hybrid network end to end (shapes, lambda, branch skipping)."""

from __future__ import annotations

import pytest
import torch

from logloc.models.fusion import fuse
from logloc.models.head import HybridHead
from logloc.models.hybrid import HybridConfig, HybridNet


def test_fusion_sum_and_concat() -> None:
    rgb, sem = torch.ones(2, 4), torch.full((2, 4), 3.0)
    assert torch.allclose(fuse(rgb, sem, 0.25, "sum"), torch.full((2, 4), 0.25 + 0.75 * 3))
    cat = fuse(rgb, sem, 0.25, "concat")
    assert cat.shape == (2, 8)
    assert torch.allclose(cat[:, :4], torch.full((2, 4), 0.25))
    assert torch.allclose(cat[:, 4:], torch.full((2, 4), 2.25))
    with pytest.raises(ValueError, match="lambda1"):
        fuse(rgb, sem, 1.5, "sum")
    with pytest.raises(ValueError, match="lambda1"):
        fuse(rgb, sem, -0.1, "energy")
    with pytest.raises(ValueError, match="unknown fusion"):
        fuse(rgb, sem, 0.5, "max")


def test_energy_fusion_makes_lambda_the_share_of_squared_distances() -> None:
    # two unit vectors in unrelated coordinates, as the branches' NetVLAD vectors are
    gen = torch.Generator().manual_seed(0)
    rgb_a, rgb_b, sem_a, sem_b = torch.nn.functional.normalize(torch.randn(4, 1, 16384, generator=gen), dim=2)
    for lam in (0.2, 0.5, 0.8):
        a, b = fuse(rgb_a, sem_a, lam, "energy"), fuse(rgb_b, sem_b, lam, "energy")
        assert a.norm().item() == pytest.approx(1.0, abs=0.02)
        share = lam * (rgb_a - rgb_b).square().sum() / (a - b).square().sum()
        assert share.item() == pytest.approx(lam, abs=0.03)
        # the plain weighted sum gives the RGB branch lambda1^2 : lambda2^2 instead
        s_a, s_b = fuse(rgb_a, sem_a, lam, "sum"), fuse(rgb_b, sem_b, lam, "sum")
        plain = lam ** 2 * (rgb_a - rgb_b).square().sum() / (s_a - s_b).square().sum()
        assert plain.item() == pytest.approx(lam ** 2 / (lam ** 2 + (1 - lam) ** 2), abs=0.03)
    assert torch.equal(fuse(rgb_a, sem_a, 1.0, "energy"), rgb_a)


def test_head_maps_16k_to_unit_1024() -> None:
    head = HybridHead(16384, channels=2, kind="pool")
    out = head(torch.randn(3, 2 * 16384))
    assert out.shape == (3, 1024)
    assert torch.allclose(out.norm(dim=1), torch.ones(3), atol=1e-5)
    with pytest.raises(ValueError, match="square"):
        HybridHead(1000, kind="pool")


def test_local_head_starts_as_its_conv_projection() -> None:
    """The local head's FC correction starts at zero: its output is the normalised 1024
    numbers of its last conv, a projection of the whole vector (no pooling)."""
    head = HybridHead(16384, kind="local")
    x = torch.randn(3, 16384)
    with torch.no_grad():
        z = head.convs(x.view(3, 1, 128, 128) * 128.0).flatten(1)
        out = head(x)
    assert z.shape == (3, 1024) and out.shape == (3, 1024)
    assert torch.allclose(out, torch.nn.functional.normalize(z, dim=1), atol=1e-6)
    # every block of the input reaches the output: a change anywhere changes it
    y = x.clone()
    y[:, -1] += 1.0
    with torch.no_grad():
        assert not torch.allclose(head(y), out)
    assert HybridHead(16384, channels=2, kind="local")(torch.randn(2, 32768)).shape == (2, 1024)
    with pytest.raises(ValueError, match="unknown head"):
        HybridHead(16384, kind="mean")
    # checkpoints without the field keep the first layout
    assert HybridConfig().head == "pool" and HybridConfig.from_dict({}).head == "pool"
    with pytest.raises(ValueError, match="unknown head"):
        HybridConfig(head="mean")


def _inputs(seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(2, 3, 24, 32, generator=gen), torch.randint(0, 12, (2, 24, 32), generator=gen)


@pytest.mark.parametrize("fusion", ["sum", "energy", "concat"])
def test_network_output(fusion: str) -> None:
    net = HybridNet(HybridConfig(width=32, height=24, fusion=fusion, trunk_width=4)).eval()
    rgb, labels = _inputs(0)
    out = net(rgb, labels)
    assert out.shape == (2, 1024)
    assert torch.allclose(out.norm(dim=1), torch.ones(2), atol=1e-5)
    assert net.branch_dim == 16384


def test_lambda_one_ignores_semantics_and_zero_ignores_rgb() -> None:
    rgb_a, lab_a = _inputs(0)
    rgb_b, lab_b = _inputs(1)
    rgb_only = HybridNet(HybridConfig(width=32, height=24, lambda1=1.0, trunk_width=4)).eval()
    with torch.no_grad():
        assert torch.allclose(rgb_only(rgb_a, lab_a), rgb_only(rgb_a, lab_b))
        assert torch.allclose(rgb_only(rgb_a, None), rgb_only(rgb_a, lab_a))
        assert not torch.allclose(rgb_only(rgb_a, lab_a), rgb_only(rgb_b, lab_a))
    sem_only = HybridNet(HybridConfig(width=32, height=24, lambda1=0.0, trunk_width=4)).eval()
    with torch.no_grad():
        assert torch.allclose(sem_only(rgb_a, lab_a), sem_only(rgb_b, lab_a))
        assert not torch.allclose(sem_only(rgb_a, lab_a), sem_only(rgb_a, lab_b))


def test_forward_branches_gives_the_descriptor_and_the_fused_vectors() -> None:
    rgb, labels = _inputs(0)
    for lam, active in ((0.5, (True, True)), (1.0, (True, False)), (0.0, (False, True))):
        net = HybridNet(HybridConfig(width=32, height=24, lambda1=lam, trunk_width=4)).eval()
        assert net.active_branches() == active
        with torch.no_grad():
            desc, v_rgb, v_sem = net.forward_branches(rgb, labels)
            assert torch.equal(desc, net(rgb, labels))
            assert torch.allclose(net.head(fuse(v_rgb, v_sem, lam, net.config.fusion)), desc)
            for vec, used in zip((v_rgb, v_sem), active, strict=True):
                assert vec.shape == (2, net.branch_dim)
                # a weighted branch is a unit NetVLAD vector, an unweighted one is not computed
                norms = torch.ones(2) if used else torch.zeros(2)
                assert torch.allclose(vec.norm(dim=1), norms, atol=1e-5)


def test_config_round_trip_and_checks() -> None:
    cfg = HybridConfig(lambda1=0.3, fusion="concat")
    assert HybridConfig.from_dict({**cfg.to_dict(), "future_key": 1}) == cfg
    with pytest.raises(ValueError, match="backbone"):
        HybridConfig(backbone="resnet")


def test_semantic_trunk_can_differ_from_the_rgb_one() -> None:
    from logloc.models.backbones import FineTrunk, LightTrunk

    cfg = HybridConfig(width=32, height=24, backbone="fine", sem_backbone="light", trunk_width=4,
                       coord_weight=1.5)
    net = HybridNet(cfg).eval()
    assert isinstance(net.rgb_trunk, FineTrunk) and isinstance(net.sem_trunk, LightTrunk)
    rgb, labels = _inputs(0)
    assert net(rgb, labels).shape == (2, 1024)
    # a checkpoint's config without the key (written before it existed): the same trunk twice
    old = {k: v for k, v in cfg.to_dict().items() if k != "sem_backbone"}
    assert HybridConfig.from_dict(old).semantic_backbone == "fine"
    assert HybridConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="backbone"):
        HybridConfig(sem_backbone="resnet")
    with pytest.raises(ValueError, match="branches must match"):
        HybridNet(HybridConfig(backbone="vgg16", sem_backbone="light"))


def test_semantic_input_is_the_one_hot_convolution() -> None:
    import torch.nn.functional as F

    net = HybridNet(HybridConfig(width=32, height=24, trunk_width=4))
    _, labels = _inputs(3)
    onehot = F.one_hot(labels, 12).permute(0, 3, 1, 2).float()
    ref = net.sem_embed(onehot)
    ref.square().sum().backward()
    ref_grad = net.sem_embed.weight.grad.clone()
    net.sem_embed.weight.grad = None
    ref_bias = net.sem_embed.bias.grad.clone()
    net.sem_embed.bias.grad = None
    out = net.semantic_input(labels)
    assert out.shape == ref.shape and out.is_contiguous()
    assert torch.allclose(out, ref, atol=1e-6)
    out.square().sum().backward()
    assert torch.allclose(net.sem_embed.weight.grad, ref_grad, atol=1e-4)
    assert torch.allclose(net.sem_embed.bias.grad, ref_bias, atol=1e-4)


def full_input(net: HybridNet, labels: torch.Tensor) -> torch.Tensor:
    """The embedded class map without any scaling (the one-hot convolution)."""
    onehot = torch.nn.functional.one_hot(labels, net.config.num_classes).permute(0, 3, 1, 2).float()
    out: torch.Tensor = net.sem_embed(onehot)
    return out


def test_sem_scale_feeds_the_semantic_branch_a_smaller_class_map() -> None:
    rgb, labels = _inputs(0)
    net = HybridNet(HybridConfig(width=32, height=24, trunk_width=4, sem_scale=0.5)).eval()
    with torch.no_grad():
        _, v_sem = net.branches(rgb, labels)
        # nearest neighbour at exactly half size keeps every other row and column
        small = labels[:, ::2, ::2]
        assert net.semantic_input(labels).shape == (2, 3, 12, 16)
        ref = net.sem_pool(net.sem_trunk(full_input(net, small)))
        assert torch.allclose(v_sem, ref, rtol=1e-4, atol=1e-5)
        full = HybridNet(HybridConfig(width=32, height=24, trunk_width=4)).eval()
        full.load_state_dict(net.state_dict())
        assert not torch.allclose(full.branches(rgb, labels)[1], v_sem)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="sem_scale"):
            HybridConfig(sem_scale=bad)
