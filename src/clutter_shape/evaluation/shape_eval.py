"""Scoring shape estimates of a split (Table I): chamfer distance over true positives."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.reader import load_scene
from clutter_shape.dataset.shape_predictions import OBJECTS, load_estimates
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.chamfer import chamfer_distance, subsample
from clutter_shape.evaluation.segmentation_ap import SegmentationAPConfig, true_positives
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.objects.categories import CATEGORY_NAMES

MM2 = 1e6
"""m^2 -> mm^2."""


@dataclass
class ShapeCD:
    """Chamfer distance (mm^2) over the true-positive instances of a split."""

    mean: float
    true_positives: int
    ground_truth: int
    """Counted ground-truth instances (>= the AP size floor)."""
    per_category: dict[str, float] = field(default_factory=dict)
    per_instance: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "CD_mm2": self.mean,
            "true_positives": self.true_positives,
            "ground_truth": self.ground_truth,
            "per_category_CD_mm2": self.per_category,
            "instances": self.per_instance,
        }


def has_estimates(pred_root: Path, split_dir: Path) -> bool:
    """Whether the predictions of a split carry shape estimates (objects.json)."""
    pairs = find_prediction_dirs(split_dir, pred_root)
    present = [(pred / OBJECTS).is_file() for _, pred in pairs]
    if any(present) and not all(present):
        missing = next(pred for (_, pred), here in zip(pairs, present, strict=True) if not here)
        raise ClutterShapeError(
            f"{pred_root}: {present.count(False)} scene(s) of {split_dir} lack {OBJECTS}, e.g. {missing}"
        )
    return all(present)


def scene_chamfer(
    scene_dir: Path, pred_dir: Path, fusion: FusionConfig, config: SegmentationAPConfig
) -> tuple[list[dict], int]:
    """Per true positive: {"scene", "inst_id", "category", "CD_mm2"}; and the counted ground truth."""
    scene = load_scene(scene_dir)
    instances = scene_instances(scene_dir, pred_dir, fusion)
    objects = load_estimates(pred_dir, scene_dir.name)
    if len(objects) != len(instances.pred_category):
        raise ClutterShapeError(f"{pred_dir}: objects.json and segmentation.npz disagree on the number of instances")
    poses = {o.inst_id: o for o in scene.objects}
    shapes = scene.gt_shapes
    rows = []
    for m, inst in true_positives(instances, 0.5, config.min_gt_points):
        true_points = transform_points(poses[inst].T_world_obj, subsample(shapes[inst]))
        cd = chamfer_distance(subsample(objects[m].shape_points), true_points) * MM2
        rows.append({"scene": scene.name, "inst_id": inst, "category": poses[inst].category, "CD_mm2": cd})
    sizes = np.bincount(instances.gt_instance[instances.gt_instance >= 0], minlength=max(poses, default=0) + 1)
    counted = int(sum(sizes[i] >= config.min_gt_points for i in poses))
    return rows, counted


def evaluate_shape_split(
    split_dir: Path,
    pred_root: Path,
    fusion: FusionConfig | None = None,
    config: SegmentationAPConfig | None = None,
    progress: bool = True,
) -> ShapeCD:
    fusion, config = fusion or FusionConfig(), config or SegmentationAPConfig()
    rows, counted = [], 0
    pairs = find_prediction_dirs(split_dir, pred_root)
    for scene, pred in tqdm(pairs, desc=f"chamfer {split_dir.name}", unit="scene", disable=not progress):
        scene_rows, scene_counted = scene_chamfer(scene, pred, fusion, config)
        rows += scene_rows
        counted += scene_counted
    if not rows:  # no true positive: no chamfer distance (the table shows "-")
        return ShapeCD(float("nan"), 0, counted)
    per_category = {}
    for name in CATEGORY_NAMES:
        values = [r["CD_mm2"] for r in rows if r["category"] == name]
        if values:
            per_category[name] = float(np.mean(values))
    return ShapeCD(float(np.mean([r["CD_mm2"] for r in rows])), len(rows), counted, per_category, rows)
