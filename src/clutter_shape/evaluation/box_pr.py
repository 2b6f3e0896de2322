"""Shape precision and recall at 3D box IoU (the paper's Table III; spec section 4).

A predicted object is a true positive at threshold t when its category matches and the
exact oriented 3D IoU of its box (T_world_obj, extent) with a ground-truth box is >= t
(the best over turns about the symmetry axis for rotationally symmetric categories),
matched one-to-one, greedily by score, each prediction taking the unmatched box it overlaps
most. Precision = TP / predictions and recall = TP / ground truth per t in 0.10..0.55;
mAP / mAR are their means over the 10 thresholds, F1 = 2 mAP mAR / (mAP + mAR).

Which objects count: every object of ``objects.json`` is a prediction, so fragments and
duplicates cost precision; the ground truth is every object with at least
``min_gt_points`` points in the fused cloud (Table II's rule: an object the cameras do not
see cannot be found), and a prediction matched to an unseen one is neither right nor wrong.
Overall figures pool the counts of every category (each object weighs the same).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene
from clutter_shape.dataset.records import InstanceGT
from clutter_shape.dataset.shape_predictions import load_estimates
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.segmentation_ap import SegmentationAPConfig
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES

BOX_THRESHOLDS: tuple[float, ...] = tuple(round(0.10 + 0.05 * k, 2) for k in range(10))
"""0.10, 0.15, ..., 0.55 (spec section 4)."""


def pairwise_box_iou(
    categories: list[str], poses: list[np.ndarray], extents: list[np.ndarray], truth: list[InstanceGT]
) -> np.ndarray:
    """(P, G) box IoU of every prediction with every ground-truth instance of its category,
    the best over the instance's symmetry group (spec section 4), 0 across categories."""
    iou = np.zeros((len(categories), len(truth)))
    for p, (category, pose, extent) in enumerate(zip(categories, poses, extents, strict=True)):
        for g, true in enumerate(truth):
            if true.category == category:
                iou[p, g] = true.group.box_iou(pose, extent, true.T_world_obj, true.extent)
    return iou


def greedy_matches(iou: np.ndarray, scores: np.ndarray, counted: np.ndarray, threshold: float) -> np.ndarray:
    """(P,) the ground truth each prediction is matched to at ``threshold`` (-1: none), one to
    one, greedily by score, each taking the unmatched box it overlaps most, a counted one
    before an uncounted one."""
    taken = np.zeros(iou.shape[1], dtype=bool)
    match = np.full(iou.shape[0], -1, dtype=np.int64)
    for p in sorted(range(iou.shape[0]), key=lambda i: (-float(scores[i]), i)):
        candidates = ~taken & (iou[p] >= threshold)
        if not np.any(candidates):
            continue
        if np.any(candidates & counted):
            candidates &= counted
        match[p] = int(np.argmax(np.where(candidates, iou[p], -1.0)))
        taken[match[p]] = True
    return match


def match_counts(
    iou: np.ndarray, scores: np.ndarray, counted: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy one-to-one matching at ``threshold`` (``greedy_matches``): per prediction, whether
    it is a true positive, and whether it counts (False where it matched an uncounted ground truth)."""
    match = greedy_matches(iou, scores, counted, threshold)
    matched_counted = np.zeros(len(match), dtype=bool)
    matched_counted[match >= 0] = counted[match[match >= 0]]
    return matched_counted, (match < 0) | matched_counted


@dataclass
class BoxCounts:
    """Summed over scenes, per category and threshold: true positives, counted predictions
    and counted ground truth."""

    tp: dict[str, np.ndarray] = field(default_factory=dict)
    predictions: dict[str, np.ndarray] = field(default_factory=dict)
    ground_truth: dict[str, int] = field(default_factory=dict)

    def add(self, category: str, tp: np.ndarray, predictions: np.ndarray, ground_truth: int) -> None:
        zeros = np.zeros(len(BOX_THRESHOLDS))
        self.tp[category] = self.tp.get(category, zeros) + tp
        self.predictions[category] = self.predictions.get(category, zeros) + predictions
        self.ground_truth[category] = self.ground_truth.get(category, 0) + ground_truth


def scene_box_counts(
    scene_dir: Path,
    pred_dir: Path,
    fusion: FusionConfig,
    config: SegmentationAPConfig,
    tallies: dict[float, BoxCounts],
) -> None:
    """Add one scene's matches to each tally, keyed by a minimum score: the objects scored
    at least that (0 for all of them; several, to choose a threshold on validation scenes)."""
    scene = load_scene(scene_dir)
    if scene.objects is None:
        raise ClutterShapeError(f"{scene_dir}: Table III needs scene_objects.json (true boxes)")
    every = load_estimates(pred_dir, scene_dir.name)
    labels = fuse_scene(scene, fusion, with_labels=True).labels  # the fused cloud's points of each object
    sizes = np.bincount(labels[labels >= 0], minlength=max((o.inst_id for o in scene.objects), default=0) + 1)
    truth = scene.objects
    counted = np.array([sizes[o.inst_id] >= config.min_gt_points for o in scene.objects], dtype=bool)
    every_iou = pairwise_box_iou(
        [o.category for o in every], [o.T_world_obj for o in every], [o.extent for o in every], truth
    )
    for min_score, tally in tallies.items():
        keep = [k for k, o in enumerate(every) if o.score >= min_score]
        objects, iou = [every[k] for k in keep], every_iou[keep]
        scores = np.array([o.score for o in objects])
        per_threshold = [match_counts(iou, scores, counted, t) for t in BOX_THRESHOLDS]
        for name in CATEGORY_NAMES:
            mine = np.array([o.category == name for o in objects], dtype=bool)
            ground_truth = int(sum(c and o.category == name for c, o in zip(counted, scene.objects, strict=True)))
            if not mine.any() and ground_truth == 0:
                continue
            tp = np.array([np.sum(hit & mine) for hit, _ in per_threshold], dtype=float)
            predictions = np.array([np.sum(shown & mine) for _, shown in per_threshold], dtype=float)
            tally.add(name, tp, predictions, ground_truth)


def summary(tp: np.ndarray, predictions: np.ndarray, ground_truth: int) -> dict[str, float]:
    """Precision and recall (%) per threshold, their means, AP10/25/50 and F1."""
    precision = 100.0 * tp / np.maximum(predictions, 1)
    recall = 100.0 * tp / max(ground_truth, 1)
    mean_p, mean_r = float(precision.mean()), float(recall.mean())
    index = {t: k for k, t in enumerate(BOX_THRESHOLDS)}
    return {
        "mAP": mean_p,
        "mAR": mean_r,
        "F1": 2 * mean_p * mean_r / (mean_p + mean_r) if mean_p + mean_r > 0 else 0.0,
        **{f"AP{round(100 * t)}": float(precision[index[t]]) for t in (0.10, 0.25, 0.5)},
        **{f"AR{round(100 * t)}": float(recall[index[t]]) for t in (0.10, 0.25, 0.5)},
        "precision": precision.tolist(),
        "recall": recall.tolist(),
        "predictions": int(predictions[0]),
        "ground_truth": int(ground_truth),
    }


@dataclass
class BoxPrecisionRecall:
    overall: dict[str, float]
    per_category: dict[str, dict[str, float]]

    @classmethod
    def of(cls, counts: BoxCounts) -> BoxPrecisionRecall:
        per_category = {
            name: summary(counts.tp[name], counts.predictions[name], counts.ground_truth[name])
            for name in CATEGORY_NAMES
            if name in counts.tp
        }
        zeros = np.zeros(len(BOX_THRESHOLDS))
        overall = summary(
            sum(counts.tp.values(), zeros),
            sum(counts.predictions.values(), zeros),
            sum(counts.ground_truth.values()),
        )
        return cls(overall, per_category)

    def to_json(self) -> dict:
        return {"thresholds": list(BOX_THRESHOLDS), "overall": self.overall, "per_category": self.per_category}


def evaluate_box_split(
    split_dir: Path,
    pred_root: Path,
    fusion: FusionConfig | None = None,
    config: SegmentationAPConfig | None = None,
    progress: bool = True,
    min_scores: tuple[float, ...] = (0.0,),
) -> dict[float, BoxPrecisionRecall]:
    """Table III of one split's predictions (``pred_root/<split>/<scene>/objects.json``),
    for the objects scored at least each of ``min_scores``."""
    fusion, config = fusion or FusionConfig(), config or SegmentationAPConfig()
    tallies = {min_score: BoxCounts() for min_score in min_scores}
    pairs = find_prediction_dirs(split_dir, pred_root)
    for scene, pred in tqdm(pairs, desc=f"boxes {split_dir.name}", unit="scene", disable=not progress):
        scene_box_counts(scene, pred, fusion, config, tallies)
    return {min_score: BoxPrecisionRecall.of(counts) for min_score, counts in tallies.items()}
