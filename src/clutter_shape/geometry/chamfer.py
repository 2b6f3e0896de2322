"""The spec's chamfer distance (section 4, paper Table I), defined once:

    CD(A, B) = mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2

in the squared unit of the points, computed two ways on the same definition:
``chamfer_distance`` with k-d trees on numpy arrays (the metric, and the merging of the RGB
branch, which keeps its trees and may average over strided subsets), and ``chamfer_torch``,
batched and differentiable (the shape regressor's training loss); ``squared_distances`` is
the batched all-pairs product that the test-time fits find each point's nearest sample by.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree


def _both_ways(squared_ab, squared_ba):
    """The definition, from the squared nearest distances of each side to the other (numpy
    arrays or torch tensors; means over the last axis)."""
    return squared_ab.mean(-1) + squared_ba.mean(-1)


def strided(points: np.ndarray, samples: int) -> np.ndarray:
    """The evenly strided subset of ``points`` that a ``samples`` estimate averages over
    (``samples`` to twice as many points)."""
    return points[:: max(1, len(points) // samples)]


def chamfer_distance(
    a: np.ndarray,
    b: np.ndarray,
    tree_a: cKDTree | None = None,
    tree_b: cKDTree | None = None,
    samples: int | None = None,
    workers: int = -1,
    stop_at: float = np.inf,
) -> float:
    """CD between point sets ``a`` (n, 3) and ``b`` (m, 3), by nearest-neighbour queries.

    ``tree_a``/``tree_b``: prebuilt trees of ``a``/``b`` (built here when not given). With
    ``samples``, each mean is taken over evenly strided points of its side, ``samples`` to
    twice as many (against the whole other side): an estimate that stays fast for large sets.
    ``stop_at``: once one side's mean reaches it, inf is returned without the other side (for
    callers that only need to know whether CD is below it).
    """
    if len(a) == 0 or len(b) == 0:
        raise ValueError("chamfer distance needs two non-empty point sets")
    tree_a = cKDTree(a) if tree_a is None else tree_a
    tree_b = cKDTree(b) if tree_b is None else tree_b
    if samples is not None:
        a, b = strided(a, samples), strided(b, samples)
    ab = squared_nearest(a, tree_b, workers)
    if float(np.mean(ab)) >= stop_at:
        return np.inf
    return float(_both_ways(ab, squared_nearest(b, tree_a, workers)))


def squared_nearest(points: np.ndarray, tree: cKDTree, workers: int = -1) -> np.ndarray:
    """(n,) squared distance of each of ``points`` (n, 3) to the nearest point of ``tree``:
    one side of the chamfer distance, before its mean (the RGB branch's merging measures the
    two sides of a pair at different times)."""
    nearest, _ = tree.query(points, workers=workers)
    return nearest**2


def chamfer_torch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """CD between ``a`` (..., n, 3) and ``b`` (..., m, 3) by all pairwise distances:
    shape (...), differentiable (for (B, n, 3) inputs: one distance per batch row)."""
    distance = torch.cdist(a, b).square()
    return _both_ways(distance.min(dim=-1).values, distance.min(dim=-2).values)


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(k, n, m) squared distances between (k, n, 3) and (k, m, 3) points, as |a|^2 + |b|^2 -
    2 a.b by one batched product (several times faster than ``cdist`` on a CPU)."""
    return torch.baddbmm(
        a.square().sum(-1, keepdim=True) + b.square().sum(-1)[:, None, :], a, b.transpose(1, 2), alpha=-2.0
    )
