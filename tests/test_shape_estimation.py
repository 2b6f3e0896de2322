"""Shape estimation end to end on real scenes: estimate, the files it writes, evaluate
(Table I), training with resume, and the shipped model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from clutter_shape.cli.main import main
from clutter_shape.dataset.cloud import fuse_scene
from clutter_shape.dataset.predictions import Segmentation, load_segmentation, save_segmentation
from clutter_shape.dataset.reader import load_scene
from clutter_shape.dataset.shape_predictions import load_estimates
from clutter_shape.evaluation.chamfer import chamfer_distance, subsample
from clutter_shape.evaluation.segmentation_ap import SceneInstances, true_positives
from clutter_shape.geometry.transforms import transform_points
from clutter_shape.objects.categories import CATEGORY_NAMES, category_id
from clutter_shape.shape.config import RegressorConfig, ShapeTrainConfig
from clutter_shape.shape.model_io import SHIPPED_SHAPE_MODEL, load_shape_model, save_shape_model
from clutter_shape.shape.regressor import ShapeRegressor
from clutter_shape.shape.templates import load_templates
from clutter_shape.shape.train import train_shape
from clutter_shape.torch_io import save_torch

SMALL = RegressorConfig(input_points=64, template_points=32, channels=(16, 32, 32), head_width=32, neighbours=6)


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    """A real regressor with initial weights (every head starts at the template)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("shape") / "untrained.pt"
    save_shape_model(path, ShapeRegressor(SMALL, len(CATEGORY_NAMES)), SMALL, load_templates(), {"note": "untrained"})
    return path


def estimate(scene, out, model, *extra):
    return main(["estimate", str(scene), "--out", str(out), "--model", str(model), "--quiet", *extra])


def test_estimate_writes_the_spec_files(ten_object_scene, untrained_model, tmp_path):
    out = tmp_path / "pred"
    assert estimate(ten_object_scene, out, untrained_model, "--segmentation", "gt", "--deform", "full") == 0
    data = json.loads((out / "objects.json").read_text())
    assert data["format"] == "clutter-shape-pred/1" and data["scene"] == ten_object_scene.name
    assert data["method"]["deform"] == "full" and data["method"]["pose"] == "known"
    segmentation = load_segmentation(out)
    assert len(data["objects"]) == len(segmentation.instance_category) > 5
    scene = load_scene(ten_object_scene)
    truth = {o.inst_id: o for o in scene.objects}
    labels = fuse_scene(scene, with_labels=True).labels
    present = sorted(int(i) for i in np.unique(labels[labels >= 0]))  # gt segments, in inst_id order
    assert len(present) == len(data["objects"]) + len(data["skipped"])
    skipped = {entry["segment"] for entry in data["skipped"]}
    kept = [inst for j, inst in enumerate(present) if j not in skipped]
    for i, entry in enumerate(data["objects"]):
        assert entry["id"] == i and entry["category"] == CATEGORY_NAMES[segmentation.instance_category[i]]
        assert entry["num_points"] == int(np.sum(segmentation.instance == i)) >= 20
        template = entry["deformation"]["template"]  # the category's template or one of its variants
        assert template == entry["category"] or template.startswith(entry["category"] + ".")
        shape = trimesh.load(out / entry["shape"])
        mesh = trimesh.load(out / entry["mesh"])
        assert len(shape.vertices) >= 2048 and mesh.is_watertight
        # Known pose: the canonical frame is that of the instance the segment shows, and the mesh sits in it.
        pose = np.array(entry["T_world_obj"])
        inst = kept[i]
        assert np.allclose(pose, truth[inst].T_world_obj)
        assert np.mean(segmentation.instance[labels == inst] == i) > 0.99
        local = transform_points(np.linalg.inv(pose), np.asarray(mesh.vertices))
        assert np.allclose(np.ptp(local, axis=0), entry["extent"], atol=1e-6)
    assert all(skipped["num_points"] < 20 for skipped in data["skipped"])
    # The picture of the estimates: observed cloud, estimated and true shapes.
    assert main(["preview", str(ten_object_scene), "--pred", str(out), "--out", str(tmp_path / "s.png")]) == 0
    from PIL import Image

    assert Image.open(tmp_path / "s.png").size == (1200, 300)


def test_deform_none_places_the_template(ten_object_scene, untrained_model, tmp_path):
    """``--deform none --no-surface-fit`` is the paper's undeformed template; the surface fit,
    on by default, then moves it onto the observed points (and says so in objects.json)."""
    assert (
        estimate(
            ten_object_scene,
            tmp_path / "p",
            untrained_model,
            "--segmentation",
            "gt",
            "--deform",
            "none",
            "--no-surface-fit",
        )
        == 0
    )
    templates = load_templates()
    placed = load_estimates(tmp_path / "p")
    for obj in placed:
        assert obj.scale == (1.0, 1.0, 1.0) and obj.surface == 0.0
        assert np.allclose(obj.extent, templates[obj.category].extent, atol=1e-6)
    assert estimate(ten_object_scene, tmp_path / "f", untrained_model, "--segmentation", "gt", "--deform", "none") == 0
    fitted = load_estimates(tmp_path / "f")
    assert [o.category for o in fitted] == [o.category for o in placed]
    assert all(o.scale == (1.0, 1.0, 1.0) for o in fitted)
    assert (
        sum(not np.allclose(f.extent, p.extent, atol=1e-4) for f, p in zip(fitted, placed, strict=True))
        > len(placed) // 2
    )
    method = json.loads((tmp_path / "f" / "objects.json").read_text())["method"]
    assert method["surface_fit"]["enabled"] is True
    assert json.loads((tmp_path / "p" / "objects.json").read_text())["method"]["surface_fit"]["enabled"] is False


def test_small_instances_are_skipped_and_counted(capfd, ten_object_scene, untrained_model, tmp_path):
    scene = load_scene(ten_object_scene)
    cloud = fuse_scene(scene, with_labels=True)
    first = min(o.inst_id for o in scene.objects)
    members = np.flatnonzero(cloud.labels == first)
    instance = np.full(len(cloud.points), -1)
    instance[members[:10]] = 0  # 10 points: too few
    instance[members[10:]] = 1
    category = category_id(next(o.category for o in scene.objects if o.inst_id == first))
    save_segmentation(
        tmp_path / "seg",
        Segmentation(
            cloud.points,
            instance,
            np.where(instance >= 0, category, -1),
            np.array([category] * 2),
            np.array([0.9, 0.8]),
        ),
    )
    code = main(
        [
            "estimate",
            str(ten_object_scene),
            "--segmentation",
            str(tmp_path / "seg"),
            "--out",
            str(tmp_path / "p"),
            "--model",
            str(untrained_model),
        ]
    )
    captured = capfd.readouterr()
    assert code == 0
    warning = [line for line in captured.err.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "skipped 1 instance" in warning[0] and "fewer than 20 points" in warning[0]
    data = json.loads((tmp_path / "p" / "objects.json").read_text())
    assert [s["segment"] for s in data["skipped"]] == [0] and data["skipped"][0]["num_points"] == 10
    assert len(data["objects"]) == 1 and data["objects"][0]["num_points"] == len(members) - 10
    renumbered = load_segmentation(tmp_path / "p")
    assert np.all(renumbered.instance[members[:10]] == -1) and np.all(renumbered.instance[members[10:]] == 0)


def one_line_error(capsys, argv, fragment):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err


def test_bad_input_is_a_one_line_error(capsys, ten_object_scene, untrained_model, tmp_path):
    cloud = fuse_scene(load_scene(ten_object_scene), with_labels=True)
    instance = np.zeros(len(cloud.points), dtype=np.int64)
    save_segmentation(
        tmp_path / "seg", Segmentation(cloud.points, instance, instance + 99, np.array([99]), np.array([1.0]))
    )
    args = ["estimate", str(ten_object_scene), "--out", str(tmp_path / "p"), "--model", str(untrained_model)]
    one_line_error(capsys, [*args, "--segmentation", str(tmp_path / "seg")], "category")
    # A model whose templates lack a category the segmentation names.
    model = load_shape_model(untrained_model)
    templates = {k: v for k, v in model.templates.items() if k != "can"}
    save_shape_model(tmp_path / "nocan.pt", model.network, SMALL, templates, {})
    can = category_id("can")
    save_segmentation(
        tmp_path / "seg2", Segmentation(cloud.points, instance, instance + can, np.array([can]), np.array([1.0]))
    )
    one_line_error(
        capsys,
        [
            "estimate",
            str(ten_object_scene),
            "--out",
            str(tmp_path / "p"),
            "--model",
            str(tmp_path / "nocan.pt"),
            "--segmentation",
            str(tmp_path / "seg2"),
        ],
        "no template for category 'can'",
    )
    one_line_error(capsys, [*args, "--segmentation", str(tmp_path / "missing")], "segmentation folder not found")
    (tmp_path / "bad.pt").write_bytes(b"junk")
    one_line_error(capsys, [*args[:-1], str(tmp_path / "bad.pt"), "--segmentation", "gt"], "cannot read shape model")
    same = ["estimate", str(ten_object_scene), "--out", str(tmp_path / "seg"), "--model", str(untrained_model)]
    one_line_error(capsys, [*same, "--segmentation", str(tmp_path / "seg")], "is the segmentation folder it reads")
    gt = [*args, "--segmentation", "gt"]
    one_line_error(capsys, [*gt, "--surface-fit-radius", "0"], "--surface-fit-radius must be above 0")
    one_line_error(capsys, [*gt, "--surface-fit-smoothness", "-1"], "--surface-fit-smoothness must be 0 or more")
    one_line_error(capsys, [*gt, "--surface-fit-smoothness", "inf"], "--surface-fit-smoothness must be 0 or more")
    one_line_error(capsys, [*gt, "--surface-fit-radius", "nan"], "--surface-fit-radius must be above 0")
    assert not (tmp_path / "p").exists()


def test_true_positives_match_one_to_one_by_score():
    gt = np.array([0, 0, 0, 0, 1, 1, 1, 1, -1, -1])
    pred = np.array([0, 0, 0, 1, 2, 2, 2, 2, -1, -1])
    scene = SceneInstances(gt, {0: 3, 1: 3}, pred, np.array([3, 3, 4]), np.array([0.9, 0.95, 0.5]))
    # prediction 0 covers 3/4 of gt 0 (IoU 0.75); prediction 1 only 1/4; prediction 2 has another category
    assert true_positives(scene, 0.5, min_gt_points=1) == [(0, 0)]
    assert true_positives(scene, 0.2, min_gt_points=1) == [(1, 0)]  # higher score takes gt 0 first
    assert true_positives(scene, 0.5, min_gt_points=5) == []  # both instances are too small to count


def test_chamfer_distance_by_hand():
    a = np.array([[0.0, 0, 0], [1, 0, 0]])
    b = np.array([[0.0, 0, 0], [0, 2, 0], [0, 0, 3]])
    # a->b: 0, 1 ; b->a: 0, 4, 9
    assert chamfer_distance(a, b) == pytest.approx(0.5 + 13 / 3)
    assert chamfer_distance(b, b) == 0.0


def test_evaluate_prints_table_one(capsys, ten_object_dataset, untrained_model, tmp_path):
    split = ten_object_dataset / "test"
    runs = {"none": ["--deform", "none"], "plain": ["--deform", "full", "--refine-steps", "0"], "full": []}
    for name, extra in runs.items():
        argv = ["estimate", str(split), "--segmentation", "gt", "--out", str(tmp_path / name / "test")]
        assert main([*argv, "--model", str(untrained_model), "--quiet", *extra]) == 0
    report = tmp_path / "r.json"
    argv = ["evaluate", str(split), "--json", str(report), "--quiet"]
    for name in runs:
        argv += ["--pred", str(tmp_path / name), "--name", name]
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0 and "Table I" in out and "| none |" in out and "| full |" in out
    figures = json.loads(report.read_text())["shape"]
    none, plain, fitted = (figures[name]["test"] for name in runs)
    assert none["true_positives"] == none["ground_truth"] > 5  # gt segmentation finds every counted instance
    # Untrained heads output the undeformed template, so without fitting both rows agree;
    # the test-time fitting to the observed points then brings the shapes closer to the truth.
    assert plain["CD_mm2"] == pytest.approx(none["CD_mm2"], rel=1e-4)
    assert fitted["CD_mm2"] < 0.8 * none["CD_mm2"]
    # The figure is the spec's CD of the written shapes against gt_shapes.
    scene = load_scene(split / "000000")
    first = none["instances"][0]
    obj = next(o for o in scene.objects if o.inst_id == first["inst_id"])
    estimate_of = {o.T_world_obj.tobytes(): o for o in load_estimates(tmp_path / "none" / "test" / "000000")}
    predicted = estimate_of[obj.T_world_obj.tobytes()].shape_points
    truth = transform_points(obj.T_world_obj, subsample(scene.gt_shapes[obj.inst_id]))
    assert len(predicted) == 4096 and len(truth) == 4096
    assert first["CD_mm2"] == pytest.approx(chamfer_distance(predicted, truth) * 1e6, rel=1e-9)


def test_training_runs_validates_and_resumes(tiny_dataset, tmp_path, monkeypatch):
    config = ShapeTrainConfig(epochs=2, batch_size=8, max_train_scenes=2, val_scenes=1, loss_points=128)
    first = train_shape(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert [h["epoch"] for h in first["history"]] == [1, 2]
    assert all(h["val_full"] > 0 and h["val_none"] > 0 for h in first["history"])
    model = load_shape_model(tmp_path / "a.pt")
    assert model.config == SMALL and set(model.templates) == set(load_templates())
    assert model.templates["bottle.sprayer"].category == "bottle"
    per_template = first["train_instances_per_template"]
    assert sum(per_template.values()) == first["train_instances"] and set(per_template) <= set(model.templates)
    # The same seed reproduces the weights, also when the run is killed after epoch 1 and resumed.
    saves = []

    def save_then_stop(path, payload):
        save_torch(path, payload)
        saves.append(path)
        raise KeyboardInterrupt

    monkeypatch.setattr("clutter_shape.training.checkpoint.save_torch", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        train_shape(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False)
    monkeypatch.undo()
    assert saves == [tmp_path / "b.pt.checkpoint"] and not (tmp_path / "b.pt").exists()
    second = train_shape(tiny_dataset, tmp_path / "b.pt", config, SMALL, progress=False)
    again = load_shape_model(tmp_path / "b.pt").network
    for (name, a), (_, b) in zip(model.network.state_dict().items(), again.state_dict().items(), strict=True):
        assert torch.allclose(a.float(), b.float(), atol=1e-6), name
    assert second["history"] == first["history"]
    resumed = train_shape(tiny_dataset, tmp_path / "a.pt", config, SMALL, progress=False)
    assert resumed["history"] == first["history"]  # nothing left to train


def test_the_shipped_model_beats_the_template(ten_object_dataset, tmp_path):
    """The model `estimate` uses by default, trained by `train shape` (README): on a fresh scene
    of held-out instances its shapes are closer to the truth than the undeformed template,
    and closer still after the surface fit (the default)."""
    assert SHIPPED_SHAPE_MODEL.is_file()
    scene_dir = ten_object_dataset / "test" / "000000"
    scene = load_scene(scene_dir)
    totals = {}
    for name, flags in (
        ("none", ["--deform", "none", "--no-surface-fit"]),
        ("cage", ["--no-surface-fit"]),
        ("full", []),
    ):
        out = tmp_path / name
        assert main(["estimate", str(scene_dir), "--segmentation", "gt", "--out", str(out), "--quiet", *flags]) == 0
        by_pose = {o.T_world_obj.tobytes(): o for o in load_estimates(out)}
        totals[name] = np.mean(
            [
                chamfer_distance(
                    by_pose[o.T_world_obj.tobytes()].shape_points,
                    transform_points(o.T_world_obj, scene.gt_shapes[o.inst_id]),
                )
                for o in scene.objects
                if o.T_world_obj.tobytes() in by_pose
            ]
        )
    assert totals["cage"] < 0.85 * totals["none"], totals
    assert totals["full"] < totals["cage"], totals  # the surface fit after the box cage
