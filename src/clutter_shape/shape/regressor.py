"""The shape regressor: a 3D-GCN over the partial cloud and the template, one head per
deformation family, and the category templates it deforms.

The observed points and the template vertices form one graph (a flag feature tells them
apart), so its kernels see where the observation lies against the template: the
correspondence pattern the paper learns. Coordinates join the features after the first
layer, because 3D-GCN kernels alone are blind to size, and size is what alpha restores.
Heads ``full`` (alpha and eps), ``scale`` (alpha, eps = 0) and ``surface`` (eps, alpha = 1)
share the encoder and are trained together, so Table I's baselines each get a head trained
for their own deformation family, from one training run.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from clutter_shape.objects.categories import CATEGORIES
from clutter_shape.shape.config import RegressorConfig
from clutter_shape.shape.deform import SurfaceSampler, deform
from clutter_shape.shape.gcn import GraphConv, SurfaceConv, graph_max_pool, knn, neighbour_directions
from clutter_shape.shape.templates import Template, distinct_turns

LEARNT_MODES = ("full", "scale", "surface")
COORDINATE_SCALE = 10.0
"""Coordinates enter the network in decimetres, so they are of order one."""


def farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points spread by farthest-point sampling, from a fixed start."""
    count = min(count, len(points))
    chosen = np.zeros(count, dtype=np.int64)
    distance = np.full(len(points), np.inf)
    for i in range(1, count):
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[i - 1]], axis=1))
        chosen[i] = int(np.argmax(distance))
    return chosen


class TemplateBank:
    """Per template key (``bottle``, ``bottle.sprayer``, see ``shape.templates``): vertices and
    faces as tensors, the network's vertex subset and a surface sampler."""

    def __init__(self, templates: dict[str, Template], template_points: int, sample_count: int, seed: int = 0):
        self.templates = templates
        self.vertices = {n: torch.from_numpy(t.vertices.astype(np.float32)) for n, t in templates.items()}
        self.faces = {n: torch.from_numpy(t.faces) for n, t in templates.items()}
        self.network_points = {
            n: self.vertices[n][farthest_points(t.vertices, template_points)] for n, t in templates.items()
        }
        self.samplers = {n: SurfaceSampler(self.faces[n], sample_count, seed) for n in templates}
        self._turns: dict[str, np.ndarray] = {}

    def turns(self, key: str) -> np.ndarray:
        """(k, 3) diagonals of the half turns worth trying for a template, the identity first
        (``templates.distinct_turns``), computed on first use."""
        if key not in self._turns:
            self._turns[key] = distinct_turns(self.templates[key])
        return self._turns[key]

    def __contains__(self, category: str) -> bool:
        return any(t.category == category for t in self.templates.values())

    def keys_of(self, category: str) -> list[str]:
        """The template keys of a category, its main template (key = category) first."""
        return sorted(
            (k for k, t in self.templates.items() if t.category == category), key=lambda k: (k != category, k)
        )

    def category_of(self, key: str) -> str:
        return self.templates[key].category


def _mlp(width_in: int, width: int, out: int) -> nn.Sequential:
    last = nn.Linear(width, out)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)  # every head starts at the undeformed template
    return nn.Sequential(nn.Linear(width_in, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU(), last)


class ShapeRegressor(nn.Module):
    """(partial cloud, template vertices, category) -> box-cage parameters per head."""

    def __init__(self, config: RegressorConfig, num_categories: int):
        super().__init__()
        self.config = config
        c0, c1, c2 = config.channels
        self.surface_conv = SurfaceConv(config.supports, 32)
        self.conv1 = GraphConv(32 + 4, c0, config.supports)
        self.conv2 = GraphConv(c0, c1, config.supports)
        self.conv3 = GraphConv(c1, c2, config.supports)
        self.norms = nn.ModuleList([nn.BatchNorm1d(c) for c in (32, c0, c1, c2)])
        self.num_categories = num_categories
        self.heads = nn.ModuleDict({m: _mlp(2 * c2 + num_categories, config.head_width, 4) for m in LEARNT_MODES})
        symmetric = torch.tensor([c.symmetric for c in CATEGORIES[:num_categories]])
        self.register_buffer("symmetric", symmetric, persistent=False)

    @staticmethod
    def _norm(norm: nn.BatchNorm1d, features: torch.Tensor) -> torch.Tensor:
        return torch.relu(norm(features.reshape(-1, features.shape[-1])).reshape(features.shape))

    def encode(self, partial: torch.Tensor, template: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        """(B, N, 3), (B, M, 3), (B,) -> (B, D) global feature."""
        k, rate = self.config.neighbours, self.config.pool_ratio
        n, m = partial.shape[1], template.shape[1]
        points = torch.cat([partial, template], dim=1) * COORDINATE_SCALE
        flag = torch.cat([partial.new_zeros(n), partial.new_ones(m)]).expand(points.shape[0], -1).unsqueeze(-1)
        index = knn(points, k)
        directions = neighbour_directions(points, index)
        features = self._norm(self.norms[0], self.surface_conv(directions))
        features = torch.cat([features, points, flag], dim=-1)
        for level, conv in enumerate((self.conv1, self.conv2, self.conv3)):
            if level > 0:
                # Keep the first observed and the first template points: observed points
                # arrive shuffled and template points in farthest-point order, so both
                # prefixes spread over the object.
                n_kept, m_kept = max(n // rate, 1), max(m // rate, 1)
                keep = torch.cat([torch.arange(n_kept), n + torch.arange(m_kept)]).to(points.device)
                features = graph_max_pool(features, index, keep)
                points, n, m = points[:, keep], n_kept, m_kept
                index = knn(points, min(k, points.shape[1] - 1))
                directions = neighbour_directions(points, index)
            features = self._norm(self.norms[level + 1], conv(features, index, directions))
        onehot = nn.functional.one_hot(category, self.num_categories).to(features)
        return torch.cat([features[:, :n].max(dim=1).values, features[:, n:].max(dim=1).values, onehot], dim=1)

    def forward(self, partial: torch.Tensor, template: torch.Tensor, category: torch.Tensor) -> dict:
        """Per learnt mode: (scale (B, 3), surface (B,))."""
        feature = self.encode(partial, template, category)
        low, high = np.log(self.config.scale_range[0]), np.log(self.config.scale_range[1])
        out = {}
        for mode, head in self.heads.items():
            raw = head(feature)
            scale = torch.exp(low + (high - low) * torch.sigmoid(raw[:, :3]))
            surface = self.config.surface_range * torch.tanh(raw[:, 3])
            if mode == "scale":
                surface = torch.zeros_like(surface)
            elif mode == "surface":
                scale = torch.ones_like(scale)
            tied = 0.5 * (scale[:, 0] + scale[:, 1])
            symmetric = self.symmetric[category]
            scale = torch.stack(
                [torch.where(symmetric, tied, scale[:, 0]), torch.where(symmetric, tied, scale[:, 1]), scale[:, 2]], 1
            )
            out[mode] = (scale, surface)
        return out


def deformed_samples(
    bank: TemplateBank,
    key: str,
    scale: torch.Tensor,
    surface: torch.Tensor,
    generator: torch.Generator | None = None,
    draw: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """(B, count, 3) points uniform on the template ``key`` deformed by each item's parameters
    (fresh ones from ``generator``, or the given ``draw``: ``SurfaceSampler.__call__``)."""
    vertices = deform(bank.vertices[key].to(scale), scale, surface)
    return bank.samplers[key](vertices, generator, draw)
