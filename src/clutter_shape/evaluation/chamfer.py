"""Chamfer distance between point sets (spec section 4, paper Table I)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

CD_POINTS = 4096
"""Points on each surface the spec's chamfer distance uses."""


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """mean_a min_b |a-b|^2 + mean_b min_a |a-b|^2, in the squared unit of the points."""
    if len(a) == 0 or len(b) == 0:
        raise ValueError("chamfer distance needs two non-empty point sets")
    ab, _ = cKDTree(b).query(a, workers=-1)
    ba, _ = cKDTree(a).query(b, workers=-1)
    return float(np.mean(ab**2) + np.mean(ba**2))


def subsample(points: np.ndarray, count: int = CD_POINTS, seed: int = 0) -> np.ndarray:
    """``count`` of ``points`` without repeats (all of them when there are fewer), reproducibly.
    Both surfaces are sampled uniformly by their writers, so a random subset stays uniform."""
    if len(points) <= count:
        return points
    return points[np.random.default_rng(seed).choice(len(points), count, replace=False)]
