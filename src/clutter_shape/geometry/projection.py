"""Projecting a cloud into a view with a depth test: which points a camera sees.

This is the inverse of back-projection, used to carry 2D masks onto cloud points: a
point is visible in a view when it projects inside the image onto a pixel whose
measured depth agrees with the point's own depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clutter_shape.geometry.camera import Camera


@dataclass(frozen=True)
class ProjectionConfig:
    depth_tolerance: float = 0.006
    """|point depth - measured depth| allowed for a visible point, metres: covers the
    4 mm voxel averaging plus depth quantisation, and is well below the spacing of
    stacked objects that occlude each other."""


@dataclass(frozen=True, eq=False)
class Visibility:
    visible: np.ndarray
    """(n,) bool: the point is seen in the view."""
    pixels: np.ndarray
    """(n,) int64 flat pixel index (row * width + column) of visible points, -1 otherwise."""


def project_to_view(
    points_world: np.ndarray, camera: Camera, depth: np.ndarray, config: ProjectionConfig | None = None
) -> Visibility:
    """Depth-tested projection of (n, 3) world points into one view.

    Parameters
    ----------
    points_world : (n, 3) float
    camera : Camera
    depth : (height, width) float
        The view's measured depth, metres, 0 = no measurement (such pixels see nothing).
    """
    config = config or ProjectionConfig()
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth must be ({camera.height}, {camera.width}), got {depth.shape}")
    points_world = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    uv, z = camera.project(points_world)
    with np.errstate(invalid="ignore"):
        u = np.rint(uv[:, 0])
        v = np.rint(uv[:, 1])
        inside = (z > 0) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    flat = np.full(len(points_world), -1, dtype=np.int64)
    flat[inside] = v[inside].astype(np.int64) * camera.width + u[inside].astype(np.int64)
    measured = np.zeros(len(points_world))
    measured[inside] = depth.reshape(-1)[flat[inside]]
    visible = inside & (measured > 0) & (np.abs(z - measured) <= config.depth_tolerance)
    flat[~visible] = -1
    return Visibility(visible=visible, pixels=flat)
