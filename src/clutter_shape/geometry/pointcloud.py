"""The fused observed cloud (spec section 4) from arrays: every view's world points cropped
to the workspace, table removed, voxel-downsampled. All numpy, no loops over points. A
scene's views are read and back-projected by ``dataset.cloud.fuse_scene``, which calls this.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from clutter_shape.geometry.voxels import unique_rows, voxel_cells

WORKSPACE_SIZE = (0.4, 0.4)
"""Inner size (x, y) of the workspace walls, centred on the origin, metres: where the
simulator drops its objects (``sim.config.WorkspaceConfig``) and what the fused cloud is
cropped around."""


@dataclass(frozen=True)
class FusionConfig:
    """Defaults of the fused cloud; metres, world frame (z up, table top z = 0)."""

    workspace_size: tuple[float, float] = WORKSPACE_SIZE
    """The workspace the cloud is cropped to (the simulator's, by default)."""
    margin: float = 0.1
    """How far past the workspace walls the crop reaches: an object whose centre stays in
    the workspace may overhang it once the walls are gone, and keeps all of its points."""
    table_clearance: float = 0.003
    """Points below this height are the table (spec section 4: z < 3 mm) and are removed."""
    table_noise_sigmas: float = 3.5
    """With a noisy sensor the table's points scatter above 3 mm: a view's table cut rises
    to this many times the spread of its points below the table (z < 0, where only the
    table's noise can put them), so exact depth keeps the plain 3 mm."""
    table_noise_window: float = 0.03
    """Only points within this distance below the table measure its noise."""
    max_height: float = 0.5
    voxel_size: float = 0.004
    """Edge of the downsampling voxel (spec default 4 mm); 0 keeps every point."""

    @property
    def crop_min(self) -> np.ndarray:
        """(3,) lower corner of the kept box."""
        half = np.asarray(self.workspace_size) / 2 + self.margin
        return np.array([-half[0], -half[1], self.table_clearance])

    @property
    def crop_max(self) -> np.ndarray:
        """(3,) upper corner of the kept box."""
        half = np.asarray(self.workspace_size) / 2 + self.margin
        return np.array([half[0], half[1], self.max_height])


@dataclass(frozen=True, eq=False)
class FusedCloud:
    """A scene's fused observed cloud."""

    points: np.ndarray
    """(n, 3) float32 world coordinates, metres (voxel centroids)."""
    colors: np.ndarray
    """(n, 3) uint8 mean RGB of the pixels in each voxel."""
    labels: np.ndarray
    """(n,) int32 ground-truth instance index (scene_gt order): the majority label of the
    pixels in the voxel, taken from the visible masks of the views that saw them; -1
    where no mask covers the majority, or when the scene has no masks."""
    counts: np.ndarray
    """(n,) int32 number of pixels merged into each point."""

    def __len__(self) -> int:
        return len(self.points)


def table_cut(points: np.ndarray, config: FusionConfig) -> float:
    """Height (m) below which one view's points count as the table.

    Points below z = 0 can only be the table seen through depth noise; their root mean
    square height is the noise's spread along the vertical (half-normal), estimated from
    the view itself, so the same rule serves simulated sensors and real captures.
    """
    z = points[:, 2]
    below = z[(z < 0) & (z > -config.table_noise_window)]
    if len(below) < 100:
        return config.table_clearance
    spread = float(np.sqrt(np.mean(below**2)))
    return max(config.table_clearance, config.table_noise_sigmas * spread)


def crop(points: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(n,) bool: points inside the axis-aligned box [lower, upper]."""
    return np.all((points >= lower) & (points <= upper), axis=1)


def voxel_downsample(
    points: np.ndarray, colors: np.ndarray, labels: np.ndarray, voxel_size: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge the points of each voxel: centroid, mean colour, majority label, count.

    Ties between labels go to the smallest label, so the result is deterministic.
    Output is ordered by voxel index (x-major), independent of the input order.
    """
    if len(points) == 0:
        return (np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32), np.zeros(0, np.int32))
    inverse, counts = voxel_cells(points, voxel_size)
    n = len(counts)
    centroids = np.stack([np.bincount(inverse, weights=points[:, j], minlength=n) for j in range(3)], axis=1)
    centroids /= counts[:, None]
    mean_colors = np.stack([np.bincount(inverse, weights=colors[:, j], minlength=n) for j in range(3)], axis=1)
    mean_colors = np.rint(mean_colors / counts[:, None]).astype(np.uint8)
    if len(labels) and (labels == labels[0]).all():  # one label (none, without masks): nothing to count
        return centroids, mean_colors, np.full(n, labels[0], dtype=np.int32), counts.astype(np.int32)
    # Majority label: count (voxel, label) pairs, keep the most frequent pair per voxel.
    pairs, _, pair_counts = unique_rows(np.stack([inverse, labels.astype(np.int64)], axis=1))
    order = np.lexsort((pairs[:, 1], -pair_counts, pairs[:, 0]))
    first = order[np.r_[True, pairs[order[1:], 0] != pairs[order[:-1], 0]]]
    majority = np.empty(n, dtype=np.int32)
    majority[pairs[first, 0]] = pairs[first, 1]
    return centroids, mean_colors, majority, counts.astype(np.int32)


def fuse_views(
    views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
    config: FusionConfig | None = None,
    workspace: tuple[float, float, float, float] | None = None,
) -> tuple[FusedCloud, int]:
    """The fused cloud of several views' world points (n_k, 3), colours (n_k, 3) and labels
    (n_k,) (-1: none): each view's table cut, the crop, the voxel means. ``workspace``:
    (xmin, xmax, ymin, ymax) instead of the configured box (a capture's own). Also returns
    how many points lay on the table or above it inside the box: none means the depth is in
    other units or the cameras look elsewhere (the caller names the scene)."""
    config = config or FusionConfig()
    crop_min, crop_max = config.crop_min.copy(), config.crop_max.copy()
    if workspace is not None:
        crop_min[:2], crop_max[:2] = workspace[0::2], workspace[1::2]
    parts, on_table = [], 0
    table_low = np.array([*crop_min[:2], -config.table_noise_window])
    for points, colors, labels in views:
        lower = crop_min.copy()
        lower[2] = table_cut(points, config)
        keep = crop(points, lower, crop_max)
        on_table += int(np.count_nonzero(crop(points, table_low, crop_max)))
        parts.append((points[keep], colors[keep], labels[keep]))
    if not parts:
        parts = [(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))]
    points = np.concatenate([p[0] for p in parts])
    colors = np.concatenate([p[1] for p in parts])
    labels = np.concatenate([p[2] for p in parts])
    if config.voxel_size > 0:
        points, colors, labels, counts = voxel_downsample(points, colors, labels, config.voxel_size)
    else:
        counts = np.ones(len(points), dtype=np.int32)
    cloud = FusedCloud(
        points=points.astype(np.float32), colors=colors.astype(np.uint8), labels=labels.astype(np.int32), counts=counts
    )
    return cloud, on_table
