"""Estimated poses: symmetry-aware errors and losses on hand-built cases, the solvers, the
pose network's training, and `estimate --pose estimated` / `evaluate` on real scenes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from clutter_shape.cli.main import main
from clutter_shape.dataset.reader import load_scene
from clutter_shape.dataset.records import InstanceGT
from clutter_shape.evaluation.pose_eval import instance_pose_error
from clutter_shape.geometry.transforms import make_transform, rotation_z
from clutter_shape.objects.categories import CATEGORIES, CATEGORY_NAMES
from clutter_shape.objects.deformation import Deformation
from clutter_shape.objects.symmetry import TURN_X, TURN_Y, TURN_Z, group_of_kind, instance_group
from clutter_shape.pose.config import PoseNetConfig, PoseTrainConfig
from clutter_shape.pose.losses import coordinate_loss
from clutter_shape.pose.model_io import load_pose_model, save_pose_model
from clutter_shape.pose.network import CanonicalCoordNet
from clutter_shape.pose.rigid_fit import RansacConfig, ransac_rigid, umeyama
from clutter_shape.pose.train import train_pose

TINY = PoseNetConfig(input_points=64, neighbours=6, channels=(16, 16, 32), global_width=32, head_width=32)


def turned(axis: str, degrees: float) -> np.ndarray:
    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()


def rotation_error(predicted: np.ndarray, truth: np.ndarray, kind: str) -> np.ndarray:
    return group_of_kind(kind).rotation_error(predicted, truth)


def test_symmetry_groups_follow_the_spec():
    groups = {c.name: c.symmetry for c in CATEGORIES}
    assert {n for n, g in groups.items() if g == "none"} == {"mug"}
    assert {n for n, g in groups.items() if g == "box"} == {"box", "tall_box"}
    assert {n for n, g in groups.items() if g == "axial_flip"} == {"can", "marker"}
    assert {n for n, g in groups.items() if g == "axial"} == {"bowl", "cup", "bottle", "pear"}
    assert groups["banana"] == "flip_y" and groups["fruit"] == "sphere"
    for kind in ("none", "box", "axial", "axial_flip", "flip_y", "sphere"):
        group = group_of_kind(kind).elements
        assert np.allclose(group @ np.swapaxes(group, 1, 2), np.eye(3)) and np.allclose(np.linalg.det(group), 1)


@pytest.mark.parametrize(
    ("symmetry", "turn", "expected"),
    [
        ("axial_flip", turned("z", 73), 0.0),  # a can turned about its axis
        ("axial_flip", TURN_X, 0.0),  # a can upside down
        ("axial_flip", turned("x", 30), 30.0),  # a can tipped over by 30 degrees
        ("axial", turned("z", 120), 0.0),  # a cup turned about its axis
        ("axial", TURN_X, 180.0),  # a cup upside down is wrong
        ("none", turned("z", 30), 30.0),  # a mug turned about its axis is wrong
        ("box", TURN_Y, 0.0),
        ("box", TURN_Z, 0.0),
        ("box", turned("z", 90), 90.0),  # a box turned by a quarter is wrong
        ("box", turned("z", 170), 10.0),
        ("flip_y", TURN_Y, 0.0),  # a banana end for end, its bend the same way
        ("flip_y", TURN_Z, 180.0),  # its bend turned the other way is wrong
        ("sphere", turned("xyz", [77, -40, 120]), 0.0),  # a fruit is scored on translation and box alone
    ],
)
def test_rotation_error_under_symmetry(symmetry, turn, expected):
    truth = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    assert float(rotation_error(truth @ turn, truth, symmetry)) == pytest.approx(expected, abs=1e-5)
    both = rotation_error(np.stack([truth @ turn, truth]), np.stack([truth, truth]), symmetry)
    assert both.shape == (2,) and both[1] == pytest.approx(0.0, abs=1e-5)


def _truth(category: str, pose: np.ndarray, extent: list[float], handle_visible: bool | None = None) -> InstanceGT:
    grey = (0.5, 0.5, 0.5)
    return InstanceGT(0, 1, category, "m", pose, np.asarray(extent), Deformation(), grey, False, handle_visible)


def test_box_iou_of_a_turned_can_counts_as_a_match_and_of_a_turned_mug_does_not():
    truth = make_transform(turned("x", 12), [0.1, 0.2, 0.05])
    spun = truth.copy()
    spun[:3, :3] = truth[:3, :3] @ rotation_z(np.radians(40))
    can = instance_pose_error(spun, np.array([0.07, 0.07, 0.1]), _truth("can", truth, [0.07, 0.07, 0.1]))
    assert can["rotation_deg"] == pytest.approx(0.0, abs=1e-5) and can["iou"] == pytest.approx(1.0, abs=1e-6)
    mug = instance_pose_error(spun, np.array([0.12, 0.08, 0.1]), _truth("mug", truth, [0.12, 0.08, 0.1], True))
    assert mug["rotation_deg"] == pytest.approx(40.0, abs=1e-5) and mug["iou"] < 0.8
    assert mug["translation_m"] == pytest.approx(0.0)


def test_umeyama_recovers_a_known_similarity_transform():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(4, 30, 3))
    rotation = Rotation.random(4, random_state=1).as_matrix()
    scale, translation = np.array([0.5, 1.0, 2.0, 3.3]), rng.normal(size=(4, 3))
    target = scale[:, None, None] * source @ np.swapaxes(rotation, 1, 2) + translation[:, None]
    s, r, t = umeyama(source, target, with_scale=True)
    assert np.allclose(s, scale) and np.allclose(r, rotation) and np.allclose(t, translation)
    _, r, _ = umeyama(source[0], source[0] @ np.diag([-1.0, 1, 1]))  # a mirror: the best proper rotation
    assert np.linalg.det(r) == pytest.approx(1.0)
    _, r, t = umeyama(source[0], source[0] @ rotation[0].T + translation[0])  # rigid: scale 1
    assert np.allclose(r, rotation[0]) and np.allclose(t, translation[0])


def test_ransac_keeps_the_transform_most_correspondences_agree_with():
    rng = np.random.default_rng(2)
    source = rng.uniform(-0.05, 0.05, (200, 3))
    rotation = Rotation.random(random_state=3).as_matrix()
    target = source @ rotation.T + [0.3, -0.1, 0.05] + rng.normal(0, 0.001, (200, 3))
    target[:60] = rng.uniform(-0.2, 0.2, (60, 3))  # 30% of the correspondences are wrong
    r, t, inliers = ransac_rigid(source, target, RansacConfig(threshold=0.005))
    assert float(rotation_error(r, rotation, "none")) < 1.0 and np.linalg.norm(t - [0.3, -0.1, 0.05]) < 0.002
    assert inliers[60:].mean() > 0.95 and inliers[:60].mean() < 0.1
    with pytest.raises(ValueError, match="at least 3"):
        ransac_rigid(source[:2], target[:2])


def test_coordinate_loss_forgives_exactly_the_symmetric_turns():
    rng = np.random.default_rng(4)
    target = torch.from_numpy(rng.uniform(-0.05, 0.05, (1, 100, 3)))

    def loss(name: str, turn: np.ndarray) -> float:
        predicted = target @ torch.from_numpy(turn).T
        return float(coordinate_loss(predicted, target, [instance_group(name)])[0])

    assert loss("can", turned("z", 37) @ TURN_X) == pytest.approx(0.0, abs=1e-6)
    assert loss("cup", turned("z", 200)) == pytest.approx(0.0, abs=1e-6)
    assert loss("cup", TURN_X) > 1.0  # upside down
    assert loss("box", TURN_Y) == pytest.approx(0.0, abs=1e-9) and loss("box", turned("z", 90)) > 1.0
    assert loss("mug", turned("z", 20)) > 0.5 and loss("mug", np.eye(3)) == 0.0
    assert loss("banana", TURN_Y) == pytest.approx(0.0, abs=1e-9) and loss("banana", TURN_X) > 1.0
    assert loss("fruit", turned("xyz", [63, 20, -75])) == pytest.approx(0.0, abs=1e-6)
    cube = [instance_group("box", np.array([0.06, 0.06, 0.06]))]
    assert float(coordinate_loss(target @ torch.from_numpy(turned("z", 90)).T, target, cube)[0]) < 1e-6


def test_starting_rotations_come_close_to_an_elongated_objects_pose():
    """The principal-axis starts hold the true rotation of a box-shaped cloud, up to the box
    group, whatever way the box lies; starts the symmetry makes equal are kept once."""
    from clutter_shape.pose.hypotheses import rotation_hypotheses

    rng = np.random.default_rng(5)
    local = rng.uniform(-1, 1, (500, 3)) * [0.08, 0.04, 0.015]
    for seed in range(5):
        truth = Rotation.random(random_state=seed).as_matrix()
        starts = rotation_hypotheses(local @ truth.T + [0.1, 0, 0.05], group_of_kind("box"))
        errors = rotation_error(starts, np.broadcast_to(truth, starts.shape), "box")
        assert errors.min() < 3.0 and len(starts) <= 10
    none, flip = group_of_kind("none"), group_of_kind("axial_flip")
    assert len(rotation_hypotheses(local, none)) > len(rotation_hypotheses(local, flip))


def test_joint_fit_brings_a_perturbed_pose_back():
    """The template's own surface, seen from one side, posed 12 degrees and 2 cm off: the fit
    of pose and scale returns to the truth, and scores it better than the start."""
    from clutter_shape.pose.joint_fit import JointFitConfig, fit_pose_and_scale, template_surface
    from clutter_shape.shape.model_io import load_shape_model

    shape = load_shape_model()
    bank = shape.bank(256)
    points = template_surface(bank, "mug")[len(bank.vertices["mug"]) :].numpy()
    points = points[points[:, 0] > -0.01] * [1.1, 1.0, 0.9]  # the handle's half, stretched
    truth = make_transform(turned("y", 70), [0.05, -0.1, 0.08])
    observed = points @ truth[:3, :3].T + truth[:3, 3]
    start = truth.copy()
    start[:3, :3] = turned("x", 12) @ truth[:3, :3]
    start[:3, 3] += [0.02, 0.0, -0.005]
    args = (bank, ["mug"], torch.from_numpy(observed[None]), torch.from_numpy(np.stack([start, start])[:1]))
    ones, zero = torch.ones(1, 3, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)
    fitted, alpha, score = fit_pose_and_scale(*args, ones, zero, JointFitConfig(steps=60), shape.config.scale_range)
    _, _, before = fit_pose_and_scale(*args, ones, zero, JointFitConfig(steps=0), shape.config.scale_range)
    assert float(rotation_error(fitted[0, :3, :3].numpy(), truth[:3, :3], "none")) < 3.0
    assert np.linalg.norm(fitted[0, :3, 3].numpy() - truth[:3, 3]) < 0.005
    assert float(score[0]) < float(before[0])
    assert np.allclose(alpha[0].numpy(), [1.1, 1.0, 0.9], atol=0.08)
    # where the deformation mode holds alpha (--deform none, surface) only the pose moves
    held, alpha, _ = fit_pose_and_scale(*args, ones, zero, JointFitConfig(steps=60), shape.config.scale_range, False)
    assert torch.equal(alpha, ones)
    assert float(rotation_error(held[0, :3, :3].numpy(), truth[:3, :3], "none")) < 12.0


def test_network_output_is_per_point_and_moves_with_the_input():
    torch.manual_seed(0)
    network = CanonicalCoordNet(TINY, len(CATEGORY_NAMES)).eval()
    points = torch.rand(3, 64, 3) * 0.1
    with torch.no_grad():
        coords, centre = network(points, torch.tensor([0, 2, 8]))
        shifted, _ = network(points + torch.tensor([0.5, 0.0, 0.0]), torch.tensor([0, 2, 8]))
    assert coords.shape == (3, 64, 3) and torch.allclose(centre, points.mean(dim=1))
    assert torch.allclose(coords, shifted, atol=1e-5)  # the network sees points about their mean


def test_training_learns_and_resumes(tiny_dataset, tmp_path):
    config = PoseTrainConfig(epochs=2, batch_size=4, max_train_scenes=2, val_scenes=1)
    first = train_pose(tiny_dataset, tmp_path / "pose.pt", config, TINY, progress=False)
    history = first["history"]
    assert [h["epoch"] for h in history] == [1, 2] and history[1]["train_loss"] < history[0]["train_loss"]
    assert 0 <= first["final_val"]["10deg5cm"] <= 100 and first["final_val"]["translation_mm"] > 0
    model = load_pose_model(tmp_path / "pose.pt")
    assert model.config == TINY
    again = train_pose(tiny_dataset, tmp_path / "pose.pt", config, TINY, progress=False)
    assert again["history"] == history  # the finished checkpoint: nothing left to train


@pytest.fixture(scope="module")
def untrained_pose_model(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("pose") / "untrained.pt"
    save_pose_model(path, CanonicalCoordNet(TINY, len(CATEGORY_NAMES)), TINY, {"note": "untrained"})
    return path


def test_estimated_pose_reads_neither_truth_nor_masks(ten_object_scene, untrained_pose_model, tmp_path):
    """`estimate --pose estimated` on a segmentation needs the scene's views alone: the same
    objects with scene_objects.json, gt_shapes and every mask removed."""
    seg = tmp_path / "seg"
    assert main(["segment", str(ten_object_scene), "--method", "point", "--out", str(seg), "--quiet"]) == 0
    bare = tmp_path / "bare" / ten_object_scene.name
    shutil.copytree(ten_object_scene, bare)
    for name in ("scene_objects.json", "gt_shapes.npz", "scene_gt.json", "scene_gt_info.json"):
        (bare / name).unlink(missing_ok=True)
    for folder in ("mask", "mask_visib"):
        shutil.rmtree(bare / folder, ignore_errors=True)
    outputs = []
    for scene in (ten_object_scene, bare):
        out = tmp_path / f"pred_{scene.parent.name}"
        args = ["estimate", str(scene), "--segmentation", str(seg), "--pose", "estimated"]
        assert main([*args, "--pose-model", str(untrained_pose_model), "--out", str(out), "--quiet"]) == 0
        outputs.append(json.loads((out / "objects.json").read_text()))
    assert outputs[0]["method"]["pose"] == "estimated" and len(outputs[0]["objects"]) > 5
    first, second = ([o["T_world_obj"] for o in out["objects"]] for out in outputs)
    assert np.allclose(first, second, atol=1e-6)  # the same poses (up to torch's summation order)
    for entry in outputs[0]["objects"]:
        rotation = np.array(entry["T_world_obj"])[:3, :3]
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9) and np.linalg.det(rotation) > 0


def test_evaluate_scores_estimated_poses(capsys, ten_object_dataset, untrained_pose_model, tmp_path):
    """Known poses written as if estimated score 100% within every angle and distance; the
    untrained network's poses score less, and the table says so."""
    split = ten_object_dataset / "test"
    known, guessed = tmp_path / "known", tmp_path / "guessed"
    base = ["estimate", str(split), "--segmentation", "gt", "--quiet"]
    assert main([*base, "--out", str(known)]) == 0
    assert main([*base, "--pose", "estimated", "--pose-model", str(untrained_pose_model), "--out", str(guessed)]) == 0
    for path in known.glob("*/objects.json"):
        data = json.loads(path.read_text())
        data["method"]["pose"] = "estimated"
        path.write_text(json.dumps(data))
    capsys.readouterr()
    out_json = tmp_path / "eval.json"
    args = ["evaluate", str(split), "--pred", str(known), "--pred", str(guessed), "--json", str(out_json), "--quiet"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "Pose accuracy" in printed and "| known |" in printed and "| guessed |" in printed
    pose = json.loads(out_json.read_text())["pose"]
    exact = pose["known"]["test"]
    assert all(exact["of_true_positives"][m] == 100.0 for m in ("5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm"))
    assert exact["true_positives"] == exact["ground_truth"] > 5
    assert pose["guessed"]["test"]["of_true_positives"]["5deg2cm"] < 100.0
    scene = load_scene(split / "000000")
    assert set(pose["known"]["test"]["per_category"]) <= {o.category for o in scene.objects}


def test_the_shipped_pose_model_places_a_fresh_scenes_objects(ten_object_dataset, tmp_path):
    """The model `estimate --pose estimated` uses by default (`train pose`, README), on a fresh
    scene of held-out instances with ground-truth segments: most boxes overlap the truth and
    the symmetric, elongated objects are found to within a few degrees."""
    split = ten_object_dataset / "test"
    out = tmp_path / "pred"
    args = ["estimate", str(split), "--segmentation", "gt", "--pose", "estimated", "--out", str(out), "--quiet"]
    assert main(args) == 0
    assert main(["evaluate", str(split), "--pred", str(out), "--json", str(tmp_path / "e.json"), "--quiet"]) == 0
    pose = json.loads((tmp_path / "e.json").read_text())["pose"]["pred"]["test"]
    assert pose["true_positives"] >= 8
    assert pose["of_true_positives"]["IoU25"] >= 90.0 and pose["of_true_positives"]["10deg5cm"] >= 60.0  # 100, 90
    rows = pose["instances"]
    assert np.median([r["translation_m"] for r in rows]) < 0.02


def test_fits_of_several_templates_in_one_batch_equal_their_fits_alone():
    """The search, the final fit and the shape stage's refinement batch every template's rows
    together: the rows must not interact (the same result as each template fitted alone)."""
    from clutter_shape.pose.joint_fit import JointFitConfig, fit_pose_and_scale
    from clutter_shape.shape.config import RefineFitConfig
    from clutter_shape.shape.model_io import load_shape_model
    from clutter_shape.shape.refine import refine_parameters

    shape = load_shape_model()
    bank = shape.bank(256)
    keys = ["mug", "can", "mug", "box"]
    rng = np.random.default_rng(3)
    observed = torch.from_numpy(rng.normal(scale=0.03, size=(4, 64, 3)))
    poses = torch.from_numpy(np.stack([make_transform(turned("z", 20 * k), [0.0, 0.01 * k, 0.05]) for k in range(4)]))
    scale, surface = torch.from_numpy(rng.uniform(0.9, 1.1, (4, 3))), torch.from_numpy(rng.uniform(-0.1, 0.1, 4))
    config, limits = JointFitConfig(steps=10), shape.config.scale_range
    together = fit_pose_and_scale(bank, keys, observed, poses, scale, surface, config, limits)
    refined = refine_parameters(
        bank, keys, observed.float(), scale.float(), surface.float(), "full", RefineFitConfig(), limits, 0.5
    )
    for key in dict.fromkeys(keys):
        rows = [i for i, k in enumerate(keys) if k == key]
        alone = fit_pose_and_scale(
            bank, [key] * len(rows), observed[rows], poses[rows], scale[rows], surface[rows], config, limits
        )
        for batched, single in zip(together, alone, strict=True):
            assert torch.allclose(batched[rows], single, atol=1e-10)
        alone = refine_parameters(
            bank,
            [key] * len(rows),
            observed[rows].float(),
            scale[rows].float(),
            surface[rows].float(),
            "full",
            RefineFitConfig(),
            limits,
            0.5,
        )
        for batched, single in zip(refined, alone, strict=True):
            assert torch.allclose(batched[rows], single, atol=1e-6)


def test_point_to_plane_icp_returns_a_perturbed_pose_and_scale_to_the_truth():
    """Every observed point of one side of a stretched mug (the shipped template), the start
    12 degrees, 1.5 cm and 10% of alpha away: pose and alpha come back, the far side unseen."""
    from clutter_shape.pose.icp import IcpConfig, refine_pose_and_scale, template_samples
    from clutter_shape.shape.model_io import load_shape_model

    bank = load_shape_model(None, "cpu").bank(256, 0)
    vertices, faces = bank.vertices["mug"].double().numpy(), bank.faces["mug"].numpy()
    base, normals = template_samples(vertices, faces, 4000, 0)
    alpha = np.array([1.1, 0.9, 1.05])
    truth = make_transform(turned("xyz", [20, -35, 60]), [0.1, -0.05, 0.06])
    surface, _ = template_samples(vertices * alpha, faces, 3000, 1)
    seen = surface[surface @ np.array([0.6, 0.0, 0.8]) > -0.01]  # one side and the top
    observed = seen @ truth[:3, :3].T + truth[:3, 3]
    start = make_transform(truth[:3, :3] @ turned("y", 12), truth[:3, 3] + [0.01, -0.01, 0.005])
    pose, fitted = refine_pose_and_scale(
        observed, base, normals, start, alpha * [0.9, 1.1, 1.0], IcpConfig(scale_prior=0.0), (0.6, 1.6), tied=False
    )
    assert float(rotation_error(pose[:3, :3], truth[:3, :3], "none")) < 0.5
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.001
    assert np.abs(fitted - alpha).max() < 0.01
    held, kept = refine_pose_and_scale(
        observed, base, normals, start, alpha, IcpConfig(), (0.6, 1.6), tied=False, scale_free=False
    )
    assert np.array_equal(kept, alpha) and float(rotation_error(held[:3, :3], truth[:3, :3], "none")) < 1.5


def test_free_space_ranks_the_true_pose_above_its_flip_for_a_mug_and_a_bottle(mug_and_bottle_scene):
    """The true complete shape drawn into the five views against the same shape turned end for
    end (a bottle) or about its axis (a mug, its handle to the other side): the flip puts surface
    where the cameras saw through, the truth does not, for every mug and bottle of the scene."""
    from clutter_shape.pose.views import FreeSpaceConfig, depth_views, free_space_cost

    scene = load_scene(mug_and_bottle_scene)
    views, config = depth_views(scene.views), FreeSpaceConfig()
    flips = {"mug": rotation_z(np.pi), "bottle": TURN_X}
    checked = set()
    for obj in scene.objects:
        points = scene.gt_shapes[obj.inst_id][: config.samples].astype(np.float64)
        flipped = obj.T_world_obj.copy()
        flipped[:3, :3] = obj.T_world_obj[:3, :3] @ flips[obj.category]
        shapes = np.stack([points @ T[:3, :3].T + T[:3, 3] for T in (obj.T_world_obj, flipped)])
        truth_cost, flip_cost = free_space_cost(views, shapes, config)
        assert truth_cost < 0.5 * flip_cost, (obj.category, truth_cost, flip_cost)
        checked.add(obj.category)
    assert checked == {"mug", "bottle"}


def test_the_axis_of_revolution_is_found_from_a_partial_view():
    """A cup's outside seen from one side only (a third of its round), its normals estimated
    from the points: the line they meet is the cup's axis, within a degree and a millimetre,
    and the revolution starts hold a rotation within 25 degrees of any turn about it."""
    import trimesh

    from clutter_shape.geometry.revolution import axis_of_revolution, estimated_normals
    from clutter_shape.pose.hypotheses import about_revolution_axis

    cone = trimesh.creation.cone(radius=0.05, height=0.3, sections=64)
    points, _ = trimesh.sample.sample_surface(cone, 8000, seed=0)
    points = points[(points[:, 0] > 0.01) & (points[:, 2] > 0.01) & (points[:, 2] < 0.1)]  # a cup's side
    truth = make_transform(turned("xyz", [70, 10, -30]), [0.1, 0.2, 0.05])
    world = points @ truth[:3, :3].T + truth[:3, 3]
    axis, point = axis_of_revolution(world, estimated_normals(world))
    true_axis = truth[:3, 2]
    assert np.degrees(np.arccos(min(1.0, abs(axis @ true_axis)))) < 1.0
    offset = point - truth[:3, 3]
    assert np.linalg.norm(offset - (offset @ true_axis) * true_axis) < 0.001
    starts = about_revolution_axis(world)
    for spin in (0.0, 1.0, 2.5):
        target = truth[:3, :3] @ rotation_z(spin)
        assert float(rotation_error(starts, np.broadcast_to(target, starts.shape), "none").min()) < 25.0
