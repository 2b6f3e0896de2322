"""The table plane of a depth view, and the world frame it defines for a capture without
extrinsics (spec section 1b: z up, the table at z = 0).

A capture seen by one uncalibrated camera still has a floor to stand on: the table is the
largest plane in the view, so RANSAC over minimal samples of three points finds it among
the objects and the background, and a least-squares refit on its inliers settles it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlaneConfig:
    """RANSAC of the table plane."""

    hypotheses: int = 256
    """Minimal samples (three points each), all scored at once."""
    threshold: float = 0.006
    """A point within this distance (m) of a hypothesis is its inlier (a depth sensor's noise
    at a metre is a few millimetres)."""
    scored_points: int = 20_000
    """Points the hypotheses are scored on (a random subset; the refit uses all inliers)."""
    seed: int = 0


def fit_plane(points: np.ndarray, config: PlaneConfig | None = None) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane n . p = d with most inliers among ``points`` (n, 3) metres, refitted to them:
    unit normal (3,), offset d (m) and the (n,) bool inliers. Raises ValueError with fewer
    than 3 points."""
    config = config or PlaneConfig()
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        raise ValueError(f"a plane needs at least 3 points, got {len(points)}")
    rng = np.random.default_rng(config.seed)
    scored = points[rng.choice(len(points), min(config.scored_points, len(points)), replace=False)]
    picks = points[rng.integers(0, len(points), size=(config.hypotheses, 3))]
    normals = np.cross(picks[:, 1] - picks[:, 0], picks[:, 2] - picks[:, 0])
    length = np.linalg.norm(normals, axis=1)
    valid = length > 1e-9
    normals = normals[valid] / length[valid, None]
    if len(normals) == 0:
        raise ValueError("the points lie on a line: no plane")
    offsets = np.einsum("hi,hi->h", normals, picks[valid, 0])
    support = (np.abs(scored @ normals.T - offsets) < config.threshold).sum(axis=0)
    best = int(np.argmax(support))
    normal, offset = normals[best], offsets[best]
    for _ in range(2):  # least squares on the inliers: the smallest principal axis
        inliers = np.abs(points @ normal - offset) < config.threshold
        if inliers.sum() < 3:
            break
        centre = points[inliers].mean(axis=0)
        _, _, vt = np.linalg.svd(points[inliers] - centre, full_matrices=False)
        normal = vt[2] if vt[2] @ normal >= 0 else -vt[2]
        offset = float(normal @ centre)
    inliers = np.abs(points @ normal - offset) < config.threshold
    return normal, float(offset), inliers


def table_frame(
    points: np.ndarray, normal: np.ndarray, offset: float, inliers: np.ndarray, margin: float = 0.03
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float, float] | None]:
    """The frame a table plane defines for one camera, and what stands on the table.

    ``points`` (n, 3) are the view's camera-frame points, ``inliers`` the plane's. The frame:
    z along the plane's normal towards the camera, x the camera's x axis laid onto the plane,
    the origin on the plane under the middle of what stands on it (points 1 cm to 50 cm above
    the plane, over the table's extent); the table's own middle when nothing does. Returns
    world-to-camera (R_w2c (3, 3), t_w2c (3,) m) and the (xmin, xmax, ymin, ymax) world box of
    the standing points grown by ``margin`` (m), or None when nothing stands on the table.
    """
    normal = np.asarray(normal, dtype=np.float64)
    if offset > 0:  # the camera (the origin) must lie on the +z side: n . 0 - d > 0
        normal, offset = -normal, -offset
    x = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    if np.linalg.norm(x) < 1e-6:  # the camera's x is the normal: take its y instead
        x = np.array([0.0, 1.0, 0.0]) - normal[1] * normal
    x /= np.linalg.norm(x)
    axes = np.stack([x, np.cross(normal, x), normal])  # rows: the world axes in camera coordinates
    table_middle = points[inliers].mean(axis=0)
    origin = table_middle - (table_middle @ normal - offset) * normal
    world = (points - origin) @ axes.T
    table = world[inliers, :2]
    lower, upper = table.min(axis=0), table.max(axis=0)
    over = np.all((world[:, :2] >= lower) & (world[:, :2] <= upper), axis=1)
    standing = world[over & (world[:, 2] > 0.01) & (world[:, 2] < 0.5)]
    if len(standing) == 0:
        return axes.T, origin, None
    middle = np.median(standing[:, :2], axis=0)
    origin = origin + middle @ axes[:2]
    low, high = standing[:, :2].min(axis=0) - middle - margin, standing[:, :2].max(axis=0) - middle + margin
    return axes.T, origin, (float(low[0]), float(high[0]), float(low[1]), float(high[1]))
