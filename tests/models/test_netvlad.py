"""NetVLAD pooling: dimensions, normalisation, orderlessness and centroid initialisation."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from logloc.models.pooling import NetVLAD


def test_output_is_k_times_c_unit_vector_with_equal_blocks() -> None:
    pool = NetVLAD(num_clusters=8, dim=16)
    out = pool(torch.randn(3, 16, 5, 7))
    assert out.shape == (3, 8 * 16)
    assert torch.allclose(out.norm(dim=1), torch.ones(3), atol=1e-5)
    # Intra-normalisation then global: every non-empty cluster block has norm 1/sqrt(K).
    blocks = out.view(3, 8, 16).norm(dim=2)
    assert torch.allclose(blocks, torch.full_like(blocks, 8 ** -0.5), atol=1e-4)


def test_orderless_over_positions() -> None:
    pool = NetVLAD(num_clusters=4, dim=8)
    x = torch.randn(1, 8, 4, 6)
    flat = x.view(1, 8, 24)
    shuffled = flat[:, :, torch.randperm(24)].view(1, 8, 4, 6)
    assert torch.allclose(pool(x), pool(shuffled), atol=1e-5)


def test_init_centroids_makes_assignment_pick_the_nearest_centroid() -> None:
    gen = torch.Generator().manual_seed(0)
    centres = F.normalize(torch.randn(4, 8, generator=gen), dim=1)
    feats = torch.cat([c + 0.05 * torch.randn(50, 8, generator=gen) for c in centres])
    pool = NetVLAD(num_clusters=4, dim=8, alpha=50.0)
    pool.init_centroids(feats, iterations=20)
    assert torch.allclose(pool.centroids.norm(dim=1), torch.ones(4), atol=1e-5)
    x = F.normalize(feats, dim=1)
    conv_choice = pool.conv(x[:, :, None, None]).squeeze(-1).squeeze(-1).argmax(dim=1)
    nearest = (x @ pool.centroids.T).argmax(dim=1)
    assert torch.equal(conv_choice, nearest)
    # Each true centre has a learned centroid close to it.
    assert ((centres @ pool.centroids.T).max(dim=1).values > 0.95).all()


def test_coordinates_make_netvlad_see_the_layout() -> None:
    """Plain NetVLAD is orderless: moving features around leaves it unchanged; with
    coord_weight the same features in other places give another vector."""
    import torch

    from logloc.models.pooling import NetVLAD

    torch.manual_seed(0)
    feats = torch.randn(1, 14, 4, 6)
    swapped = torch.cat([feats[..., 3:], feats[..., :3]], dim=3)
    plain = NetVLAD(8, 14)
    assert torch.allclose(plain(feats), plain(swapped), atol=1e-5)
    coords = NetVLAD(8, 16, coord_weight=1.5)
    local = coords.local_features(feats)
    assert local.shape == (1, 16, 4, 6)
    assert torch.allclose(local[0, 14, 0], 1.5 * torch.linspace(-1, 1, 6))
    assert torch.allclose(local[0, 15, :, 0], 1.5 * torch.linspace(-1, 1, 4))
    assert not torch.allclose(coords(feats), coords(swapped), atol=1e-3)
    assert coords(feats).shape == (1, 8 * 16)
