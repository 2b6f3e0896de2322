"""2D masks to cloud partitions, and partitions merged across views (the paper's equation 1).

Each view's masks are eroded at their borders and carried to the fused-cloud points that
view sees (depth-tested projection): one partition S_m^k per mask m of view k, with its
category c_m^k. Every partition starts as an instance; the two closest instances of one
category (chamfer distance) are united while that distance is below h, so a growing
instance keeps collecting the partitions of other views (the paper's iteration, stopped
when no instance grows). Two masks of one view are two objects, so instances holding
partitions of the same view are never united.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.dataset.reader import ViewData
from clutter_shape.geometry.projection import project_to_view
from clutter_shape.segmentation.rgb.config import MergeConfig
from clutter_shape.segmentation.rgb.detect import ViewMasks


@dataclass
class Partition:
    """S_m^k, or a union of partitions once merged."""

    points: np.ndarray
    """(n,) int64 indices into the fused cloud."""
    category: int
    scores: list[float]
    views: set[int]


def partitions(
    points: np.ndarray, views: list[ViewData], masks: list[ViewMasks], config: MergeConfig
) -> list[Partition]:
    """One partition per (eroded) mask of each view, holding the cloud points it covers."""
    out = []
    structure = ndimage.generate_binary_structure(2, 1)
    for k, (view, found) in enumerate(zip(views, masks, strict=True)):
        seen = project_to_view(points, view.camera, view.depth)
        visible = np.flatnonzero(seen.visible)
        pixels = seen.pixels[visible]
        for mask, category, score in zip(found.masks, found.category, found.score, strict=True):
            if config.erosion > 0:
                mask = ndimage.binary_erosion(mask, structure, iterations=config.erosion)
            members = visible[mask.reshape(-1)[pixels]]
            if len(members) >= config.min_points:
                out.append(Partition(members, int(category), [float(score)], {k}))
    return out


def chamfer(a: np.ndarray, b: np.ndarray, tree_a: cKDTree, tree_b: cKDTree) -> float:
    """Spec chamfer distance between point sets ``a`` and ``b`` (m^2), with their trees."""
    ab, _ = tree_b.query(a)
    ba, _ = tree_a.query(b)
    return float(np.mean(ab**2) + np.mean(ba**2))


def merge_partitions(cloud_points: np.ndarray, parts: list[Partition], threshold: float) -> list[Partition]:
    """Unite partitions of one category and disjoint views while the closest pair is below h."""
    if len(parts) < 2:
        return list(parts)
    alive = list(parts)
    trees = [cKDTree(cloud_points[p.points]) for p in alive]
    n = len(alive)
    distance = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            if alive[i].category == alive[j].category and not (alive[i].views & alive[j].views):
                distance[i, j] = chamfer(
                    cloud_points[alive[i].points], cloud_points[alive[j].points], trees[i], trees[j]
                )
    active = np.ones(n, dtype=bool)
    while True:
        masked = np.where(active[:, None] & active[None], distance, np.inf)
        i, j = np.unravel_index(int(np.argmin(masked)), masked.shape)
        if not np.isfinite(masked[i, j]) or masked[i, j] >= threshold:
            break
        a, b = alive[i], alive[j]
        alive[i] = Partition(np.union1d(a.points, b.points), a.category, a.scores + b.scores, a.views | b.views)
        trees[i] = cKDTree(cloud_points[alive[i].points])
        active[j] = False
        distance[j, :] = distance[:, j] = np.inf
        for other in np.flatnonzero(active):
            if other == i:
                continue
            lo, hi = min(i, other), max(i, other)
            if alive[other].category == alive[i].category and not (alive[other].views & alive[i].views):
                distance[lo, hi] = chamfer(
                    cloud_points[alive[i].points], cloud_points[alive[other].points], trees[i], trees[other]
                )
            else:
                distance[lo, hi] = np.inf
    return [alive[i] for i in np.flatnonzero(active)]


def instance_score(partition: Partition, num_views: int) -> float:
    """Mean mask score, discounted when few views agree (an object seen by one camera only is
    less certain than one every camera confirms)."""
    support = len(partition.views) / max(num_views, 1)
    return float(np.mean(partition.scores) * (0.5 + 0.5 * support))


def segmentation_from_partitions(
    points: np.ndarray, merged: list[Partition], num_views: int, min_points: int
) -> Segmentation:
    """Disjoint instances: a point claimed by several goes to the best-scored one."""
    scores = np.array([instance_score(p, num_views) for p in merged])
    order = np.argsort(-scores, kind="stable")
    instance = np.full(len(points), -1, dtype=np.int64)
    kept_category, kept_score = [], []
    for index in order:
        free = merged[index].points[instance[merged[index].points] < 0]
        if len(free) < min_points:
            continue
        instance[free] = len(kept_category)
        kept_category.append(merged[index].category)
        kept_score.append(scores[index])
    categories = np.array(kept_category, dtype=np.int64)
    per_point = np.where(instance >= 0, categories[np.maximum(instance, 0)] if len(categories) else -1, -1)
    return Segmentation(points, instance, per_point, categories, np.array(kept_score, dtype=np.float64))
