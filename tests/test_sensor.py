"""The depth-sensor model: its noise follows its formula, it drops what a Kinect drops,
and ``ideal`` leaves the simulator's output exactly as it was."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import IDEAL
from scene_digest import assert_same_json, scene_digest

from clutter_shape.geometry.camera import Camera
from clutter_shape.sim.generate import generate_split
from clutter_shape.sim.rig import RigConfig
from clutter_shape.sim.sensor import (
    DepthNoiseConfig,
    SensorConfig,
    apply_sensor,
    incidence_angle,
    kinect_colour,
    kinect_depth,
    thin_structure,
)

DATA = Path(__file__).parent / "data"


def _camera() -> Camera:
    rig = RigConfig()
    return Camera(rig.K, np.eye(3), np.zeros(3), rig.width, rig.height)


def _plane_noise(distance: float, seed: int = 0) -> np.ndarray:
    """Measured minus true depth of a wall facing the camera at ``distance`` (no holes)."""
    config = DepthNoiseConfig(holes_per_view=0.0)
    camera = _camera()
    depth = np.full((camera.height, camera.width), distance)
    body = np.zeros(depth.shape, dtype=np.int64)
    measured = kinect_depth(depth, body, camera, config, np.random.default_rng(seed))
    inner = measured[40:-40, 40:-40]
    assert np.all(inner > 0)
    return inner - distance


@pytest.mark.parametrize("distance", [0.5, 1.0])
def test_axial_noise_matches_the_nguyen_formula(distance):
    """sigma_z = 1.2 mm + 1.9 mm (z - 0.4)^2 facing the sensor, plus the disparity rounding
    (a uniform error of one quantisation step: step^2 / 12)."""
    config = DepthNoiseConfig()
    sigma = 0.0012 + 0.0019 * (distance - 0.4) ** 2
    assert config.axial_sigma(distance) == pytest.approx(sigma)
    step = distance**2 / (8 * 580.0 * 0.075)
    expected = np.sqrt(sigma**2 + step**2 / 12)
    error = _plane_noise(distance)
    assert abs(float(error.mean())) < 0.05 * sigma
    assert float(error.std()) == pytest.approx(expected, rel=0.04)


def test_noise_grows_at_grazing_angles():
    config = DepthNoiseConfig()
    angles = np.deg2rad([0.0, 30.0, 60.0, 70.0])
    sigma = config.axial_sigma(0.7, angles)
    assert np.all(np.diff(sigma) > 0)
    assert config.lateral_sigma(0.0) == pytest.approx(0.8)
    assert np.all(np.diff(config.lateral_sigma(angles)) > 0)


def test_depth_is_quantised_in_disparity():
    config = DepthNoiseConfig()
    depth = np.linspace(0.45, 1.2, 5000)
    quantised = config.quantise(depth)
    assert np.all(np.abs(quantised - depth) <= config.quantisation_step(depth) * 0.51 + 1e-9)
    levels = np.unique(quantised)
    # The step between representable depths grows as z^2: about 2.9 mm at 1 m.
    near_one = np.diff(levels[(levels > 0.98) & (levels < 1.02)])
    assert near_one.mean() == pytest.approx(1.0 / (8 * 43.5), rel=0.05)
    assert config.quantise(np.zeros(3)).tolist() == [0.0, 0.0, 0.0]


def test_grazing_surfaces_lose_their_depth():
    """A floor seen almost edge-on reads nothing; the same floor seen from above reads."""
    camera = _camera()
    height, width = camera.height, camera.width
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - camera.K[0, 2]) / camera.K[0, 0], (v - camera.K[1, 2]) / camera.K[1, 1], np.ones_like(u)])
    # A plane whose normal is 84 degrees off the optical axis, 0.8 m away along it.
    normal = np.array([0.0, -np.sin(np.deg2rad(84.0)), np.cos(np.deg2rad(84.0))])
    dot = np.einsum("c,chw->hw", normal, rays)
    grazing = np.where(dot > 0, normal[2] * 0.8 / np.maximum(dot, 1e-9), 0.0)
    rows = slice(205, 238)
    angle = incidence_angle(grazing, camera)
    assert np.median(angle[rows, 100:540]) > np.deg2rad(80)
    body = np.zeros((height, width), dtype=np.int64)
    config = DepthNoiseConfig(holes_per_view=0.0)
    tilted = kinect_depth(grazing, body, camera, config, np.random.default_rng(1))
    facing = kinect_depth(np.full((height, width), 0.8), body, camera, config, np.random.default_rng(1))
    assert (tilted[rows, 100:540] > 0).mean() < 0.5
    assert (facing[100:380, 100:540] > 0).mean() > 0.99


def test_thin_structures_and_edges():
    camera = _camera()
    depth = np.full((camera.height, camera.width), 0.9)
    body = np.full(depth.shape, 7, dtype=np.int64)  # the table
    depth[100:300, 100:300], body[100:300, 100:300] = 0.6, 1  # a box in front
    depth[100:300, 400:403], body[100:300, 400:403] = 0.6, 2  # a 3-pixel-wide stick
    thin = thin_structure(body, radius=2)
    assert thin[150:250, 400:403].all()
    assert not thin[110:290, 110:290].any()
    measured = kinect_depth(depth, body, camera, DepthNoiseConfig(holes_per_view=0.0), np.random.default_rng(2))
    assert (measured[150:250, 400:403] > 0).mean() < 0.4
    # Flying pixels: around the box's border some depths lie between box and table.
    border = measured[95:305, 95:105]
    assert np.any((border > 0.65) & (border < 0.85))
    # Away from edges the box reads its own depth.
    assert np.all(np.abs(measured[150:250, 150:250] - 0.6) < 0.01)


def test_colour_model_changes_colour_but_keeps_the_picture():
    rng = np.random.default_rng(3)
    rgb = np.zeros((60, 80, 3), dtype=np.uint8)
    rgb[:, 40:] = 200
    out = kinect_colour(rgb, SensorConfig().colour, rng)
    assert out.dtype == np.uint8 and out.shape == rgb.shape
    assert not np.array_equal(out, rgb)
    assert out[:, 50:].mean() > out[:, :30].mean() + 100
    assert out[:, 50:].std() > 0.5  # noise


def test_ideal_returns_the_render_untouched():
    rgb = np.full((4, 5, 3), 9, dtype=np.uint8)
    depth = np.full((4, 5), 0.5)
    out_rgb, out_depth = apply_sensor(rgb, depth, np.zeros((4, 5), int), _camera(), SensorConfig(kind="ideal"), None)
    assert out_rgb is rgb and out_depth is depth


POSE_FILES = ("scene_gt.json", "scene_objects.json")
"""Files whose floats are compared to 1e-9, not by digest (``assert_same_json`` says why)."""


def test_ideal_ycb_scenes_are_those_of_before(tmp_path):
    """``--sensor ideal`` with the YCB library alone gives the scenes recorded when frames
    version 2 came in (issue 38; the record before it was made at 327a315, before the sensor
    model and the procedural library): every image, depth, mask and point set by digest, the
    pose files' values to 1e-9 (their text differs in the last bits between an AVX2 and an
    AVX-512 machine, the pixels do not)."""
    digests = json.loads((DATA / "ideal_ycb_digest.json").read_text())["scenes"]
    values = json.loads((DATA / "ideal_ycb_json.json").read_text())["scenes"]
    root = tmp_path / "data"
    generate_split(root, "train", scenes=2, objects=(3, 5), seed=5, library_path="ycb", config=IDEAL, progress=False)
    assert sorted(digests) == sorted(values) == ["000000", "000001"]
    for scene, digest in digests.items():
        scene_dir = root / "train" / scene
        actual = scene_digest(scene_dir)
        assert sorted(actual) == sorted(digest)
        assert {k: v for k, v in actual.items() if k not in POSE_FILES} == {
            k: v for k, v in digest.items() if k not in POSE_FILES
        }
        for name in POSE_FILES:
            assert_same_json(json.loads((scene_dir / name).read_text()), values[scene][name], f"{scene}/{name}")


def test_pose_files_are_compared_to_their_last_meaningful_digit():
    """The comparison the test above makes of pose files does fail on a real difference."""
    reference = json.loads((DATA / "ideal_ycb_json.json").read_text())["scenes"]["000000"]["scene_gt.json"]
    assert_same_json(json.loads(json.dumps(reference)), reference)
    moved = json.loads(json.dumps(reference))
    moved["0"][0]["cam_t_m2c"][2] += 1e-3  # a micrometre, in BOP's millimetres
    with pytest.raises(AssertionError, match="cam_t_m2c"):
        assert_same_json(moved, reference)
    renamed = json.loads(json.dumps(reference))
    renamed["0"][0]["obj_id"] += 1
    with pytest.raises(AssertionError, match="obj_id"):
        assert_same_json(renamed, reference)
    renamed["0"][0]["obj_id"] = float(reference["0"][0]["obj_id"])  # the same number, written as a float
    with pytest.raises(AssertionError, match="obj_id"):
        assert_same_json(renamed, reference)


def test_kinect_scenes_are_deterministic_and_noisy(tmp_path):
    kinect = generate_split(
        tmp_path / "k", "train", scenes=1, objects=(3, 3), seed=8, library_path="ycb", progress=False
    )
    assert kinect == [0]
    again = generate_split(
        tmp_path / "k2", "train", scenes=1, objects=(3, 3), seed=8, library_path="ycb", progress=False
    )
    assert again == [0]
    assert scene_digest(tmp_path / "k" / "train" / "000000") == scene_digest(tmp_path / "k2" / "train" / "000000")
    generate_split(
        tmp_path / "i", "train", scenes=1, objects=(3, 3), seed=8, library_path="ycb", config=IDEAL, progress=False
    )
    noisy, exact = scene_digest(tmp_path / "k" / "train" / "000000"), scene_digest(tmp_path / "i" / "train" / "000000")
    # Same objects, poses and masks; other colour and depth.
    for name in ("scene_gt.json", "scene_objects.json", "gt_shapes.npz:inst_0", "mask_visib/000000_000000.png"):
        assert noisy[name] == exact[name]
    assert noisy["depth/000000.png"] != exact["depth/000000.png"]
    assert noisy["rgb/000000.png"] != exact["rgb/000000.png"]
    manifest = json.loads((tmp_path / "k" / "dataset.json").read_text())
    assert manifest["simulation"]["sensor"]["kind"] == "kinect"
    assert manifest["simulation"]["sensor"]["depth"]["axial_base"] == 0.0012
