"""Voxel cells of a cloud: which points share a voxel, in x-major voxel order.

``np.unique(cells, axis=0)`` gives the answer but sorts the (n, 3) rows as opaque byte
strings; the same rows packed into one int64 key (per-axis offsets from the minimum, mixed
radix) sort as plain integers in the same lexicographic order. Fusing and the voxel
hierarchy both pool this way: the same arrays, and fusing a scene with its hierarchy takes
0.67x the time (``benchmarks/fusion.py``), for training's hundreds of scenes and for
inference alike.
"""

from __future__ import annotations

import numpy as np


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(rows, axis=0, return_inverse=True, return_counts=True)`` for (n, d)
    integer rows: the unique rows (m, d) in lexicographic order, the unique row (n,) of
    each row and the count (m,) of each unique row."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return rows.reshape(0, rows.shape[1] if rows.ndim == 2 else 0), np.zeros(0, np.int64), np.zeros(0, np.int64)
    shifted = rows - rows.min(axis=0)
    extent = shifted.max(axis=0) + 1
    if np.prod(extent.astype(np.float64)) >= 2.0**62:  # too wide to pack: the slow exact path
        unique, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        return unique, inverse.reshape(-1).astype(np.int64), counts.astype(np.int64)
    key = shifted[:, 0]
    for axis in range(1, rows.shape[1]):
        key = key * extent[axis] + shifted[:, axis]
    _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    return rows[first], inverse.reshape(-1).astype(np.int64), counts.astype(np.int64)


def voxel_cells(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """The voxel (n,) of each point, voxels numbered in x-major order of their integer
    cell, and the number of points in each voxel (m,)."""
    _, inverse, counts = unique_rows(np.floor(np.asarray(points) / voxel_size).astype(np.int64))
    return inverse, counts
