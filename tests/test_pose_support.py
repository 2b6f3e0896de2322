"""The table under the pile (``pose.support``) and the re-ranking of the search's best
hypotheses (``pose.rerank``): worked by hand, and the ICP with the table on a flat can seen
from above."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from clutter_shape.geometry.transforms import make_transform
from clutter_shape.objects.symmetry import group_of_kind
from clutter_shape.pose.icp import (
    IcpConfig,
    IcpProblem,
    refine_pose_and_scale,
    refine_poses_and_scales,
    template_samples,
)
from clutter_shape.pose.rerank import RerankConfig, explained_cost, flipped, turns_of
from clutter_shape.pose.support import TableConfig, below_table_cost, table_pairs


def turned(axis: str, degrees: float) -> np.ndarray:
    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()


def test_below_table_cost_by_hand():
    """Samples 13 mm and 53 mm under the table with a 3 mm margin and a 3 cm cap: 1 cm and
    3 cm of violation, (1 + 9) / 4 cm^2 over four samples; above or within the margin, free."""
    surfaces = np.array([[[0, 0, -0.013], [0, 0, -0.053], [0, 0, 0.2], [0, 0, -0.002]]])
    cost = below_table_cost(surfaces, TableConfig(margin=0.003, cap=0.03))
    assert cost == pytest.approx([2.5])
    assert below_table_cost(surfaces[:, 2:], TableConfig()) == pytest.approx([0.0])


def test_table_pairs_put_each_sunken_sample_on_the_table_plane():
    """In the canonical frame of a tilted pose, each sunken sample's foot lies on the table
    (world z = 0) straight above or below it along the world's vertical."""
    rotation, translation = turned("xyz", [30, -20, 50]), np.array([0.1, 0.0, 0.01])
    samples = np.random.default_rng(0).uniform(-0.05, 0.05, (200, 3))
    sunk, height, up = table_pairs(samples[None], rotation[None], translation[None], 0.003)
    sunk, up = sunk[0], up[0]
    feet = samples[sunk] - height[0, sunk, None] * up
    world = samples @ rotation.T + translation
    assert np.array_equal(sunk, world[:, 2] < -0.003) and sunk.any()
    feet_world = feet @ rotation.T + translation
    assert np.allclose(feet_world[:, 2], 0.0, atol=1e-12)
    assert np.allclose(feet_world[:, :2], world[sunk, :2], atol=1e-12)
    assert np.allclose(up @ rotation.T, [0, 0, 1])
    # Poses in a batch are each their own: the same samples under a pose high above the table.
    lifted = translation + np.array([0.0, 0.0, 0.5])
    both, _, _ = table_pairs(np.stack([samples] * 2), np.stack([rotation] * 2), np.stack([translation, lifted]), 0.003)
    assert np.array_equal(both[0], sunk) and not both[1].any()


def cylinder(radius: float, height: float, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    return template_samples(np.asarray(mesh.vertices), np.asarray(mesh.faces), count, seed)


def test_the_table_shortens_a_can_seen_from_above_instead_of_sinking_it():
    """A 3 cm tall can on the table seen only from above (its top and the upper half of its
    side), fitted from a template 6 cm tall started at the can's centre: without the table
    the fit meets the top and sinks the rest under the table; with it, the can is shortened
    to stand on the table."""
    base, normals = cylinder(0.045, 0.06, 3000, 0)
    truth_alpha = np.array([1.0, 1.0, 0.5])
    surface, _ = cylinder(0.045, 0.03, 3000, 1)
    seen = surface[surface[:, 2] > 0.0]  # the top and the upper half of the side
    truth = make_transform(np.eye(3), [0.0, 0.0, 0.015])  # base on the table
    observed = seen + truth[:3, 3]
    start = truth.copy()
    config = IcpConfig(iterations=15)
    plain, plain_alpha = refine_pose_and_scale(observed, base, normals, start, np.ones(3), config, (0.3, 3.0), True)
    table = TableConfig()
    pose, alpha = refine_pose_and_scale(
        observed, base, normals, start, np.ones(3), config, (0.3, 3.0), True, True, table
    )
    lowest = lambda p, a: float((base * a @ p[:3, :3].T + p[:3, 3])[:, 2].min())  # noqa: E731
    assert lowest(plain, plain_alpha) < -0.01  # sunk by more than 1 cm
    assert lowest(pose, alpha) > -0.005
    assert abs(alpha[2] - truth_alpha[2]) < 0.05 and abs(pose[2, 3] - truth[2, 3]) < 0.004


def test_rows_refined_in_one_batch_are_refined_as_if_alone():
    """``refine_poses_and_scales``: a tall can seen from above and a short one (different
    point counts, so padded), the tall one twice from two starts (one shared problem, one
    k-d tree), round and free scales, the table on, and a row too far from its points to
    pair at all (it stays where it started): each row as ``refine_pose_and_scale`` gives it."""
    base, normals = cylinder(0.045, 0.06, 2000, 0)
    tall, _ = cylinder(0.045, 0.03, 2000, 1)
    short, _ = cylinder(0.03, 0.02, 2000, 2)
    clouds = [tall[tall[:, 2] > 0] + [0.0, 0.0, 0.015], short[short[:, 2] > -0.005] + [0.1, 0.0, 0.01]]
    problems = [IcpProblem(clouds[0], base, normals), IcpProblem(clouds[1], base, normals)]
    rows = [problems[0], problems[0], problems[1], problems[1]]
    starts = np.stack(
        [
            make_transform(turned("x", 8), [0.0, 0.0, 0.02]),
            make_transform(turned("y", -6), [0.005, 0.0, 0.01]),
            make_transform(turned("z", 20), [0.1, 0.0, 0.012]),
            make_transform(np.eye(3), [0.5, 0.5, 0.5]),  # nothing within reach
        ]
    )
    alphas = np.array([[1.0, 1.0, 1.0], [1.1, 1.1, 0.9], [0.8, 0.7, 0.5], [1.0, 1.0, 1.0]])
    tied = np.array([True, False, True, False])
    config, table = IcpConfig(iterations=6), TableConfig()
    poses, sizes = refine_poses_and_scales(rows, starts, alphas, config, (0.3, 3.0), tied, True, table)
    for c, problem in enumerate(rows):
        alone = refine_pose_and_scale(
            problem.observed, base, normals, starts[c], alphas[c], config, (0.3, 3.0), bool(tied[c]), True, table
        )
        assert np.allclose(poses[c], alone[0], atol=1e-12) and np.allclose(sizes[c], alone[1], atol=1e-12), c
    assert np.allclose(poses[3], starts[3]) and np.array_equal(sizes[3], alphas[3])
    assert sizes[0, 0] == sizes[0, 1] and sizes[1, 0] != sizes[1, 1]


def test_distinct_rotations_keep_the_best_of_each_basin():
    """Scores 3, 1, 2, 0 for rotations at 0, 5, 40 and 42 degrees about z (group none): with 10
    degrees apart, the 42 (best), then the 5 (the 40 repeats the 42, the 0 the 5)."""
    rotations = np.stack([turned("z", a) for a in (0, 5, 40, 42)])
    best_first = np.argsort([3.0, 1.0, 2.0, 0.0], kind="stable")
    none = group_of_kind("none")
    assert none.distinct(rotations, 10.0, best_first, 3) == [3, 1]
    assert none.distinct(rotations, 10.0, best_first, 1) == [3]
    # every turn about z is one rotation for an axial object
    assert group_of_kind("axial").distinct(rotations, 10.0, limit=3) == [0]
    # in the given order after those kept: the 40 repeats the kept 42, the 5 the 0 just kept
    assert none.distinct(rotations, 10.0, [2, 0, 1], kept=[3]) == [3, 0]


def test_turned_winners_carry_their_sizes_and_a_mug_is_also_turned_about_z():
    pose = make_transform(turned("x", 30), [0.1, 0.2, 0.05])
    alpha = np.array([1.2, 0.8, 1.0])
    quarter = turned("z", 90)[None]
    poses, sizes = flipped(pose, alpha, quarter)
    assert np.allclose(poses[0, :3, :3], pose[:3, :3] @ quarter[0]) and np.allclose(poses[0, :3, 3], pose[:3, 3])
    assert np.allclose(sizes[0], [0.8, 1.2, 1.0])  # the new x lies along the old y
    assert len(turns_of("flat_box")) == 3 and len(turns_of("mug")) == 3 + 11


def test_explained_cost_by_hand():
    """Points 0, 5 mm and 5 cm from the nearest sample, capped at 1 cm: (0 + 0.25 + 1) / 3 cm^2."""
    surface = np.array([[0.0, 0.0, 0.0]])
    observed = np.array([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.05, 0.0, 0.0]])
    assert explained_cost(observed, surface, 0.01) == pytest.approx(1.25 / 3)


def test_rerank_settings_validate_themselves():
    with pytest.raises(ValueError):
        RerankConfig(candidates=0)
    with pytest.raises(ValueError):
        TableConfig(margin=-1.0)
