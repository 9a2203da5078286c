"""NetVLAD pooling (Arandjelovic et al.): soft-assigned residual aggregation to K x C dims."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

_EPS = 1e-12


class NetVLAD(nn.Module):
    """NetVLAD layer over (B, C, h, w) features, giving (B, K * C) L2-normalised vectors.

    Parameter names (``centroids`` (K, C), ``conv`` a 1x1 Conv2d C -> K) match
    pytorch-NetVLAD's ``pool.*`` so its checkpoints load. Local features are L2-normalised
    over channels first; the output is intra-normalised per cluster, then globally.

    Args:
        num_clusters: K.
        dim: C, the trunk's out_channels.
        alpha: sharpness of the soft assignment used by ``init_centroids``.
        bias: whether the assignment conv has a bias (pytorch-NetVLAD's vladv2).
    """

    def __init__(self, num_clusters: int, dim: int, alpha: float = 100.0, bias: bool = True,
                 coord_weight: float = 0.0) -> None:
        super().__init__()
        self.num_clusters = num_clusters
        self.dim = dim
        # > 0: the last 2 of the dim channels are the feature's image position (x, y in
        # [-1, 1]) times this weight, appended after the trunk's dim - 2 channels are
        # L2-normalised, so that assignments and residuals keep the scene's layout.
        self.coord_weight = coord_weight
        self.alpha = alpha
        self.conv = nn.Conv2d(dim, num_clusters, kernel_size=1, bias=bias)
        self.centroids = nn.Parameter(F.normalize(torch.randn(num_clusters, dim), dim=1))
        self._set_assignment()

    @property
    def out_dim(self) -> int:
        return self.num_clusters * self.dim

    def _set_assignment(self) -> None:
        with torch.no_grad():
            c = self.centroids
            self.conv.weight.copy_((2.0 * self.alpha * c)[:, :, None, None])
            if self.conv.bias is not None:
                self.conv.bias.copy_(-self.alpha * (c * c).sum(dim=1))

    @torch.no_grad()
    def init_centroids(self, features: Tensor, iterations: int = 10, seed: int = 0) -> None:
        """Centroids from spherical k-means on sampled local features (N, C), then the
        assignment conv set so it starts as a soft nearest-centroid rule."""
        x = F.normalize(features.float(), dim=1)
        gen = torch.Generator().manual_seed(seed)
        if x.shape[0] < self.num_clusters:
            raise ValueError(
                f"NetVLAD needs >= {self.num_clusters} local features to initialise, got {x.shape[0]}"
            )
        c = x[torch.randperm(x.shape[0], generator=gen)[: self.num_clusters]].clone()
        for _ in range(iterations):
            assign = (x @ c.T).argmax(dim=1)
            sums = torch.zeros_like(c).index_add_(0, assign, x)
            counts = torch.bincount(assign, minlength=self.num_clusters)
            keep = counts > 0
            c[keep] = F.normalize(sums[keep], dim=1)
        self.centroids.copy_(c)
        self._set_assignment()

    def local_features(self, x: Tensor) -> Tensor:
        """(B, C', h, w) trunk output -> (B, dim, h, w) local features as pooled."""
        x = F.normalize(x, dim=1)
        if self.coord_weight > 0:
            b, _, h, w = x.shape
            ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype)
            xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype)
            grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), 0)  # (2, h, w)
            x = torch.cat([x, self.coord_weight * grid.expand(b, 2, h, w)], dim=1)
        return x

    def forward(self, x: Tensor) -> Tensor:
        x = self.local_features(x)
        b, c, h, w = x.shape
        soft = F.softmax(self.conv(x).view(b, self.num_clusters, h * w), dim=1)  # (B, K, N)
        flat = x.view(b, c, h * w)  # (B, C, N)
        # sum_n a_kn (x_n - c_k) = (A X^T)_k - (sum_n a_kn) c_k
        vlad = torch.bmm(soft, flat.transpose(1, 2)) - soft.sum(dim=2, keepdim=True) * self.centroids
        vlad = F.normalize(vlad, dim=2, eps=_EPS)
        return F.normalize(vlad.reshape(b, -1), dim=1, eps=_EPS)
