"""How much the point branch's instances and an image method's complement each other: an
upper look at what combining the two branches after the fact could add (docs/fusion.md).

    python benchmarks/late_fusion.py data/val --point pred/point --other pred/fused [--weight 0.3 0.6]

Both prediction folders must hold the same scenes on the standard fused cloud (as `segment`
writes them). For every scene this scores, with the spec's segmentation AP:

- ``point``: the point branch's instances as they are;
- ``rescored``: the same instances, each score times ``w + (1 - w) * a``, where ``a`` is its
  best point IoU with any instance of the other method (agreement as a confidence);
- ``union``: those rescored instances and, below them, the other method's instances that no
  point instance matches (IoU < 0.5) at ``w`` times their score, each kept where at least half
  its points are still free (``grouping.resolve_overlaps``: disjoint instances, as the spec wants).

It prints mAP and category-blind mAP per combination and weight ``w``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from clutter_shape.dataset.predictions import Segmentation, load_segmentation
from clutter_shape.evaluation.segmentation_ap import SceneInstances, category_blind, segmentation_ap
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs, scene_instances
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES
from clutter_shape.segmentation.config import GroupingConfig
from clutter_shape.segmentation.grouping import resolve_overlaps

UNION = GroupingConfig(min_points=1, min_kept_fraction=0.5)


def point_iou(a: np.ndarray, b: np.ndarray, num_a: int, num_b: int) -> np.ndarray:
    """(num_a, num_b) point IoU of two per-point instance labellings of one cloud (-1: none)."""
    both = (a >= 0) & (b >= 0)
    inter = np.zeros((num_a, num_b))
    np.add.at(inter, (a[both], b[both]), 1.0)
    size_a = np.bincount(a[a >= 0], minlength=num_a).astype(float)
    size_b = np.bincount(b[b >= 0], minlength=num_b).astype(float)
    return inter / np.maximum(size_a[:, None] + size_b[None] - inter, 1.0)


def combine(point: SceneInstances, other: Segmentation, mode: str, weight: float) -> SceneInstances:
    """``point``'s scene with the instances of ``mode`` (see the module docstring)."""
    m, k = len(point.pred_category), len(other.instance_category)
    iou = point_iou(point.pred_instance, other.instance, m, k)
    agree = iou.max(1) if k else np.zeros(m)
    score = point.pred_score * (weight + (1 - weight) * agree)
    if mode == "rescored":
        return SceneInstances(point.gt_instance, point.gt_category, point.pred_instance, point.pred_category, score)
    unmatched = np.flatnonzero(iou.max(0) < 0.5) if m else np.arange(k)
    found = [(float(score[i]), int(point.pred_category[i]), np.flatnonzero(point.pred_instance == i)) for i in range(m)]
    for j in unmatched:
        found.append(
            (
                float(weight * other.instance_score[j]),
                int(other.instance_category[j]),
                np.flatnonzero(other.instance == j),
            )
        )
    # the point branch's own rule: best-scored first, each kept where half its points are still free
    kept = resolve_overlaps([f for f in found if len(f[2])], len(point.pred_instance), UNION)
    return SceneInstances(point.gt_instance, point.gt_category, kept.instance, kept.category, kept.score)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("split", type=Path, help="a split folder, e.g. data/val")
    parser.add_argument("--point", type=Path, required=True, help="the point branch's prediction folder")
    parser.add_argument("--other", type=Path, required=True, help="an image method's prediction folder")
    parser.add_argument("--weight", type=float, nargs="+", default=[0.3, 0.6])
    args = parser.parse_args()
    fusion = FusionConfig()
    others = dict(find_prediction_dirs(args.split, args.other))
    scenes = []
    for scene_dir, pred_dir in find_prediction_dirs(args.split, args.point):
        point = scene_instances(scene_dir, pred_dir, fusion)
        other = load_segmentation(others[scene_dir], len(CATEGORY_NAMES))
        if len(other.instance) != len(point.pred_instance):
            raise SystemExit(f"{others[scene_dir]}: not the standard fused cloud of {scene_dir}")
        scenes.append((point, other))

    def report(name: str, combined: list[SceneInstances]) -> None:
        full = segmentation_ap(combined, CATEGORY_NAMES).mAP
        blind = segmentation_ap([category_blind(s) for s in combined], ("any",)).mAP
        print(f"{name:<18} mAP {100 * full:6.2f}   category-blind {100 * blind:6.2f}")

    print(f"{args.split}: {len(scenes)} scenes")
    report("point", [p for p, _ in scenes])
    for mode in ("rescored", "union"):
        for weight in args.weight:
            report(f"{mode} w={weight:g}", [combine(p, o, mode, weight) for p, o in scenes])


if __name__ == "__main__":
    main()
