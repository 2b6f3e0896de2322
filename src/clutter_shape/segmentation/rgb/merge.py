"""2D masks to cloud partitions, and partitions merged across views (the paper's equation 1).

Each view's masks are eroded at their borders and carried to the fused-cloud points that
view sees (depth-tested projection): one partition S_m^k per mask m of view k, with its
category c_m^k. Every partition starts as an instance; the two closest instances of one
category (chamfer distance) are united while that distance is below h, so a growing
instance keeps collecting the partitions of other views (the paper's iteration, stopped
when no instance grows). Two masks of one view are two objects, so instances holding
partitions of the same view are never united. Beyond the paper, instances of different
categories may unite too (``MergeConfig.across_categories``), and after merging the
instances grow over the cloud points no mask reached (``grow_instances``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from clutter_shape.dataset.predictions import Segmentation
from clutter_shape.dataset.reader import ViewData
from clutter_shape.geometry.chamfer import squared_nearest, strided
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
    votes: dict[int, float] = field(default_factory=dict)
    """Summed mask score per category of the members (``MergeConfig.across_categories``)."""

    def __post_init__(self) -> None:
        if not self.votes:
            self.votes = {self.category: float(sum(self.scores))}

    def united(self, other: Partition) -> Partition:
        """The union of two partitions; its category is the one its masks' scores favour."""
        votes = dict(self.votes)
        for category, weight in other.votes.items():
            votes[category] = votes.get(category, 0.0) + weight
        category = max(votes, key=lambda c: (votes[c], -c))
        points = np.union1d(self.points, other.points)
        return Partition(points, category, self.scores + other.scores, self.views | other.views, votes)


def eroded_labels(labels: np.ndarray, erosion: int) -> np.ndarray:
    """``labels`` (H, W) with every pixel within ``erosion`` steps (4-connected) of another
    label, of no label or of the image border set to -1: each mask eroded at once.

    A pixel survives ``t + 1`` cross-shaped erosions when it and its four neighbours survived
    ``t`` and the neighbours carry its label, so one boolean array eroded ``erosion`` times by
    shifted slices gives every mask's erosion (what a min and a max filter with the diamond
    footprint give, an order of magnitude faster)."""
    if erosion <= 0:
        return labels
    same_below = labels[1:] == labels[:-1]  # pixel (r + 1, c) has the label of (r, c)
    same_right = labels[:, 1:] == labels[:, :-1]
    kept = labels >= 0
    for _ in range(erosion):
        step = np.zeros_like(kept)
        inner = step[1:-1, 1:-1]
        inner[...] = kept[1:-1, 1:-1]
        inner &= kept[:-2, 1:-1] & same_below[:-1, 1:-1]  # the pixel above
        inner &= kept[2:, 1:-1] & same_below[1:, 1:-1]  # below
        inner &= kept[1:-1, :-2] & same_right[1:-1, :-1]  # left
        inner &= kept[1:-1, 2:] & same_right[1:-1, 1:]  # right
        kept = step
    return np.where(kept, labels, -1)


def mask_votes(found: ViewMasks, m: int) -> dict[int, float]:
    """Mask ``m``'s votes for a union's category: its score on its category where the detector
    named it; its score times each category's probability where the mask classifier did, so
    that views that each lean a little the wrong way can still agree on the right name."""
    if found.category_scores is None:
        return {int(found.category[m]): float(found.score[m])}
    row = found.category_scores[m]
    return {int(c): float(found.score[m] * row[c]) for c in np.flatnonzero(row > 0)}


def partitions(
    points: np.ndarray, views: list[ViewData], masks: list[ViewMasks], config: MergeConfig
) -> list[Partition]:
    """One partition per (eroded) mask of each view, holding the cloud points it covers."""
    out = []
    for k, (view, found) in enumerate(zip(views, masks, strict=True)):
        seen = project_to_view(points, view.camera, view.depth)
        visible = np.flatnonzero(seen.visible)
        labels = eroded_labels(found.labels, config.erosion).reshape(-1)[seen.pixels[visible]]
        order = np.argsort(labels, kind="stable")
        bounds = np.searchsorted(labels[order], np.arange(len(found.score) + 1))
        for m, (category, score) in enumerate(zip(found.category, found.score, strict=True)):
            members = visible[order[bounds[m] : bounds[m + 1]]]  # ascending: the argsort is stable
            if len(members) >= config.min_points:
                out.append(Partition(members, int(category), [float(score)], {k}, mask_votes(found, m)))
    return out


def merge_partitions(
    cloud_points: np.ndarray,
    parts: list[Partition],
    threshold: float,
    across_categories: bool = False,
    samples: int = 256,
) -> list[Partition]:
    """Unite partitions of one category (of any, with ``across_categories``) and disjoint views
    while the closest pair is below h.

    The distance is the spec's chamfer distance, each mean over ``samples`` to twice as many
    evenly strided points of its side against the whole other side (an estimate that keeps
    merging fast as partitions grow). Pairs are measured only as far as the choice of the
    closest pair needs: a point is at least as far from a set as from that set's bounding box
    (``box_bounds``), and one side's mean is at most the whole distance, so each pair's bound
    is refined only while it is the smallest, and a pair whose bound or first side reaches h
    is never measured further. The unions are those of measuring every pair whole.
    """
    return merge_partitions_at(cloud_points, parts, [threshold], across_categories, samples)[0]


def merge_partitions_at(
    cloud_points: np.ndarray,
    parts: list[Partition],
    thresholds: list[float],
    across_categories: bool = False,
    samples: int = 256,
) -> list[list[Partition]]:
    """``merge_partitions`` at every h of ``thresholds`` in one pass (for the tuning).

    The merging unites the closest pair first whatever h is, and h only says when to stop,
    so the unions below a smaller h are the first ones of a larger h: one run up to the
    largest h, with the instances taken as they stand when the next union is at least each
    h, gives each h's result (pairs the box gap rules out for the largest h are at least it
    apart, so they are never the closest pair below it)."""
    order = np.argsort(thresholds, kind="stable")
    results: list[list[Partition]] = [[] for _ in thresholds]
    if len(parts) < 2:
        for k in order:
            results[k] = list(parts)
        return results
    largest = float(thresholds[order[-1]])
    alive = list(parts)
    trees = [cKDTree(cloud_points[p.points]) for p in alive]
    sampled = [strided(cloud_points[p.points], samples) for p in alive]
    boxes = np.array([[*cloud_points[p.points].min(0), *cloud_points[p.points].max(0)] for p in alive])
    n = len(alive)

    categories = np.array([p.category for p in alive])
    view_bits = np.array([sum(1 << k for k in p.views) for p in alive])
    # A pair's distance is found in steps, each a lower bound of the next: the box bound, then
    # the mean of the first side's squared distances (with the box bound, whichever is larger),
    # then the whole chamfer distance. ``distance`` holds what is known and ``level`` which step
    # it is (0, 1, 2), ``source`` the instance whose points the first side averaged over. The
    # closest pair by what is known is taken one step further until it is whole, so a pair that
    # is never the closest is never measured to the end (and most are never measured at all).
    distance = np.full((n, n), np.inf)
    level = np.zeros((n, n), dtype=np.int8)
    source = np.zeros((n, n), dtype=np.int64)
    known = np.zeros((n, n))
    """The first side's mean of each pair at level >= 1 (``distance`` may hold the box bound)."""

    def bound_row(i: int, others: np.ndarray) -> None:
        """The box bounds of instance ``i`` to ``others`` (inf where they may not unite: another
        category, a shared view, or a bound that reaches the largest h)."""
        out = np.full(len(others), np.inf)
        allowed = (view_bits[others] & view_bits[i]) == 0
        if not across_categories:
            allowed &= categories[others] == categories[i]
        candidates = np.flatnonzero(allowed)
        if len(candidates):
            theirs = [sampled[others[c]] for c in candidates]
            bound = box_bounds(sampled[i], boxes[others[candidates]]) + box_bounds_each(theirs, boxes[i])
            out[candidates] = np.where(bound < largest, bound, np.inf)
        low, high = np.minimum(i, others), np.maximum(i, others)
        distance[low, high], level[low, high], source[low, high] = out, 0, i

    def step(i: int, j: int) -> None:
        """Pair (i, j), i < j, one step further: the first side (instance ``source``'s points
        against the other's), or the second side added to it as ``chamfer_distance`` adds them.
        A first side that reaches the largest h ends the pair (inf), as ``stop_at`` does."""
        a = source[i, j]
        b = j if a == i else i
        if level[i, j] == 0:
            first = float(squared_nearest(sampled[a], trees[b], workers=1).mean())
            known[i, j] = first
            distance[i, j] = max(first, distance[i, j]) if first < largest else np.inf
        else:
            distance[i, j] = known[i, j] + squared_nearest(sampled[b], trees[a], workers=1).mean()
        level[i, j] += 1

    for i in range(n - 1):
        bound_row(i, np.arange(i + 1, n))
    active = np.ones(n, dtype=bool)
    pending = list(order)  # thresholds not yet reached, smallest first
    while pending:
        masked = np.where(active[:, None] & active[None], distance, np.inf)
        i, j = np.unravel_index(int(np.argmin(masked)), masked.shape)
        if level[i, j] < 2 and masked[i, j] < largest:
            step(i, j)  # a bound below some h: it may not be the closest pair once known better
            continue
        while pending and not masked[i, j] < thresholds[pending[0]]:
            results[pending.pop(0)] = [alive[k] for k in np.flatnonzero(active)]
        if not pending:
            break
        a, b = alive[i], alive[j]
        alive[i] = a.united(b)
        trees[i] = cKDTree(cloud_points[alive[i].points])
        sampled[i] = strided(cloud_points[alive[i].points], samples)
        boxes[i] = np.concatenate([np.minimum(boxes[i, :3], boxes[j, :3]), np.maximum(boxes[i, 3:], boxes[j, 3:])])
        active[j] = False
        distance[j, :] = distance[:, j] = np.inf
        categories[i], view_bits[i] = alive[i].category, view_bits[i] | view_bits[j]
        others = np.flatnonzero(active)
        bound_row(i, others[others != i])
    return results


def box_bounds(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Mean squared distance of ``points`` (m, 3) to each axis-aligned box of ``boxes`` (k, 6:
    min xyz, max xyz), shape (k,). It is no more than their mean squared distance to any set
    inside the box, so the bounds of a pair's two sides add up to a lower bound of the chamfer
    estimate, and pairs whose bound reaches h are not measured."""
    gap = np.maximum(0.0, np.maximum(boxes[:, None, :3] - points, points - boxes[:, None, 3:]))
    return np.einsum("kmi,kmi->km", gap, gap).mean(axis=1)


def box_bounds_each(point_sets: list[np.ndarray], box: np.ndarray) -> np.ndarray:
    """``box_bounds`` of each of ``point_sets`` to the one ``box``, shape (len(point_sets),)."""
    lengths = np.array([len(p) for p in point_sets])
    points = np.concatenate(point_sets)
    gap = np.maximum(0.0, np.maximum(box[:3] - points, points - box[3:]))
    squared = np.einsum("mi,mi->m", gap, gap)
    return np.add.reduceat(squared, np.concatenate([[0], np.cumsum(lengths)[:-1]])) / lengths


def instance_score(partition: Partition, num_views: int) -> float:
    """Mean mask score, discounted when few views agree (an object seen by one camera only is
    less certain than one every camera confirms)."""
    support = len(partition.views) / max(num_views, 1)
    return float(np.mean(partition.scores) * (0.5 + 0.5 * support))


def grow_instances(points: np.ndarray, instance: np.ndarray, radius: float, rounds: int) -> np.ndarray:
    """``instance`` (n,) with every unlabelled point (-1) that lies within ``radius`` of a
    labelled one given that point's label, repeated up to ``rounds`` times."""
    instance = instance.copy()
    for _ in range(rounds if radius > 0 else 0):
        held, free = np.flatnonzero(instance >= 0), np.flatnonzero(instance < 0)
        if len(held) == 0 or len(free) == 0:
            break
        distance, nearest = cKDTree(points[held]).query(points[free], distance_upper_bound=radius)
        reached = np.isfinite(distance)
        if not reached.any():
            break
        instance[free[reached]] = instance[held[nearest[reached]]]
    return instance


def segmentation_from_partitions(
    points: np.ndarray, merged: list[Partition], num_views: int, config: MergeConfig
) -> Segmentation:
    """Disjoint instances: a point claimed by several goes to the best-scored one; then the
    instances grow over the points none claimed (``MergeConfig.grow_radius``)."""
    min_points = config.min_points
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
    instance = grow_instances(points, instance, config.grow_radius, config.grow_rounds)
    categories = np.array(kept_category, dtype=np.int64)
    per_point = np.where(instance >= 0, categories[np.maximum(instance, 0)] if len(categories) else -1, -1)
    return Segmentation(points, instance, per_point, categories, np.array(kept_score, dtype=np.float64))
