"""A pinhole camera in the OpenCV convention (x right, y down, z forward).

Pixel (u, v) = (column, row) sees the ray through K^-1 [u, v, 1]: integer coordinates are
pixel centres, as in OpenCV and BOP. Extrinsics map world to camera:
p_cam = R_w2c p_world + t_w2c, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Camera:
    """Intrinsics and extrinsics of one view."""

    K: np.ndarray
    """(3, 3) float64 intrinsic matrix, pixels."""
    R_w2c: np.ndarray
    """(3, 3) float64 rotation world -> camera."""
    t_w2c: np.ndarray
    """(3,) float64 translation world -> camera, metres."""
    width: int
    height: int

    @property
    def position(self) -> np.ndarray:
        """(3,) camera centre in the world frame, metres."""
        return -self.R_w2c.T @ self.t_w2c

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world points -> (n, 3) camera-frame points."""
        return np.asarray(points, dtype=np.float64) @ self.R_w2c.T + self.t_w2c

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (n, 3) world points.

        Returns
        -------
        uv : (n, 2) float64 continuous pixel coordinates (column, row).
        z : (n,) float64 depth along the optical axis, metres (<= 0 behind the camera).
        """
        cam = self.world_to_camera(points_world)
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = cam @ self.K.T
            uv = uvw[:, :2] / z[:, None]
        return uv, z

    def pixel_rays(self, pixels: np.ndarray | None = None) -> np.ndarray:
        """(height, width, 3) float64 camera-frame rays with z = 1, one per pixel centre; with
        ``pixels`` (n,) flat indices (row * width + column), (n, 3) rays of those alone."""
        if pixels is None:
            pixels = np.arange(self.width * self.height)
            shape: tuple[int, ...] = (self.height, self.width, 3)
        else:
            shape = (len(pixels), 3)
        v, u = np.divmod(np.asarray(pixels, dtype=np.int64), self.width)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        y = (v - cy) / fy
        x = (u - cx - self.K[0, 1] * y) / fx
        return np.stack([x, y, np.ones_like(x)], axis=-1).reshape(shape)

    def backproject(self, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project a depth image to world points.

        Parameters
        ----------
        depth : (height, width) float
            Depth along the optical axis in metres; 0 (or non-finite) means no measurement.

        Returns
        -------
        points : (n, 3) float64 world points of the valid pixels, in row-major pixel order.
        pixels : (n,) int64 flat pixel indices (row * width + column) of those points.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth must be ({self.height}, {self.width}), got {depth.shape}")
        flat = depth.reshape(-1)
        pixels = np.flatnonzero(np.isfinite(flat) & (flat > 0))
        rays = self.pixel_rays(pixels)
        cam = rays * flat[pixels, None]
        world = (cam - self.t_w2c) @ self.R_w2c
        return world, pixels


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R_w2c (3, 3), t_w2c (3,)) of an OpenCV camera at ``eye`` looking at ``target``.

    ``up`` (default world +z) fixes the roll: the image's "up" (-y) leans towards it. It
    must not be parallel to the viewing direction.
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    norm = np.linalg.norm(right)
    if norm < 1e-9:
        raise ValueError("up is parallel to the viewing direction")
    right /= norm
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    return rotation, -rotation @ eye
