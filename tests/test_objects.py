"""The object library: categories, canonical frames, splits, user libraries."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

from clutter_shape.errors import ClutterShapeError
from clutter_shape.objects.canonical import axis_spread, canonical_transform, frame_rules_hold
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.objects.library import BUILTIN_LIBRARY, _load_raw_mesh, load_library

PAPER_AND_EXTRA = {"box", "tall_box", "can", "marker", "banana", "pear", "mug", "bowl", "bottle", "cup", "fruit"}


@pytest.fixture(scope="module")
def library():
    return load_library()


def test_builtin_library_covers_the_paper_categories(library):
    present = {m.category for m in library.models}
    assert PAPER_AND_EXTRA <= present
    assert len(present) >= 9
    assert [m.obj_id for m in library.models] == list(range(1, len(library.models) + 1))


def test_unknown_category_names_the_known_ones():
    with pytest.raises(ClutterShapeError, match="unknown category 'teapot'.*mug"):
        category_id("teapot")


def test_canonical_frames_are_centred_and_keep_their_rules(library):
    for model in library.models:
        vertices = library.mesh(model).vertices
        centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        extent = vertices.max(axis=0) - vertices.min(axis=0)
        assert np.abs(centre).max() < 1e-9, model.name
        spread = axis_spread(library.mesh(model).trimesh)
        assert frame_rules_hold(model.category, extent, spread), (model.name, extent)


def test_stored_frames_match_the_tool(library):
    """The package data is what tools/build_ycb_library.py computes from the meshes."""
    data = json.loads(BUILTIN_LIBRARY.read_text())
    for entry, model in zip(data["models"], library.models, strict=True):
        raw, _, _ = _load_raw_mesh(model)
        computed = canonical_transform(raw, model.category)
        assert np.allclose(computed, np.asarray(entry["T_canon_from_mesh"]), atol=1e-9), model.name
        assert np.allclose(library.mesh(model).extent, entry["extent"], atol=1e-6), model.name


def test_mug_x_points_at_the_handle(library):
    mesh = library.mesh(library.model_by_name("025_mug")).trimesh
    centroid = (mesh.triangles_center * mesh.area_faces[:, None]).sum(axis=0) / mesh.area
    extent = mesh.extents
    assert extent[0] > extent[1] + 0.01  # the handle makes x the long side
    assert centroid[0] < -0.005  # the body sits on -x, the handle on +x
    assert abs(centroid[1]) < 0.002


def _bent_tube(thick_end: float) -> trimesh.Trimesh:
    """A tube along x whose ends bend 2 cm towards -y, thicker towards ``thick_end`` * x."""
    tube = trimesh.creation.cylinder(radius=0.015, height=0.18, sections=24)
    tube = tube.subdivide_to_size(0.004)
    v = np.asarray(tube.vertices)[:, [2, 1, 0]] * [1.0, 1.0, -1.0]  # axis along x, still closed
    u = v[:, 0] / 0.09
    radial = v[:, 1:] * (1.0 + 0.4 * thick_end * u)[:, None]
    return trimesh.Trimesh(np.column_stack([v[:, 0], radial[:, 0] - 0.02 * u**2, radial[:, 1]]), tube.faces)


@pytest.mark.parametrize("thick_end", [1.0, -1.0])
@pytest.mark.parametrize("yaw", [0.0, 0.6, np.pi, 4.0])
def test_banana_rule_turns_the_convex_side_to_plus_y(thick_end: float, yaw: float) -> None:
    mesh = _bent_tube(thick_end)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    canonical = mesh.copy().apply_transform(canonical_transform(mesh, "banana"))
    x, y = canonical.vertices[:, 0], canonical.vertices[:, 1]
    middle, ends = np.abs(x) < 0.02, np.abs(x) > 0.07
    assert y[middle].mean() - y[ends].mean() > 0.015  # the back (convex side) on +y
    assert abs(canonical.extents[2] - 0.03 * (1 + 0.4)) < 0.004  # z kept


def test_marker_z_is_its_symmetry_axis(library):
    extent = library.mesh(library.model_by_name("040_large_marker")).extent
    assert extent[2] > 5 * extent[0]
    assert abs(extent[0] - extent[1]) < 0.002


def test_standing_objects_keep_their_up_axis(library):
    for name in ("003_cracker_box", "021_bleach_cleanser", "002_master_chef_can"):
        extent = library.mesh(library.model_by_name(name)).extent
        assert extent[2] == extent.max(), name


def test_splits_hold_out_whole_models_or_a_deformation_range(library):
    by_category: dict[str, list] = {}
    for model in library.models:
        by_category.setdefault(model.category, []).append(model)
    for category, models in by_category.items():
        splits = {m.split for m in models}
        if len(models) == 1:
            assert splits == {"both"}, category
        else:
            assert splits == {"train", "test"}, category
    train = {m.name for m, _ in library.instance_pool("train")}
    test = {m.name for m, held in library.instance_pool("test") if not held}
    assert not train & test
    assert {m.name for m, held in library.instance_pool("test") if held} <= train


def test_held_out_deformations_lie_outside_the_training_range():
    from clutter_shape.objects.deformation import DeformationConfig

    config = DeformationConfig()
    rng = np.random.default_rng(0)
    for _ in range(300):
        held = config.sample(rng, symmetric=False, held_out=True)
        assert not config.train.contains(np.asarray(held.scale), held.surface)
        assert config.outer.contains(np.asarray(held.scale), held.surface)
        seen = config.sample(rng, symmetric=True, held_out=False)
        assert config.train.contains(np.asarray(seen.scale), seen.surface)
        assert seen.scale[0] == seen.scale[1]


def _write_textured_obj(folder: Path) -> Path:
    box = trimesh.creation.box(extents=(80.0, 50.0, 30.0))  # millimetres
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    checker = np.kron(np.indices((8, 8)).sum(axis=0) % 2, np.ones((16, 16))).astype(np.uint8) * 255
    image = Image.fromarray(np.stack([checker, 255 - checker, checker // 2], axis=-1))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    path = folder / "textured_box.obj"
    box.export(path)
    return path


def _write_library(folder: Path, models: list[dict]) -> Path:
    path = folder / "library.yaml"
    path.write_text(yaml.safe_dump({"name": "mine", "version": "7", "models": models}))
    return path


def test_user_library_loads_stl_ply_and_textured_obj(tmp_path):
    trimesh.creation.cylinder(radius=30.0, height=100.0).export(tmp_path / "can.stl")
    trimesh.creation.icosphere(radius=0.035).export(tmp_path / "ball.ply")
    obj = _write_textured_obj(tmp_path)
    path = _write_library(
        tmp_path,
        [
            {"name": "can", "category": "can", "mesh": "can.stl", "scale": 0.001, "split": "train"},
            {"name": "ball", "category": "fruit", "mesh": "ball.ply", "split": "test"},
            {"name": "box", "category": "box", "mesh": obj.name, "scale": 0.001, "up": "y"},
        ],
    )
    library = load_library(path)
    assert (library.name, library.version, len(library.models)) == ("mine", "7", 3)
    can = library.mesh(library.models[0])
    assert np.allclose(can.extent, [0.06, 0.06, 0.1], atol=1e-3)
    assert library.mesh(library.models[1]).texture is None
    box = library.mesh(library.models[2])
    assert box.texture is not None and box.uv is not None
    # The frame is the surface's (a box's z its shortest side), whichever mesh axis is "up".
    assert np.allclose(box.extent, [0.08, 0.05, 0.03], atol=1e-6)
    assert [m.name for m, _ in library.instance_pool("test")] == ["ball", "box"]


@pytest.mark.parametrize(
    ("models", "message"),
    [
        ([{"name": "pot", "category": "teapot", "mesh": "x.stl"}], "unknown category 'teapot'"),
        ([{"name": "gone", "category": "can", "mesh": "missing.stl"}], "mesh file not found"),
        ([{"name": "nomesh", "category": "can"}], "has no 'mesh'"),
        ([{"name": "a", "category": "can", "mesh": "can.stl", "split": "val"}], "split must be"),
        ([{"name": "a", "category": "can", "mesh": "can.stl", "scale": -1}], "scale must be positive"),
        ([{"name": "a", "category": "can", "mesh": "can.stl"}] * 2, "duplicate model names"),
    ],
)
def test_bad_library_entries_are_named(tmp_path, models, message):
    trimesh.creation.cylinder(radius=30.0, height=100.0).export(tmp_path / "can.stl")
    with pytest.raises(ClutterShapeError, match=message):
        load_library(_write_library(tmp_path, models))


def test_corrupt_library_and_mesh_files(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("models: [unclosed")
    with pytest.raises(ClutterShapeError, match="cannot be parsed"):
        load_library(bad)
    (tmp_path / "broken.stl").write_bytes(b"solid nothing here\n")
    library = load_library(_write_library(tmp_path, [{"name": "b", "category": "box", "mesh": "broken.stl"}]))
    with pytest.raises(ClutterShapeError, match="broken.stl"):
        library.verify()


def test_category_table_is_stable():
    """Category ids are stored in files: the order may only grow at the end."""
    assert CATEGORY_NAMES[:11] == (
        "box", "tall_box", "can", "bottle", "marker", "banana", "pear", "fruit", "mug", "bowl", "cup",
    )  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"scale": "abc"}, "scale must be a number"),
        ({"T_canon_from_mesh": [[1, 0], [0, 1]]}, "must be 4x4"),
        ({"T_canon_from_mesh": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "matrix of numbers"),
        ({"T_canon_from_mesh": np.zeros((4, 4)).tolist()}, "rigid transform"),
        ({"up": "w"}, "up must be one of"),
    ],
)
def test_bad_numbers_in_a_library_entry(tmp_path, extra, message):
    trimesh.creation.cylinder(radius=30.0, height=100.0).export(tmp_path / "can.stl")
    entry = {"name": "c", "category": "can", "mesh": "can.stl", **extra}
    with pytest.raises(ClutterShapeError, match=message):
        load_library(_write_library(tmp_path, [entry]))


def test_flat_mesh_is_rejected_on_load(tmp_path):
    flat = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], [[0, 1, 2]])
    flat.export(tmp_path / "flat.stl")
    library = load_library(_write_library(tmp_path, [{"name": "f", "category": "box", "mesh": "flat.stl"}]))
    with pytest.raises(ClutterShapeError, match="flat or empty"):
        library.verify()
