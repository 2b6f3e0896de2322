"""Axes of revolution from surface normals, and normals of a point cloud.

Normal lines (n, p x n) of a surface of revolution all meet its axis (a, c): the linear
condition a . (p x n) + (c x a) . n = 0 holds for each (a linear line complex; Pottmann and
Randrup, "Rotational and helical surface approximation for reverse engineering", Computing
1998). The least-squares solution with |a| = 1 is the smallest eigenvector of a Schur
complement; residuals then re-weight the samples (Cauchy weights at the median residual), so
a handle, a scan's ragged rim or a partial view's stray points count less on the next pass.
It needs no full view: the normals of any part of the surface of revolution meet the axis.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def axis_of_revolution(
    points: np.ndarray, normals: np.ndarray, weights: np.ndarray | None = None, iterations: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """The axis (unit direction (3,), the point of it nearest the points' centroid (3,)) that
    the normal lines of ``points`` (n, 3) with unit ``normals`` (n, 3) meet best."""
    points, normals = np.asarray(points, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    base = np.full(len(points), 1.0 / len(points)) if weights is None else np.asarray(weights, dtype=np.float64)
    centroid = base @ points / base.sum()
    lines = np.concatenate([np.cross(points - centroid, normals), normals], axis=1)  # (n, 6)
    weight = base.copy()
    axis, moment = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    for _ in range(iterations):
        m = (lines * weight[:, None]).T @ lines
        a_block, b_block, e_block = m[:3, :3], m[:3, 3:], m[3:, 3:]
        e_inverse = np.linalg.pinv(e_block)
        schur = a_block - b_block @ e_inverse @ b_block.T
        axis = np.linalg.eigh(0.5 * (schur + schur.T))[1][:, 0]
        moment = -e_inverse @ b_block.T @ axis
        residual = np.abs(lines @ np.concatenate([axis, moment]))
        scale = max(float(np.median(residual)), 1e-9)
        weight = base / (1.0 + (residual / (2.0 * scale)) ** 2)
    # moment = c x a: the point of the line nearest the centroid is a x moment.
    return axis, np.cross(axis, moment) + centroid


def estimated_normals(points: np.ndarray, neighbours: int = 12) -> np.ndarray:
    """(n, 3) unit normals of a point cloud (n, 3): the direction of least spread of each
    point's ``neighbours`` nearest points (their sign is arbitrary: a normal line has none)."""
    points = np.asarray(points, dtype=np.float64)
    count = min(neighbours, len(points))
    _, index = cKDTree(points).query(points, k=count)
    local = points[index] - points[index].mean(axis=1, keepdims=True)  # (n, k, 3)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1][:, :, 0]
