"""Tests for box_iou: hand-computed values, Monte Carlo agreement, symmetry handling and degenerate contacts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from clutter_shape.geometry.box_iou import box_corners, box_intersection_volume, box_iou, symmetric_box_iou

OCTAGON_AREA = 2.0 * (np.sqrt(2.0) - 1.0)  # unit square intersected with itself turned 45 deg about its centre


def make_pose(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def rot_z(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def random_pose(rng: np.random.Generator, spread: float) -> np.ndarray:
    return make_pose(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-spread, spread, 3))


def monte_carlo_iou(pose_a, extent_a, pose_b, extent_b, n: int, rng: np.random.Generator) -> float:
    """IoU estimate from points sampled uniformly inside box A, tested for membership in box B."""
    local_a = (rng.random((n, 3)) - 0.5) * extent_a
    world = local_a @ pose_a[:3, :3].T + pose_a[:3, 3]
    local_b = (world - pose_b[:3, 3]) @ pose_b[:3, :3]
    frac = np.mean(np.all(np.abs(local_b) <= 0.5 * extent_b, axis=1))
    inter = frac * np.prod(extent_a)
    return inter / (np.prod(extent_a) + np.prod(extent_b) - inter)


UNIT = np.ones(3)


# --- box_corners -------------------------------------------------------------------------------------------------


def test_corners_axis_aligned():
    corners = box_corners(make_pose(translation=(1.0, 2.0, 3.0)), np.array([2.0, 4.0, 6.0]))
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners.min(axis=0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(corners.max(axis=0), [2.0, 4.0, 6.0])
    assert len({tuple(c) for c in np.round(corners, 9)}) == 8


def test_corners_rotated_match_trimesh_box():
    rng = np.random.default_rng(0)
    pose = random_pose(rng, 1.0)
    extent = np.array([0.3, 0.7, 1.1])
    ours = box_corners(pose, extent)
    ref = trimesh.creation.box(extents=extent, transform=pose).vertices
    # Same point set (order may differ).
    dist = np.linalg.norm(ours[:, None, :] - ref[None, :, :], axis=-1)
    assert np.all(dist.min(axis=1) < 1e-12)


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        box_corners(np.eye(3), UNIT)
    with pytest.raises(ValueError):
        box_iou(np.eye(4), np.ones(2), np.eye(4), UNIT)
    with pytest.raises(ValueError):
        box_iou(np.eye(4), -UNIT, np.eye(4), UNIT)


# --- hand values -------------------------------------------------------------------------------------------------


def test_identical_boxes():
    rng = np.random.default_rng(1)
    for _ in range(5):
        pose = random_pose(rng, 3.0)
        extent = rng.uniform(0.1, 2.0, 3)
        assert box_iou(pose, extent, pose, extent) == pytest.approx(1.0, abs=1e-9)
        assert box_intersection_volume(pose, extent, pose, extent) == pytest.approx(np.prod(extent), rel=1e-9)


def test_disjoint_boxes():
    assert box_iou(make_pose(), UNIT, make_pose(translation=(3.0, 0.0, 0.0)), UNIT) == 0.0
    # Bounding spheres overlap but the boxes do not: the cheap rejection does not apply.
    pose_b = make_pose(rot_z(45.0), (0.5 + np.sqrt(0.5) + 0.01, 0.0, 0.0))
    assert box_iou(make_pose(), UNIT, pose_b, UNIT) == 0.0


def test_box_inside_larger_box():
    rng = np.random.default_rng(2)
    big = np.array([4.0, 4.0, 4.0])
    small = np.array([0.5, 1.0, 1.5])
    pose_small = make_pose(Rotation.random(random_state=rng).as_matrix(), (0.2, -0.3, 0.1))
    expected = np.prod(small) / np.prod(big)
    assert box_iou(make_pose(), big, pose_small, small) == pytest.approx(expected, rel=1e-9)
    assert box_iou(pose_small, small, make_pose(), big) == pytest.approx(expected, rel=1e-9)


def test_unit_cubes_shifted_half_side():
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = 0.5
        iou = box_iou(make_pose(), UNIT, make_pose(translation=shift), UNIT)
        assert iou == pytest.approx(1.0 / 3.0, abs=1e-12)


def test_cube_vs_cube_turned_45_deg():
    inter = box_intersection_volume(make_pose(), UNIT, make_pose(rot_z(45.0)), UNIT)
    assert inter == pytest.approx(OCTAGON_AREA, abs=1e-12)
    iou = box_iou(make_pose(), UNIT, make_pose(rot_z(45.0)), UNIT)
    assert iou == pytest.approx(OCTAGON_AREA / (2.0 - OCTAGON_AREA), abs=1e-12)


def test_crossing_rods():
    # Two rods (length L, width w, height h) crossing at right angles: the overlap is a w x w x h block. An
    # axis-aligned-box approximation of the 45-degree-turned pair would give IoU 1.
    length, width, height = 2.0, 0.1, 0.3
    extent = np.array([length, width, height])
    iou = box_iou(make_pose(rot_z(45.0)), extent, make_pose(rot_z(-45.0)), extent)
    inter = width * width * height
    assert iou == pytest.approx(inter / (2 * np.prod(extent) - inter), abs=1e-12)


def test_iou_is_symmetric_in_its_arguments():
    rng = np.random.default_rng(3)
    for _ in range(20):
        pa, pb = random_pose(rng, 0.4), random_pose(rng, 0.4)
        ea, eb = rng.uniform(0.2, 1.5, 3), rng.uniform(0.2, 1.5, 3)
        assert box_iou(pa, ea, pb, eb) == pytest.approx(box_iou(pb, eb, pa, ea), abs=1e-10)


def test_invariant_to_common_rigid_motion():
    rng = np.random.default_rng(4)
    pa, pb = random_pose(rng, 0.4), random_pose(rng, 0.4)
    ea, eb = rng.uniform(0.2, 1.5, 3), rng.uniform(0.2, 1.5, 3)
    motion = random_pose(rng, 10.0)
    assert box_iou(pa, ea, pb, eb) == pytest.approx(box_iou(motion @ pa, ea, motion @ pb, eb), abs=1e-9)


# --- Monte Carlo -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [10, 11, 12, 13, 14])
def test_agrees_with_monte_carlo(seed: int):
    rng = np.random.default_rng(seed)
    pose_a, pose_b = random_pose(rng, 0.3), random_pose(rng, 0.3)
    extent_a, extent_b = rng.uniform(0.3, 1.5, 3), rng.uniform(0.3, 1.5, 3)
    exact = box_iou(pose_a, extent_a, pose_b, extent_b)
    estimate = monte_carlo_iou(pose_a, extent_a, pose_b, extent_b, 200_000, rng)
    assert 0.0 < exact < 1.0  # a genuine partial overlap, not a trivial case
    assert exact == pytest.approx(estimate, abs=0.01)


def test_octagon_volume_matches_shoelace_area():
    # Independent check of the 45-degree case via the octagon polygon area computed with the shoelace formula.
    angles = np.deg2rad(22.5 + 45.0 * np.arange(8))
    radius = 0.5 / np.cos(np.deg2rad(22.5))  # circumradius of the octagon whose apothem is 0.5
    x, y = radius * np.cos(angles), radius * np.sin(angles)
    shoelace = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert box_intersection_volume(make_pose(), UNIT, make_pose(rot_z(45.0)), UNIT) == pytest.approx(shoelace)


# --- symmetry ----------------------------------------------------------------------------------------------------


def test_symmetric_iou_square_footprint_turned_30_deg():
    extent = np.array([0.6, 0.6, 1.2])  # square footprint: a 90-degree yaw maps it onto itself
    gt = make_pose(translation=(0.1, 0.2, 0.3))
    pred = make_pose(rot_z(30.0), (0.1, 0.2, 0.3))
    plain = box_iou(pred, extent, gt, extent)
    assert plain < 0.9
    assert symmetric_box_iou(pred, extent, gt, extent) == pytest.approx(1.0, abs=1e-9)


def test_symmetric_iou_rectangular_footprint_turned_90_deg():
    # Not a symmetry of the box itself, but a turn of the prediction about its z axis recovers the ground truth.
    extent = np.array([0.4, 0.8, 1.0])
    gt = make_pose()
    pred = make_pose(rot_z(90.0))
    assert box_iou(pred, extent, gt, extent) < 0.6
    assert symmetric_box_iou(pred, extent, gt, extent) == pytest.approx(1.0, abs=1e-9)


def test_symmetric_iou_never_below_plain_iou():
    rng = np.random.default_rng(5)
    for _ in range(5):
        pa, pb = random_pose(rng, 0.3), random_pose(rng, 0.3)
        ea, eb = rng.uniform(0.3, 1.5, 3), rng.uniform(0.3, 1.5, 3)
        assert symmetric_box_iou(pa, ea, pb, eb) >= box_iou(pa, ea, pb, eb) - 1e-12


def test_symmetric_iou_rejects_bad_steps():
    with pytest.raises(ValueError):
        symmetric_box_iou(np.eye(4), UNIT, np.eye(4), UNIT, steps=0)


# --- degenerate contacts -----------------------------------------------------------------------------------------


def test_touching_faces_is_zero():
    assert box_iou(make_pose(), UNIT, make_pose(translation=(1.0, 0.0, 0.0)), UNIT) == 0.0
    # Touching along a face with a lateral offset and different sizes.
    assert box_iou(make_pose(), UNIT, make_pose(translation=(0.3, 1.0, 0.0)), np.array([0.5, 1.0, 2.0])) == 0.0


def test_touching_rotated_face_is_zero():
    # Same contact seen in an arbitrary world frame: rounding must not raise or produce a spurious volume.
    rng = np.random.default_rng(6)
    motion = random_pose(rng, 5.0)
    iou = box_iou(motion, UNIT, motion @ make_pose(translation=(0.0, 0.0, 1.0)), UNIT)
    assert iou == pytest.approx(0.0, abs=1e-9)


def test_touching_edge_and_corner_is_zero():
    assert box_iou(make_pose(), UNIT, make_pose(translation=(1.0, 1.0, 0.0)), UNIT) == 0.0
    assert box_iou(make_pose(), UNIT, make_pose(translation=(1.0, 1.0, 1.0)), UNIT) == 0.0
    # A turned cube whose vertical edge just touches a face of the other.
    pose_b = make_pose(rot_z(45.0), (0.5 + np.sqrt(0.5), 0.0, 0.0))
    assert box_iou(make_pose(), UNIT, pose_b, UNIT) == pytest.approx(0.0, abs=1e-9)


def test_zero_extent_box_is_zero():
    flat = np.array([1.0, 1.0, 0.0])
    assert box_iou(make_pose(), flat, make_pose(), UNIT) == 0.0
    assert box_iou(make_pose(), flat, make_pose(), flat) == 0.0


# --- independent mesh-boolean reference ----------------------------------------------------------------------------


def test_agrees_with_mesh_boolean():
    pytest.importorskip("manifold3d")
    rng = np.random.default_rng(20)
    for _ in range(25):
        pose_a, pose_b = random_pose(rng, 0.5), random_pose(rng, 0.5)
        extent_a, extent_b = rng.uniform(0.2, 1.5, 3), rng.uniform(0.2, 1.5, 3)
        mesh_a = trimesh.creation.box(extents=extent_a, transform=pose_a)
        mesh_b = trimesh.creation.box(extents=extent_b, transform=pose_b)
        inter = trimesh.boolean.intersection([mesh_a, mesh_b], engine="manifold")
        reference = inter.volume if len(inter.faces) else 0.0
        assert box_intersection_volume(pose_a, extent_a, pose_b, extent_b) == pytest.approx(reference, abs=1e-6)
