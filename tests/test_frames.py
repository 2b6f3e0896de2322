"""Canonical frames version 2 (spec section 1) and their symmetry groups (spec section 4).

Every YCB mesh and every generator, under 200 box-cage deformations each as the simulator
draws them, keeps its frame: the deformed extents keep the frame rule's order, and the frame
computed again from the deformed surface alone is the stored one up to the instance's group.
The groups are checked by hand: a cube's 24 elements, a square section's 8, a ball's IoU
that ignores orientation, a mug whose hidden handle makes it axial.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.transforms import make_transform, rotation_z
from clutter_shape.objects.canonical import axis_spread, canonical_rotation, frame_rules_hold
from clutter_shape.objects.categories import CATEGORY_NAMES, get_category
from clutter_shape.objects.deformation import DeformationConfig, deform_vertices
from clutter_shape.objects.handles import handle_mask, handle_visible
from clutter_shape.objects.library import load_library
from clutter_shape.objects.symmetry import TURN_X, TURN_Y, box_elements, group_of_kind, instance_group
from clutter_shape.sim.sampling import keeps_frame

DRAWS = 200
RECOMPUTED_EVERY = 10
"""The frame is computed again from scratch for every 10th draw (20 of the 200, both ranges):
the tightest-box search of the box rules costs tens of milliseconds a mesh."""
TOLERANCE_DEG = {"banana": 10.0, "bottle": 10.0, "mug": 10.0}
"""How far the frame found again may turn: the surface factor tapers a box-cage along z, which
tilts a banana's chord, a bottle's tightest box and a mug's body by a few degrees."""
DEFAULT_TOLERANCE_DEG = 4.0


def _deformations_keep_the_frame(name: str, category: str, mesh) -> None:
    rule = get_category(category)
    config = DeformationConfig()
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    errors = []
    for draw in range(DRAWS):
        held_out = draw % 2 == 1
        deformation = config.sample(rng, rule.symmetric, held_out, lambda d: keeps_frame(category, mesh, d))
        vertices, _ = deform_vertices(mesh.vertices, deformation)
        extent = vertices.max(axis=0) - vertices.min(axis=0)
        deformed = trimesh.Trimesh(vertices, mesh.faces, process=False)
        spread = axis_spread(deformed) if rule.frame == "principal" else None
        assert frame_rules_hold(category, extent, spread), (name, deformation, extent)
        if draw % RECOMPUTED_EVERY == 0:
            found = canonical_rotation(deformed, rule.frame)
            errors.append(float(instance_group(category, extent, handle_visible=True).rotation_error(np.eye(3), found)))
    assert max(errors) <= TOLERANCE_DEG.get(category, DEFAULT_TOLERANCE_DEG), (name, np.round(errors, 2))


def test_every_ycb_mesh_keeps_its_frame_under_the_simulators_deformations() -> None:
    library = load_library("ycb")
    for model in library.models:
        _deformations_keep_the_frame(model.name, model.category, library.mesh(model))


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_every_generator_keeps_its_frame_under_the_simulators_deformations(category: str) -> None:
    library = load_library("procedural")
    for split in ("train", "heldout"):
        model = library.model_by_name(f"procedural_{category}_{split}_000")
        _deformations_keep_the_frame(model.name, category, library.mesh(model))


def test_a_frame_follows_the_object_wherever_it_lies() -> None:
    """The frame is the surface's, not the mesh's: a box and a banana turned at random get
    the same canonical axes back (up to their groups)."""
    library = load_library("ycb")
    for name in ("010_potted_meat_can", "011_banana", "025_mug", "016_pear"):
        model = library.model_by_name(name)
        mesh = library.mesh(model).trimesh
        rule = get_category(model.category)
        for seed in range(3):
            turn = Rotation.random(random_state=seed).as_matrix()
            found = canonical_rotation(trimesh.Trimesh(mesh.vertices @ turn.T, mesh.faces), rule.frame)
            error = instance_group(model.category, library.mesh(model).extent, True).rotation_error(
                np.eye(3), found @ turn
            )
            assert float(error) < 2.0, (name, seed, float(error))


def test_box_group_has_the_quarter_turns_of_alike_sides_only() -> None:
    assert len(box_elements(np.array([0.06, 0.06, 0.06]))) == 24  # a cube
    assert len(box_elements(np.array([0.09, 0.05, 0.05]))) == 8  # a square section
    assert len(box_elements(np.array([0.10, 0.0960, 0.05]))) == 8  # 4 mm apart: alike (under 5 mm)
    assert len(box_elements(np.array([0.30, 0.286, 0.05]))) == 8  # 14 mm apart but under 5%
    assert len(box_elements(np.array([0.10, 0.09, 0.05]))) == 4  # a plain box: the half turns
    square = instance_group("tall_box", np.array([0.05, 0.05, 0.2]))
    quarter = rotation_z(np.pi / 2)
    assert float(square.rotation_error(quarter, np.eye(3))) == pytest.approx(0.0, abs=1e-6)
    plain = instance_group("tall_box", np.array([0.08, 0.05, 0.2]))
    assert float(plain.rotation_error(quarter, np.eye(3))) == pytest.approx(90.0, abs=1e-6)


def test_mug_group_depends_on_whether_its_handle_was_seen() -> None:
    spun = rotation_z(np.radians(70))
    assert float(instance_group("mug", handle_visible=True).rotation_error(spun, np.eye(3))) == pytest.approx(70.0)
    assert float(instance_group("mug", handle_visible=False).rotation_error(spun, np.eye(3))) == pytest.approx(0.0)
    assert float(instance_group("mug", handle_visible=False).rotation_error(TURN_X, np.eye(3))) == pytest.approx(180)
    assert instance_group("mug").kind == "none"  # a predictor cannot know: the category's group


def test_sphere_box_iou_ignores_orientation_and_axial_iou_the_turn() -> None:
    truth = make_transform(Rotation.from_euler("xyz", [5, 10, 15], degrees=True).as_matrix(), [0.1, 0.0, 0.04])
    extent = np.array([0.08, 0.075, 0.07])
    tumbled = make_transform(Rotation.random(random_state=4).as_matrix(), [0.1, 0.0, 0.04])
    sizes_swapped = extent[[2, 0, 1]]
    fruit = group_of_kind("sphere")
    assert fruit.box_iou(tumbled, sizes_swapped, truth, extent) == pytest.approx(1.0, abs=1e-9)
    assert float(fruit.rotation_error(tumbled[:3, :3], truth[:3, :3])) == 0.0
    shifted = tumbled.copy()
    shifted[:3, 3] += [0.02, 0.0, 0.0]
    assert fruit.box_iou(shifted, extent, truth, extent) < 0.8  # translation still counts
    cup = group_of_kind("axial")
    spun = truth @ make_transform(rotation_z(0.7), np.zeros(3))
    assert cup.box_iou(spun, extent, truth, extent) > 0.99
    assert group_of_kind("flip_y").box_iou(spun, extent, truth, extent) < 0.95


def test_flip_y_forgives_end_for_end_only() -> None:
    banana = group_of_kind("flip_y")
    assert float(banana.rotation_error(TURN_Y, np.eye(3))) == pytest.approx(0.0, abs=1e-9)
    assert float(banana.rotation_error(TURN_X, np.eye(3))) == pytest.approx(180.0, abs=1e-6)


def _synthetic_mug() -> trimesh.Trimesh:
    body = trimesh.creation.cylinder(radius=0.04, height=0.09, sections=48)
    handle = trimesh.creation.box(extents=[0.03, 0.012, 0.05])
    handle.apply_translation([0.05, 0.0, 0.0])
    mug = trimesh.util.concatenate([body, handle])
    mug.apply_translation(-0.5 * (mug.bounds[0] + mug.bounds[1]))
    return mug


def test_handle_points_are_those_past_the_body_and_visibility_counts_nearby_points() -> None:
    mug = _synthetic_mug()
    points, _ = trimesh.sample.sample_surface(mug, 8000, seed=0)
    mask = handle_mask(points)
    body_x_max = points[:, 0].min() + 0.08  # the body's far side plus its diameter
    assert mask.any() and np.all(points[mask, 0] > body_x_max + 0.003 - 1e-9)
    assert not np.any(points[~mask, 0] > body_x_max + 0.004)
    handle = points[mask]
    near = handle[:25] + np.array([0.002, 0.0, 0.0])
    assert handle_visible(handle, near)
    assert not handle_visible(handle, near[:19])  # fewer than 20 points
    assert not handle_visible(handle, handle[:40] + np.array([0.0, 0.0, 0.2]))  # nowhere near
    assert not handle_visible(np.zeros((0, 3)), near)


def test_handle_visibility_is_recorded_for_simulated_mugs(mug_and_bottle_scene) -> None:
    """Every mug of a simulated version-2 scene says whether its handle was seen; no other
    category carries the key; the dataset says it is version 2."""
    seen = []
    for inst in json.loads((mug_and_bottle_scene / "scene_objects.json").read_text())["instances"]:
        if inst["category"] == "mug":
            seen.append(inst["handle_visible"])
        else:
            assert "handle_visible" not in inst
    assert seen and all(isinstance(v, bool) for v in seen)
    assert json.loads((mug_and_bottle_scene.parent.parent / "dataset.json").read_text())["format"] == "clutter-shape/2"


def test_the_pose_table_refuses_a_version_1_dataset(tmp_path) -> None:
    from clutter_shape.evaluation.pose_eval import evaluate_pose_split

    (tmp_path / "test").mkdir()
    (tmp_path / "dataset.json").write_text(json.dumps({"format": "clutter-shape/1", "splits": {}}))
    with pytest.raises(ClutterShapeError, match=r"clutter-shape/1.*simulate it again") as error:
        evaluate_pose_split(tmp_path / "test", tmp_path / "pred")
    assert "\n" not in str(error.value)
