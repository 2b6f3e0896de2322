"""SoftGroup-style grouping: points shifted to their predicted instance centres are linked
per category, with soft category assignment, and the proposals are scored.

Soft assignment (Vu et al., SoftGroup, CVPR 2022): a point joins the grouping of every
category whose score passes a low threshold, not only of its argmax, so a wrong semantic
guess on part of an object does not split it. Proposals of different categories may then
overlap; the best-scored proposal keeps the contested points.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from clutter_shape.segmentation.config import GroupingConfig


@dataclass(frozen=True, eq=False)
class InstanceSet:
    """A hard partition of a cloud into scored instances."""

    instance: np.ndarray
    """(n,) int32 instance index per point, -1 for none."""
    category: np.ndarray
    """(m,) int32 category id per instance."""
    score: np.ndarray
    """(m,) float32 score per instance in 0..1."""

    @classmethod
    def empty(cls, num_points: int) -> InstanceSet:
        return cls(np.full(num_points, -1, np.int32), np.zeros(0, np.int32), np.zeros(0, np.float32))


def surface_components(
    points: np.ndarray, shifted: np.ndarray, members: np.ndarray, config: GroupingConfig
) -> list[np.ndarray]:
    """Groups of ``members`` (indices into points) linked on the surface whose shifted
    positions agree; groups smaller than ``min_points`` are dropped."""
    n = len(members)
    if n < config.min_points:
        return []
    own = points[members]
    distance, index = cKDTree(own).query(own, k=min(config.neighbours, n), distance_upper_bound=config.link_radius)
    distance, index = distance.reshape(n, -1), index.reshape(n, -1)
    near = np.isfinite(distance)
    rows = np.repeat(np.arange(n), index.shape[1])[near.reshape(-1)]
    cols = index[near]
    agree = np.linalg.norm(shifted[members[rows]] - shifted[members[cols]], axis=1) < config.shift_tolerance
    graph = coo_matrix((np.ones(int(agree.sum()), np.int8), (rows[agree], cols[agree])), shape=(n, n))
    labels = connected_components(graph, directed=False)[1]
    counts = np.bincount(labels)
    return [members[labels == label] for label in np.flatnonzero(counts >= config.min_points)]


def proposals(
    points: np.ndarray, offsets: np.ndarray, probabilities: np.ndarray, config: GroupingConfig
) -> list[tuple[float, int, np.ndarray]]:
    """(score, category, point indices) of every proposal, before overlaps are resolved.

    Per category, the points scoring above ``score_threshold`` are grouped (soft
    assignment); with ``class_agnostic`` all points are grouped once more, named by their
    most likely category. A proposal's score is the mean probability of its category.
    Every (link radius, shift tolerance) of ``more_scales`` groups the same way again.
    """
    points = np.asarray(points, dtype=np.float64)
    shifted = points + offsets
    per_category = [np.flatnonzero(probabilities[:, c] > config.score_threshold) for c in range(probabilities.shape[1])]
    found = []
    for link, shift in [(config.link_radius, config.shift_tolerance), *config.more_scales]:
        scale = replace(config, link_radius=link, shift_tolerance=shift)
        for category, members in enumerate(per_category):
            for chosen in surface_components(points, shifted, members, scale):
                found.append((float(probabilities[chosen, category].mean()), category, chosen))
        if config.class_agnostic:
            for chosen in surface_components(points, shifted, np.arange(len(points)), scale):
                mean = probabilities[chosen].mean(axis=0)
                found.append((float(mean.max()), int(mean.argmax()), chosen))
    return found


def resolve_overlaps(
    found: list[tuple[float, int, np.ndarray]], num_points: int, config: GroupingConfig
) -> InstanceSet:
    """Best-scored proposals first take their points; one left with too few is dropped."""
    owner = np.full(num_points, -1, dtype=np.int32)
    categories, scores = [], []
    for score, category, members in sorted(found, key=lambda p: (-p[0], p[1], int(p[2][0]))):
        free = members[owner[members] < 0]
        if len(free) < config.min_points or len(free) < config.min_kept_fraction * len(members):
            continue
        owner[free] = len(categories)
        categories.append(category)
        scores.append(score)
    return InstanceSet(owner, np.asarray(categories, np.int32), np.asarray(scores, np.float32))


def group_instances(
    points: np.ndarray, offsets: np.ndarray, probabilities: np.ndarray, config: GroupingConfig | None = None
) -> InstanceSet:
    """Instances of a cloud from per-point offsets (n, 3) and category probabilities (n, c)."""
    config = config or GroupingConfig()
    if len(points) == 0:
        return InstanceSet.empty(0)
    return resolve_overlaps(proposals(points, offsets, probabilities, config), len(points), config)
