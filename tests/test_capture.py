"""Capture folders (spec section 1b): the table plane, the frame it defines for one
uncalibrated view, the reader's one-line errors, and `predict` on a capture built from a
freshly simulated scene's files against the multi-view prediction."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from clutter_shape.cli.main import main
from clutter_shape.dataset.reader import load_scene
from clutter_shape.geometry.plane import fit_plane, table_frame


def make_capture(scene_dir: Path, out: Path, views: list[int], extrinsics: bool = False) -> Path:
    """A capture folder holding ``views`` of a simulated scene (JPEG colour for the first)."""
    cameras = json.loads((scene_dir / "scene_camera.json").read_text())
    entries = []
    for k, view in enumerate(views):
        camera = cameras[str(view)]
        (out / "rgb").mkdir(parents=True, exist_ok=True)
        (out / "depth").mkdir(exist_ok=True)
        rgb = f"rgb/{k}.jpg" if k == 0 else f"rgb/{k}.png"
        Image.open(scene_dir / "rgb" / f"{view:06d}.png").save(out / rgb, quality=95)
        shutil.copy(scene_dir / "depth" / f"{view:06d}.png", out / "depth" / f"{k}.png")
        entry = {"rgb": rgb, "depth": f"depth/{k}.png", "cam_K": camera["cam_K"]}
        if extrinsics:
            entry.update(cam_R_w2c=camera["cam_R_w2c"], cam_t_w2c=camera["cam_t_w2c"])
        entries.append(entry)
    depth_scale = cameras[str(views[0])]["depth_scale"]
    capture = {"format": "clutter-shape-capture/1", "depth_scale": depth_scale, "views": entries}
    (out / "capture.json").write_text(json.dumps(capture))
    return out


def camera_to_world(camera) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = camera.R_w2c, camera.t_w2c
    return np.linalg.inv(transform)


def test_plane_fit_finds_the_dominant_plane_among_outliers():
    rng = np.random.default_rng(0)
    normal = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    on_plane = rng.uniform(-0.5, 0.5, size=(3000, 2)) @ np.stack([u, v]) + 0.8 * normal
    on_plane += rng.normal(scale=0.001, size=on_plane.shape)
    clutter = rng.uniform(-0.5, 0.5, size=(2000, 3)) + 0.5 * normal
    found, offset, inliers = fit_plane(np.concatenate([on_plane, clutter]))
    assert abs(found @ normal) > 0.9999 and abs(abs(offset) - 0.8) < 0.002
    assert inliers[:3000].mean() > 0.99 and inliers[3000:].mean() < 0.05
    with pytest.raises(ValueError):
        fit_plane(on_plane[:2])


def test_table_frame_puts_the_camera_above_the_table_and_the_objects_in_the_box():
    table = np.column_stack([np.random.default_rng(1).uniform(-0.3, 0.3, size=(2000, 2)), np.full(2000, 1.0)])
    block = np.column_stack([np.random.default_rng(2).uniform(0.05, 0.1, size=(300, 2)), np.full(300, 0.9)])
    points = np.concatenate([table, block])  # a camera 1 m above a table, looking down its z
    inliers = np.arange(len(points)) < 2000
    rotation, translation, box = table_frame(points, np.array([0.0, 0.0, 1.0]), 1.0, inliers)
    world = (points - translation) @ rotation  # R_w2c^T (p - t)
    assert np.allclose(world[:2000, 2], 0.0, atol=1e-9) and np.allclose(world[2000:, 2], 0.1, atol=1e-9)
    assert np.allclose(np.median(world[2000:, :2], axis=0), 0.0, atol=1e-9)  # the origin under the block
    assert box is not None and box[0] < -0.025 and box[1] > 0.025 and box[1] - box[0] < 0.12
    assert (-translation @ rotation)[2] > 0  # the camera looks down from +z


def test_one_view_without_extrinsics_finds_the_simulators_table(ten_object_scene: Path, tmp_path):
    capture = load_scene(make_capture(ten_object_scene, tmp_path / "cap", [0]))
    truth = load_scene(ten_object_scene).views[0].camera
    assert capture.objects is None and capture.workspace is not None and len(capture.views) == 1
    # the capture's world z is the simulator's, and its origin lies on the table (z = 0)
    to_sim = camera_to_world(truth) @ np.linalg.inv(camera_to_world(capture.views[0].camera))
    assert np.degrees(np.arccos(np.clip(to_sim[2, 2], -1, 1))) < 0.5
    assert abs(to_sim[2, 3]) < 0.003
    assert capture.views[0].rgb.shape == (truth.height, truth.width, 3)  # JPEG colour reads


def test_calibrated_views_keep_their_world(ten_object_scene: Path, tmp_path):
    capture = load_scene(make_capture(ten_object_scene, tmp_path / "cap", [0, 1, 2], extrinsics=True))
    scene = load_scene(ten_object_scene)
    for ours, theirs in zip(capture.views, scene.views[:3], strict=False):
        assert np.allclose(ours.camera.R_w2c, theirs.camera.R_w2c)
        assert np.allclose(ours.camera.t_w2c, theirs.camera.t_w2c)
        assert np.array_equal(ours.depth, theirs.depth)
    assert capture.workspace is None  # the simulator's workspace, around the world origin


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(format="other"), "format must be 'clutter-shape-capture/1'"),
        (lambda c: c.update(depth_scale=-1), "depth_scale must be positive"),
        (lambda c: c["views"][0].update(depth="depth/missing.png"), "missing file"),
        (lambda c: c["views"][0].update(cam_K=[1, 2, 3]), "'cam_K' must hold 9"),
        (lambda c: c["views"].append(dict(c["views"][0])), "2 views without extrinsics cannot be fused"),
        (lambda c: c.update(workspace=[0.2, -0.2, 0, 1]), "workspace must be [xmin, xmax, ymin, ymax]"),
        (lambda c: c["views"][0].update(rgb="small.png"), "colour and depth must be registered to one size"),
    ],
)
def test_a_broken_capture_is_one_line(ten_object_scene: Path, tmp_path, capsys, edit, message):
    folder = make_capture(ten_object_scene, tmp_path / "cap", [0])
    Image.new("RGB", (320, 240)).save(folder / "small.png")
    data = json.loads((folder / "capture.json").read_text())
    edit(data)
    (folder / "capture.json").write_text(json.dumps(data))
    assert main(["predict", str(folder), "--out", str(tmp_path / "pred")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "pred").exists()


def test_predict_on_one_uncalibrated_view_finds_the_multi_view_objects(ten_object_scene: Path, tmp_path):
    """The overhead view alone, placed by its table and carried into the simulator's frame
    through the view's true extrinsics: every object it keeps stands within 5 cm of a true
    object and most within 3 cm, and most within 3 cm of an object of the five-view
    prediction (category-blind: the two namings differ in places, and one view's is not the
    worse). One view sees one side of each object, so a centre a few cm off is no failure."""
    folder = make_capture(ten_object_scene, tmp_path / "cap", [0])
    assert main(["predict", str(folder), "--out", str(tmp_path / "one"), "--quiet"]) == 0
    assert main(["predict", str(ten_object_scene), "--out", str(tmp_path / "many"), "--quiet"]) == 0
    one = json.loads((tmp_path / "one" / "objects.json").read_text())
    many = json.loads((tmp_path / "many" / "objects.json").read_text())["objects"]
    assert one["method"]["pipeline"] == "predict" and len(one["objects"]) >= 4
    scene = load_scene(ten_object_scene)
    to_sim = camera_to_world(scene.views[0].camera) @ np.linalg.inv(camera_to_world(load_scene(folder).views[0].camera))
    centres = np.array([(to_sim @ np.asarray(o["T_world_obj"]))[:3, 3] for o in one["objects"]])
    truth = np.array([o.T_world_obj[:3, 3] for o in scene.objects])
    five_views = np.array([np.asarray(m["T_world_obj"])[:3, 3] for m in many])
    to_truth = np.linalg.norm(centres[:, None] - truth[None], axis=-1).min(axis=1)
    to_five = np.linalg.norm(centres[:, None] - five_views[None], axis=-1).min(axis=1)
    # most: two thirds (5 of this scene's 7). On the 20 validation scenes' overhead views alone
    # (ground-truth segments) 93.9% of the centres are within 3 cm: `python
    # benchmarks/pose_choice.py data/val --views 0`, docs/pose.md
    assert np.all(to_truth < 0.05) and np.mean(to_truth < 0.03) >= 2 / 3, to_truth
    assert np.mean(to_five < 0.03) >= 0.6, to_five
