"""Scoring segmentation predictions of a split against its ground truth (Table II)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from clutter_shape.dataset.cloud import load_sample
from clutter_shape.dataset.predictions import Segmentation, load_segmentation
from clutter_shape.dataset.reader import scene_dirs
from clutter_shape.errors import ClutterShapeError
from clutter_shape.evaluation.segmentation_ap import (
    SceneInstances,
    SegmentationAP,
    SegmentationAPConfig,
    category_blind,
    segmentation_ap,
)
from clutter_shape.geometry.pointcloud import FusionConfig
from clutter_shape.objects.categories import CATEGORY_NAMES


def predictions_on_cloud(points: np.ndarray, prediction: Segmentation, voxel_size: float) -> np.ndarray:
    """The predicted instance of every ground-truth cloud point ((n, 3) ``points``).

    When the method used the standard fused cloud, its points are the ground truth's and
    are taken as they are; otherwise each ground-truth point takes the instance of the
    nearest predicted point within one voxel (-1 beyond), so every method is scored on
    the same points.
    """
    if prediction.points.shape == points.shape and np.allclose(prediction.points, points, atol=1e-6):
        return prediction.instance
    if len(prediction.points) == 0 or len(points) == 0:
        return np.full(len(points), -1, dtype=np.int64)
    distance, index = cKDTree(prediction.points).query(points, distance_upper_bound=voxel_size)
    found = np.isfinite(distance)
    out = np.full(len(points), -1, dtype=np.int64)
    out[found] = prediction.instance[index[found]]
    return out


def scene_instances(scene_dir: Path, pred_dir: Path, fusion: FusionConfig) -> SceneInstances:
    truth = load_sample(scene_dir, fusion)  # the fused cloud with its instance categories
    prediction = load_segmentation(pred_dir, len(CATEGORY_NAMES))
    return SceneInstances(
        gt_instance=truth.instance,
        gt_category=truth.instance_category,
        pred_instance=predictions_on_cloud(truth.points, prediction, fusion.voxel_size),
        pred_category=prediction.instance_category,
        pred_score=prediction.instance_score,
    )


def find_prediction_dirs(split_dir: Path, pred_root: Path) -> list[tuple[Path, Path]]:
    """(scene, prediction folder) pairs: ``pred_root/<split>/<scene>`` or ``pred_root/<scene>``."""
    scenes = scene_dirs(split_dir)
    base = pred_root / split_dir.name if (pred_root / split_dir.name).is_dir() else pred_root
    if not scenes:
        raise ClutterShapeError(f"{split_dir} holds no scenes")
    pairs = [(scene, base / scene.name) for scene in scenes]
    missing = [p for _, p in pairs if not p.is_dir()]
    if missing:
        raise ClutterShapeError(
            f"no prediction for {len(missing)} of {len(pairs)} scenes of {split_dir}, e.g. {missing[0]}"
        )
    return pairs


def evaluate_segmentation_split(
    split_dir: Path,
    pred_root: Path,
    fusion: FusionConfig | None = None,
    config: SegmentationAPConfig | None = None,
    progress: bool = True,
) -> SegmentationAP:
    fusion = fusion or FusionConfig()
    pairs = find_prediction_dirs(split_dir, pred_root)
    scenes = [
        scene_instances(scene, pred, fusion)
        for scene, pred in tqdm(pairs, desc=f"evaluate {split_dir.name}", unit="scene", disable=not progress)
    ]
    result = segmentation_ap(scenes, CATEGORY_NAMES, config)
    if not result.per_category:
        raise ClutterShapeError(f"{split_dir}: no ground-truth instance is large enough to score")
    result.category_blind = segmentation_ap([category_blind(s) for s in scenes], ("any",), config)
    return result
