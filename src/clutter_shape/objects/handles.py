"""A mug's handle on its true surface, and whether an observed cloud shows it (spec section 1).

A mug's canonical x points at its handle (frames version 2), so the handle is the part of
the surface that reaches further towards +x than the body does: per height, the body's
radius along x is read off the side away from the handle (the axis lies midway across the
bottom, which no handle reaches), and points more than ``HANDLE_MARGIN`` past it are the
handle. Its visibility decides the mug's symmetry group: a mug whose handle no camera saw
is forgiven any turn about its axis (``axial``), as it cannot be told from a cup.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

HANDLE_MARGIN = 0.003
"""Metres past the body's radius where the handle begins (spec: 3 mm)."""
SEEN_DISTANCE = 0.005
SEEN_POINTS = 20
"""The handle is visible when at least 20 observed points lie within 5 mm of it (spec)."""
SLICES = 16
BOTTOM_SHARE = 0.04


def handle_mask(points: np.ndarray) -> np.ndarray:
    """(n,) bool: which of a mug's true surface points (n, 3), canonical frame, are its handle."""
    points = np.asarray(points, dtype=np.float64)
    z = points[:, 2]
    low, high = float(z.min()), float(z.max())
    bottom = points[z <= low + BOTTOM_SHARE * (high - low)]
    axis_x = 0.5 * (bottom[:, 0].min() + bottom[:, 0].max())
    edges = np.linspace(low, high, SLICES + 1)
    band = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, SLICES - 1)
    far_side = np.full(SLICES, np.inf)
    np.minimum.at(far_side, band, points[:, 0])
    radius = axis_x - far_side[band]
    return points[:, 0] - axis_x > radius + HANDLE_MARGIN


def handle_visible(surface_world: np.ndarray, cloud: np.ndarray) -> bool:
    """Whether the observed ``cloud`` (m, 3) has at least ``SEEN_POINTS`` points within
    ``SEEN_DISTANCE`` of the handle's true surface points ``surface_world`` (k, 3), both in
    the world frame (k = 0: a mug without a handle, never visible)."""
    if len(surface_world) == 0 or len(cloud) == 0:
        return False
    distance, _ = cKDTree(surface_world).query(cloud, distance_upper_bound=SEEN_DISTANCE)
    return int(np.count_nonzero(np.isfinite(distance))) >= SEEN_POINTS
