"""Instance-segmentation AP on the fused cloud (spec section 4, paper Table II).

Per category, predictions of all scenes are ranked by score (ties: scene, then
prediction order) and matched one-to-one, greedily, to unmatched ground-truth instances
of the same category and scene at point IoU >= t (each prediction takes the candidate of
highest IoU, counted instances before ignored ones, as COCO does). AP is the area under the
precision/recall curve with the precision envelope, over all recall points. Ground-truth
instances with fewer than ``min_gt_points`` points are ignored, and so is any prediction
matched to one. mAP averages over t in {0.50, 0.55, ..., 0.95} and over the categories
that have ground truth; AP25 and AP50 are single thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from clutter_shape.dataset.predictions import renumbered_labels

MAP_THRESHOLDS: tuple[float, ...] = tuple(round(0.5 + 0.05 * i, 2) for i in range(10))


@dataclass(frozen=True)
class SegmentationAPConfig:
    thresholds: tuple[float, ...] = MAP_THRESHOLDS
    """IoU thresholds averaged into mAP."""
    min_gt_points: int = 50
    """Ground-truth instances with fewer points in the fused cloud are ignored."""


@dataclass(frozen=True, eq=False)
class SceneInstances:
    """Ground truth and prediction of one scene, on one point set."""

    gt_instance: np.ndarray
    """(n,) int ground-truth instance per point, -1 for none."""
    gt_category: dict[int, int]
    """Category id of each ground-truth instance id."""
    pred_instance: np.ndarray
    """(n,) int predicted instance per point (index into pred_category), -1 for none."""
    pred_category: np.ndarray
    """(m,) int category id of each predicted instance."""
    pred_score: np.ndarray
    """(m,) float score of each predicted instance, used to rank them."""


def iou_matrix(pred: np.ndarray, gt: np.ndarray, num_pred: int, num_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """Point IoU between every predicted and ground-truth instance.

    Parameters
    ----------
    pred, gt : (n,) int instance ids per point, -1 for none (ids < num_pred / num_gt).

    Returns
    -------
    iou : (num_pred, num_gt) float64.
    gt_size : (num_gt,) int64 points per ground-truth instance.
    """
    pred = np.asarray(pred, dtype=np.int64)
    gt = np.asarray(gt, dtype=np.int64)
    both = (pred >= 0) & (gt >= 0)
    inter = np.bincount(pred[both] * num_gt + gt[both], minlength=num_pred * num_gt).reshape(num_pred, num_gt)
    pred_size = np.bincount(pred[pred >= 0], minlength=num_pred)
    gt_size = np.bincount(gt[gt >= 0], minlength=num_gt)
    union = pred_size[:, None] + gt_size[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou, gt_size


def average_precision(tp: np.ndarray, num_positives: int) -> float:
    """All-point AP from a ranked list of true (1) / false (0) positives."""
    if num_positives == 0:
        raise ValueError("AP needs at least one positive")
    if len(tp) == 0:
        return 0.0
    tp = np.asarray(tp, dtype=np.float64)
    cum_tp = np.cumsum(tp)
    precision = cum_tp / np.arange(1, len(tp) + 1)
    recall = cum_tp / num_positives
    precision = np.concatenate([[0.0], precision, [0.0]])
    recall = np.concatenate([[0.0], recall, [recall[-1]]])
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # the envelope
    steps = np.flatnonzero(recall[1:] != recall[:-1])
    return float(np.sum((recall[steps + 1] - recall[steps]) * precision[steps + 1]))


@dataclass
class PreparedScene:
    iou: np.ndarray
    gt_ids: np.ndarray
    gt_cat: np.ndarray
    gt_size: np.ndarray
    scene: SceneInstances


def prepare_scene(scene: SceneInstances) -> PreparedScene:
    """The point IoU of every prediction with every ground-truth instance, whose ids are
    ``gt_ids`` (ascending) with categories ``gt_cat`` and sizes ``gt_size``."""
    gt_ids = np.array(sorted(scene.gt_category), dtype=np.int64)
    gt = renumbered_labels(scene.gt_instance, gt_ids)
    iou, gt_size = iou_matrix(scene.pred_instance, gt, len(scene.pred_category), len(gt_ids))
    gt_cat = np.array([scene.gt_category[int(g)] for g in gt_ids], dtype=np.int64)
    return PreparedScene(iou=iou, gt_ids=gt_ids, gt_cat=gt_cat, gt_size=gt_size, scene=scene)


def category_ap(prepared: list[PreparedScene], category: int, threshold: float, min_gt_points: int) -> float | None:
    """AP of one category at one IoU threshold over scenes; None without ground truth."""
    num_positives = 0
    ranked = []  # (-score, scene index, prediction index)
    for s, p in enumerate(prepared):
        num_positives += int(np.sum((p.gt_cat == category) & (p.gt_size >= min_gt_points)))
        for m in np.flatnonzero(p.scene.pred_category == category):
            ranked.append((-float(p.scene.pred_score[m]), s, int(m)))
    if num_positives == 0:
        return None
    ranked.sort()
    matched = [np.zeros(len(p.gt_ids), dtype=bool) for p in prepared]
    tp = []
    for _, s, m in ranked:
        p = prepared[s]
        candidates = (p.gt_cat == category) & ~matched[s] & (p.iou[m] >= threshold)
        if not np.any(candidates):
            tp.append(0)
            continue
        valid = candidates & (p.gt_size >= min_gt_points)
        if np.any(valid):  # an ignored instance never takes a match from a counted one
            candidates = valid
        best = int(np.argmax(np.where(candidates, p.iou[m], -1.0)))
        matched[s][best] = True
        if p.gt_size[best] < min_gt_points:
            continue  # matched to an ignored instance: neither true nor false
        tp.append(1)
    return average_precision(np.asarray(tp), num_positives)


@dataclass
class SegmentationAP:
    """AP results: ``per_category[name][threshold]`` and the summary figures (0..1)."""

    per_category: dict[str, dict[float, float]] = field(default_factory=dict)
    mAP: float = 0.0
    AP25: float = 0.0
    AP50: float = 0.0
    category_blind: SegmentationAP | None = None
    """The same scenes scored with every category taken as one: how well instances are
    cut out, whatever category they are given (the gap to ``mAP`` is the category error)."""

    def to_json(self) -> dict:
        data = {
            "mAP": self.mAP,
            "AP25": self.AP25,
            "AP50": self.AP50,
            "per_category": {c: {f"{t:.2f}": v for t, v in aps.items()} for c, aps in self.per_category.items()},
        }
        if self.category_blind is not None:
            blind = self.category_blind
            data["category_blind"] = {"mAP": blind.mAP, "AP25": blind.AP25, "AP50": blind.AP50}
        return data


def segmentation_ap(
    scenes: list[SceneInstances],
    category_names: list[str] | tuple[str, ...],
    config: SegmentationAPConfig | None = None,
) -> SegmentationAP:
    """Segmentation AP over scenes (spec section 4)."""
    config = config or SegmentationAPConfig()
    prepared = [prepare_scene(s) for s in scenes]
    thresholds = sorted({*config.thresholds, 0.25, 0.5})
    result = SegmentationAP()
    for category, name in enumerate(category_names):
        aps = {t: category_ap(prepared, category, t, config.min_gt_points) for t in thresholds}
        if aps[thresholds[0]] is not None:
            result.per_category[name] = {t: float(v) for t, v in aps.items() if v is not None}
    if result.per_category:
        values = result.per_category.values()
        result.mAP = float(np.mean([np.mean([aps[t] for t in config.thresholds]) for aps in values]))
        result.AP25 = float(np.mean([aps[0.25] for aps in values]))
        result.AP50 = float(np.mean([aps[0.5] for aps in values]))
    return result


def category_blind(scene: SceneInstances) -> SceneInstances:
    """``scene`` with every ground-truth and predicted instance in category 0."""
    return SceneInstances(
        gt_instance=scene.gt_instance,
        gt_category={k: 0 for k in scene.gt_category},
        pred_instance=scene.pred_instance,
        pred_category=np.zeros(len(scene.pred_category), dtype=np.int64),
        pred_score=scene.pred_score,
    )


def true_positives(scene: SceneInstances, threshold: float = 0.5, min_gt_points: int = 50) -> list[tuple[int, int]]:
    """(prediction index, ground-truth instance id) of a scene's true positives at point IoU
    >= ``threshold``: the matching of :func:`category_ap` (per category, by score, one-to-one),
    in one scene. Predictions matched to ignored instances are not true positives."""
    p = prepare_scene(scene)
    matched = np.zeros(len(p.gt_ids), dtype=bool)
    pairs = []
    for m in sorted(range(len(scene.pred_category)), key=lambda i: (-float(scene.pred_score[i]), i)):
        candidates = (p.gt_cat == scene.pred_category[m]) & ~matched & (p.iou[m] >= threshold)
        if not np.any(candidates):
            continue
        valid = candidates & (p.gt_size >= min_gt_points)
        if np.any(valid):
            candidates = valid
        best = int(np.argmax(np.where(candidates, p.iou[m], -1.0)))
        matched[best] = True
        if p.gt_size[best] >= min_gt_points:
            pairs.append((m, int(p.gt_ids[best])))
    return pairs
