"""A freshly simulated 10-object scene: its ground truth must be exact."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import depth_to_mesh_mm, point_to_surface

from clutter_shape.dataset import layout
from clutter_shape.dataset.files import load_image
from clutter_shape.dataset.reader import load_scene
from clutter_shape.geometry.projection import project_to_view
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.objects.deformation import Deformation
from clutter_shape.objects.instance import instance_geometry
from clutter_shape.objects.library import load_library
from clutter_shape.sim.config import SimulationConfig
from clutter_shape.sim.rig import RigConfig, build_cameras


@pytest.fixture(scope="module")
def scene(ten_object_scene):
    return load_scene(ten_object_scene)


def _instance_points(view, obj):
    points, pixels = view.camera.backproject(view.depth)
    return points[view.labels.reshape(-1)[pixels] == obj.inst_id]


def test_scene_has_ten_dropped_objects(scene, ten_object_scene):
    data = json.loads((ten_object_scene / layout.SCENE_OBJECTS).read_text())
    assert len(data["instances"]) + len(data["removed"]) == 10
    assert len(scene.objects) >= 7
    assert data["settle"]["at_rest"]
    half = np.asarray(SimulationConfig().workspace.size) / 2
    for obj in scene.objects:
        assert np.all(np.abs(obj.T_world_obj[:2, 3]) <= half)
        rotation = obj.T_world_obj[:3, :3]
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9) and np.linalg.det(rotation) > 0


def test_depth_in_each_mask_lies_on_the_true_surface(scene):
    """The issue's bound, against gt_shapes: distance to the plane of the nearest samples
    (thin walls of bowls and cups read about 0.5 mm here, half their thickness)."""
    shapes = scene.gt_shapes
    for view in scene.views:
        distances = []
        for obj in scene.objects:
            points = _instance_points(view, obj)
            if len(points):
                surface = transform_points(obj.T_world_obj, shapes[obj.inst_id])
                distances.append(point_to_surface(points, surface))
        d_mm = np.concatenate(distances) * 1000
        assert len(d_mm) > 5000
        assert np.median(d_mm) <= 1.0, view.view_id
        assert np.percentile(d_mm, 95) <= 3.0, view.view_id


def test_depth_lies_on_the_exact_mesh(scene):
    """Exact point-to-mesh distances on the instances rebuilt from the library: far
    tighter than the issue's bound, so that a half-pixel slip in the projection
    convention (which alone moves the median to about 0.35 mm) fails here."""
    d_mm = depth_to_mesh_mm(scene, load_library())
    assert np.median(d_mm) <= 0.1
    assert np.percentile(d_mm, 95) <= 1.0


def test_views_agree_on_each_instance(scene):
    """Points of an instance seen in view a, where view b sees them, carry b's same label."""
    agree, total = 0, 0
    for a in scene.views:
        for obj in scene.objects:
            points = _instance_points(a, obj)
            for b in scene.views:
                if b is a or not len(points):
                    continue
                seen = project_to_view(points, b.camera, b.depth)
                labels = b.labels.reshape(-1)[seen.pixels[seen.visible]]
                agree += int(np.sum(labels == obj.inst_id))
                total += len(labels)
    assert total > 10000
    assert agree / total >= 0.97


def test_extent_matches_gt_shapes(scene):
    for obj in scene.objects:
        points = scene.gt_shapes[obj.inst_id]
        assert points.shape[0] >= 4096 and points.dtype == np.float32
        lo, hi = points.min(axis=0), points.max(axis=0)
        assert np.allclose(hi - lo, obj.extent, atol=2e-3), obj.source_model
        assert np.allclose(0.5 * (lo + hi), 0.0, atol=1.5e-3), obj.source_model


def test_gt_shapes_reproduce_from_the_library(scene):
    """An instance is fully described by source_model + deformation: rebuilding it from the
    library gives the surface gt_shapes was sampled on."""
    library = load_library()
    for obj in scene.objects[:4]:
        model = library.model_by_name(obj.source_model)
        geometry = instance_geometry(library, model, obj.deformation)
        assert np.allclose(geometry.extent, obj.extent, atol=1e-9)
        distance = trimesh.proximity.closest_point(geometry.mesh, scene.gt_shapes[obj.inst_id])[1]
        assert distance.max() < 1e-6


def test_bop_files_read_back_in_the_spec_units(scene, ten_object_scene):
    cameras = json.loads((ten_object_scene / layout.SCENE_CAMERA).read_text())
    gt = json.loads((ten_object_scene / layout.SCENE_GT).read_text())
    rig = RigConfig()
    for k, camera in enumerate(build_cameras(rig)):
        entry = cameras[str(k)]
        assert np.allclose(np.reshape(entry["cam_K"], (3, 3)), rig.K)
        assert np.allclose(np.reshape(entry["cam_R_w2c"], (3, 3)), camera.R_w2c)
        assert np.allclose(entry["cam_t_w2c"], camera.t_w2c * 1000.0)  # millimetres
        assert entry["depth_scale"] == rig.depth_scale
        assert (entry["width"], entry["height"]) == (rig.width, rig.height)
        assert len(gt[str(k)]) == len(scene.objects)
        for obj, item in zip(scene.objects, gt[str(k)], strict=True):
            assert item["obj_id"] == obj.obj_id
            t_cam = camera.R_w2c @ obj.T_world_obj[:3, 3] + camera.t_w2c
            assert np.allclose(item["cam_t_m2c"], t_cam * 1000.0)
            assert np.allclose(np.reshape(item["cam_R_m2c"], (3, 3)), camera.R_w2c @ obj.T_world_obj[:3, :3])
    raw = load_image(layout.depth_path(ten_object_scene, 0))
    assert raw.dtype == np.uint16
    metres = scene.views[0].depth
    valid = raw > 0
    assert np.allclose(metres[valid], raw[valid] * rig.depth_scale / 1000.0)
    # The overhead camera sees the table top 0.75 m away.
    assert abs(np.percentile(metres[valid], 99) - rig.overhead_height) < 0.01


def test_gt_info_is_consistent_with_the_masks(scene, ten_object_scene):
    info = json.loads((ten_object_scene / layout.SCENE_GT_INFO).read_text())
    for view in scene.views:
        for index, item in enumerate(info[str(view.view_id)]):
            mask = view.mask_visib(index)
            assert item["px_count_visib"] == int(mask.sum())
            assert 0.0 <= item["visib_fract"] <= 1.0
            assert item["px_count_all"] >= item["px_count_visib"] - 3
            assert item["px_count_valid"] <= item["px_count_all"]
            if item["px_count_visib"]:
                x, y, w, h = item["bbox_visib"]  # BOP: w = x_max - x_min
                ys, xs = np.nonzero(mask)
                assert (x, y, x + w, y + h) == (xs.min(), ys.min(), xs.max(), ys.max())
                bx, by, bw, bh = item["bbox_obj"]
                assert bx <= x and by <= y and bx + bw >= x + w and by + bh >= y + h
                if item["visib_fract"] == 1.0:
                    assert item["bbox_obj"] == item["bbox_visib"]
            else:
                assert item["bbox_visib"] == [-1, -1, -1, -1]
    fractions = [i["visib_fract"] for v in info.values() for i in v]
    assert min(fractions) < 0.9  # a dense pile occludes something


def test_rig_is_one_overhead_and_four_side_cameras():
    rig = RigConfig()
    cameras = build_cameras(rig)
    assert len(cameras) == 5
    assert np.allclose(cameras[0].R_w2c[2], [0, 0, -1])  # optical axis straight down
    heights = [c.position[2] for c in cameras[1:]]
    assert np.allclose(heights, rig.side_height)
    azimuths = np.sort(
        np.degrees(np.arctan2([c.position[1] for c in cameras[1:]], [c.position[0] for c in cameras[1:]]))
    )
    assert np.allclose(np.diff(azimuths), 90.0)
    for camera in cameras:
        uv, z = camera.project(np.asarray([rig.target]))
        assert np.allclose(uv[0], [rig.cx, rig.cy], atol=1e-6) and z[0] > 0


def test_textured_models_keep_their_texture(tmp_path):
    """A textured OBJ renders with its texture, not a flat colour."""
    import trimesh
    import yaml
    from PIL import Image

    from clutter_shape.sim.simulator import Simulator

    box = trimesh.creation.box(extents=(0.12, 0.12, 0.06))
    checker = np.kron(np.indices((8, 8)).sum(axis=0) % 2, np.ones((32, 32))).astype(np.uint8) * 255
    image = Image.fromarray(np.stack([checker, checker, 255 - checker], axis=-1))
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    box.export(tmp_path / "box.obj")
    library_file = tmp_path / "lib.yaml"
    library_file.write_text(yaml.safe_dump({"models": [{"name": "box", "category": "box", "mesh": "box.obj"}]}))
    library = load_library(library_file)
    with Simulator(library, "train") as simulator:
        record = simulator.simulate(1, seed=0)
    view = record.views[0]
    pixels = view.rgb[view.masks_visib[0]].astype(float)
    assert len(pixels) > 1000
    assert pixels.std(axis=0).max() > 40  # a flat colour varies by shading only


def test_deformation_record_round_trips(scene):
    for obj in scene.objects:
        assert isinstance(obj.deformation, Deformation)
        assert all(0.7 <= s <= 1.3 for s in obj.deformation.scale)


def test_gt_info_of_a_truncated_silhouette():
    """Parts outside the image count in px_count_all (BOP's enlarged canvas), not in
    px_count_valid; boxes follow bop_toolkit's calc_2d_bbox (w = x_max - x_min)."""
    from clutter_shape.sim.render import Silhouette, gt_info_entry

    silhouette = Silhouette(u0=-5, v0=2, mask=np.ones((4, 10), dtype=bool))  # columns -5..4, rows 2..5
    visible = np.zeros((8, 8), dtype=bool)
    visible[3:5, 0:3] = True
    valid = np.ones((8, 8), dtype=bool)
    valid[2, :] = False
    info = gt_info_entry(silhouette, visible, valid)
    assert info["px_count_all"] == 40
    assert info["px_count_valid"] == 15  # 5 columns inside the image, rows 3..5
    assert info["px_count_visib"] == 6 and info["visib_fract"] == 6 / 40
    assert info["bbox_obj"] == [-5, 2, 9, 3]
    assert info["bbox_visib"] == [0, 3, 2, 1]
    hidden = gt_info_entry(Silhouette(0, 0, np.zeros((0, 0), dtype=bool)), np.zeros((8, 8), bool), valid)
    assert hidden["bbox_obj"] == hidden["bbox_visib"] == [-1, -1, -1, -1] and hidden["visib_fract"] == 0.0
