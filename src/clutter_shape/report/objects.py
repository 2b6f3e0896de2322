"""Per-object and overall figures of one predicted scene against its truth, for the report.

Each predicted object is paired with the unmatched true object of its category whose box it
overlaps most, greedily by score (Table III's matching, at any overlap), and gets that
object's box IoU and pose errors (``evaluation.pose_eval``); the scene's Table III comes from
``evaluation.box_pr`` itself, so the report and ``evaluate`` agree.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from clutter_shape.dataset.reader import SceneData
from clutter_shape.dataset.shape_predictions import EstimatedObject
from clutter_shape.evaluation.box_pr import (
    BoxCounts,
    BoxPrecisionRecall,
    greedy_matches,
    pairwise_box_iou,
    scene_box_counts,
)
from clutter_shape.evaluation.pose_eval import instance_pose_error
from clutter_shape.evaluation.segmentation_ap import SegmentationAPConfig
from clutter_shape.geometry.pointcloud import FusionConfig


@dataclass(frozen=True)
class ObjectRow:
    """One predicted object and the true object it was paired with (None: no overlap)."""

    id: int
    category: str
    score: float
    num_points: int
    extent_mm: tuple[float, float, float]
    truth_id: int | None = None
    iou: float | None = None
    rotation_deg: float | None = None
    translation_mm: float | None = None


def object_rows(scene: SceneData, objects: list[EstimatedObject]) -> list[ObjectRow]:
    """A row per predicted object, paired with the truth where the scene has it."""
    extent_mm = [tuple(float(v) for v in 1000 * np.asarray(o.extent)) for o in objects]
    if scene.objects is None:
        return [ObjectRow(o.id, o.category, o.score, o.num_points, e) for o, e in zip(objects, extent_mm, strict=True)]  # type: ignore[arg-type]
    iou = pairwise_box_iou(
        [o.category for o in objects], [o.T_world_obj for o in objects], [o.extent for o in objects], scene.objects
    )
    scores = np.array([o.score for o in objects])
    overlap = np.nextafter(0.0, 1.0)  # any overlap at all pairs an object
    match = greedy_matches(iou, scores, np.ones(len(scene.objects), dtype=bool), overlap)
    rows = []
    for obj, extent, g in zip(objects, extent_mm, match, strict=True):
        row = ObjectRow(obj.id, obj.category, obj.score, obj.num_points, extent)  # type: ignore[arg-type]
        if g >= 0:
            true = scene.objects[g]
            errors = instance_pose_error(obj.T_world_obj, obj.extent, true)
            translation_mm = 1000 * errors["translation_m"]
            row = replace(
                row,
                truth_id=true.inst_id,
                iou=errors["iou"],
                rotation_deg=errors["rotation_deg"],
                translation_mm=translation_mm,
            )
        rows.append(row)
    return rows


def scene_table_iii(scene_dir: Path, pred_dir: Path) -> BoxPrecisionRecall:
    """Table III of one predicted scene (``evaluate``'s own figures, one scene)."""
    counts = BoxCounts()
    scene_box_counts(scene_dir, pred_dir, FusionConfig(), SegmentationAPConfig(), {0.0: counts})
    return BoxPrecisionRecall.of(counts)
