"""Where each segmented instance's canonical frame lies: a pluggable step.

The paper places estimated shapes with known poses; ``KnownPose`` does that, taking the
true pose of the ground-truth instance a segment covers. An estimated pose (the next
step of the project) plugs in as another :class:`PoseSource`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from clutter_shape.dataset.reader import SceneData
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusedCloud


@dataclass(frozen=True)
class Segment:
    """One segmented instance: its observed world points and predicted category."""

    index: int
    category: str
    score: float
    points: np.ndarray
    """(n, 3) float world metres."""


class PoseSource(Protocol):
    """Gives T_world_obj (4, 4) of a segment, or None when it cannot (the segment is skipped)."""

    name: str

    def pose(self, segment: Segment) -> np.ndarray | None: ...


class KnownPose:
    """The true pose from scene_objects.json of the ground-truth instance holding most of a
    segment's points (at least ``min_share`` of them; none otherwise: a false positive)."""

    name = "known"

    def __init__(self, scene: SceneData, truth: FusedCloud, min_share: float = 0.5, tolerance: float = 0.003):
        if scene.objects is None:
            raise ClutterShapeError(f"{scene.path}: --pose known needs scene_objects.json (true poses)")
        self.poses = {obj.inst_id: obj.T_world_obj for obj in scene.objects}
        self.truth = truth
        self.tree = cKDTree(truth.points) if len(truth.points) else None
        self.min_share = min_share
        self.tolerance = tolerance

    def pose(self, segment: Segment) -> np.ndarray | None:
        if self.tree is None or len(segment.points) == 0:
            return None
        distance, index = self.tree.query(segment.points, distance_upper_bound=self.tolerance)
        labels = self.truth.labels[index[np.isfinite(distance)]]
        labels = labels[labels >= 0]
        if len(labels) == 0:
            return None
        values, counts = np.unique(labels, return_counts=True)
        best = int(np.argmax(counts))
        if counts[best] < self.min_share * len(segment.points):
            return None
        return self.poses.get(int(values[best]))  # None for a label scene_objects.json lacks
