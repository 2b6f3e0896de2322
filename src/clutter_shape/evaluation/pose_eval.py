"""Pose accuracy of estimated poses (spec section 4, "Pose error"; the NOCS / CAMERA25
convention with exact oriented box IoU).

Each true-positive instance (segmentation IoU >= 0.5, one-to-one by score) has a rotation
error under its category's symmetry group, a translation error of the canonical origins and
the 3D IoU of its box (T_world_obj, extent) with the true one, the best over turns about
the symmetry axis for rotationally symmetric categories. Reported: the share of true
positives within each threshold, per category and overall, and, beside it, the same share
counted over every ground-truth object, so a missed object counts as a miss.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.files import load_json
from clutter_shape.dataset.reader import load_scene
from clutter_shape.dataset.records import InstanceGT
from clutter_shape.dataset.shape_predictions import OBJECTS, load_estimates
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.provenance import require_frames_v2
from clutter_shape.evaluation.segmentation_ap import SegmentationAPConfig, true_positives
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES

POSE_THRESHOLDS: tuple[tuple[str, float, float], ...] = (
    ("5deg2cm", 5.0, 0.02),
    ("5deg5cm", 5.0, 0.05),
    ("10deg2cm", 10.0, 0.02),
    ("10deg5cm", 10.0, 0.05),
)
"""(name, degrees, metres) of each rotation-and-translation threshold."""
IOU_THRESHOLDS: tuple[tuple[str, float], ...] = (("IoU25", 0.25), ("IoU50", 0.5), ("IoU75", 0.75))
METRICS: tuple[str, ...] = tuple(n for n, _, _ in POSE_THRESHOLDS) + tuple(n for n, _ in IOU_THRESHOLDS)


def instance_pose_error(predicted: np.ndarray, predicted_extent: np.ndarray, truth: InstanceGT) -> dict[str, float]:
    """{"rotation_deg", "translation_m", "iou"} of one predicted pose (4, 4) and box size (3,)
    against a true instance, under the instance's symmetry group (spec section 4)."""
    group = truth.group
    return {
        "rotation_deg": float(group.rotation_error(predicted[:3, :3], truth.T_world_obj[:3, :3])),
        "translation_m": float(np.linalg.norm(predicted[:3, 3] - truth.T_world_obj[:3, 3])),
        "iou": group.box_iou(predicted, predicted_extent, truth.T_world_obj, truth.extent),
    }


def hits(row: dict) -> dict[str, bool]:
    """Which thresholds an instance's errors meet."""
    out = {name: row["rotation_deg"] <= deg and row["translation_m"] <= m for name, deg, m in POSE_THRESHOLDS}
    out.update({name: row["iou"] >= t for name, t in IOU_THRESHOLDS})
    return out


@dataclass
class PoseAccuracy:
    """Shares (%) of the true positives (``of_true_positives``) and of every counted
    ground-truth object (``of_ground_truth``) within each threshold, overall and per category."""

    of_true_positives: dict[str, float]
    of_ground_truth: dict[str, float]
    true_positives: int
    ground_truth: int
    per_category: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per category: shares of its true positives, ``true_positives`` / ``ground_truth``, and
    ``of_ground_truth``: the shares of its counted ground truth (a missed object a miss)."""
    category_mean: dict[str, float] = field(default_factory=dict)
    """The mean over the categories with ground truth of their ``of_ground_truth`` shares."""
    per_instance: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "of_true_positives": self.of_true_positives,
            "of_ground_truth": self.of_ground_truth,
            "true_positives": self.true_positives,
            "ground_truth": self.ground_truth,
            "per_category": self.per_category,
            "category_mean_of_ground_truth": self.category_mean,
            "instances": self.per_instance,
        }


def has_estimated_poses(pred_root: Path, split_dir: Path) -> bool:
    """Whether a split's shape estimates were placed with estimated poses (objects.json's
    method says so); known poses have no pose error to score."""
    pairs = find_prediction_dirs(split_dir, pred_root)
    first = pairs[0][1] / OBJECTS
    if not first.is_file():
        return False
    method = load_json(first).get("method", {})  # type: ignore[union-attr]
    return isinstance(method, dict) and method.get("pose") == "estimated"


def scene_pose_rows(
    scene_dir: Path, pred_dir: Path, fusion: FusionConfig, config: SegmentationAPConfig
) -> tuple[list[dict], dict[str, int]]:
    """Per true positive {"scene", "inst_id", "category", errors}; and the counted ground
    truth per category (objects with at least ``config.min_gt_points`` fused points)."""
    scene = load_scene(scene_dir)
    if scene.objects is None:
        raise ClutterShapeError(f"{scene_dir}: pose accuracy needs scene_objects.json (true poses)")
    instances = scene_instances(scene_dir, pred_dir, fusion)
    objects = load_estimates(pred_dir, scene_dir.name)
    if len(objects) != len(instances.pred_category):
        raise ClutterShapeError(f"{pred_dir}: objects.json and segmentation.npz disagree on the number of instances")
    truth = {o.inst_id: o for o in scene.objects}
    rows = []
    for m, inst in true_positives(instances, 0.5, config.min_gt_points):
        gt = truth[inst]
        errors = instance_pose_error(objects[m].T_world_obj, objects[m].extent, gt)
        rows.append({"scene": scene.name, "inst_id": inst, "category": gt.category, **errors})
    sizes = np.bincount(instances.gt_instance[instances.gt_instance >= 0], minlength=max(truth, default=0) + 1)
    counted: dict[str, int] = {}
    for inst, gt in truth.items():
        if sizes[inst] >= config.min_gt_points:
            counted[gt.category] = counted.get(gt.category, 0) + 1
    return rows, counted


def _shares(rows: list[dict], total: int) -> dict[str, float]:
    met = [hits(r) for r in rows]
    return {name: 100.0 * sum(h[name] for h in met) / max(total, 1) for name in METRICS}


def evaluate_pose_split(
    split_dir: Path,
    pred_root: Path,
    fusion: FusionConfig | None = None,
    config: SegmentationAPConfig | None = None,
    progress: bool = True,
) -> PoseAccuracy:
    require_frames_v2(split_dir)
    fusion, config = fusion or FusionConfig(), config or SegmentationAPConfig()
    rows: list[dict] = []
    counted: dict[str, int] = {}
    pairs = find_prediction_dirs(split_dir, pred_root)
    for scene, pred in tqdm(pairs, desc=f"pose {split_dir.name}", unit="scene", disable=not progress):
        scene_rows, scene_counted = scene_pose_rows(scene, pred, fusion, config)
        rows += scene_rows
        for name, count in scene_counted.items():
            counted[name] = counted.get(name, 0) + count
    ground_truth = sum(counted.values())
    per_category = {}
    for name in CATEGORY_NAMES:
        mine = [r for r in rows if r["category"] == name]
        if mine or counted.get(name):
            per_category[name] = {
                **_shares(mine, len(mine)),
                "true_positives": len(mine),
                "ground_truth": counted.get(name, 0),
                "of_ground_truth": _shares(mine, counted.get(name, 0)),
            }
    seen = [c["of_ground_truth"] for c in per_category.values() if c["ground_truth"]]
    mean = {m: float(np.mean([c[m] for c in seen])) if seen else 0.0 for m in METRICS}
    overall = _shares(rows, len(rows))
    return PoseAccuracy(
        overall, _shares(rows, ground_truth), len(rows), ground_truth, per_category, mean, per_instance=rows
    )
