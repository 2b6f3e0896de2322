"""3D graph convolution with deformable kernels (Lin et al., CVPR 2020), as FS-Net uses it.

A kernel is a set of learnable *support directions* k_s with weights. At a point p with
neighbours p_n (kNN), the response to support s is max_n ReLU(cos(p_n - p, k_s)) * w_s . f_n:
the kernel looks for features in learnt directions, so it is translation invariant and
independent of point order and density. A centre term w_0 . f_p adds the point's own
feature. Written in plain torch (batched kNN by distance matrix), so it runs on a CPU.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def knn(points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, V, k) indices of each point's k nearest other points."""
    distance = torch.cdist(points, points)
    return distance.topk(k + 1, dim=-1, largest=False).indices[..., 1:]


def gather(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, V, C), index (B, V', k) -> (B, V', k, C)."""
    batch, count, k = index.shape
    flat = index.reshape(batch, count * k, 1).expand(-1, -1, values.shape[-1])
    return torch.gather(values, 1, flat).reshape(batch, count, k, values.shape[-1])


def neighbour_directions(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, V, k, 3) unit vectors from each point to its neighbours."""
    offsets = gather(points, index) - points.unsqueeze(2)
    return nn.functional.normalize(offsets, dim=-1)


class _Supports(nn.Module):
    def __init__(self, supports: int, kernels: int):
        super().__init__()
        self.supports, self.kernels = supports, kernels
        bound = 1.0 / math.sqrt(supports * kernels)
        self.directions = nn.Parameter(torch.empty(3, supports * kernels).uniform_(-bound, bound))

    def similarity(self, directions: torch.Tensor) -> torch.Tensor:
        """(B, V, k, S*K) ReLU of the cosine between neighbour and support directions."""
        return torch.relu(directions @ nn.functional.normalize(self.directions, dim=0))


class SurfaceConv(_Supports):
    """First 3D-GCN layer: features from the local shape alone (no input features)."""

    def forward(self, directions: torch.Tensor) -> torch.Tensor:
        theta = self.similarity(directions).max(dim=2).values  # (B, V, S*K)
        return theta.reshape(*theta.shape[:2], self.supports, self.kernels).sum(dim=2)


class GraphConv(_Supports):
    """3D-GCN layer with input features."""

    def __init__(self, in_channels: int, out_channels: int, supports: int):
        super().__init__(supports, out_channels)
        self.linear = nn.Linear(in_channels, (supports + 1) * out_channels)

    def forward(self, features: torch.Tensor, index: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
        out = self.linear(features)
        centre, support = out[..., : self.kernels], out[..., self.kernels :]
        response = self.similarity(directions) * gather(support, index)  # (B, V, k, S*K)
        response = response.max(dim=2).values.reshape(*features.shape[:2], self.supports, self.kernels)
        return centre + response.sum(dim=2)


def graph_max_pool(features: torch.Tensor, index: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """3D-GCN pooling: max over each kept point's neighbourhood. features (B, V, C), keep (V',)."""
    pooled = gather(features, index[:, keep]).max(dim=2).values
    return torch.maximum(pooled, features[:, keep])
