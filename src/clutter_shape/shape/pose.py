"""Where each segmented instance's canonical frame lies: a pluggable step.

The paper places estimated shapes with known poses; ``KnownPose`` does that, taking the
true pose of the ground-truth instance a segment covers. An estimated pose (the next
step of the project, ``pose.estimate.EstimatedPose``) is another :class:`PoseSource`.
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


@dataclass(frozen=True, eq=False)
class FirstEstimate:
    """The shape stage's first answer for the segments a pose source posed."""

    segments: list[Segment]
    poses: list[np.ndarray]
    """(4, 4) T_world_obj of each segment, as the pose source gave them."""
    scale: np.ndarray
    """(k, 3) alpha regressed (and fitted) in those frames."""
    surface: np.ndarray
    """(k,) eps."""
    keys: list[str]
    """The template each segment was deformed from."""
    scale_free: bool = True
    """Whether a refit may change alpha: not where the deformation mode holds it at 1
    (``--deform none`` or ``surface``), so only the pose moves."""


class PoseSource(Protocol):
    """Gives T_world_obj (4, 4) of each segment, or None when it cannot (the segment is
    skipped); all of a scene's segments at once, so a network can batch them."""

    name: str

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]: ...

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        """The poses and (k, 3) alpha again, once the shape stage has regressed its parameters
        from the first poses: an estimated pose fits both together (``pose.joint_fit``); a
        known pose returns ``first.poses`` itself and ``first.scale`` unchanged."""
        ...


class KnownPose:
    """The true pose from scene_objects.json of the ground-truth instance holding most of a
    segment's points (at least ``min_share`` of them; none otherwise: a false positive)."""

    name = "known"

    def __init__(self, scene: SceneData, truth: FusedCloud, min_share: float = 0.5, tolerance: float = 0.003):
        if scene.objects is None:
            raise ClutterShapeError(f"{scene.path}: --pose known needs scene_objects.json (true poses)")
        self.true_poses = {obj.inst_id: obj.T_world_obj for obj in scene.objects}
        self.truth = truth
        self.tree = cKDTree(truth.points) if len(truth.points) else None
        self.min_share = min_share
        self.tolerance = tolerance

    def poses(self, segments: list[Segment]) -> list[np.ndarray | None]:
        return [self.pose(segment) for segment in segments]

    def refit(self, first: FirstEstimate) -> tuple[list[np.ndarray], np.ndarray]:
        return first.poses, first.scale  # the truth needs no fitting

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
        return self.true_poses.get(int(values[best]))  # None for a label scene_objects.json lacks
