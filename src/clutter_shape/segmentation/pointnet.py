"""The point network: a kNN point U-Net with semantic, offset and embedding heads.

Why this backbone: SoftGroup runs on a sparse-voxel U-Net (spconv), whose CPU build does
not work with a CPU-only torch. A U-Net over a voxel hierarchy with kNN aggregation
(PointNet++-style set abstraction: an MLP on neighbour features and relative positions,
max-pooled) gives the same multi-scale receptive field in plain torch, runs on CPU and
GPU alike, and costs time in proportion to the number of points, not of voxels.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from clutter_shape.segmentation.config import PointNetConfig
from clutter_shape.segmentation.hierarchy import Hierarchy

COORD_SCALE = 0.3
"""Coordinates enter the network divided by this (metres): the workspace spans about +-1."""
OFFSET_SCALE = 0.1
"""Offsets leave the network in units of 10 cm."""


def _dense(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout), nn.ReLU(inplace=True))


class LocalAggregation(nn.Module):
    """Residual kNN block: MLP on [neighbour feature, relative position], max over neighbours.

    The edge layer is one linear map of the concatenation, W [f_j, r_ij] = W_f f_j + W_r r_ij.
    While training it is computed as such: W_f projects each point's feature once and the
    projections are gathered, instead of multiplying every (point, neighbour) pair, and the
    max over neighbours is ``max`` (whose backward scatters to the winner) rather than
    ``amax`` (whose backward compares the whole edge tensor again): 20-40 % less time per
    training step on CPU (``benchmarks/point_step.py``). Without gradients the plain form,
    gather, concatenate, multiply and ``amax``, is the faster one, so inference keeps it.
    The parameters and the function are the same either way.
    """

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.edge = nn.Linear(cin + 3, cout, bias=False)
        self.edge_norm = nn.BatchNorm1d(cout)
        self.out = nn.Linear(cout, cout, bias=False)
        self.out_norm = nn.BatchNorm1d(cout)
        self.skip = nn.Identity() if cin == cout else nn.Linear(cin, cout, bias=False)

    def forward(
        self, features: torch.Tensor, points: torch.Tensor, neighbours: torch.Tensor, scale: float
    ) -> torch.Tensor:
        n, k = neighbours.shape
        relative = (points[neighbours] - points[:, None, :]) / scale
        backward = torch.is_grad_enabled()  # the projected form pays off only with a backward pass
        if backward:
            weight, cin = self.edge.weight, features.shape[1]
            edges = (features @ weight[:, :cin].T)[neighbours] + relative @ weight[:, cin:].T
        else:
            edges = self.edge(torch.cat([features[neighbours], relative], dim=-1))
        edges = torch.relu(self.edge_norm(edges.reshape(n * k, -1))).reshape(n, k, -1)
        pooled = edges.max(dim=1).values if backward else edges.amax(dim=1)
        return torch.relu(self.out_norm(self.out(pooled)) + self.skip(features))


def _pool_max(features: torch.Tensor, parent: torch.Tensor, size: int) -> torch.Tensor:
    out = features.new_zeros((size, features.shape[1]))
    index = parent[:, None].expand(-1, features.shape[1])
    return out.scatter_reduce(0, index, features, reduce="amax", include_self=False)


class PointSegNet(nn.Module):
    """Per point: category logits, offset to the instance centre, and an embedding.

    ``forward`` takes the input features (n, c_in) of level-0 points and their hierarchy
    (as tensors, see :func:`hierarchy_tensors`) and returns a dict with
    ``semantic`` (n, num_categories) logits, ``offset`` (n, 3) metres and
    ``embedding`` (n, embedding) features.
    """

    def __init__(self, config: PointNetConfig, num_categories: int):
        super().__init__()
        self.config = config
        ch = config.channels
        if len(ch) != len(config.voxel_sizes) + 1:
            raise ValueError("need one channel width per level (len(voxel_sizes) + 1)")
        self.stem = _dense(config.input_channels, ch[0])
        self.encoders = nn.ModuleList([LocalAggregation(ch[0], ch[0])])
        self.encoders.extend(LocalAggregation(ch[i - 1], ch[i]) for i in range(1, len(ch)))
        self.fuse = nn.ModuleList([_dense(ch[i + 1] + ch[i], ch[i]) for i in range(len(ch) - 1)])
        self.decoders = nn.ModuleList([LocalAggregation(ch[i], ch[i]) for i in range(len(ch) - 1)])
        self.embed = _dense(ch[0], config.embedding)
        self.semantic_head = nn.Linear(config.embedding, num_categories)
        self.offset_head = nn.Sequential(_dense(config.embedding, config.embedding), nn.Linear(config.embedding, 3))
        self.scales = [0.004 * 4, *(4 * v for v in config.voxel_sizes)]

    def forward(self, features: torch.Tensor, levels: dict[str, list[torch.Tensor]]) -> dict[str, torch.Tensor]:
        points, neighbours, parents = levels["points"], levels["neighbours"], levels["parents"]
        x = self.stem(features)
        skips = [self.encoders[0](x, points[0], neighbours[0], self.scales[0])]
        for level in range(1, len(points)):
            pooled = _pool_max(skips[-1], parents[level - 1], len(points[level]))
            skips.append(self.encoders[level](pooled, points[level], neighbours[level], self.scales[level]))
        x = skips[-1]
        for level in range(len(points) - 2, -1, -1):
            up = x[parents[level]]
            x = self.fuse[level](torch.cat([up, skips[level]], dim=-1))
            x = self.decoders[level](x, points[level], neighbours[level], self.scales[level])
        embedding = self.embed(x)
        return {
            "semantic": self.semantic_head(embedding),
            "offset": self.offset_head(embedding) * OFFSET_SCALE,
            "embedding": embedding,
        }


def input_features(points: np.ndarray, colors: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(n, c_in) float32 network input: scaled xyz, centred rgb (and normals)."""
    parts = [np.asarray(points, dtype=np.float32) / COORD_SCALE, np.asarray(colors, dtype=np.float32) / 255.0 - 0.5]
    if normals is not None:
        parts.append(np.asarray(normals, dtype=np.float32))
    return np.concatenate(parts, axis=1)


def hierarchy_tensors(hierarchy: Hierarchy, device: torch.device | str) -> dict[str, list[torch.Tensor]]:
    return {
        "points": [torch.from_numpy(np.ascontiguousarray(p)).to(device) for p in hierarchy.points],
        "neighbours": [torch.from_numpy(n).to(device) for n in hierarchy.neighbours],
        "parents": [torch.from_numpy(p).to(device) for p in hierarchy.parents],
    }


def estimate_normals(points: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(n, 3) float32 unit normals from PCA of each point's kNN, oriented to +z (towards the cameras)."""
    nb = points[neighbours].astype(np.float64)
    centred = nb - nb.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    normals = vectors[:, :, 0]
    normals *= np.where(normals[:, 2:3] < 0, -1.0, 1.0)
    return normals.astype(np.float32)
