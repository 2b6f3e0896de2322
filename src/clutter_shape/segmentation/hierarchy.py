"""The voxel hierarchy and kNN graphs the point network runs on (numpy + cKDTree).

Built once per cloud. Training rotates and mirrors the coordinates of every level but
keeps the graphs: voxel pooling is axis-aligned, so this is not the hierarchy a rebuild
would give, but it is a valid one (neighbours stay neighbours) and costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from clutter_shape.geometry.voxels import voxel_cells


@dataclass(frozen=True, eq=False)
class Hierarchy:
    """Levels 0..L of a cloud: level 0 is the cloud, level l pools level l-1 into voxels."""

    points: list[np.ndarray]
    """Per level, (n_l, 3) float32 points (voxel centroids for l >= 1), metres."""
    neighbours: list[np.ndarray]
    """Per level, (n_l, k) int64 indices of each point's k nearest points (itself included)."""
    parents: list[np.ndarray]
    """Per level l >= 1 (list index l - 1), (n_{l-1},) int64: the level-l voxel of each point."""


def knn_graph(points: np.ndarray, k: int) -> np.ndarray:
    """(n, k) int64 indices of the k nearest points of each point; repeats when n < k."""
    n = len(points)
    if n == 0:
        return np.zeros((0, k), dtype=np.int64)
    _, index = cKDTree(points).query(points, k=min(k, n), workers=-1)
    index = np.asarray(index, dtype=np.int64).reshape(n, -1)
    if index.shape[1] < k:
        index = np.concatenate([index, np.repeat(index[:, :1], k - index.shape[1], axis=1)], axis=1)
    return index


def voxel_pool(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (m, 3) of the occupied voxels and the voxel (n,) of each point."""
    parent, counts = voxel_cells(points, voxel_size)
    centroids = np.stack([np.bincount(parent, weights=points[:, j], minlength=len(counts)) for j in range(3)], 1)
    return (centroids / counts[:, None]).astype(np.float32), parent.astype(np.int64)


def build_hierarchy(points: np.ndarray, voxel_sizes: tuple[float, ...], k: tuple[int, ...]) -> Hierarchy:
    """The hierarchy of a (n, 3) cloud for the given coarser voxel sizes and per-level k."""
    if len(k) != len(voxel_sizes) + 1:
        raise ValueError("need one k per level (len(voxel_sizes) + 1)")
    levels = [np.asarray(points, dtype=np.float32)]
    parents = []
    for size in voxel_sizes:
        pooled, parent = voxel_pool(levels[-1].astype(np.float64), size)
        levels.append(pooled)
        parents.append(parent)
    return Hierarchy(
        points=levels, neighbours=[knn_graph(p, n) for p, n in zip(levels, k, strict=True)], parents=parents
    )


def concatenate(hierarchies: list[Hierarchy]) -> Hierarchy:
    """One hierarchy holding several clouds side by side (a batch); indices are offset."""
    depth = len(hierarchies[0].points)
    points, neighbours, parents = [], [], []
    for level in range(depth):
        sizes = [len(h.points[level]) for h in hierarchies]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        points.append(np.concatenate([h.points[level] for h in hierarchies]))
        neighbours.append(np.concatenate([h.neighbours[level] + o for h, o in zip(hierarchies, offsets, strict=True)]))
        if level >= 1:
            parents.append(
                np.concatenate([h.parents[level - 1] + o for h, o in zip(hierarchies, offsets, strict=True)])
            )
    return Hierarchy(points=points, neighbours=neighbours, parents=parents)
