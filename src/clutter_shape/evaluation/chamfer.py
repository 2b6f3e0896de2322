"""Chamfer distance between point sets (spec section 4, paper Table I): the distance itself
is ``geometry.chamfer`` (re-exported here); this module adds how evaluation samples it."""

from __future__ import annotations

import numpy as np

from clutter_shape.geometry.chamfer import chamfer_distance

__all__ = ["CD_POINTS", "chamfer_distance", "subsample"]

CD_POINTS = 4096
"""Points on each surface the spec's chamfer distance uses."""


def subsample(points: np.ndarray, count: int = CD_POINTS, seed: int = 0) -> np.ndarray:
    """``count`` of ``points`` without repeats (all of them when there are fewer), reproducibly.
    Both surfaces are sampled uniformly by their writers, so a random subset stays uniform."""
    if len(points) <= count:
        return points
    return points[np.random.default_rng(seed).choice(len(points), count, replace=False)]
