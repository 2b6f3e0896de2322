"""2D mask AP of per-view instance masks (COCO-style IoU thresholds 0.50:0.95), for reference.

Pixels play the role of points in :mod:`segmentation_ap`: predictions are a view's disjoint
masks (each pixel to its best-scored mask, as they are projected onto the cloud), ground
truth the visible masks. Instances under ``min_gt_points`` visible pixels are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from clutter_shape.dataset.predictions import VIEW_MASKS, load_view_masks, renumbered_labels
from clutter_shape.dataset.reader import load_scene
from clutter_shape.evaluation.segmentation_ap import (
    SceneInstances,
    SegmentationAP,
    SegmentationAPConfig,
    segmentation_ap,
)
from clutter_shape.evaluation.segmentation_eval import find_prediction_dirs
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id

MIN_MASK_PIXELS = 50
"""Visible masks smaller than this (pixels at full resolution) are ignored."""


def view_instances(
    predicted: np.ndarray, category: np.ndarray, score: np.ndarray, labels: np.ndarray, categories: dict[int, int]
) -> SceneInstances:
    """One view as a SceneInstances: (h, w) predicted mask index per pixel (-1 none) with the
    masks' categories and scores, and (h, w) true instance labels."""
    present = {int(i): categories[int(i)] for i in np.unique(labels[labels >= 0])}
    return SceneInstances(
        labels.reshape(-1).astype(np.int64),
        present,
        predicted.reshape(-1).astype(np.int64),
        np.asarray(category, dtype=np.int64),
        np.asarray(score, dtype=np.float64),
    )


def has_view_masks(split_dir: Path, pred_root: Path) -> bool:
    return all((pred / VIEW_MASKS).is_file() for _, pred in find_prediction_dirs(split_dir, pred_root))


def evaluate_view_masks(split_dir: Path, pred_root: Path, progress: bool = True) -> SegmentationAP:
    """2D mask AP over every view of a split, from the predictions' view_masks.npz."""
    views = []
    pairs = find_prediction_dirs(split_dir, pred_root)
    for scene_dir, pred_dir in tqdm(pairs, desc=f"2D masks {split_dir.name}", unit="scene", disable=not progress):
        scene = load_scene(scene_dir)
        camera = scene.views[0].camera
        found = load_view_masks(pred_dir, (len(scene.views), camera.height, camera.width), len(CATEGORY_NAMES))
        categories = {o.inst_id: category_id(o.category) for o in scene.objects or []}
        for k, view in enumerate(scene.views):
            mine = np.flatnonzero(found.view == k)
            predicted = renumbered_labels(found.labels[k], mine)
            views.append(view_instances(predicted, found.category[mine], found.score[mine], view.labels, categories))
    return segmentation_ap(views, CATEGORY_NAMES, SegmentationAPConfig(min_gt_points=MIN_MASK_PIXELS))
