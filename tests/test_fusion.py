"""Reading scenes (ours and plain BOP), the fused cloud, and depth-tested projection."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import point_to_surface

from clutter_shape.dataset import layout
from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.reader import load_scene, scene_dirs
from clutter_shape.errors import ClutterShapeError
from clutter_shape.geometry.pointcloud import FusionConfig, voxel_downsample
from clutter_shape.geometry.projection import project_to_view
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.geometry.voxels import unique_rows


@pytest.fixture(scope="module")
def scene(ten_object_scene):
    return load_scene(ten_object_scene)


@pytest.fixture(scope="module")
def cloud(scene):
    return fuse_scene(scene, with_labels=True)


def test_fused_cloud_is_cropped_table_free_and_voxelised(cloud):
    config = FusionConfig()
    assert 5000 < len(cloud) < 60000
    assert cloud.points.dtype == np.float32 and cloud.colors.dtype == np.uint8 and cloud.labels.dtype == np.int32
    assert cloud.points[:, 2].min() >= config.crop_min[2]
    assert np.allclose(config.crop_min, [-0.3, -0.3, 0.003]) and np.allclose(config.crop_max, [0.3, 0.3, 0.5])
    assert np.all(cloud.points >= config.crop_min - 1e-6)
    assert np.all(cloud.points <= config.crop_max + 1e-6)
    cells = np.floor(cloud.points.astype(np.float64) / config.voxel_size).astype(np.int64)
    assert len(np.unique(cells, axis=0)) >= 0.98 * len(cloud)  # one point per voxel (float32 rounding aside)


def test_fused_labels_sit_on_their_instances(scene, cloud):
    labelled = cloud.labels >= 0
    assert labelled.mean() > 0.97
    assert set(np.unique(cloud.labels[labelled])) <= {o.inst_id for o in scene.objects}
    near = 0
    for obj in scene.objects:
        points = cloud.points[cloud.labels == obj.inst_id].astype(np.float64)
        if len(points):
            surface = transform_points(obj.T_world_obj, scene.gt_shapes[obj.inst_id])
            near += int(np.sum(point_to_surface(points, surface) < 0.003))
    assert near / labelled.sum() > 0.97


def test_rays_of_some_pixels_are_those_of_the_whole_image(scene):
    camera = scene.views[0].camera
    pixels = np.array([0, 1, camera.width, camera.width * camera.height - 1, 12345])
    assert np.array_equal(camera.pixel_rays(pixels), camera.pixel_rays().reshape(-1, 3)[pixels])
    assert camera.pixel_rays().shape == (camera.height, camera.width, 3)


def test_voxel_downsample_by_hand():
    points = np.array([[0.0005, 0.0005, 0.0005], [0.0015, 0.0005, 0.0005], [0.0009, 0.0001, 0.0002], [0.0105, 0, 0]])
    colors = np.array([[10, 0, 0], [20, 0, 0], [30, 0, 0], [200, 100, 50]], dtype=np.uint8)
    labels = np.array([4, 2, 2, -1], dtype=np.int32)
    out_points, out_colors, out_labels, counts = voxel_downsample(points, colors, labels, voxel_size=0.01)
    assert np.allclose(out_points[0], points[:3].mean(axis=0)) and np.allclose(out_points[1], points[3])
    assert out_colors.tolist() == [[20, 0, 0], [200, 100, 50]]
    assert out_labels.tolist() == [2, -1] and counts.tolist() == [3, 1]
    # A tie goes to the smaller label, whatever the input order.
    tie = voxel_downsample(points[:2], colors[:2], np.array([7, 3], dtype=np.int32), 0.01)[2]
    assert tie.tolist() == [3]
    empty = voxel_downsample(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32), 0.01)
    assert all(len(a) == 0 for a in empty)


@pytest.mark.parametrize("spread", [40, 2**40])
def test_packed_unique_rows_match_numpy(spread):
    """Voxel cells packed into one key give ``np.unique(axis=0)``'s rows, inverse and counts,
    in the same order; rows too wide to pack take numpy's own path."""
    rows = np.random.default_rng(1).integers(-spread, spread, (5000, 3))
    rows[::7] = rows[3]  # repeats
    unique, inverse, counts = unique_rows(rows)
    expected, expected_inverse, expected_counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    assert np.array_equal(unique, expected)
    assert np.array_equal(inverse, expected_inverse.reshape(-1))
    assert np.array_equal(counts, expected_counts)
    assert [len(a) for a in unique_rows(np.zeros((0, 3), np.int64))] == [0, 0, 0]


def test_projection_finds_what_each_view_saw(scene, cloud):
    seen_anywhere = np.zeros(len(cloud), dtype=bool)
    for view in scene.views:
        visibility = project_to_view(cloud.points, view.camera, view.depth)
        seen_anywhere |= visibility.visible
        pixels = visibility.pixels[visibility.visible]
        # Visible points carry the label of the mask at their pixel.
        agree = view.labels.reshape(-1)[pixels] == cloud.labels[visibility.visible]
        assert agree.mean() > 0.95, view.view_id
    assert seen_anywhere.mean() > 0.99


def test_projection_depth_test_hides_occluded_points(scene):
    view = scene.views[0]
    points, _ = view.camera.backproject(view.depth)
    points = points[:: max(1, len(points) // 2000)]
    ray = points - view.camera.position
    behind = points + 0.02 * ray / np.linalg.norm(ray, axis=1, keepdims=True)  # 2 cm behind the surface
    assert project_to_view(points, view.camera, view.depth).visible.mean() > 0.99
    assert project_to_view(behind, view.camera, view.depth).visible.mean() < 0.01
    outside = np.array([[5.0, 5.0, 0.1], [0.0, 0.0, 2.0]])  # out of the image, behind the camera
    assert not project_to_view(outside, view.camera, view.depth).visible.any()


def test_plain_bop_scene_reads_the_same(scene, cloud, ten_object_scene, tmp_path):
    bop = tmp_path / "bop_split" / "000007"
    bop.mkdir(parents=True)
    for name in (layout.SCENE_CAMERA, layout.SCENE_GT, layout.SCENE_GT_INFO):
        shutil.copy(ten_object_scene / name, bop / name)
    for sub in (layout.RGB_DIR, layout.DEPTH_DIR, layout.MASK_VISIB_DIR):
        shutil.copytree(ten_object_scene / sub, bop / sub)
    plain = load_scene(bop)
    assert plain.objects is None and len(plain.views) == 5
    fused = fuse_scene(plain, with_labels=True)
    assert np.array_equal(fused.points, cloud.points) and np.array_equal(fused.labels, cloud.labels)
    assert scene_dirs(bop.parent) == [bop]
    # Without cam_R_w2c the views cannot be fused: say so.
    cameras = json.loads((bop / layout.SCENE_CAMERA).read_text())
    for entry in cameras.values():
        del entry["cam_R_w2c"]
    (bop / layout.SCENE_CAMERA).write_text(json.dumps(cameras))
    with pytest.raises(ClutterShapeError, match="cam_R_w2c"):
        load_scene(bop)


def test_bop_scene_without_sizes_takes_them_from_the_images(ten_object_scene, tmp_path):
    bop = tmp_path / "000000"
    shutil.copytree(ten_object_scene, bop)
    cameras = json.loads((bop / layout.SCENE_CAMERA).read_text())
    for entry in cameras.values():
        del entry["width"], entry["height"]
    (bop / layout.SCENE_CAMERA).write_text(json.dumps(cameras))
    assert load_scene(bop).views[0].camera.width == 640


def test_missing_scene_and_split_folders(tmp_path):
    with pytest.raises(ClutterShapeError, match="scene folder not found"):
        load_scene(tmp_path / "nope")
    with pytest.raises(ClutterShapeError, match="missing file"):
        load_scene(tmp_path)
    with pytest.raises(ClutterShapeError, match="split folder not found"):
        scene_dirs(tmp_path / "nope")


def _bop_copy(ten_object_scene, tmp_path):
    bop = tmp_path / "bop" / "000000"
    shutil.copytree(ten_object_scene, bop)
    for name in (layout.SCENE_OBJECTS, layout.GT_SHAPES):
        (bop / name).unlink()
    return bop


def test_plain_bop_entries_are_matched_across_views_by_pose(scene, cloud, ten_object_scene, tmp_path):
    """BOP does not promise one entry order in every view: reorder view 3's entries (and
    its mask files) and the fused labels must not change."""
    bop = _bop_copy(ten_object_scene, tmp_path)
    gt = json.loads((bop / layout.SCENE_GT).read_text())
    order = list(range(len(gt["3"])))[::-1]
    gt["3"] = [gt["3"][i] for i in order]
    (bop / layout.SCENE_GT).write_text(json.dumps(gt))
    for new, old in enumerate(order):
        shutil.copy(layout.mask_visib_path(ten_object_scene, 3, old), layout.mask_visib_path(bop, 3, new))
    plain = load_scene(bop)
    assert plain.views[3].gt_instances == order
    assert np.array_equal(fuse_scene(plain, with_labels=True).labels, cloud.labels)


def test_plain_bop_without_masks_has_unlabelled_points(cloud, ten_object_scene, tmp_path):
    bop = _bop_copy(ten_object_scene, tmp_path)
    shutil.rmtree(bop / layout.MASK_VISIB_DIR)
    fused = fuse_scene(load_scene(bop), with_labels=True)
    assert np.array_equal(fused.points, cloud.points)
    assert np.all(fused.labels == -1)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c, g: c["0"].update(width="abc"), "must be numbers"),
        (lambda c, g: c["0"].update(depth_scale=None), "must be numbers"),
        (lambda c, g: c["1"].update(cam_K=[0] * 9), "positive focal"),
        (lambda c, g: c["1"].update(cam_R_w2c=[1] * 9), "not a rotation"),
        (lambda c, g: c["2"].update(cam_t_w2c=[1, 2]), "must hold 3 numbers"),
        (lambda c, g: g["0"].__setitem__(0, {}), "needs obj_id"),
        (lambda c, g: g["0"][0].update(obj_id="x"), "obj_id must be an integer"),
        (lambda c, g: g.__setitem__("1", {"a": 1}), "must be a list"),
    ],
)
def test_malformed_bop_files_are_named(ten_object_scene, tmp_path, edit, message):
    bop = _bop_copy(ten_object_scene, tmp_path)
    cameras = json.loads((bop / layout.SCENE_CAMERA).read_text())
    gt = json.loads((bop / layout.SCENE_GT).read_text())
    edit(cameras, gt)
    (bop / layout.SCENE_CAMERA).write_text(json.dumps(cameras))
    (bop / layout.SCENE_GT).write_text(json.dumps(gt))
    with pytest.raises(ClutterShapeError, match=message):
        load_scene(bop)
