"""The canonical-coordinate network: observed points of one instance -> each point's
coordinates in the instance's canonical frame (metres).

Why this design: the correspondences it predicts give rotation and translation by a closed
form (Umeyama) that RANSAC makes robust to the points it gets wrong, and a per-point answer
averages the network's errors over hundreds of points, where a regressed rotation is one
guess (NOCS, Wang et al. CVPR 2019, take the same route). The backbone is DGCNN's EdgeConv
(kNN graph, MLP on [f_i, f_j - f_i], max over neighbours), batched in plain torch so it runs
on a CPU; a global max-pooled feature and a learnt category embedding join every point, and
each category has its own three output channels, as NOCS has.
"""

from __future__ import annotations

import torch
from torch import nn

from clutter_shape.pose.config import PoseNetConfig
from clutter_shape.shape.gcn import gather, knn

COORD_SCALE = 0.1
"""Points enter centred on their mean and divided by this (metres): objects span about +-1;
coordinates leave in the same unit."""


def _dense(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout), nn.ReLU(inplace=True))


class _PointDense(nn.Module):
    """``_dense`` over the last axis of (B, N, C) features."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.layer = _dense(cin, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layer(x.reshape(-1, x.shape[-1])).reshape(*x.shape[:-1], -1)


class EdgeConv(nn.Module):
    """max_j ReLU(BN(W [f_i, f_j - f_i])) over the k nearest neighbours j of each point i.

    The linear map of the concatenation is split, W [f_i, f_j - f_i] = A f_i + B f_j, and A
    and B are applied to each point once before the neighbours are gathered, instead of to
    every (point, neighbour) pair: the same function with k times fewer multiplications."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.centre = nn.Linear(cin, cout, bias=False)
        self.neighbour = nn.Linear(cin, cout, bias=False)
        self.norm = nn.BatchNorm1d(cout)

    def forward(self, features: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        edges = self.centre(features).unsqueeze(2) + gather(self.neighbour(features), index)  # (B, N, k, C)
        shape = edges.shape
        edges = torch.relu(self.norm(edges.reshape(-1, shape[-1]))).reshape(shape)
        return edges.max(dim=2).values if torch.is_grad_enabled() else edges.amax(dim=2)


def edge_features(blocks: nn.ModuleList, neighbours: int, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The EdgeConv blocks' features of every point, concatenated (B, N, sum of widths), of
    points (B, N, 3) world metres seen about their mean (B, 3), also returned."""
    centre = points.mean(dim=1)
    x = (points - centre[:, None]) / COORD_SCALE
    index = knn(x, neighbours)
    features, outputs = x, []
    for block in blocks:
        features = block(features, index)
        outputs.append(features)
    return torch.cat(outputs, dim=-1), centre


class CanonicalCoordNet(nn.Module):
    """``forward(points (B, N, 3) world metres, category (B,) ids)`` -> (B, N, 3) canonical
    coordinates in metres, and the points' mean (B, 3) it centred them on."""

    def __init__(self, config: PoseNetConfig, num_categories: int):
        super().__init__()
        self.config, self.num_categories = config, num_categories
        widths = (3, *config.channels)
        self.blocks = nn.ModuleList(EdgeConv(widths[i], widths[i + 1]) for i in range(len(config.channels)))
        local = sum(config.channels)
        self.global_layer = _PointDense(local, config.global_width)
        self.category = nn.Embedding(num_categories, config.category_width)
        self.head = nn.Sequential(
            _PointDense(local + config.global_width + config.category_width, config.head_width),
            _PointDense(config.head_width, config.head_width // 2),
            nn.Linear(config.head_width // 2, 3 * num_categories),
        )

    def forward(self, points: torch.Tensor, category: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        local, centre = edge_features(self.blocks, self.config.neighbours, points)
        pooled = self.global_layer(local).amax(dim=1)  # (B, G)
        count = points.shape[1]
        joined = torch.cat(
            [local, pooled[:, None].expand(-1, count, -1), self.category(category)[:, None].expand(-1, count, -1)],
            dim=-1,
        )
        out = self.head(joined).reshape(len(points), count, self.num_categories, 3)
        chosen = out[torch.arange(len(points), device=points.device), :, category]  # (B, N, 3)
        return chosen * COORD_SCALE, centre
