"""SoftGroup-style grouping on hand-built clouds (4 mm point spacing, as the fused cloud)."""

from __future__ import annotations

import numpy as np

from clutter_shape.segmentation.config import GroupingConfig
from clutter_shape.segmentation.grouping import group_instances, proposals


def patch(corner, size=0.05, spacing=0.004):
    """A flat square patch of points in the z = corner[2] plane."""
    u = np.arange(0, size, spacing)
    xx, yy = np.meshgrid(u, u)
    return np.stack([xx.ravel() + corner[0], yy.ravel() + corner[1], np.full(xx.size, corner[2])], axis=1)


def two_patches(rng, gap=0.1):
    a, b = patch((0.0, 0.0, 0.05)), patch((0.05 + gap, 0.0, 0.05))
    points = np.concatenate([a, b])
    centres = np.concatenate(
        [np.repeat(a.mean(0, keepdims=True), len(a), 0), np.repeat(b.mean(0, keepdims=True), len(b), 0)]
    )
    offsets = centres - points + rng.normal(0, 0.002, points.shape)
    return points, offsets, len(a)


def test_shifted_points_group_into_their_instances():
    rng = np.random.default_rng(0)
    points, offsets, n = two_patches(rng)
    probabilities = np.zeros((len(points), 3))
    probabilities[:n, 0] = 1.0  # first patch: category 0
    probabilities[n:, 2] = 1.0  # second patch: category 2
    found = group_instances(points, offsets, probabilities)
    assert sorted(found.category.tolist()) == [0, 2]
    first = found.instance[0]
    assert np.all(found.instance[:n] == first) and np.all(found.instance[n:] == 1 - first)
    assert np.allclose(found.score, 1.0)


def test_soft_assignment_keeps_an_object_whole():
    """Half of a patch prefers the wrong category: grouping by argmax would split it,
    soft assignment (score > 0.2) proposes it whole under both categories."""
    rng = np.random.default_rng(1)
    points, offsets, n = two_patches(rng)
    probabilities = np.zeros((len(points), 2))
    probabilities[:n] = [0.65, 0.35]
    probabilities[: n // 2] = [0.4, 0.6]  # wrong argmax on half of patch one
    probabilities[n:] = [0.0, 1.0]
    config = GroupingConfig(class_agnostic=False)
    whole = [c for _, c, m in proposals(points, offsets, probabilities, config) if len(m) == n and 0 in m]
    assert sorted(whole) == [0, 1]  # patch one in full, once per category
    found = group_instances(points, offsets, probabilities, config)
    assert len(set(found.instance[:n].tolist())) == 1 and found.instance[0] >= 0


def test_touching_objects_are_cut_where_their_offsets_diverge():
    rng = np.random.default_rng(3)
    points, offsets, n = two_patches(rng, gap=0.004)  # touching: one point spacing apart
    probabilities = np.ones((len(points), 1))
    merged = group_instances(points, np.zeros_like(points), probabilities)
    split = group_instances(points, offsets, probabilities)
    assert len(merged.category) == 1
    assert len(split.category) == 2
    assert np.all(split.instance[:n] == split.instance[0]) and np.all(split.instance[n:] != split.instance[0])


def test_small_and_empty_inputs():
    points = patch((0, 0, 0.05), size=0.02)  # 25 points < min_points
    found = group_instances(points, np.zeros_like(points), np.ones((len(points), 1)))
    assert len(found.category) == 0 and np.all(found.instance == -1)
    empty = group_instances(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))
    assert empty.instance.shape == (0,) and len(empty.score) == 0


def test_more_scales_add_the_proposals_of_each_setting():
    """Touching patches: a loose shift tolerance merges them, a tight one cuts them; with both
    scales every proposal of either setting is offered (the refiner's score then decides)."""
    rng = np.random.default_rng(4)
    points, offsets, n = two_patches(rng, gap=0.004)
    offsets[:n] *= 0.2  # patch one points only a little towards its centre
    offsets[n:] *= 0.2
    probabilities = np.ones((len(points), 1))
    tight, loose = GroupingConfig(shift_tolerance=0.005), GroupingConfig(shift_tolerance=0.2)
    both = GroupingConfig(shift_tolerance=0.005, more_scales=((loose.link_radius, 0.2),))
    alone = [sorted(len(m) for _, _, m in proposals(points, offsets, probabilities, c)) for c in (tight, loose)]
    assert set(alone[0]) == {n} and set(alone[1]) == {2 * n}  # per category and class-agnostic
    union = sorted(len(m) for _, _, m in proposals(points, offsets, probabilities, both))
    assert union == sorted(alone[0] + alone[1])
